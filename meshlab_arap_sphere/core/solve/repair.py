"""Flip repair (paper Section 7.3).

Flipped triangles are found by their orientation against the outward sphere
normal (det[u0, u1, u2] <= 0).  Their vertices and a ring of neighbours are
freed, re-solved with a harmonic (uniform / Tutte) energy while every other
vertex stays fixed, and projected back onto the sphere; the ring grows until
no flip is left or the budget is spent.

This is the paper's post-processing, kept for maps produced by the plain
paper loop.  The certified solver never folds a triangle, so on its output
this stage finds nothing to do.  When local repair fails (a folded finger can
need a region that is no longer a disc), the caller falls back to the
certified solver.
"""
import numpy as np

from ..geometry.faces import bad_faces, has_bad_faces
from ..geometry.laplacians import uniform_laplacian
from ..geometry.linsolve import SPDSolver


def repair_flips(F, U, *, max_rounds=12, first_rings=1):
    """Remove flipped triangles by local harmonic re-solves with growing rings.

    Parameters
    ----------
    F : (m, 3) int64
    U : (n, 3) float64
        Positions on a sphere of radius r about the origin.
    max_rounds : int
        Number of ring-growth rounds.
    first_rings : int
        Rings around the flipped vertices freed in the first round; each
        round frees one more.

    Returns
    -------
    U : (n, 3) float64
        Repaired positions (same sphere); unchanged if nothing was flipped.
    info : dict
        ``flipped_before``, ``flipped_after``, ``rounds``, ``freed_vertices``.
    """
    U = np.array(U, dtype=np.float64)
    n = len(U)
    radius = float(np.linalg.norm(U, axis=1).mean())
    if not has_bad_faces(U, F):          # the certified maps: one pass, no mask
        return U, {"flipped_before": 0, "flipped_after": 0, "rounds": 0, "freed_vertices": 0}
    bad = bad_faces(U, F)
    info = {"flipped_before": int(bad.sum()), "flipped_after": int(bad.sum()),
            "rounds": 0, "freed_vertices": 0}
    L = uniform_laplacian(F, n).to_scipy()        # Tutte weights: D - A
    A = (L != 0).astype(np.float64)               # adjacency (+ diagonal) for ring growth
    free = np.zeros(n, dtype=bool)
    free[F[bad].reshape(-1)] = True
    for _ in range(first_rings):
        free |= (A @ free.astype(np.float64)) > 0
    for round_ in range(1, max_rounds + 1):
        if free.all():
            break
        fixed = ~free
        L_ff = L[free][:, free]
        L_fb = L[free][:, fixed]
        P = U.copy()
        P[free] = SPDSolver(L_ff).solve(-(L_fb @ U[fixed]))
        P[free] *= radius / np.linalg.norm(P[free], axis=1)[:, None]
        bad = bad_faces(P, F)
        info.update(rounds=round_, freed_vertices=int(free.sum()), flipped_after=int(bad.sum()))
        if not bad.any():
            return P, info
        # grow: the faces still bad and one more ring
        free[F[bad].reshape(-1)] = True
        free |= (A @ free.astype(np.float64)) > 0
    info["flipped_after"] = int(bad_faces(U, F).sum())
    return U, info
