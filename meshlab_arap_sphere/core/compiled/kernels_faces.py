"""The certificate's face tests of a sphere map in one compiled pass, for the meshes numba maps.

:func:`~meshlab_arap_sphere.core.metrics.certify` counts the flipped and the
degenerate faces of a map and sums its faces' signed solid angles (its
degree), and the stages count their flipped or bad faces
(:func:`.faces.flipped_count`, :func:`.faces.has_bad_faces`).  In numpy each is
several passes of (m, 3) temporaries; here it is one pass that keeps nothing
per face but the doubled area (docs/results.md, "The checks and the set-up").
The tests and formulas are :mod:`.faces`' and :func:`.metrics.map_degree`'s (the
same float operations, summed in another order).  Only used when numba is
installed.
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
