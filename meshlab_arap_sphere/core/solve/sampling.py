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

A part that curves one way only (a finger, a tail, a blade's edge) needs its
samples close together across the curve and not along it: the error of a
triangle of sizes h1, h2 along the principal directions is about
k1 h1^2 + k2 h2^2.  :func:`sampling_metric` gives each face a target metric
of determinant 1 whose axes are the principal directions, in which the
objective measures the inverse map's stretch: the isotropic stretch asked
the same spacing both ways and bought it on a long finger with area.
"""
from __future__ import annotations

import numpy as np

from ...options import SAMPLING_AREA_WEIGHT, SAMPLING_STRETCH_POWER, SAMPLING_STRETCH_WEIGHT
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
#: the target metric's eigenvalue ratio is ((k1^2 + floor^2) / (k2^2 + floor^2))^EXPONENT,
#: capped at ANISOTROPY_RANGE.  1/2 is the ratio k1 / k2 at which a triangle's error
#: k1 h1^2 + k2 h2^2 is least for its area; the map's rigidity and area terms pull back from
#: the target, and 1 reached the lower remesh error on the shared meshes (docs/results.md,
#: "The sampling objective": hand_closed L5 RMS 0.034 % at 1/2, 0.031 % at 1)
ANISOTROPY_EXPONENT = 1.0
ANISOTROPY_RANGE = 16.0


def _vertex_normals(V, F):
    """Unit area-weighted vertex normals, (n, 3) float64 (zero where the faces cancel)."""
    normals = cross_rows(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    vertex_normals = np.zeros_like(V)
    for k in range(3):
        np.add.at(vertex_normals, F[:, k], normals)
    length = np.linalg.norm(vertex_normals, axis=1)
    vertex_normals /= np.where(length > 0, length, 1.0)[:, None]
    return vertex_normals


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
    vertex_normals = _vertex_normals(V, F)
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


def _smooth_rows_over_vertices(values, F, n, weights):
    """:func:`_smooth_over_vertices` of every column of ``values`` (m, k) at once."""
    k = values.shape[1]
    slots = (F[:, :, None] * k + np.arange(k)).reshape(-1)
    weighted = np.repeat((values * weights[:, None])[:, None, :], 3, axis=1).reshape(-1)
    at_vertex = np.bincount(slots, weights=weighted, minlength=n * k).reshape(n, k)
    weight_at_vertex = np.bincount(F.ravel(), weights=np.repeat(weights, 3), minlength=n)
    at_vertex /= np.where(weight_at_vertex > 0, weight_at_vertex, 1.0)[:, None]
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
        map's squared stretch in :func:`sampling_metric` to SAMPLING_STRETCH_POWER,
        area and stretch measured against :func:`sampling_density`.
    use_kernels : bool or None

    Returns
    -------
    PolishObjective
    """
    if options.objective == "sampling":
        return PolishObjective(V, F, options.polish_angle_weight,
                               options.polish_area_weight + SAMPLING_AREA_WEIGHT,
                               SAMPLING_STRETCH_WEIGHT, density=sampling_density(V, F),
                               metric=sampling_metric(V, F),
                               stretch_power=SAMPLING_STRETCH_POWER, use_kernels=use_kernels)
    return PolishObjective(V, F, options.polish_angle_weight, options.polish_area_weight,
                           use_kernels=use_kernels)


def _dot(a, b):
    """Row-wise dot products of two (k, 3) arrays, (k,)."""
    return np.einsum("ij,ij->i", a, b)


def _face_frames(V, F):
    """Per-face orthonormal tangent frame: t1 along the first edge, t2 = n x t1, both (m, 3)."""
    e1, e2 = V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
    normal = cross_rows(e1, e2)
    normal /= np.maximum(np.sqrt(_dot(normal, normal)), 1e-300)[:, None]
    t1 = e1 / np.maximum(np.sqrt(_dot(e1, e1)), 1e-300)[:, None]
    return t1, cross_rows(normal, t1)


def _squared_shape_operators(V, F, t1, t2):
    """S^2 of every face's shape operator S (from the turn of the vertex normals, symmetrised),
    in the face's frame: (m, 3) (C00, C01, C11)."""
    vertex_normals = _vertex_normals(V, F)
    e1, e2 = V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
    n1 = vertex_normals[F[:, 1]] - vertex_normals[F[:, 0]]
    n2 = vertex_normals[F[:, 2]] - vertex_normals[F[:, 0]]
    l1, x2, y2 = _dot(e1, t1), _dot(e2, t1), _dot(e2, t2)    # the edges in the frame
    ok = (l1 > 0) & (y2 > 0)
    l1, y2 = np.where(ok, l1, 1.0), np.where(ok, y2, 1.0)
    # S = D E^-1, D the normals' turns in the frame, E^-1 = [[1/l1, -x2/(l1 y2)], [0, 1/y2]]
    d00, d01, d10, d11 = _dot(n1, t1), _dot(n2, t1), _dot(n1, t2), _dot(n2, t2)
    s00 = d00 / l1
    s11 = d11 / y2 - d10 * x2 / (l1 * y2)
    s01 = 0.5 * (d01 / y2 - d00 * x2 / (l1 * y2) + d10 / l1)
    s00, s01, s11 = (np.where(ok, x, 0.0) for x in (s00, s01, s11))
    return np.stack([s00 * s00 + s01 * s01, s01 * (s00 + s11), s01 * s01 + s11 * s11], axis=1)


def _lift(C, t1, t2):
    """2x2 tensors (m, 3) in the face frames as 3x3 ones, the 6 entries (m, 6) xx yy zz xy xz yz."""
    rows = []
    for a, b in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)):
        rows.append(C[:, 0] * t1[:, a] * t1[:, b] + C[:, 2] * t2[:, a] * t2[:, b]
                    + C[:, 1] * (t1[:, a] * t2[:, b] + t2[:, a] * t1[:, b]))
    return np.stack(rows, axis=1)


def _restrict(T, u, v):
    """u^T T v for the 3x3 symmetric tensors T (m, 6) of :func:`_lift`, (m,)."""
    xx, yy, zz, xy, xz, yz = T.T
    return (xx * u[:, 0] * v[:, 0] + yy * u[:, 1] * v[:, 1] + zz * u[:, 2] * v[:, 2]
            + xy * (u[:, 0] * v[:, 1] + u[:, 1] * v[:, 0])
            + xz * (u[:, 0] * v[:, 2] + u[:, 2] * v[:, 0])
            + yz * (u[:, 1] * v[:, 2] + u[:, 2] * v[:, 1]))


def _unimodular_power(c00, c01, c11, exponent, max_ratio):
    """(C / sqrt(det C))^exponent of SPD 2x2 tensors, eigenvalue ratio capped: (m, 3)."""
    half_trace, half_gap = 0.5 * (c00 + c11), np.hypot(0.5 * (c00 - c11), c01)
    big, small = half_trace + half_gap, np.maximum(half_trace - half_gap, 1e-300)
    log_ratio = np.minimum(exponent * np.log(big / small), np.log(max_ratio))
    # eigenvector of the larger eigenvalue: (cos, sin) of half the angle of (c00 - c11, 2 c01)
    angle = 0.5 * np.arctan2(2.0 * c01, c00 - c11)
    c, s = np.cos(angle), np.sin(angle)
    up, down = np.exp(0.5 * log_ratio), np.exp(-0.5 * log_ratio)
    return np.stack([up * c * c + down * s * s, (up - down) * c * s, up * s * s + down * c * c],
                    axis=1)


def sampling_metric(V, F, exponent=ANISOTROPY_EXPONENT, max_ratio=ANISOTROPY_RANGE):
    """Unimodular target metric A of every face, in its reference frame: (m, 3) (A00, A01, A11).

    The stretch term of the sampling objective measures the inverse map's stretch in this
    metric: tr(A (J^T J)^-1).  A remesh triangle of sizes h1, h2 along the principal
    directions leaves an error of about k1 h1^2 + k2 h2^2; for a given area the error is
    least at k1 h1^2 = k2 h2^2, which the term's minimum gives with A ~ diag(k1, k2)
    (``exponent`` 1/2 of the squared curvatures; the default, ANISOTROPY_EXPONENT, asks for
    more, as the map's other terms pull back from it), normalised to det 1 (the scalar
    density stays :func:`sampling_density`'s) and capped at ``max_ratio`` between its
    eigenvalues.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
        Outward-oriented triangles.
    exponent, max_ratio : float
        Of the eigenvalue ratio of (k^2 + floor^2) (CURVATURE_FLOOR), smoothed as the density.

    Returns
    -------
    (m, 3) float64
        In the polish's reference frame: first axis along V[F[:, 1]] - V[F[:, 0]], second in
        the face's plane to its left.  The identity on a sphere and on flat parts.
    """
    V_unit, _ = normalised_mesh(np.asarray(V, dtype=np.float64))
    F = np.asarray(F, dtype=np.int64)
    area = 0.5 * doubled_areas(V_unit, F)
    t1, t2 = _face_frames(V_unit, F)
    T = _lift(_squared_shape_operators(V_unit, F, t1, t2), t1, t2)
    for _ in range(_SMOOTHING_PASSES):          # smoothed in 3-D, where the faces' frames meet
        T = _smooth_rows_over_vertices(T, F, len(V_unit), area)
    floor_sq = CURVATURE_FLOOR ** 2
    return _unimodular_power(_restrict(T, t1, t1) + floor_sq, _restrict(T, t1, t2),
                             _restrict(T, t2, t2) + floor_sq, exponent, max_ratio)
