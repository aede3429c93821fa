"""Remeshing through the sphere, arrays in and out: pull an icosphere back onto the surface.

A certified spherical map ``U`` of a closed genus-0 mesh ``(V, F)`` is a
bijection between the surface and the sphere (each flat mesh triangle goes to
the central projection of the flat chord triangle ``U[F]``).  Every vertex of
an icosphere of level ``L`` (``10 * 4**L + 2`` vertices) is located in the
spherical triangulation and placed at the same barycentric combination of the
original surface positions; the icosphere's faces are kept, so the result is
closed, manifold and genus 0, with subdivision connectivity (the start of
multiresolution editing, compression and geometry images).  With ``snap``, the
samples nearest to the surface points the remesh would miss most (tips,
corners, bumps between samples) move onto them (:mod:`.snapping`).
"""
from __future__ import annotations

import time

import numpy as np
from scipy.spatial import cKDTree

from ...errors import CertificationError
from ...options import ICOSPHERE_DEFAULT_LEVEL, ICOSPHERE_MAX_LEVEL
from ..geometry.frame import model_alignment, principal_frame
from ..geometry.linalg3 import unit_rows
from .snapping import snap_samples

__all__ = ["icosphere", "icosphere_level_for", "locate_points_on_sphere_map",
           "resample_through_sphere"]


def icosphere(level):
    """Unit icosphere by ``level`` rounds of 1-to-4 subdivision.

    Parameters
    ----------
    level : int >= 0

    Returns
    -------
    V : (10 * 4**level + 2, 3) float64
        Unit vectors.
    F : (20 * 4**level, 3) int64
        Outward (counter-clockwise seen from outside) triangles.
    """

    level = int(level)
    if level < 0:
        raise ValueError(f"icosphere level must be >= 0, got {level}")
    t = (1.0 + 5.0 ** 0.5) / 2.0
    V = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0],
                  [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], dtype=np.float64)
    F = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
                  [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
                  [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
                  [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]], dtype=np.int64)
    V /= np.linalg.norm(V, axis=1)[:, None]
    for _ in range(level):
        edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        keys = edges[:, 0] * len(V) + edges[:, 1]
        uniq, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
        ends = edges[first]
        mid = V[ends[:, 0]] + V[ends[:, 1]]
        mid /= np.linalg.norm(mid, axis=1)[:, None]
        m = inverse.reshape(3, -1).T + len(V)          # (faces, 3): midpoints of ab, bc, ca
        V = np.vstack([V, mid])
        a, b, c = F.T
        ab, bc, ca = m.T
        F = np.vstack([np.c_[a, ab, ca], np.c_[b, bc, ab], np.c_[c, ca, bc], np.c_[ab, bc, ca]])
    return V, F


def icosphere_level_for(n_vertices):
    """Smallest icosphere level with at least ``n_vertices`` vertices.

    Parameters
    ----------
    n_vertices : int >= 1

    Returns
    -------
    int
        ``L`` with ``10 * 4**L + 2 >= n_vertices`` (capped at ``ICOSPHERE_MAX_LEVEL``).
    """
    level = 0
    while 10 * 4 ** level + 2 < n_vertices and level < ICOSPHERE_MAX_LEVEL:
        level += 1
    return level


def _gnomonic_scores(P, cross, faces):
    """Barycentrics of points in candidate faces (central projection).

    Parameters
    ----------
    P : (n, 3) float64 unit points.
    cross : (m, 3, 3) float64
        Per face the rows ``u1 x u2``, ``u2 x u0``, ``u0 x u1``.
    faces : (n, k) int64 candidate face indices.

    Returns
    -------
    bary : (n, k, 3) float64
        ``lambda_i = det(p, u_{i+1}, u_{i+2}) / sum_j det(...)``: the
        barycentrics of the point where the ray through ``p`` meets the plane
        of the chord triangle.
    score : (n, k) float64
        ``min_i lambda_i`` (>= 0 inside), ``-inf`` when the ray hits the
        triangle's plane behind the origin (the antipodal side).
    """

    raw = np.einsum("nd,nkjd->nkj", P, cross[faces])
    total = raw.sum(axis=2)
    front = total > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        bary = raw / np.where(front, total, 1.0)[..., None]
    score = np.where(front, bary.min(axis=2), -np.inf)
    return bary, score


def _nearest_face_candidates(P, cross, centroid, k):
    """Best of the ``k`` faces with the nearest centroids: (face, bary, score) per point."""
    k = int(min(max(k, 1), len(centroid)))
    _, cand = cKDTree(centroid).query(P, k=k)
    cand = np.asarray(cand, dtype=np.int64).reshape(len(P), k)
    face = np.empty(len(P), dtype=np.int64)
    bary = np.empty((len(P), 3), dtype=np.float64)
    best_score = np.empty(len(P), dtype=np.float64)
    for lo in range(0, len(P), 65536):           # chunks bound the (n, k, 3) temporaries
        sl = slice(lo, lo + 65536)
        b_all, s_all = _gnomonic_scores(P[sl], cross, cand[sl])
        j = np.argmax(s_all, axis=1)
        rows = np.arange(len(j))
        face[sl] = cand[sl][rows, j]
        bary[sl] = b_all[rows, j]
        best_score[sl] = s_all[rows, j]
    return face, bary, best_score


def _cap_pairs(Pm, centroid, radius):
    """(point, face) pairs where the point lies in the face's bounding cap, faces grouped
    by cap chord radius in factor-2 classes (each class one KD-tree ball search)."""
    huge = radius > 1.3   # cap near a hemisphere: containment in the cap is not implied
    cls = np.floor(np.log2(np.maximum(radius, 1e-300))).astype(np.int64)
    cls[huge] = np.iinfo(np.int64).max
    pair_point, pair_face = [], []
    for value in np.unique(cls):
        members = np.flatnonzero(cls == value)
        if value == np.iinfo(np.int64).max:
            pi = np.repeat(np.arange(len(Pm)), len(members))
            pf = np.tile(members, len(Pm))
        else:
            r = radius[members].max() * (1 + 1e-9) + 1e-12
            hits = cKDTree(centroid[members]).query_ball_point(Pm, r)
            lengths = np.fromiter((len(h) for h in hits), dtype=np.int64, count=len(hits))
            if lengths.sum() == 0:
                continue
            pi = np.repeat(np.arange(len(Pm)), lengths)
            pf = members[np.concatenate([np.asarray(h, dtype=np.int64) for h in hits if h])]
        pair_point.append(pi)
        pair_face.append(pf)
    if not pair_point:
        return None
    return np.concatenate(pair_point), np.concatenate(pair_face)


def _locate_exactly(P, miss, cross, centroid, radius, face, bary, best_score):
    """Improve ``face``, ``bary``, ``best_score`` in place for the points ``miss``."""
    pairs = _cap_pairs(P[miss], centroid, radius)
    if pairs is None:
        return
    pi, pf = pairs
    b_pairs, s_pairs = _gnomonic_scores(P[miss][pi], cross, pf[:, None])
    s_pairs = s_pairs[:, 0]
    b_pairs = b_pairs[:, 0]
    order = np.lexsort((-s_pairs, pi))            # best score first per point
    first = order[np.r_[True, pi[order][1:] != pi[order][:-1]]]
    improve = s_pairs[first] > best_score[miss[pi[first]]]
    sel = first[improve]
    tgt = miss[pi[sel]]
    face[tgt] = pf[sel]
    bary[tgt] = b_pairs[sel]
    best_score[tgt] = s_pairs[sel]


def locate_points_on_sphere_map(U, F, P, *, k=8, tol=1e-9, return_info=False):
    """Find the spherical triangle of a sphere map containing each point.

    Parameters
    ----------
    U : (n, 3) float64
        A bijective, origin-centred sphere map (any radius), e.g. a certified
        :class:`~meshlab_arap_sphere.SphereMap`'s ``U`` or a Tutte map.
    F : (m, 3) int
        Its positively oriented triangles.
    P : (p, 3) float64
        Query directions (normalised internally; zero rows are not allowed).
    k : int
        Nearest face centroids tested first (a KD-tree on the normalised
        centroids).  Points not inside any of them are located exactly: a
        face can contain ``p`` only if ``|p - c_f| <= r_f``, ``r_f`` the
        chord radius of the face's bounding cap, so faces are grouped by
        ``r_f`` (powers of two) and each group's KD-tree is searched with a
        ball of that group's largest ``r_f``.
    tol : float
        A point counts as inside a face when all its barycentrics are
        ``>= -tol`` (points on edges and vertices are found).
    return_info : bool
        Also return a dict ``{'knn_hits', 'fallback', 'worst_score'}``.

    Returns
    -------
    face : (p,) int64
        Containing face of each point.
    bary : (p, 3) float64
        Barycentrics in that face (clipped to >= 0, summing to 1) of the
        point where the ray through ``p`` meets the flat chord triangle
        (gnomonic barycentrics: exact inverse of the piecewise-linear map).
    info : dict, only with ``return_info``

    Raises
    ------
    CertificationError
        Some point lies in no face by more than ``1e-6`` (the map is not a
        bijection onto the sphere: flipped faces or a gap).
    """

    U = unit_rows(U)
    F = np.asarray(F, dtype=np.int64)
    P = unit_rows(P)
    a, b, c = U[F[:, 0]], U[F[:, 1]], U[F[:, 2]]
    cross = np.stack([np.cross(b, c), np.cross(c, a), np.cross(a, b)], axis=1)
    centroid = unit_rows(a + b + c)
    face, bary, best_score = _nearest_face_candidates(P, cross, centroid, k)
    miss = np.flatnonzero(best_score < -tol)
    knn_hits = len(P) - len(miss)
    if len(miss):
        radius = np.sqrt(np.max(np.stack([((a - centroid) ** 2).sum(1),
                                          ((b - centroid) ** 2).sum(1),
                                          ((c - centroid) ** 2).sum(1)]), axis=0))
        _locate_exactly(P, miss, cross, centroid, radius, face, bary, best_score)
    worst = float(best_score.min()) if len(P) else 0.0
    if worst < -1e-6:
        n_bad = int(np.sum(best_score < -1e-6))
        raise CertificationError(
            f"{n_bad} of {len(P)} points lie in no triangle of the sphere map (worst barycentric "
            f"{worst:.3g}): the map is not a bijection onto the sphere")
    bary = np.clip(bary, 0.0, None)
    bary /= bary.sum(axis=1, keepdims=True)
    if return_info:
        return face, bary, {"knn_hits": int(knn_hits), "fallback": int(len(miss)), "worst_score": worst}
    return face, bary


# --------------------------------------------------------------------------
# resampling
# --------------------------------------------------------------------------
def resample_through_sphere(V, F, U, level=ICOSPHERE_DEFAULT_LEVEL, *, return_info=False,
                            canonical=True, snap=False):
    """Pull an icosphere back onto the surface through a sphere map.

    Parameters
    ----------
    V : (n, 3) float64
        Surface positions.
    F : (m, 3) int
        Faces of both the surface and the sphere map.
    U : (n, 3) float64
        Bijective origin-centred sphere map of ``(V, F)``.
    level : int
        Icosphere level; the output has ``10 * 4**level + 2`` vertices.
    return_info : bool
        Also return the point-location info dict (see
        :func:`locate_points_on_sphere_map`) plus ``seconds``.
    canonical : bool
        Sample the sphere, turned to face like the model, at the icosphere
        laid in the model's principal frame (:mod:`.frame`): the remesh then
        turns with the model whatever the sphere's own rotation, so copies
        of one shape give remeshes that correspond vertex for vertex.  False:
        the icosphere as it is, on ``U`` as given.
    snap : bool
        Move the samples nearest to the surface vertices the remesh misses
        most (tips, corners, bumps) onto them, where that keeps the spherical
        triangulation fold-free and lowers the local error
        (:func:`.snapping.snap_samples`); ``info['snapped']`` counts them.

    Returns
    -------
    V_new : (10 * 4**level + 2, 3) float64
        Surface points: each icosphere vertex at the barycentric combination
        of ``V`` over the face of ``U`` that contains it.
    F_ico : (20 * 4**level, 3) int64
        The icosphere's faces (closed, manifold, genus 0; outward when the
        map is positively oriented).
    info : dict, only with ``return_info``
    """

    t = time.perf_counter()
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    S, F_ico = icosphere(level)
    if canonical:
        _, axes, ties = principal_frame(V, F)
        R, _ = model_alignment(V, F, U)
        S = S @ axes @ R           # in U's own frame: R^T (the icosphere in the model's frame)
    face, bary, info = locate_points_on_sphere_map(U, F, S, return_info=True)
    if canonical:
        info["frame_sign_ties"] = ties
    V_new = np.einsum("pi,pid->pd", bary, V[F[face]])
    if snap:
        _, V_new, moved = snap_samples(V, F, U, S, F_ico, V_new)
        info["snapped"] = int(moved.sum())
    info["seconds"] = time.perf_counter() - t
    if return_info:
        return V_new, F_ico, info
    return V_new, F_ico
