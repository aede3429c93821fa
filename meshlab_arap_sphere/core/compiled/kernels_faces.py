"""The certificate's face tests of a sphere map in one compiled pass, for the meshes numba maps;
and the Möbius balancing's automorphism of the sphere, whose candidates those tests accept.

:func:`~meshlab_arap_sphere.core.metrics.certify` counts the flipped and the
degenerate faces of a map and sums its faces' signed solid angles (its
degree), and the stages count their flipped or bad faces
(:func:`.faces.flipped_count`, :func:`.faces.has_bad_faces`).  In numpy each is
several passes of (m, 3) temporaries; here it is one pass that keeps nothing
per face but the doubled area (docs/results.md, "The checks and the set-up").
The tests and formulas are :mod:`.faces`' and :func:`.metrics.map_degree`'s (the
same float operations, summed in another order).  :func:`mobius_automorphism`
is :func:`.initial.mobius_balance`'s step, bit for bit numpy's (each of its
tries was several numpy passes: a crushed Tutte map tries hundreds).  Only used
when numba is installed.
"""
import math

import numpy as np

from .kernels import HAVE_NUMBA

if HAVE_NUMBA:
    from numba import njit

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
