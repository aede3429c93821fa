"""Initial maps of a closed genus-0 mesh onto the unit sphere.

The ARAP iteration of the paper (Section 7.1) starts from a valid embedding.
Three classical constructions are offered, all returning points on the unit
sphere, positively oriented (``det[u0, u1, u2] > 0`` for the faces in their
given, outward order) and Möbius balanced (the mesh-area-weighted centroid of
the vertices is at the origin):

* :func:`tutte_map` -- puncture one face, Tutte embedding (uniform weights)
  of the remaining disk into an equilateral triangle, inverse stereographic
  projection.  Bijective by construction (convex combination map).
* :func:`conformal_map` -- the linear spherical conformal map of Choi, Lam
  and Lui: cotangent Laplacian with the punctured face at its true shape as
  Dirichlet boundary, inverse stereographic projection, a south-pole
  correction step.  Cotangent weights may be negative, so flips are possible
  and are left visible.
* :func:`harmonic_map` -- Gu-Yau style harmonic map: implicit tangential
  heat flow of the cotangent Laplacian started from the Tutte map, projected
  to the sphere and Möbius centred after every step.

:func:`initial_map` picks one and falls back to Tutte when the requested map
is not flip free.
"""
from __future__ import annotations

import time

import numpy as np

from ...errors import InitialMapError
from ..compiled import jit
from ..geometry.charts import (inverse_stereographic, inverse_stereographic_from_south,
                               rotation_to_north, stereographic_from_south)
from ..geometry.faces import (defect_counts, degenerate_faces, face_orientation, flipped_count,
                              flipped_faces)
from ..geometry.frame import vertex_area_weights
from ..geometry.laplacians import cotan_laplacian, uniform_laplacian
from ..geometry.linsolve import SPDSolver as _SPDSolver
from ..geometry.sparse import csr_from_triplets, triplets_of

METHODS = ("conformal", "tutte", "harmonic")
#: the method ``init='auto'`` and the plugin's initial-map filter use
DEFAULT_METHOD = "conformal"


def _face_doubled_areas(P, F):
    return np.linalg.norm(np.cross(P[F[:, 1]] - P[F[:, 0]], P[F[:, 2]] - P[F[:, 0]]), axis=1)


# --------------------------------------------------------------------------
# Möbius balancing
# --------------------------------------------------------------------------
def _mobius_automorphism(U, c, n_faces=0):
    """Conformal automorphism of the unit sphere sending the ball point c to 0.

    ``x -> (1 - |c|^2)(x - c) / |x - c|^2 - c`` (restriction of the ball
    isometry; orientation preserving, and the points gather *away* from
    ``c/|c|``, so the weighted centroid moves towards the origin).  One
    compiled pass for the meshes of ``n_faces`` faces :mod:`.jit` compiles for.
    """
    one_minus = (1.0 - np.linalg.norm(c)) * (1.0 + np.linalg.norm(c))
    compiled = jit.compiled_module("kernels_faces", n_faces)
    if compiled is not None:
        return compiled.mobius_automorphism(U, c, one_minus)
    diff = U - c
    out = one_minus * diff / np.einsum("ij,ij->i", diff, diff)[:, None] - c
    return out / np.linalg.norm(out, axis=1)[:, None]


def mobius_balance(U, F, weights=None, max_iter=50, tol=1e-10):
    """Möbius-normalise a sphere map so its weighted centroid is the origin.

    Damped Newton iteration on the ball point ``c`` of the automorphism
    ``x -> (1-|c|^2)(x-c)/|x-c|^2 - c`` (the centring of Kazhdan et al.'s
    conformalized mean curvature flow).  Linearising at ``c = 0`` the
    centroid changes by ``-2 (I - S) c`` with ``S = sum_i w_i x_i x_i^T``,
    which gives the Newton step; far from balance the plain fixed-point step
    ``c = centroid`` is used.  A step is accepted only when it shrinks the
    centroid and does not increase the number of flipped faces (flat chord
    triangles can flip when a face's circumcircle grows past a hemisphere);
    otherwise it is halved.  So a flip-free input stays flip free.

    Parameters
    ----------
    U : (n, 3) float64
        Points on the unit sphere (they are renormalised).
    F : (m, 3) int64
        Triangles (used for the flip check).
    weights : (n,) float64 or None
        Vertex weights, e.g. :func:`vertex_area_weights` of the original mesh.
        None: uniform.  (The map's own area is useless here: a covering of
        the sphere always has its area centroid at the origin.)
    max_iter : int
        Maximum accepted Newton/fixed-point steps.
    tol : float
        Stop when the weighted centroid's norm is below ``tol``.

    Returns
    -------
    (n, 3) float64
        Balanced points on the unit sphere.
    """
    U = np.asarray(U, float)
    U = U / np.linalg.norm(U, axis=1)[:, None]
    w = np.full(len(U), 1.0 / len(U)) if weights is None else np.asarray(weights, float) / np.sum(weights)
    flips = flipped_count(U, F)
    centroid = w @ U
    for _ in range(max_iter):
        norm_c = np.linalg.norm(centroid)
        if norm_c < tol:
            break
        if norm_c < 0.5:
            S = (U * w[:, None]).T @ U
            step = np.linalg.solve(2.0 * (np.eye(3) - S), centroid)
            if not np.all(np.isfinite(step)) or np.linalg.norm(step) > 0.9:
                step = centroid
        else:
            step = centroid
        accepted = False
        for _ in range(30):
            candidate = _mobius_automorphism(U, step, len(F))
            candidate_centroid = w @ candidate
            if np.all(np.isfinite(candidate)) and np.linalg.norm(candidate_centroid) < norm_c:
                candidate_flips = flipped_count(candidate, F)
                if candidate_flips <= flips:
                    accepted = True
                    break
            step = 0.5 * step
        if not accepted:
            break
        U, centroid, flips = candidate, candidate_centroid, candidate_flips
    return U


# --------------------------------------------------------------------------
# planar disk map + stereographic projection
# --------------------------------------------------------------------------
def _triangle_quality(V, F):
    """(m,) float64 in (0, 1]: 4 sqrt(3) area / sum of squared edge lengths."""
    p0, p1, p2 = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    squared = (np.sum((p1 - p0) ** 2, 1) + np.sum((p2 - p1) ** 2, 1) + np.sum((p0 - p2) ** 2, 1))
    return 2.0 * np.sqrt(3.0) * _face_doubled_areas(V, F) / np.maximum(squared, 1e-300)


def choose_puncture_face(V, F):
    """Face to remove before the disk map: the one maximising area x quality.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64

    Returns
    -------
    int
        Face index.
    """
    return int(np.argmax(_face_doubled_areas(V, F) * _triangle_quality(V, F)))


def _solve_disk(L, boundary, boundary_xy):
    """Solve ``L x = 0`` on the interior with the boundary vertices fixed.

    Parameters
    ----------
    L : (n, n) float64 :class:`.sparse.CsrMatrix` or scipy.sparse matrix
        Laplacian (PSD); its interior block must be positive definite.
    boundary : (k,) int64
    boundary_xy : (k, 2) float64

    Returns
    -------
    (n, 2) float64
    """
    n = L.shape[0]
    rows, cols, values = triplets_of(L)
    on_boundary = np.zeros(n, dtype=bool)
    on_boundary[boundary] = True
    interior = np.flatnonzero(~on_boundary)
    local = np.full(n, -1, dtype=np.int64)
    local[interior] = np.arange(len(interior))
    xy = np.zeros((n, 2))
    xy[boundary] = boundary_xy
    inner_row = ~on_boundary[rows]
    block = inner_row & ~on_boundary[cols]                     # L_ii
    L_ii = csr_from_triplets(local[rows[block]], local[cols[block]], values[block], len(interior))
    mixed = inner_row & on_boundary[cols]                      # -L_ib @ boundary_xy
    rhs = np.stack([np.bincount(local[rows[mixed]], weights=-values[mixed] * xy[cols[mixed], c],
                                minlength=len(interior)) for c in range(2)], axis=1)
    xy[interior] = _SPDSolver(L_ii).solve(rhs)
    return xy


def _planar_to_sphere(xy, F, weights):
    """Normalise a planar disk map, project it to the sphere, orient it.

    The plane is translated to the weighted centroid and scaled to unit
    weighted RMS radius (a first Möbius normalisation, done in the plane
    where it is a similarity), then inverse stereographic projected.  If the
    majority of faces come out negatively oriented the map is mirrored
    (which keeps bijectivity).
    """
    xy = xy - weights @ xy
    xy = xy / np.sqrt(weights @ np.einsum("ij,ij->i", xy, xy))
    U = inverse_stereographic(xy)
    if np.sum(np.sign(face_orientation(U, F))) < 0:
        U[:, 0] = -U[:, 0]
    return U


# --------------------------------------------------------------------------
# the three maps
# --------------------------------------------------------------------------
def tutte_map(V, F, *, puncture=None):
    """Tutte (uniform convex-combination) map onto the unit sphere.

    Parameters
    ----------
    V : (n, 3) float64
        Closed genus-0 mesh, outward oriented.
    F : (m, 3) int64
    puncture : int or None
        Face removed before the disk map; default :func:`choose_puncture_face`.

    Returns
    -------
    (n, 3) float64
        Unit-sphere points, positively oriented, Möbius balanced with the
        mesh vertex areas.
    """
    V = np.asarray(V, float)
    F = np.asarray(F, np.int64)
    face = choose_puncture_face(V, F) if puncture is None else int(puncture)
    angles = np.pi / 2 + 2 * np.pi * np.arange(3) / 3  # counter-clockwise
    corners = np.c_[np.cos(angles), np.sin(angles)]
    xy = _solve_disk(uniform_laplacian(F, len(V)), F[face], corners)
    weights = vertex_area_weights(V, F)
    return mobius_balance(_planar_to_sphere(xy, F, weights), F, weights)


def conformal_map(V, F, *, puncture=None, south_pole_correction=True):
    """Linear spherical conformal map (Choi, Lam and Lui 2015).

    The punctured face keeps its true shape as the Dirichlet boundary of a
    cotangent-Laplace problem in the plane; the result is inverse
    stereographically projected and Möbius balanced.  The south-pole
    correction then re-solves the cotangent-Laplace problem on the half of
    the sphere around the puncture (where the first projection is most
    distorted), in the stereographic chart centred there, with the other
    half fixed; it is kept only if it does not add flipped faces.

    Parameters
    ----------
    V : (n, 3) float64
        Closed genus-0 mesh, outward oriented.
    F : (m, 3) int64
    puncture : int or None
        Face removed; default :func:`choose_puncture_face`.
    south_pole_correction : bool
        Apply the correction step.

    Returns
    -------
    (n, 3) float64
        Unit-sphere points, balanced.  Negative cotangent weights (obtuse
        meshes) may leave flipped faces; they are not hidden -- check with
        :func:`meshlab_arap_sphere.metrics.flipped_faces`.
    """
    V = np.asarray(V, float)
    F = np.asarray(F, np.int64)
    face = choose_puncture_face(V, F) if puncture is None else int(puncture)
    a, b, c = V[F[face]]
    ab, ac = b - a, c - a
    length_ab = np.linalg.norm(ab)
    x_c = ab @ ac / length_ab
    y_c = np.linalg.norm(np.cross(ab, ac)) / length_ab
    corners = np.array([[0.0, 0.0], [length_ab, 0.0], [x_c, y_c]])  # counter-clockwise
    L = cotan_laplacian(V, F)
    xy = _solve_disk(L, F[face], corners)
    weights = vertex_area_weights(V, F)
    U = mobius_balance(_planar_to_sphere(xy, F, weights), F, weights)
    if south_pole_correction:
        U_corrected = _south_pole_correction(U, F, L, face)
        if U_corrected is not None and np.sum(flipped_faces(U_corrected, F)) <= np.sum(flipped_faces(U, F)):
            U = mobius_balance(U_corrected, F, weights)
    return U


def _south_pole_correction(U, F, L, face):
    """Re-solve the half sphere around the punctured face (None if it fails)."""
    R = rotation_to_north(U[F[face]].mean(axis=0))
    rotated = U @ R.T
    xy = stereographic_from_south(rotated)  # puncture near the origin
    fixed = np.flatnonzero(rotated[:, 2] < 0.0)  # far half: |xy| > 1
    if len(fixed) < 3 or len(fixed) == len(U):
        return None
    new_xy = _solve_disk(L, fixed, xy[fixed])
    if not np.all(np.isfinite(new_xy)):
        return None
    return inverse_stereographic_from_south(new_xy) @ R


def _clamped(L):
    """Laplacian L (n, n) scipy.sparse with its negative edge weights set to zero."""
    import scipy.sparse as sp

    W = -(L - sp.diags(L.diagonal())).tocsr()
    W.data = np.maximum(W.data, 0.0)
    return (sp.diags(np.asarray(W.sum(axis=1)).ravel()) - W).tocsr()


def harmonic_energy(L, U):
    """Dirichlet energy ``tr(U^T L U) / 2`` of the map U (n, 3) for Laplacian L."""
    return 0.5 * float(np.einsum("ij,ij->", U, L @ U))


def _heat_step(solver, mass, L, U, F, weights, energy, flips, degenerate):
    """One implicit heat step of :func:`harmonic_map`, projected and Moebius centred.

    Returns (map, its energy, whether it lowers the energy, whether it adds
    flipped or degenerate faces).
    """
    stepped = solver.solve(mass @ U)
    stepped /= np.linalg.norm(stepped, axis=1)[:, None]
    if not np.all(np.isfinite(stepped)):
        return stepped, np.inf, False, False
    stepped = mobius_balance(stepped, F, weights)
    new_energy = harmonic_energy(L, stepped)
    adds_defects = (np.sum(flipped_faces(stepped, F)) > flips
                    or np.any(degenerate_faces(stepped, F) & ~degenerate))
    return stepped, new_energy, new_energy < energy * (1.0 - 1e-7), adds_defects


def harmonic_map(V, F, iterations=40, *, time_step=0.05, start=None, return_history=False):
    """Harmonic map onto the sphere (Gu, Wang, Chan, Thompson and Yau 2004).

    Implicit tangential heat flow: with the cotangent Laplacian ``L`` and
    lumped vertex areas ``M`` of the mesh scaled to area 4 pi, each step
    solves ``(M + t L) U' = M U`` (one Cholesky factorisation per time step),
    projects ``U'`` radially to the sphere and Möbius-centres it; the
    projection removes the normal part of the Laplacian, so this is the
    projected gradient flow of the harmonic energy ``tr(U^T L U) / 2``
    (which is >= 4 pi, with equality for a conformal map).  A step that adds
    flipped or degenerate faces makes the flow switch (once) to the clamped
    cotangent Laplacian (negative weights set to 0, as obtuse meshes have
    them; those steps are convex combinations of neighbours); a step that does
    not lower the energy, or flips again, is retried with a quarter of the
    time step, three retries in all; then the flow stops.  The returned
    iterate is never worse than the start in flips, so a flip-free start gives
    a flip-free result.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    iterations : int
        Maximum number of accepted heat steps.
    time_step : float
        Initial ``t`` of the implicit step (mesh normalised to area 4 pi).
    start : (n, 3) float64 or None
        Initial sphere map; default: :func:`conformal_map` if it is flip and
        degeneracy free, otherwise :func:`tutte_map`.
    return_history : bool
        Also return the energies of the accepted iterates.

    Returns
    -------
    U : (n, 3) float64
        Unit-sphere points, balanced.
    history : list of float
        Only if ``return_history``: energy of the start, then of each
        accepted step, measured with the Laplacian in use (after a switch to
        the clamped Laplacian the values are of that, larger, energy).
    """
    V = np.asarray(V, float)
    F = np.asarray(F, np.int64)
    weights = vertex_area_weights(V, F)
    if start is None:
        U = conformal_map(V, F)
        if np.any(flipped_faces(U, F)) or np.any(degenerate_faces(U, F)):
            U = tutte_map(V, F)
    else:
        U = np.asarray(start, float)
        U = U / np.linalg.norm(U, axis=1)[:, None]
    import scipy.sparse as sp

    L = cotan_laplacian(V, F).to_scipy()
    mass = sp.diags(4.0 * np.pi * weights)  # lumped mass of the mesh scaled to area 4 pi
    flips = int(np.sum(flipped_faces(U, F)))
    degenerate = degenerate_faces(U, F)
    energy = harmonic_energy(L, U)
    history = [energy]
    step, retries, clamped = time_step, 0, False
    solver = _SPDSolver((mass + step * L).tocsr())
    while len(history) <= iterations:
        stepped, new_energy, lowers_energy, adds_defects = _heat_step(
            solver, mass, L, U, F, weights, energy, flips, degenerate)
        if lowers_energy and not adds_defects:
            U, energy = stepped, new_energy
            history.append(energy)
            continue
        if retries == 3:
            break
        retries += 1
        if adds_defects and not clamped:
            clamped = True
            L = _clamped(L)
            energy = harmonic_energy(L, U)
        else:
            step *= 0.25
        solver = _SPDSolver((mass + step * L).tocsr())
    return (U, history) if return_history else U


# --------------------------------------------------------------------------
# dispatcher with fallback
# --------------------------------------------------------------------------
_BUILDERS = {
    "tutte": lambda V, F: tutte_map(V, F),
    "conformal": lambda V, F: conformal_map(V, F),
    "harmonic": lambda V, F: harmonic_map(V, F),
}


def initial_map(V, F, method=DEFAULT_METHOD):
    """Initial sphere map with a Tutte fallback.

    Parameters
    ----------
    V : (n, 3) float64
        Closed genus-0 mesh, outward oriented.
    F : (m, 3) int64
    method : {'conformal', 'tutte', 'harmonic'}

    Returns
    -------
    U : (n, 3) float64
        Unit-sphere points, positively oriented, balanced, flip free.
    info : dict
        ``requested``, ``used``, ``flipped_before_fallback`` (flipped faces
        of the requested map), ``fallback_reason`` (None or one sentence),
        ``seconds`` (total wall time).

    Raises
    ------
    ValueError
        Unknown method.
    InitialMapError
        Even the Tutte map has flipped, degenerate or non-finite faces (it is
        the error's ``tutte_map``).
    """
    if method not in _BUILDERS:
        raise ValueError(f"unknown initial map method {method!r}; choose one of {', '.join(METHODS)}")
    t0 = time.perf_counter()
    U = _BUILDERS[method](V, F)
    flipped, degenerate, nonfinite = defect_counts(U, F)
    info = {"requested": method, "used": method, "flipped_before_fallback": flipped,
            "fallback_reason": None, "seconds": 0.0}
    if flipped or degenerate or nonfinite:
        if nonfinite:
            problem = f"{nonfinite} vertices with non-finite coordinates"
        else:
            problem = f"{flipped} flipped and {degenerate} degenerate of {len(F)} faces"
        if method == "tutte":
            raise InitialMapError(f"the Tutte map has {problem}; no flip-free initial map",
                                  tutte_map=U)
        U = _BUILDERS["tutte"](V, F)
        t_flipped, t_degenerate, t_nonfinite = defect_counts(U, F)
        if t_flipped or t_degenerate or t_nonfinite:
            raise InitialMapError(
                f"the {method} map has {problem}, and the Tutte fallback has "
                f"{t_flipped} flipped, {t_degenerate} degenerate faces and "
                f"{t_nonfinite} non-finite vertices", tutte_map=U)
        info["used"] = "tutte"
        info["fallback_reason"] = f"the {method} map had {problem}, so the Tutte map was used instead."
    info["seconds"] = time.perf_counter() - t0
    return U, info
