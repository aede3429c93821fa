"""Non-rigid registration of a sphere map to a template remesh, after its rotation: arrays in
and out.

:func:`.alignment.align_sphere` turns a sphere so that its remesh matches a template's; two
maps of two shapes (or of one surface at two resolutions) differ by more than a rotation, so
vertex ``i`` of the two remeshes still lies up to a few degrees apart.  Here every icosphere
sample gets a tangent displacement on the (rotated) sphere (see docs/collection.md):

* the moving sample ``s_i`` moves to ``q_i = (s_i + E_i a_i) / |.|`` (``E_i`` a tangent basis
  at ``s_i``, ``a_i`` two unknowns);
* Gauss-Newton minimises ``sum_i w_i |A X(q_i) - T_i|^2 / d^2 + smoothness * G(a)``: ``X(q)``
  the surface point the map sends to ``Q q`` (the remesher's point location), ``A`` a smooth
  map of space fitted from the remesh onto the template ``T`` (weighted least squares,
  refitted every iteration, held fixed within one): a polynomial of degree ``degree`` in
  x, y, z (default 2), or with ``degree=0`` the model's rigid or similarity alignment alone;
  ``w`` the samples' shares of the sphere, ``d`` the template's bbox diagonal, ``G`` the
  membrane (gradient) energy of the displacements ``E_i a_i`` over the icosphere's edges.
  The polynomial absorbs what a smooth deformation of the shape explains (bend, twist,
  non-uniform scale), so the samples slide where the two maps differ, not towards the
  closest points of a deformed shape (which degree 0 does, measured worse on deformed
  copies, better on one surface at two resolutions);
  ``dX/dq`` on each face of the map is the exact derivative of the gnomonic barycentric
  interpolation, so every iteration solves one sparse SPD system in ``2N`` unknowns;
* every step is bounded (no sample moves by more than half an icosphere edge) and halved
  until the energy falls with every icosphere triangle still positively oriented on the
  sphere (the warp stays fold-free, hence a bijection of the sphere);
* coarse to fine: icosphere levels ``start_level..level``, each level's warp interpolated
  onto the next level's samples.

The warp sends the moving sphere's point ``q_i`` to the template's ``s_i``, and any point of
the moving sphere by barycentric interpolation over the warped icosphere triangle holding it
(:func:`warp_directions`); the remesh at the warped samples (:func:`warped_samples` at any
level, then :func:`.alignment.pull_back`) is the corresponded remesh.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..geometry.laplacians import unique_edges
from ..geometry.linalg3 import unit_rows
from ..geometry.linsolve import SPDSolver
from .alignment import (ALIGN_LEVEL, SphereLocator, apply_transform, icosphere_weights,
                        similarity_transform)

__all__ = ["REGISTER_DEGREE", "REGISTER_FINE_SMOOTHNESS", "REGISTER_LEVEL", "REGISTER_SMOOTHNESS",
           "register_sphere", "warp_directions", "warped_samples"]

#: finest icosphere level of the registration (2562 samples) and the level it starts at
REGISTER_LEVEL = ALIGN_LEVEL
REGISTER_START_LEVEL = 2
#: weight of the displacements' membrane energy against the squared relative distance, on
#: the coarse levels, and on the finest: the coarse levels carry the large, smooth motion,
#: the finest fits what is left (one weight of 2e-5 throughout left human_woman_2k against
#: its 6890-vertex original at 0.40 / 1.85 deg, median / 90th percentile; 2e-5 then 5e-6,
#: 0.27 / 1.29; 5e-6 throughout let the fish bent by 0.8 stall at 2.57 / 6.83: results.md)
REGISTER_SMOOTHNESS = 2e-5
REGISTER_FINE_SMOOTHNESS = 5e-6
#: degree of the smooth spatial deformation fitted from the remesh onto the template (0: the
#: rigid or similarity alignment alone); 2 absorbs bends, twists and non-uniform scales, so
#: the samples slide only where the maps themselves differ (docs/results.md)
REGISTER_DEGREE = 2
#: a level stops when an iteration lowers the energy by less than this fraction
REGISTER_RTOL = 1e-3
#: no sample moves by more than this fraction of the level's mean edge angle in one step
MAX_STEP_EDGES = 0.5



def _tangent_bases(S):
    """(n, 3, 2) float64: an orthonormal tangent basis at every unit vector of ``S`` (n, 3)."""
    helper = np.where((np.abs(S[:, 0]) < 0.9)[:, None], [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = unit_rows(np.cross(helper, S))
    return np.stack([e1, np.cross(S, e1)], axis=2)


def _positions(S, E, a):
    """(n, 3) float64: the unit directions ``(s_i + E_i a_i) / |.|`` (a: (n, 2))."""
    return unit_rows(S + np.einsum("ndk,nk->nd", E, a))


def _coordinates(S, E, q):
    """(n, 2) float64: the tangent coordinates ``a`` of the directions ``q`` (inverse of
    :func:`_positions`; ``q_i`` in the open hemisphere of ``s_i``)."""
    return np.einsum("ndk,nd->nk", E, q / np.einsum("nd,nd->n", S, q)[:, None])


def _folded(q, F):
    """True when some triangle ``F`` of the directions ``q`` is not positively oriented."""
    return bool(np.any(np.linalg.det(q[F]) <= 0.0))


def _membrane(S, F, w, E):
    """(2n, 2n) scipy CSR float64: ``a -> sum_edges (w_i + w_j) / 2 |E_i a_i - E_j a_j|^2 / l^2``
    (``l`` the mean edge chord), about the membrane energy of the displacements on the sphere."""
    n = len(S)
    edges = unique_edges(F)
    i, j = edges[:, 0], edges[:, 1]
    length2 = np.mean(np.sum((S[i] - S[j]) ** 2, axis=1))
    weight = 0.5 * (w[i] + w[j]) / length2
    diagonal = np.bincount(np.r_[i, j], weights=np.r_[weight, weight], minlength=n)
    L = sp.coo_matrix((np.r_[-weight, -weight, diagonal],
                       (np.r_[i, j, np.arange(n)], np.r_[j, i, np.arange(n)])), shape=(n, n))
    Eb = sp.block_diag(list(E), format="csr")                   # (3n, 2n)
    return (Eb.T @ sp.kron(L, sp.identity(3), format="csr") @ Eb).tocsr()


def _monomials(X, degree):
    """(values (n, b), gradients (n, b, 3)) of the monomials of degree 1..``degree`` (and the
    constant) of the rows of ``X`` (n, 3), which should be centred and of unit size."""
    powers = [(i, j, k) for total in range(degree + 1) for i in range(total + 1)
              for j in range(total + 1 - i) for k in [total - i - j]]
    P = np.array(powers, dtype=np.float64)                         # (b, 3)
    safe = lambda e: np.where(e > 0, e, 0.0)                       # noqa: E731
    values = np.prod(X[:, None, :] ** P[None], axis=2)
    grads = np.empty((len(X), len(P), 3))
    for d in range(3):
        lowered = P.copy()
        lowered[:, d] = safe(P[:, d] - 1.0)
        grads[:, :, d] = P[None, :, d] * np.prod(X[:, None, :] ** lowered[None], axis=2)
    return values, grads


def _smooth_fit(X, T, w, degree, ridge=1e-8):
    """The polynomial map of degree ``degree`` (3 x 3 variables) that best sends the points ``X``
    onto ``T`` (weighted least squares): (mapped (n, 3), Jacobians (n, 3, 3))."""
    centre = w @ X
    size = float(np.sqrt(w @ np.sum((X - centre) ** 2, axis=1)))
    values, grads = _monomials((X - centre) / size, degree)
    weighted = values * w[:, None]
    normal = weighted.T @ values
    normal += ridge * np.trace(normal) * np.eye(len(normal))
    C = np.linalg.solve(normal, weighted.T @ T)                     # (b, 3)
    return values @ C, np.einsum("bd,nbe->nde", C, grads) / size


class _Problem:
    """One registration's fixed data: the map, its rotation, the template at one level."""

    def __init__(self, V, F, Q, T, scale, locator, level, smoothness, degree=0):
        self.V, self.F, self.Q, self.scale, self.locator = V, F, Q, scale, locator
        self.degree = degree
        self.S, self.faces, self.w = icosphere_weights(level)
        self.T = np.asarray(T, dtype=np.float64)[:len(self.S)]
        self.diagonal = float(np.linalg.norm(np.ptp(self.T, axis=0)))
        self.E = _tangent_bases(self.S)
        self.M = smoothness * _membrane(self.S, self.faces, self.w, self.E)
        edge = unique_edges(self.faces)
        self.edge_angle = float(np.mean(np.arccos(np.clip(
            np.einsum("nd,nd->n", self.S[edge[:, 0]], self.S[edge[:, 1]]), -1.0, 1.0))))

    def state(self, a):
        """Energy, residuals (n, 3) (relative), surface points (n, 3), faces, barycentric
        scores and the model's transform at the tangent coordinates ``a`` (n, 2)."""
        q = _positions(self.S, self.E, a)
        face, bary = self.locator.locate(q @ self.Q.T)
        X = np.einsum("pi,pid->pd", bary, self.V[self.F[face]])
        transform = similarity_transform(X, self.T, self.w, self.scale)
        if self.degree:
            mapped, dmap = _smooth_fit(X, self.T, self.w, self.degree)
        else:
            mapped = apply_transform(X, transform)
            dmap = np.broadcast_to(transform["scale"] * transform["rotation"], (len(X), 3, 3))
        r = (mapped - self.T) / self.diagonal
        flat = a.ravel()
        energy = float(self.w @ np.einsum("ij,ij->i", r, r) + flat @ (self.M @ flat))
        return {"a": a, "q": q, "face": face, "r": r, "transform": transform, "dmap": dmap,
                "energy": energy}

    def jacobians(self, st):
        """(n, 3, 2) float64: d residual / d a of every sample (the transform held fixed)."""
        q, face = st["q"], st["face"]
        p = q @ self.Q.T
        cross = self.locator.cross[face]                        # (n, 3 corners, 3)
        csum = cross.sum(axis=1)
        total = np.einsum("nd,nd->n", p, csum)
        bary = np.einsum("nd,njd->nj", p, cross) / total[:, None]
        dbary = (cross - bary[:, :, None] * csum[:, None, :]) / total[:, None, None]
        dX = np.einsum("njd,nje->nde", self.V[self.F[face]], dbary)       # dX/dp (n, 3, 3)
        radius = np.linalg.norm(self.S + np.einsum("ndk,nk->nd", self.E, st["a"]), axis=1)
        dq = np.einsum("de,nek->ndk", self.Q, self.E) / radius[:, None, None]
        return np.einsum("nde,nef,nfk->ndk", st["dmap"], dX, dq) / self.diagonal

    def step(self, st, damping=1e-9):
        """The Gauss-Newton step (n, 2) from the state ``st``, bounded per sample."""
        n = len(self.S)
        J = self.jacobians(st)
        blocks = self.w[:, None, None] * np.einsum("ndk,ndl->nkl", J, J)
        rows = (2 * np.arange(n))[:, None, None] + np.array([[0, 0], [1, 1]])[None]
        cols = (2 * np.arange(n))[:, None, None] + np.array([[0, 1], [0, 1]])[None]
        H = sp.coo_matrix((blocks.ravel(), (rows.ravel(), cols.ravel())), shape=(2 * n, 2 * n))
        H = (H + self.M + damping * sp.identity(2 * n)).tocsr()
        flat = st["a"].ravel()
        g = (self.w[:, None] * np.einsum("ndk,nd->nk", J, st["r"])).ravel() + self.M @ flat
        delta = -SPDSolver(H).solve(g).reshape(n, 2)
        longest = float(np.max(np.linalg.norm(delta, axis=1)))
        bound = MAX_STEP_EDGES * self.edge_angle
        return delta * (bound / longest) if longest > bound else delta


def _solve_level(problem, a, max_iterations, rtol):
    """Gauss-Newton at one level from the coordinates ``a``: (state, iterations, halvings)."""
    st = problem.state(a)
    iteration = halvings = 0
    for iteration in range(1, max_iterations + 1):
        delta = problem.step(st)
        t, trial = 1.0, None
        for _ in range(10):
            candidate = st["a"] + t * delta
            q = _positions(problem.S, problem.E, candidate)
            if not _folded(q, problem.faces):
                trial = problem.state(candidate)
                if trial["energy"] < st["energy"]:
                    break
            t *= 0.5
            halvings += 1
            trial = None
        if trial is None:
            break
        gain = st["energy"] - trial["energy"]
        st = trial
        if gain < rtol * st["energy"]:
            break
    return st, iteration, halvings


def warped_samples(q, level, to_level):
    """The warped icosphere samples of ``level`` interpolated onto a finer icosphere.

    Parameters
    ----------
    q : (10 * 4**level + 2, 3) float64
        Warped unit directions of the icosphere vertices of ``level`` (fold-free).
    level, to_level : int
        ``to_level >= level``; ``to_level == level`` returns ``q``.

    Returns
    -------
    (10 * 4**to_level + 2, 3) float64
        Unit directions: each fine icosphere vertex at the barycentric combination of the
        warped corners of the coarse icosphere triangle holding it (the first ones ``q``).
    """
    if to_level <= level:
        return np.asarray(q, dtype=np.float64)[:10 * 4 ** to_level + 2]
    S, F, _ = icosphere_weights(level)
    fine, _, _ = icosphere_weights(to_level)
    face, bary = SphereLocator(S, F).locate(fine)
    out = unit_rows(np.einsum("pi,pid->pd", bary, q[F[face]]))
    out[:len(S)] = q
    return out


def warp_directions(q, level, P):
    """Points of the moving sphere carried to the template's sphere by the warp.

    Parameters
    ----------
    q : (10 * 4**level + 2, 3) float64
        Warped icosphere samples (``register_sphere``'s ``samples``): icosphere vertex ``i``
        of the moving remesh sits at ``q_i``, in the icosphere's frame.
    level : int
    P : (p, 3) float64
        Directions on the moving sphere, in the icosphere's frame (``U @ rotation``).

    Returns
    -------
    (p, 3) float64
        Unit directions: the icosphere vertices ``s`` of the warped triangle holding each
        point, combined with its barycentrics there.
    """
    S, F, _ = icosphere_weights(level)
    face, bary = SphereLocator(q, F).locate(unit_rows(np.asarray(P, dtype=np.float64)))
    return unit_rows(np.einsum("pi,pid->pd", bary, S[F[face]]))


def register_sphere(V, F, U, Q, T, *, scale=True, level=REGISTER_LEVEL,
                    start_level=REGISTER_START_LEVEL, smoothness=REGISTER_SMOOTHNESS,
                    fine_smoothness=REGISTER_FINE_SMOOTHNESS, degree=REGISTER_DEGREE,
                    max_iterations=30, rtol=REGISTER_RTOL, locator=None):
    """Tangent displacements of the icosphere samples that bring a rotated sphere map's remesh
    onto a template remesh (Gauss-Newton, coarse to fine, fold-free).

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    U : (n, 3) float64
        Bijective sphere map of ``(V, F)``, centred at the origin.
    Q : (3, 3) float64
        Its rotation (:func:`.alignment.align_sphere`'s ``rotation``).
    T : (k, 3) float64
        The template's remesh at an icosphere of level ``level`` or more.
    scale : bool
        Models aligned with scale (similarity) or rigidly.
    level, start_level : int
        Finest and first icosphere level.
    smoothness, fine_smoothness : float
        Weight of the displacements' membrane energy on the levels below ``level``, and at
        ``level``.
    degree : int
        Degree of the polynomial map of space fitted onto the template at every iteration
        (0: the rigid or similarity alignment alone).
    max_iterations : int
        Gauss-Newton iterations per level at most.
    rtol : float
        A level stops when an iteration lowers the energy by less than this fraction.
    locator : SphereLocator, optional
        Of ``(U, F)``.

    Returns
    -------
    dict
        ``samples`` (10 * 4**level + 2, 3) float64 (warped icosphere vertices: icosphere
        vertex ``i`` samples ``U`` at ``Q @ samples[i]``), ``level``, ``transform`` (the
        model's rigid or similarity alignment at the end), ``residual_before`` and
        ``residual_after`` (RMS distance of the remesh so aligned to the template, over its
        bbox diagonal), ``model_residual_before`` and ``model_residual_after`` (the same
        through the fitted polynomial: what is minimised),
        ``max_angle`` (degrees, the largest displacement), ``iterations`` and ``halvings``
        (per level), ``folded`` (False: every icosphere triangle positively oriented).
    """
    locator = SphereLocator(U, F) if locator is None else locator
    V, Q = np.asarray(V, dtype=np.float64), np.asarray(Q, dtype=np.float64)
    start_level = min(start_level, level)
    q, iterations, halvings = None, [], []
    for lev in range(start_level, level + 1):
        problem = _Problem(V, F, Q, T, scale, locator, lev,
                           smoothness if lev < level else fine_smoothness, degree)
        if q is None:
            q = problem.S
        q = warped_samples(q, lev - 1, lev) if len(q) < len(problem.S) else q
        st, count, cut = _solve_level(problem, _coordinates(problem.S, problem.E, q),
                                      max_iterations, rtol)
        q = st["q"]
        iterations.append(count)
        halvings.append(cut)
    a = _coordinates(problem.S, problem.E, q)
    rigid = _Problem(V, F, Q, T, scale, locator, level, 0.0)
    rms = {}
    for key, prob in (("residual", rigid), ("model_residual", problem)):
        for when, coords in (("before", np.zeros_like(a)), ("after", a)):
            r = prob.state(coords)["r"]
            rms[f"{key}_{when}"] = float(np.sqrt(prob.w @ np.einsum("ij,ij->i", r, r)))
    angle = np.arccos(np.clip(np.einsum("nd,nd->n", q, problem.S), -1.0, 1.0))
    return dict(rms, samples=q, level=level, transform=rigid.state(a)["transform"],
                max_angle=float(np.degrees(angle.max())), iterations=iterations,
                halvings=halvings, folded=_folded(q, problem.faces))
