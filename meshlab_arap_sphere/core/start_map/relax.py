"""Re-placing the needles a coarse-to-fine start leaves on thin parts.

The progressive start's unoptimised rounds insert each vertex into the kernel
of its ring (:mod:`.placement`): valid, but on a long thin part (a blade, a
tail) many inserted vertices sit near an edge of the kernel and make needles
on the sphere.  The polish then crawls: its steps are cut to 1/32 by the
needles about to turn over (docs/results.md, "Thin shapes").

:func:`relax_needles` moves the vertices of the faces with a corner under
:data:`NEEDLE_ANGLE_DEGREES` on the sphere, and their neighbours, to the
mean-value combination of their ring on the sphere, with the weights of the
surface (Floater's mean value coordinates of the vertex in its ring of the
3-D mesh, which reproduce the ring's own shape where the map is locally
affine): a local harmonic placement, a few Jacobi sweeps.  A vertex whose
move would fold a face (:func:`..geometry.faces.folded_faces`) goes back, so
the map stays certified.  A map without needles is returned as it is.
"""
from __future__ import annotations

import numpy as np

from ..compiled import jit
from ..geometry.faces import DEGENERATE_REL, GREAT_CIRCLE_REL, folded_faces

__all__ = ["NEEDLE_ANGLE_DEGREES", "RELAX_SWEEPS", "relax_needles"]

#: a face whose smallest corner on the sphere is under this is a needle
NEEDLE_ANGLE_DEGREES = 2.0
#: Jacobi sweeps of the re-placement
RELAX_SWEEPS = 10
#: rounds of sending back the vertices of folded faces within one sweep
_REVERT_ROUNDS = 200


def _corner_angles(X, F):
    """(m, 3) float64: the angle of every face at each of its corners (X (n, 3))."""
    # corner k lies between edge k (to the next corner) and minus edge k - 1 (to the previous)
    corners = [X[F[:, k]] for k in range(3)]
    edges = [corners[(k + 1) % 3] - corners[k] for k in range(3)]
    lengths = [np.linalg.norm(e, axis=1) for e in edges]
    angles = np.empty(F.shape, dtype=np.float64)
    for k in range(3):
        length = lengths[k] * lengths[k - 1]
        cosine = -np.einsum("ij,ij->i", edges[k], edges[k - 1]) / np.maximum(length, 1e-300)
        angles[:, k] = np.arccos(np.clip(cosine, -1.0, 1.0))
    return angles


def needle_faces(X, F, angle):
    """(m,) bool: the faces of ``X`` (n, 3) on ``F`` (m, 3) with a corner under ``angle`` radians
    (compiled for the meshes :mod:`..compiled.jit` compiles for)."""
    compiled = jit.compiled_module("kernels_measures", len(F))
    if compiled is not None:
        return compiled.smallest_corner_angles(X, F) < angle
    return _corner_angles(X, F).min(axis=1) < angle


def _surface_mean_value_rows(V, F, faces, n):
    """Row-normalised mean value weights (n, n) of the surface, rows of ``faces``' corners.

    w_ij = (tan(a/2) + tan(b/2)) / |x_j - x_i|, a and b the angles at x_i of the two
    faces on the edge ij (Floater 2003); every row of a vertex of ``faces`` is complete when
    ``faces`` holds all the faces around it.

    Returns
    -------
    rows, cols : (k,) int64
    weights : (k,) float64
        The nonzero entries, columns descending within a row: the order and the sums of
        ``scipy.sparse``'s ``diags(1 / W.sum(axis=1)) @ W``, which this replaced (so the
        maps are its bits, and the mapping path does not import scipy.sparse).
    """
    Fs = F[faces]
    half_tan = np.tan(0.5 * _corner_angles(V, Fs))
    rows, cols, weights = [], [], []
    for k in range(3):
        i = Fs[:, k]
        for other in (Fs[:, (k + 1) % 3], Fs[:, (k + 2) % 3]):
            rows.append(i)
            cols.append(other)
            weights.append(half_tan[:, k] / np.linalg.norm(V[other] - V[i], axis=1))
    key = np.concatenate(rows) * n + np.concatenate(cols)
    order = np.argsort(key, kind="stable")
    key, weights = key[order], np.concatenate(weights)[order]
    # the two faces on an edge give the same entry: summed (two terms, in either order)
    first = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    key, weights = key[first], np.add.reduceat(weights, first)
    rows, cols = key // n, key % n
    row_first = np.flatnonzero(np.r_[True, rows[1:] != rows[:-1]])
    total = np.zeros(n)
    total[rows[row_first]] = np.add.reduceat(weights, row_first)   # as scipy's row sums
    scale = np.where(total > 0, 1.0 / np.where(total > 0, total, 1.0), 0.0)
    weights = scale[rows] * weights
    descending = np.lexsort((-cols, rows))
    kept = descending[weights[descending] != 0.0]
    return rows[kept], cols[kept], weights[kept]


def _weighted_rows(W, U):
    """The product of the weights ``W`` (:func:`_surface_mean_value_rows`) with ``U`` (n, 3):
    each row's terms added in their order, from zero."""
    rows, cols, weights = W
    return np.stack([np.bincount(rows, weights=weights * U[cols, c], minlength=len(U))
                     for c in range(U.shape[1])], axis=1)


def _sweep(U, W, F_check, active):
    """One Jacobi sweep: the active vertices to their mean-value place, where nothing folds."""
    target = _weighted_rows(W, U)
    target /= np.maximum(np.linalg.norm(target, axis=1), 1e-300)[:, None]
    trial = U.copy()
    trial[active] = target[active]
    compiled = jit.compiled_module("kernels_faces", len(F_check))
    if compiled is not None:         # the rounds below in one pass each (the same bits)
        unfolded = compiled.revert_folds(U, trial, F_check, active, _REVERT_ROUNDS,
                                         GREAT_CIRCLE_REL, DEGENERATE_REL)
        return trial if unfolded else U
    pending = np.ones(len(F_check), dtype=bool)      # faces whose corners moved since checked
    for _ in range(_REVERT_ROUNDS):
        folded = np.zeros(len(F_check), dtype=bool)
        folded[pending] = folded_faces(trial, F_check[pending])
        if not folded.any():
            return trial
        back = np.zeros(len(U), dtype=bool)
        back[F_check[folded].ravel()] = True
        back &= active & np.any(trial != U, axis=1)
        if not back.any():
            break
        trial[back] = U[back]
        pending = back[F_check].any(axis=1)
    return U


def relax_needles(U, V, F, *, needle_angle_degrees=NEEDLE_ANGLE_DEGREES, sweeps=RELAX_SWEEPS):
    """Re-place the vertices around the needles of a certified map (module docstring).

    Parameters
    ----------
    U : (n, 3) float64
        Certified map on the unit sphere (no folded face).
    V : (n, 3) float64
        The surface.
    F : (m, 3) int64
        Outward-oriented triangles of both.
    needle_angle_degrees : float
    sweeps : int

    Returns
    -------
    U : (n, 3) float64
        Unit vectors; no folded face.  ``U`` itself when the map has no needle.
    moved : int
        Vertices the sweeps could move (0: none).
    """
    U = np.asarray(U, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    needles = needle_faces(U, F, np.radians(needle_angle_degrees))
    if not needles.any():
        return U, 0
    n = len(U)
    near = np.zeros(n, dtype=bool)
    near[F[needles].ravel()] = True
    touching = near[F].any(axis=1)
    active = np.zeros(n, dtype=bool)
    active[F[touching].ravel()] = True               # the needles' vertices and their neighbours
    around = np.flatnonzero(active[F].any(axis=1))   # every face of an active vertex
    # the sweeps work on these faces' vertices alone, numbered in their order (so every sum
    # is added as over the whole mesh, and a large mesh's few needles cost what they touch)
    local = np.unique(F[around])
    number = np.full(n, -1, dtype=np.int64)
    number[local] = np.arange(len(local))
    F_check = number[F[around]]
    W = _surface_mean_value_rows(np.asarray(V, dtype=np.float64)[local], F_check,
                                 np.arange(len(around)), len(local))
    start, active_local = U[local], active[local]
    relaxed = start
    for _ in range(sweeps):
        relaxed = _sweep(relaxed, W, F_check, active_local)
    moved = int(np.sum(np.any(relaxed != start, axis=1)))
    if not moved:
        return U, 0
    out = U.copy()
    out[local] = relaxed
    return out, moved
