"""The sphere a remesh needs: where an icosphere pulled back should sample densely.

An icosphere samples the sphere evenly, so a map's area ratio s1 s2 of a
face is the density at which the remesh samples it.  A remesh's distance to
the surface comes from its flat triangles cutting across curved parts:
about kappa h^2 for a triangle of size h on a part of curvature kappa.  For a
fixed number of samples the squared error, integrated over the surface,
is smallest when the density grows as |kappa|^(2/3); :func:`sampling_density`
gives that target per face, floored so that flat parts keep a share of the
samples, and the sampling objective of the polish (:mod:`.polish`) measures
its area and stretch terms against it.
"""
from __future__ import annotations

import numpy as np

from ...options import SAMPLING_AREA_WEIGHT, SAMPLING_STRETCH_WEIGHT
from ..geometry.faces import doubled_areas
from ..geometry.linalg3 import cross_rows
from ..geometry.metrics import normalised_mesh
from .polish import PolishObjective

#: the density follows (kappa^2 + floor^2)^EXPONENT, kappa in 1 / (unit bounding box)
CURVATURE_EXPONENT = 1.0 / 3.0
#: flat parts are sampled as if they curved this much (a sphere of radius 1/4 of the unit
#: bounding box): without a floor a cube's faces would get no samples
CURVATURE_FLOOR = 4.0
#: largest ratio of a face's target density to the mean (the remesh's worst error lies
#: where a part is sampled sparsely, so no part may be starved)
DENSITY_RANGE = 8.0
_SMOOTHING_PASSES = 2


def face_curvature(V, F):
    """Root-mean-square normal curvature of every face, from the turn of the vertex normals.

    Parameters
    ----------
    V : (n, 3) float64
        Vertices, scaled to a unit bounding box by the caller.
    F : (m, 3) int64
        Outward-oriented triangles.

    Returns
    -------
    (m,) float64
        sqrt of the mean of |n_i - n_j|^2 / |x_i - x_j|^2 over the face's edges.
    """
    normals = cross_rows(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    vertex_normals = np.zeros_like(V)
    for k in range(3):
        np.add.at(vertex_normals, F[:, k], normals)
    length = np.linalg.norm(vertex_normals, axis=1)
    vertex_normals /= np.where(length > 0, length, 1.0)[:, None]
    squared = np.zeros(len(F))
    for i, j in ((0, 1), (1, 2), (2, 0)):
        turn = vertex_normals[F[:, i]] - vertex_normals[F[:, j]]
        edge = V[F[:, i]] - V[F[:, j]]
        edge_sq = np.einsum("ij,ij->i", edge, edge)
        squared += np.einsum("ij,ij->i", turn, turn) / np.where(edge_sq > 0, edge_sq, np.inf)
    return np.sqrt(squared / 3.0)


def _smooth_over_vertices(values, F, n, weights):
    """Face values averaged through their vertices (area weighted), one pass."""
    at_vertex = np.zeros(n)
    weight_at_vertex = np.zeros(n)
    for k in range(3):
        np.add.at(at_vertex, F[:, k], values * weights)
        np.add.at(weight_at_vertex, F[:, k], weights)
    at_vertex /= np.where(weight_at_vertex > 0, weight_at_vertex, 1.0)
    return at_vertex[F].mean(axis=1)


def sampling_density(V, F, exponent=CURVATURE_EXPONENT, floor=CURVATURE_FLOOR,
                     density_range=DENSITY_RANGE):
    """Target share of the sphere's area per unit of mesh area, for every face.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
        Outward-oriented triangles.
    exponent, floor, density_range : float
        The density is ``(kappa^2 + floor^2)^exponent`` (module docstring),
        clipped to ``[mean / density_range, mean * density_range]``.

    Returns
    -------
    (m,) float64
        Positive, with mesh-area-weighted mean 1 (1 everywhere: area preserving).
    """
    V_unit, _ = normalised_mesh(np.asarray(V, dtype=np.float64))
    F = np.asarray(F, dtype=np.int64)
    area = 0.5 * doubled_areas(V_unit, F)
    curvature_sq = face_curvature(V_unit, F) ** 2
    for _ in range(_SMOOTHING_PASSES):
        curvature_sq = _smooth_over_vertices(curvature_sq, F, len(V_unit), area)
    density = (curvature_sq + floor * floor) ** exponent
    weights = area / area.sum()
    for _ in range(3):          # clip about the mean, which the clipping moves a little
        mean = float(np.dot(weights, density))
        density = np.clip(density, mean / density_range, mean * density_range)
    return density / float(np.dot(weights, density))


def polish_objective(V, F, options, use_kernels=None):
    """The polish's objective P for ``options.objective`` (:class:`~.polish.PolishObjective`).

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
        Outward-oriented triangles.
    options : MappingOptions
        'rigidity': D_rigidity + w_angle D_angle + w_area D_area* (the
        options' weights); 'sampling': the area weight raised by
        SAMPLING_AREA_WEIGHT, plus SAMPLING_STRETCH_WEIGHT times the inverse
        map's squared L2 stretch, area and stretch measured against
        :func:`sampling_density`.
    use_kernels : bool or None

    Returns
    -------
    PolishObjective
    """
    if options.objective == "sampling":
        return PolishObjective(V, F, options.polish_angle_weight,
                               options.polish_area_weight + SAMPLING_AREA_WEIGHT,
                               SAMPLING_STRETCH_WEIGHT, density=sampling_density(V, F),
                               use_kernels=use_kernels)
    return PolishObjective(V, F, options.polish_angle_weight, options.polish_area_weight,
                           use_kernels=use_kernels)
