"""The certificate's face tests of a sphere map in one compiled pass, for the meshes numba maps;
the Möbius balancing's automorphism of the sphere, whose candidates those tests accept; and
the needle relaxation's rounds of sending back the vertices of folded faces.

:func:`~meshlab_arap_sphere.core.metrics.certify` counts the flipped and the
degenerate faces of a map and sums its faces' signed solid angles (its
degree), and the stages count their flipped or bad faces
(:func:`.faces.flipped_count`, :func:`.faces.has_bad_faces`).  In numpy each is
several passes of (m, 3) temporaries; here it is one pass that keeps nothing
per face but the doubled area (docs/results.md, "The checks and the set-up").
The tests and formulas are :mod:`.faces`' and :func:`.metrics.map_degree`'s (the
same float operations, summed in another order).  :func:`mobius_automorphism`
is :func:`.initial.mobius_balance`'s step, bit for bit numpy's (each of its
tries was several numpy passes: a crushed Tutte map tries hundreds).
:func:`revert_folds` is :func:`..start_map.relax._sweep`'s numpy rounds, bit for bit
(each round was several numpy passes over the relaxed faces and vertices; docs/results.md,
"The sword's iterations cheaper").  Only used when numba is installed.
"""
import math

import numpy as np

from .kernels import HAVE_NUMBA

if HAVE_NUMBA:
    from numba import njit

    from .kernels_measures import _cross, _edges, _norm

    @njit(cache=True, nogil=True, error_model="numpy")
    def _face_tests_numba(U, P, F, degenerate_rel, with_degree):
        m = F.shape[0]
        doubled = np.empty(m)
        flipped = nonpositive = 0
        largest, solid = 0.0, 0.0
        for t in range(m):
            i, j, k = F[t, 0], F[t, 1], F[t, 2]
            ax, ay, az = U[j, 0] - U[i, 0], U[j, 1] - U[i, 1], U[j, 2] - U[i, 2]
            bx, by, bz = U[k, 0] - U[i, 0], U[k, 1] - U[i, 1], U[k, 2] - U[i, 2]
            nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
            # (u1 - u0) x (u2 - u0) . (u0 + u1 + u2) = 3 det[u0, u1, u2] (faces.face_orientation)
            side = (nx * (U[i, 0] + U[j, 0] + U[k, 0]) + ny * (U[i, 1] + U[j, 1] + U[k, 1])
                    + nz * (U[i, 2] + U[j, 2] + U[k, 2]))
            flipped += side < 0.0
            nonpositive += side <= 0.0
            doubled[t] = math.sqrt(nx * nx + ny * ny + nz * nz)
            largest = max(largest, doubled[t])
            if not with_degree:
                continue
            # Van Oosterom and Strackee on the unit directions P (metrics.map_degree)
            a0, a1, a2 = P[i, 0], P[i, 1], P[i, 2]
            b0, b1, b2 = P[j, 0], P[j, 1], P[j, 2]
            c0, c1, c2 = P[k, 0], P[k, 1], P[k, 2]
            numerator = (a0 * (b1 * c2 - b2 * c1) + a1 * (b2 * c0 - b0 * c2)
                         + a2 * (b0 * c1 - b1 * c0))
            denominator = (1.0 + (a0 * b0 + a1 * b1 + a2 * b2) + (b0 * c0 + b1 * c1 + b2 * c2)
                           + (c0 * a0 + c1 * a1 + c2 * a2))
            solid += 2.0 * math.atan2(numerator, denominator)
        threshold = degenerate_rel * max(largest, 1e-300)
        degenerate = 0
        for t in range(m):
            degenerate += doubled[t] <= threshold
        return flipped, nonpositive, degenerate, solid / (4.0 * math.pi)

    @njit(cache=True, nogil=True, error_model="numpy")
    def _mobius_automorphism_numba(U, c, one_minus, out):
        c0, c1, c2 = c[0], c[1], c[2]
        for v in range(U.shape[0]):
            d0, d1, d2 = U[v, 0] - c0, U[v, 1] - c1, U[v, 2] - c2
            squared = (d0 * d0 + d2 * d2) + d1 * d1          # numpy's einsum order, 3 columns
            x0 = one_minus * d0 / squared - c0
            x1 = one_minus * d1 / squared - c1
            x2 = one_minus * d2 / squared - c2
            norm = math.sqrt((x0 * x0 + x1 * x1) + x2 * x2)
            out[v, 0], out[v, 1], out[v, 2] = x0 / norm, x1 / norm, x2 / norm


    @njit(cache=True, inline="always")
    def _folded(T, F, t, great_circle_rel):
        """Face t's doubled area, and whether it is turned or on a great circle (:func:`.faces.
        folded_faces` but the degenerate test): numpy's operations, its einsum's order included
        ((x0 y0 + x2 y2) + x1 y1 on contiguous rows), so the same bits."""
        i, j, k = F[t, 0], F[t, 1], F[t, 2]
        a0, a1, a2 = T[i, 0], T[i, 1], T[i, 2]
        b0, b1, b2 = T[j, 0], T[j, 1], T[j, 2]
        c0, c1, c2 = T[k, 0], T[k, 1], T[k, 2]
        x0, x1, x2 = _cross(b0, b1, b2, c0, c1, c2)
        det = (a0 * x0 + a2 * x2) + a1 * x1
        ba0, ba1, ba2, ca0, ca1, ca2 = _edges(T, i, j, k)
        edges = (_norm(ba0, ba1, ba2) * _norm(c0 - b0, c1 - b1, c2 - b2)
                 * _norm(a0 - c0, a1 - c1, a2 - c2))
        n0, n1, n2 = _cross(ba0, ba1, ba2, ca0, ca1, ca2)
        s0, s1, s2 = (a0 + b0) + c0, (a1 + b1) + c1, (a2 + b2) + c2
        side = ((n0 * s0 + n2 * s2) + n1 * s1) / 3.0
        return _norm(n0, n1, n2), det <= great_circle_rel * edges or side <= 0.0

    @njit(cache=True, nogil=True)
    def _revert_folds_numba(U, trial, F, active, rounds, great_circle_rel, degenerate_rel):
        n, m = U.shape[0], F.shape[0]
        pending = np.ones(m, dtype=np.bool_)
        folded = np.zeros(m, dtype=np.bool_)
        doubled = np.empty(m)
        back = np.zeros(n, dtype=np.bool_)
        for _ in range(rounds):
            largest = 0.0
            for t in range(m):
                folded[t] = False
                if pending[t]:
                    doubled[t], folded[t] = _folded(trial, F, t, great_circle_rel)
                    largest = max(largest, doubled[t])
            threshold = degenerate_rel * max(largest, 1e-300)
            any_folded = False
            for t in range(m):
                if pending[t] and doubled[t] <= threshold:
                    folded[t] = True
                any_folded |= folded[t]
            if not any_folded:
                return True
            back[:] = False
            for t in range(m):
                if folded[t]:
                    back[F[t, 0]] = back[F[t, 1]] = back[F[t, 2]] = True
            any_back = False
            for v in range(n):
                if back[v]:
                    moved = (trial[v, 0] != U[v, 0] or trial[v, 1] != U[v, 1]
                             or trial[v, 2] != U[v, 2])
                    back[v] = active[v] and moved
                    if back[v]:
                        any_back = True
                        trial[v, 0], trial[v, 1], trial[v, 2] = U[v, 0], U[v, 1], U[v, 2]
            if not any_back:
                return False
            for t in range(m):
                pending[t] = back[F[t, 0]] or back[F[t, 1]] or back[F[t, 2]]
        return False


def mobius_automorphism(U, c, one_minus):
    """``x -> (1 - |c|^2)(x - c) / |x - c|^2 - c``, renormalised, of the rows of ``U`` (n, 3).

    ``c`` (3,) float64 is the ball point sent to 0 and ``one_minus`` its
    ``1 - |c|^2`` (as :func:`.initial._mobius_automorphism` computes it);
    returns a new (n, 3) float64 array.
    """
    U = np.ascontiguousarray(U, dtype=np.float64)
    out = np.empty_like(U)
    _mobius_automorphism_numba(U, np.ascontiguousarray(c, dtype=np.float64), float(one_minus), out)
    return out


def face_tests(U, F, degenerate_rel, with_degree=True):
    """The certificate's counts and degree of the map ``U`` (n, 3) on the faces ``F`` (m, 3).

    Returns
    -------
    flipped : int
        Faces with det[u0, u1, u2] < 0 (:func:`.faces.flipped_faces`).
    not_positive : int
        Faces with det <= 0 (:func:`.faces.bad_faces`' orientation test).
    degenerate : int
        Faces whose doubled area is at most ``degenerate_rel`` times the largest.
    degree : float
        The summed signed solid angles over 4 pi (:func:`.metrics.map_degree`); 0 without
        ``with_degree``.
    """
    U = np.ascontiguousarray(U, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        P = U / np.sqrt(np.einsum("ij,ij->i", U, U))[:, None] if with_degree else U
    flipped, nonpositive, degenerate, degree = _face_tests_numba(
        U, P, np.ascontiguousarray(F, dtype=np.int64), float(degenerate_rel), bool(with_degree))
    return int(flipped), int(nonpositive), int(degenerate), float(degree)


def revert_folds(U, trial, F, active, rounds, great_circle_rel, degenerate_rel):
    """Send the moved, active vertices of folded faces back to ``U`` until none folds.

    U, trial : (n, 3) float64
        The map before a move and after it (changed in place).
    F : (m, 3) int64
    active : (n,) bool
        The vertices that may move.
    rounds : int
        At most this many rounds of sending back.
    great_circle_rel, degenerate_rel : float
        :mod:`.faces`' thresholds of :func:`.faces.folded_faces`.

    Returns
    -------
    bool
        Whether ``trial`` has no folded face (else the move is to be dropped).  The rounds are
        :func:`..start_map.relax._sweep`'s: each tests the faces with a corner sent back in the
        round before, their degenerate test against the largest of those faces' areas.
    """
    return bool(_revert_folds_numba(np.ascontiguousarray(U, dtype=np.float64), trial,
                                    np.ascontiguousarray(F, dtype=np.int64),
                                    np.ascontiguousarray(active, dtype=np.bool_), int(rounds),
                                    float(great_circle_rel), float(degenerate_rel)))
