"""Closest points of a triangle mesh to query points (exact point-triangle distances).

Arrays in and out; used by the template alignment and by the remesh's snapping of
samples onto the surface's features.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["closest_points"]


def _closest_on_triangles(P, A, B, C):
    """Closest points of triangles ``ABC`` to ``P`` (all (N, 3)): (barycentrics (N, 3), squared
    distances (N,)); degenerate triangles by their edges."""
    AB, AC, AP = B - A, C - A, P - A
    dot = lambda x, y: np.einsum("ij,ij->i", x, y)     # noqa: E731
    d00, d01, d11, d20, d21 = dot(AB, AB), dot(AB, AC), dot(AC, AC), dot(AP, AB), dot(AP, AC)
    denom = d00 * d11 - d01 * d01
    ok = denom > 1e-300 * np.maximum(d00 * d11, 1e-300)
    safe = np.where(ok, denom, 1.0)
    v, w = (d11 * d20 - d01 * d21) / safe, (d00 * d21 - d01 * d20) / safe
    bary = np.stack([1.0 - v - w, v, w], axis=1)
    inside = ok & (bary.min(axis=1) >= 0.0)
    best = np.where(inside, ((A + v[:, None] * AB + w[:, None] * AC - P) ** 2).sum(1), np.inf)
    bary = np.where(inside[:, None], bary, 0.0)
    corners = (A, B, C)
    for i, j in ((0, 1), (1, 2), (2, 0)):
        X, Y = corners[i], corners[j]
        edge = Y - X
        t = np.clip(dot(P - X, edge) / np.maximum(dot(edge, edge), 1e-300), 0.0, 1.0)
        dist = ((X + t[:, None] * edge - P) ** 2).sum(1)
        better = dist < best
        best = np.where(better, dist, best)
        edge_bary = np.zeros_like(bary)
        edge_bary[:, i], edge_bary[:, j] = 1.0 - t, t
        bary = np.where(better[:, None], edge_bary, bary)
    return bary, best


def closest_points(V, F, P, k=12, tree=None):
    """Closest surface points of a triangle mesh to query points.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    P : (p, 3) float64
        Query points.
    k : int
        Faces tested per point: those with the ``k`` nearest centroids.
    tree : scipy.spatial.cKDTree, optional
        Of the face centroids ``V[F].mean(1)`` (built when not given).

    Returns
    -------
    face : (p,) int64
    bary : (p, 3) float64
        Barycentrics of the closest point in that face.
    distance : (p,) float64
    """
    k = int(min(k, len(F)))
    if tree is None:
        tree = cKDTree(V[F].mean(axis=1))
    _, cand = tree.query(P, k=k)
    cand = np.asarray(cand, dtype=np.int64).reshape(len(P), k)
    tri = V[F[cand.ravel()]]
    bary, dist = _closest_on_triangles(np.repeat(P, k, axis=0), tri[:, 0], tri[:, 1], tri[:, 2])
    j = np.argmin(dist.reshape(len(P), k), axis=1)
    pick = np.arange(len(P)) * k + j
    return cand[np.arange(len(P)), j], bary[pick], np.sqrt(dist[pick])
