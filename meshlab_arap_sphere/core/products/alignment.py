"""Aligning the sphere maps of a collection, arrays in and out: one rotation per sphere.

A remesh samples a sphere map at an icosphere (:mod:`.resample`); two
remeshes correspond vertex for vertex only if their spheres are turned
alike.  The rule here (see docs/collection.md):

* the rotation ``Q`` of a sphere turns the icosphere into the sphere's own
  frame: icosphere vertex ``s_i`` samples the map at ``Q s_i``;
* :func:`align_sphere` finds the ``Q`` whose remesh is closest to a
  template's remesh (same icosphere), by a spherical ICP: remesh at ``Q``,
  align the remesh to the template rigidly or with scale (weighted
  Procrustes), take for every template point the closest point of the
  aligned surface and that point's position on the sphere, and solve the
  weighted orthogonal Procrustes rotation between the icosphere directions
  and those sphere positions; until the rotation changes by less than a
  tolerance.  It starts from the best of the 24 axis permutations and signs
  of the canonical frame (:func:`canonical_rotation`), measured on a coarse
  icosphere;
* :mod:`.procrustes` aligns a whole collection to its mean with these
  (generalized Procrustes) and computes its principal modes.
"""
from __future__ import annotations

import itertools

import numpy as np
from scipy.spatial import cKDTree

from ..geometry.closest import closest_points
from ..geometry.frame import model_alignment, principal_frame, vertex_area_weights
from .resample import icosphere, locate_points_on_sphere_map

__all__ = ["ALIGN_LEVEL", "SphereLocator", "align_sphere", "apply_transform",
           "canonical_rotation", "closest_points", "icosphere_weights", "pull_back",
           "similarity_transform", "rotation_between"]

#: icosphere level of the ICP iterations (2562 samples); outputs use any level
ALIGN_LEVEL = 4
#: icosphere level on which the 24 starts are compared (162 samples)
START_LEVEL = 2
#: the closest-point iterations (the start) stop when the rotation turns by less (degrees);
#: the refinement on the vertex-wise distance when its step is shorter
ICP_TOL_DEGREES = 0.05
ROTATION_TOL_DEGREES = 0.01


def icosphere_weights(level):
    """Icosphere vertices with their shares of the sphere's area.

    Parameters
    ----------
    level : int >= 0

    Returns
    -------
    S : (10 * 4**level + 2, 3) float64
        Unit vectors (the first ones are those of every lower level).
    F : (20 * 4**level, 3) int64
    w : (10 * 4**level + 2,) float64
        Summing to 1.
    """
    S, F = icosphere(level)
    return S, F, vertex_area_weights(S, F)


def canonical_rotation(V, F, U):
    """The rotation of the icosphere that :func:`.resample.resample_through_sphere` uses.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    U : (n, 3) float64
        Sphere map of ``(V, F)``, centred at the origin.

    Returns
    -------
    Q : (3, 3) float64
        The icosphere laid in the model's principal frame, in ``U``'s frame:
        icosphere vertex ``s`` samples ``U`` at ``Q @ s``.
    """
    _, axes, _ = principal_frame(V, F)
    R, _ = model_alignment(V, F, U)
    return R.T @ axes.T


class SphereLocator:
    """Point location on one sphere map with its search structures built once (the
    alignment pulls back one map many times).

    Parameters
    ----------
    U : (n, 3) float64
        Bijective sphere map, centred at the origin.
    F : (m, 3) int64
    k : int
        Faces tested per point: those with the ``k`` nearest centroids; a point
        in none of them is located exactly by :func:`.resample.locate_points_on_sphere_map`.
    """

    def __init__(self, U, F, k=6):
        self.U = np.asarray(U, dtype=np.float64)
        self.U = self.U / np.linalg.norm(self.U, axis=1)[:, None]
        self.F = np.asarray(F, dtype=np.int64)
        a, b, c = (self.U[self.F[:, i]] for i in range(3))
        self.cross = np.stack([np.cross(b, c), np.cross(c, a), np.cross(a, b)], axis=1)
        centroid = a + b + c
        self.tree = cKDTree(centroid / np.linalg.norm(centroid, axis=1)[:, None])
        self.k = int(min(k, len(self.F)))

    def _best(self, P, k):
        """(face, barycentrics, score) of the best of the ``k`` faces with the nearest centroids."""
        _, cand = self.tree.query(P, k=k)
        cand = np.asarray(cand, dtype=np.int64).reshape(len(P), k)
        raw = np.einsum("nd,nkjd->nkj", P, self.cross[cand])
        total = raw.sum(axis=2)
        front = total > 0
        bary = raw / np.where(front, total, 1.0)[..., None]
        score = np.where(front, bary.min(axis=2), -np.inf)
        j = np.argmax(score, axis=1)
        rows = np.arange(len(P))
        return cand[rows, j], bary[rows, j], score[rows, j]

    def locate(self, P):
        """(face (p,) int64, barycentrics (p, 3) float64) of the unit directions ``P`` (p, 3)."""
        face, bary, score = self._best(P, self.k)
        miss = np.flatnonzero(score < -1e-9)
        if len(miss):                        # more candidates, then the exact search
            k = int(min(16 * self.k, len(self.F)))
            face[miss], bary[miss], score[miss] = self._best(P[miss], k)
            miss = miss[score[miss] < -1e-9]
        if len(miss):
            face[miss], bary[miss] = locate_points_on_sphere_map(self.U, self.F, P[miss])
        bary = np.clip(bary, 0.0, None)
        return face, bary / bary.sum(axis=1, keepdims=True)


def pull_back(V, F, U, Q, S, locator=None):
    """Surface points of the icosphere directions ``S`` turned by ``Q`` on the map ``U``.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    U : (n, 3) float64
        Bijective sphere map of ``(V, F)``.
    Q : (3, 3) float64
        Rotation (:func:`canonical_rotation`).
    S : (k, 3) float64
        Unit directions.
    locator : SphereLocator, optional
        Of ``(U, F)``, for many pull-backs of one map.

    Returns
    -------
    (k, 3) float64
        The remesh's vertices.
    """
    if locator is None:
        face, bary = locate_points_on_sphere_map(U, F, S @ Q.T)
    else:
        face, bary = locator.locate(S @ Q.T)
    return np.einsum("pi,pid->pd", bary, V[F[face]])


def rotation_between(A, B, w):
    """Proper rotation ``Q`` minimising ``sum_i w_i |Q a_i - b_i|^2``.

    Parameters
    ----------
    A, B : (k, 3) float64
    w : (k,) float64
        Non-negative weights.

    Returns
    -------
    (3, 3) float64
    """
    left, _, right = np.linalg.svd((B * w[:, None]).T @ A)
    return left @ np.diag([1.0, 1.0, np.sign(np.linalg.det(left @ right))]) @ right


def similarity_transform(X, Y, w, scale=True):
    """Weighted Procrustes: ``(s, R, t)`` minimising ``sum_i w_i |s R x_i + t - y_i|^2``.

    Parameters
    ----------
    X, Y : (k, 3) float64
        Corresponding points.
    w : (k,) float64
        Non-negative weights, summing to 1.
    scale : bool
        Fit ``s`` (similarity); False: ``s = 1`` (rigid).

    Returns
    -------
    dict
        ``scale`` (float), ``rotation`` (3, 3) and ``translation`` (3,), float64.
    """
    mx, my = w @ X, w @ Y
    Xc, Yc = X - mx, Y - my
    left, values, right = np.linalg.svd((Yc * w[:, None]).T @ Xc)
    signs = np.array([1.0, 1.0, np.sign(np.linalg.det(left @ right))])
    R = left @ np.diag(signs) @ right
    s = float(values @ signs / (w @ np.einsum("ij,ij->i", Xc, Xc))) if scale else 1.0
    return {"scale": s, "rotation": R, "translation": my - s * R @ mx}


def apply_transform(X, transform):
    """(k, 3) float64: ``X`` (k, 3) moved by a :func:`similarity_transform` dict."""
    return transform["scale"] * X @ transform["rotation"].T + transform["translation"]


def _fit(X, T, w, scale):
    """(transform, RMS distance) of the remesh ``X`` aligned to the template ``T``."""
    transform = similarity_transform(X, T, w, scale)
    error = apply_transform(X, transform) - T
    return transform, float(np.sqrt(w @ np.einsum("ij,ij->i", error, error)))


def _octahedral_group():
    """(24, 3, 3) float64: the proper rotations permuting and flipping the axes."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            G = np.zeros((3, 3))
            G[np.arange(3), perm] = signs
            if np.linalg.det(G) > 0:
                out.append(G)
    return np.array(out)


def best_start(V, F, U, T, scale, Q0=None, locator=None):
    """The best of the 24 axis permutations and signs of the canonical rotation.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    U : (n, 3) float64
    T : (k, 3) float64
        Template remesh; its first ``10 * 4**START_LEVEL + 2`` points are compared.
    scale : bool
    Q0 : (3, 3) float64, optional
        Default :func:`canonical_rotation`.
    locator : SphereLocator, optional

    Returns
    -------
    Q : (3, 3) float64
    """
    S, _, w = icosphere_weights(START_LEVEL)
    Q0 = canonical_rotation(V, F, U) if Q0 is None else Q0
    starts = Q0[None] @ _octahedral_group()
    errors = [_fit(pull_back(V, F, U, Q, S, locator), T[:len(S)], w, scale)[1] for Q in starts]
    return starts[int(np.argmin(errors))]


def align_sphere(V, F, U, T, *, Q=None, scale=True, level=ALIGN_LEVEL, icp_iterations=6,
                 tol_degrees=ROTATION_TOL_DEGREES, search=True, locator=None):
    """The rotation of a sphere map whose remesh best matches a template remesh.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    U : (n, 3) float64
        Bijective sphere map of ``(V, F)``, centred at the origin.
    T : (k, 3) float64
        The template's remesh at an icosphere of level ``level`` or more
        (only its first ``10 * 4**level + 2`` points are used).
    Q : (3, 3) float64, optional
        Start rotation; default :func:`canonical_rotation`.
    scale : bool
        Models aligned with scale (similarity) or rigidly.
    level : int
        Icosphere level of the iterations.
    icp_iterations : int
        Closest-point iterations at most (:func:`_icp`) before the refinement
        on the vertex-wise distance (:func:`_refine`); 0 refines ``Q`` at once.
    tol_degrees : float
        The refinement stops when its step turns the sphere by less.
    search : bool
        Start from the best of the 24 axis permutations and signs of ``Q``.
    locator : SphereLocator, optional
        Of ``(U, F)`` (built when not given).

    Returns
    -------
    dict
        ``rotation`` (3, 3) float64 (icosphere vertex ``s`` samples ``U`` at
        ``rotation @ s``), ``transform`` (the model's :func:`similarity_transform`
        onto the template), ``residual`` (RMS distance of the aligned remesh
        to the template over the template's bbox diagonal), ``iterations``
        (closest-point), ``refinement_steps``.
    """
    S, _, w = icosphere_weights(level)
    T = np.asarray(T, dtype=np.float64)[:len(S)]
    Q = canonical_rotation(V, F, U) if Q is None else np.asarray(Q, dtype=np.float64)
    locator = SphereLocator(U, F) if locator is None else locator
    if search:
        Q = best_start(V, F, U, T, scale, Q, locator)
    Q, iterations = _icp(V, F, U, Q, S, T, w, scale, icp_iterations, locator)
    Q, steps = _refine(V, F, U, Q, S, T, w, scale, tol_degrees, locator)
    transform, rms = _fit(pull_back(V, F, U, Q, S, locator), T, w, scale)
    return {"rotation": Q, "transform": transform,
            "residual": rms / float(np.linalg.norm(np.ptp(T, axis=0))),
            "iterations": iterations, "refinement_steps": steps}


def _icp(V, F, U, Q, S, T, w, scale, iterations, locator, tol_degrees=ICP_TOL_DEGREES):
    """Closest-point iterations: (Q, iterations made).  Each aligns the remesh at ``Q`` to the
    template, takes for every template point the closest point of the surface so aligned and
    its position on the sphere, and turns the icosphere onto those positions (Procrustes)."""
    tree = cKDTree(V[F].mean(axis=1))
    iteration = 0
    for iteration in range(1, iterations + 1):
        transform, _ = _fit(pull_back(V, F, U, Q, S, locator), T, w, scale)
        # the template in the model's place: (T - t) R / s
        local = (T - transform["translation"]) @ transform["rotation"] / transform["scale"]
        face, bary, _ = closest_points(V, F, local, tree=tree)
        P = np.einsum("pi,pid->pd", bary, U[F[face]])
        P /= np.linalg.norm(P, axis=1)[:, None]
        Q_new = rotation_between(S, P, w)
        turn = np.degrees(np.arccos(np.clip((np.trace(Q_new @ Q.T) - 1.0) / 2.0, -1.0, 1.0)))
        Q = Q_new
        if turn < tol_degrees:
            break
    return Q, iteration


def _turn(axis_angle):
    """(3, 3) float64: the rotation by the vector ``axis_angle`` (3,) (Rodrigues)."""
    angle = float(np.linalg.norm(axis_angle))
    if angle < 1e-300:
        return np.eye(3)
    x, y, z = np.asarray(axis_angle) / angle
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * K @ K


def _refine(V, F, U, Q, S, T, w, scale, tol_degrees, locator, max_steps=12, h=2e-3):
    """Gauss-Newton on the vertex-wise distance itself, the model's alignment refitted at every
    rotation (closest points stop short of it where the shapes differ).  Returns (Q, steps)."""
    def residual(R):
        X = pull_back(V, F, U, R, S, locator)
        return (apply_transform(X, _fit(X, T, w, scale)[0]) - T).ravel()

    root = np.repeat(np.sqrt(w), 3)
    r = residual(Q) * root
    step = 0
    for step in range(1, max_steps + 1):
        J = np.stack([(residual(_turn(h * e) @ Q) * root - r) / h for e in np.eye(3)], axis=1)
        delta = -np.linalg.lstsq(J, r, rcond=None)[0]
        for _ in range(6):                          # halve until the distance falls
            trial = residual(_turn(delta) @ Q) * root
            if trial @ trial < r @ r:
                break
            delta *= 0.5
        else:
            break
        Q, r = _turn(delta) @ Q, trial
        if np.degrees(np.linalg.norm(delta)) < tol_degrees:
            break
    return Q, step
