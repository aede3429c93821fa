"""Snapping a remesh's samples onto the surface points it misses most.

An icosphere pulled back through a sphere map samples the surface wherever its
vertices happen to fall: a fin's tip, a cube's corner or the top of a bump
that falls between samples is cut off, and the remesh's largest distance to
the surface lies there.  :func:`snap_samples` moves the sample nearest (on the
sphere) to each such surface vertex onto it, so the remesh passes through it.

A move is kept only when it keeps every triangle of the sample's ring
positively oriented on the sphere, no thinner than a quarter of the ring's
thinnest before (the remesh stays the image of a fold-free spherical
triangulation), and when it lowers the local error: the largest of the
vertex's distance to the remesh and of the ring's distances to the surface.
A sample moves by less than its distance to its neighbours, so remeshes of
copies of one shape still correspond vertex for vertex, features included.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..geometry.closest import closest_points
from ..geometry.linalg3 import cross_rows, unit_rows

__all__ = ["snap_samples"]

#: barycentrics of the points at which a remesh triangle's distance to the surface is measured
_PROBES = np.array([[0.5, 0.5, 0.0], [0.0, 0.5, 0.5], [0.5, 0.0, 0.5], [1 / 3, 1 / 3, 1 / 3]])
#: faces tested per distance: those with the nearest centroids (the remesh's and the surface's
#: triangles are small against the distances that matter here)
_NEAREST = 6
#: distances under this share of the bounding box diagonal are rounding, not missed features
_NEGLIGIBLE = 1e-9
#: a ring triangle may not become thinner on the sphere than this share of the ring's thinnest
_THINNEST_SHARE = 0.25


def _face_errors(V, F, tree, X, T):
    """Largest probe distance of each triangle ``X[T]`` (k, 3) to the surface ``(V, F)``, (k,)."""
    probes = np.einsum("pj,kjd->kpd", _PROBES, X[T]).reshape(-1, 3)
    _, _, distance = closest_points(V, F, probes, k=_NEAREST, tree=tree)
    return distance.reshape(len(T), len(_PROBES)).max(axis=1)


def _sphere_dets(S, T):
    """det(s_a, s_b, s_c) of each spherical triangle ``S[T]``, (k,): 6 × the chord tetra's volume."""
    a, b, c = S[T[:, 0]], S[T[:, 1]], S[T[:, 2]]
    return np.einsum("ij,ij->i", a, cross_rows(b, c))


def _rings(F_ico, n):
    """Faces around every sample: (offsets (n + 1,), faces) in CSR form."""
    corner_face = np.repeat(np.arange(len(F_ico)), 3)
    order = np.argsort(F_ico.ravel(), kind="stable")
    counts = np.bincount(F_ico.ravel(), minlength=n)
    return np.concatenate([[0], np.cumsum(counts)]), corner_face[order]


def _ring_runs(samples, offsets, ring_faces):
    """The rings of ``samples`` one after another: (faces, start of each run, run lengths)."""
    counts = offsets[samples + 1] - offsets[samples]
    ring = np.concatenate([ring_faces[offsets[s]:offsets[s + 1]] for s in samples])
    return ring, np.concatenate([[0], np.cumsum(counts)[:-1]]), counts


def _independent(samples, F_ico, offsets, ring_faces):
    """Which of ``samples`` (in priority order) share no triangle with one before them: (k,) bool.

    A sample is taken when it comes first among all samples around each of its triangles,
    so the taken ones share no triangle; the others wait for the next round.
    """
    ring, starts, counts = _ring_runs(samples, offsets, ring_faces)
    rank = np.repeat(np.arange(len(samples)), counts)
    first = np.full(len(F_ico), len(samples))
    np.minimum.at(first, ring, rank)
    return np.logical_and.reduceat(first[ring] == rank, starts)


def _try_moves(V, F, tree, S, X, F_ico, offsets, ring_faces, samples, vertices, directions,
               missed):
    """Move each of ``samples`` (no two sharing a triangle) to its vertex where that lowers the
    local error; returns which moved, (k,) bool.  ``S`` and ``X`` are updated in place."""
    ring, starts, _ = _ring_runs(samples, offsets, ring_faces)
    T = F_ico[ring]
    thin_before = np.minimum.reduceat(_sphere_dets(S, T), starts)
    error_before = np.maximum.reduceat(_face_errors(V, F, tree, X, T), starts)
    old_S, old_X = S[samples].copy(), X[samples].copy()
    S[samples], X[samples] = directions[vertices], V[vertices]
    thin_after = np.minimum.reduceat(_sphere_dets(S, T), starts)
    error_after = np.maximum.reduceat(_face_errors(V, F, tree, X, T), starts)
    keep = ((thin_after > _THINNEST_SHARE * thin_before)
            & (error_after < np.maximum(missed[vertices], error_before)))
    S[samples[~keep]], X[samples[~keep]] = old_S[~keep], old_X[~keep]
    return keep


def snap_samples(V, F, U, S, F_ico, X, *, threshold=2.0, passes=2):
    """Move remesh samples onto the surface vertices the remesh misses most.

    Parameters
    ----------
    V : (n, 3) float64
        Surface positions.
    F : (m, 3) int64
        Faces of the surface and of its sphere map.
    U : (n, 3) float64
        Certified sphere map of ``(V, F)`` (any radius).
    S : (k, 3) float64
        The samples on the unit sphere, in ``U``'s frame.
    F_ico : (l, 3) int64
        The samples' triangles, outward.
    X : (k, 3) float64
        The remesh: the samples pulled back onto the surface.
    threshold : float
        Surface vertices farther from the remesh than ``threshold`` times the
        RMS of all such distances are snapped to, worst first.
    passes : int
        Rounds of distances and snaps (a snap changes the distances near it).

    Returns
    -------
    S : (k, 3) float64
        The samples, moved ones on the unit sphere at their vertex's direction.
    X : (k, 3) float64
        The remesh, moved samples exactly at their vertex.
    moved : (k,) bool
    """
    V, F = np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)
    S, X = np.array(S, dtype=np.float64), np.array(X, dtype=np.float64)
    directions = unit_rows(U)
    offsets, ring_faces = _rings(F_ico, len(S))
    surface_tree = cKDTree(V[F].mean(axis=1))
    moved = np.zeros(len(S), dtype=bool)
    diagonal = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    for _ in range(passes):
        _, _, missed = closest_points(X, F_ico, V, k=_NEAREST)
        worst = np.argsort(-missed, kind="stable")
        floor = max(threshold * np.sqrt(np.mean(missed ** 2)), _NEGLIGIBLE * diagonal)
        worst = worst[missed[worst] > floor]
        _, nearest = cKDTree(S).query(directions[worst])
        nearest = np.asarray(nearest, dtype=np.int64).reshape(-1)
        _, first = np.unique(nearest, return_index=True)    # each sample: its worst vertex
        first = np.sort(first)
        worst, nearest = worst[first], nearest[first]
        open_ = ~moved[nearest]
        worst, nearest = worst[open_], nearest[open_]
        while len(nearest):
            chosen = _independent(nearest, F_ico, offsets, ring_faces)
            keep = _try_moves(V, F, surface_tree, S, X, F_ico, offsets, ring_faces,
                              nearest[chosen], worst[chosen], directions, missed)
            moved[nearest[chosen][keep]] = True
            worst, nearest = worst[~chosen], nearest[~chosen]
    return S, X, moved
