"""Per-triangle kernels of the local/global loop, compiled with numba when available.

One local/global iteration touches every triangle three times: Jacobian
J_t = U_t G_t (G_t = X_t^{-1}, paper Eq. 4), its rotation R_t = polar(J_t)
(the local step, Eq. 8) with the energy terms, and the right-hand side of the
global step (Eq. 10).  In numpy each of these is a chain of (m, 3, 3)
temporaries; here each is one pass over the faces with the nine entries in
registers (``prange`` loops, run on all cores with MESHLAB_ARAP_SPHERE_PARALLEL=1).  On large
meshes the evaluation and the right-hand side run a block of faces at a time on
the cores (:mod:`.blocks`).  Without numba the same functions fall back to the
vectorised numpy code in :mod:`.kernels_numpy` (same results to rounding).

All functions take and return float64 arrays:

- ``U`` : (n, 3) positions on the sphere,
- ``F`` : (m, 3) int64 faces,
- ``G`` : (m, 3, 3) inverses of the reference tetrahedra,
- ``volume`` : (m,) tetrahedron volumes (the weights V_t of Eq. 4).
"""
import os

import numpy as np

from ..geometry.linalg3 import polar_rotations
from .blocks import add_in_order, run_blocks, run_split
from .scipy_blas import load_cython_blas_alone

try:  # pragma: no cover - exercised through both branches in the tests
    if os.environ.get("MESHLAB_ARAP_SPHERE_NO_NUMBA"):
        raise ImportError("disabled by MESHLAB_ARAP_SPHERE_NO_NUMBA")
    import numba
    from numba import njit, prange
    HAVE_NUMBA = True
    load_cython_blas_alone()            # before numba's target loads: not all of scipy.linalg
    if not os.environ.get("NUMBA_THREADING_LAYER"):
        # Never probe TBB: an old system TBB makes numba print a warning on
        # every run.  OpenMP where the runtime is present, else numba's own
        # work queue (our kernels are launched from one thread at a time).
        numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]
except ImportError:  # pragma: no cover
    numba = None
    HAVE_NUMBA = False

_POLAR_ITERATIONS = 40
#: stop when a Newton step moved the iterate by less than this (measured and not kept:
#: 1e-7, one step fewer, 10 % of an evaluation, changed the certified loop's course on
#: sliver meshes: dirty Y.off 206 -> 178 iterations to a worse map)
_POLAR_TOL = 1e-13

#: the loop's kernels run serially unless MESHLAB_ARAP_SPHERE_PARALLEL=1: on 2 cores shared
#: with other jobs every parallel region waited for its second thread (fish, 1886 faces:
#: 11 ms a call instead of 0.02 ms; blob, 40k faces: 24 ms instead of 15 ms), and the
#: parallel compilation made the first run 16 s instead of 11 s
PARALLEL = os.environ.get("MESHLAB_ARAP_SPHERE_PARALLEL", "") == "1"

if HAVE_NUMBA:
    _jit = njit(cache=True, nogil=True, parallel=PARALLEL, error_model="numpy")

    @njit(cache=True, inline="always")
    def _cofactors3(a0, a1, a2, a3, a4, a5, a6, a7, a8):
        """Cofactors (row-major) and determinant of a 3x3 matrix given row-major.

        The cofactor matrix C satisfies A^{-T} = C / det A.
        """
        c0 = a4 * a8 - a5 * a7
        c1 = a5 * a6 - a3 * a8
        c2 = a3 * a7 - a4 * a6
        c3 = a2 * a7 - a1 * a8
        c4 = a0 * a8 - a2 * a6
        c5 = a1 * a6 - a0 * a7
        c6 = a1 * a5 - a2 * a4
        c7 = a2 * a3 - a0 * a5
        c8 = a0 * a4 - a1 * a3
        return c0, c1, c2, c3, c4, c5, c6, c7, c8, a0 * c0 + a1 * c1 + a2 * c2

    @njit(cache=True, inline="always")
    def _jacobian3(U, F, G, t):
        """Row-major entries of J_t = U_t G_t, U_t = [u_i u_j u_k] (columns)."""
        i, j, k = F[t, 0], F[t, 1], F[t, 2]
        g = G[t]
        return (U[i, 0] * g[0, 0] + U[j, 0] * g[1, 0] + U[k, 0] * g[2, 0],
                U[i, 0] * g[0, 1] + U[j, 0] * g[1, 1] + U[k, 0] * g[2, 1],
                U[i, 0] * g[0, 2] + U[j, 0] * g[1, 2] + U[k, 0] * g[2, 2],
                U[i, 1] * g[0, 0] + U[j, 1] * g[1, 0] + U[k, 1] * g[2, 0],
                U[i, 1] * g[0, 1] + U[j, 1] * g[1, 1] + U[k, 1] * g[2, 1],
                U[i, 1] * g[0, 2] + U[j, 1] * g[1, 2] + U[k, 1] * g[2, 2],
                U[i, 2] * g[0, 0] + U[j, 2] * g[1, 0] + U[k, 2] * g[2, 0],
                U[i, 2] * g[0, 1] + U[j, 2] * g[1, 1] + U[k, 2] * g[2, 1],
                U[i, 2] * g[0, 2] + U[j, 2] * g[1, 2] + U[k, 2] * g[2, 2])

    @njit(cache=True, inline="always")
    def _polar3(a0, a1, a2, a3, a4, a5, a6, a7, a8):
        """Rotation factor of a 3x3 matrix with positive determinant (row-major entries).

        Scaled Newton iteration X <- (g X + X^{-T} / g) / 2 (Higham 1986),
        quadratically convergent for det > 0.
        """
        s = np.sqrt((a0 * a0 + a1 * a1 + a2 * a2 + a3 * a3 + a4 * a4 + a5 * a5
                     + a6 * a6 + a7 * a7 + a8 * a8) / 3.0)
        x0, x1, x2, x3, x4, x5, x6, x7, x8 = (a0 / s, a1 / s, a2 / s, a3 / s, a4 / s,
                                              a5 / s, a6 / s, a7 / s, a8 / s)
        for _ in range(_POLAR_ITERATIONS):
            c0, c1, c2, c3, c4, c5, c6, c7, c8, d = _cofactors3(
                x0, x1, x2, x3, x4, x5, x6, x7, x8)
            c0 /= d
            c1 /= d
            c2 /= d
            c3 /= d
            c4 /= d
            c5 /= d
            c6 /= d
            c7 /= d
            c8 /= d
            nc = c0 * c0 + c1 * c1 + c2 * c2 + c3 * c3 + c4 * c4 + c5 * c5 + c6 * c6 + c7 * c7 + c8 * c8
            nx = x0 * x0 + x1 * x1 + x2 * x2 + x3 * x3 + x4 * x4 + x5 * x5 + x6 * x6 + x7 * x7 + x8 * x8
            g = np.sqrt(np.sqrt(nc / nx))
            h = 0.5 / g
            g *= 0.5
            y0 = g * x0 + h * c0
            y1 = g * x1 + h * c1
            y2 = g * x2 + h * c2
            y3 = g * x3 + h * c3
            y4 = g * x4 + h * c4
            y5 = g * x5 + h * c5
            y6 = g * x6 + h * c6
            y7 = g * x7 + h * c7
            y8 = g * x8 + h * c8
            change = max(abs(y0 - x0), abs(y1 - x1), abs(y2 - x2), abs(y3 - x3), abs(y4 - x4),
                         abs(y5 - x5), abs(y6 - x6), abs(y7 - x7), abs(y8 - x8))
            x0, x1, x2, x3, x4, x5, x6, x7, x8 = y0, y1, y2, y3, y4, y5, y6, y7, y8
            if change < _POLAR_TOL:
                break
        return x0, x1, x2, x3, x4, x5, x6, x7, x8

    @_jit
    def _evaluate_numba(U, F, G, volume, mu, similarity, knee, J, R, bad):
        m = F.shape[0]
        paper = 0.0
        asap_sum = 0.0
        barrier = 0.0
        nbad = 0
        for t in prange(m):
            j0, j1, j2, j3, j4, j5, j6, j7, j8 = _jacobian3(U, F, G, t)
            J[t, 0, 0] = j0
            J[t, 0, 1] = j1
            J[t, 0, 2] = j2
            J[t, 1, 0] = j3
            J[t, 1, 1] = j4
            J[t, 1, 2] = j5
            J[t, 2, 0] = j6
            J[t, 2, 1] = j7
            J[t, 2, 2] = j8
            c0, c1, c2, c3, c4, c5, c6, c7, c8, det = _cofactors3(
                j0, j1, j2, j3, j4, j5, j6, j7, j8)
            n2 = j0 * j0 + j1 * j1 + j2 * j2 + j3 * j3 + j4 * j4 + j5 * j5 + j6 * j6 + j7 * j7 + j8 * j8
            scale3 = (n2 / 3.0) ** 1.5
            if not (det > 1e-14 * max(scale3, 1e-300)):
                bad[t] = True
                nbad += 1
                continue
            bad[t] = False
            r0, r1, r2, r3, r4, r5, r6, r7, r8 = _polar3(j0, j1, j2, j3, j4, j5, j6, j7, j8)
            R[t, 0, 0] = r0
            R[t, 0, 1] = r1
            R[t, 0, 2] = r2
            R[t, 1, 0] = r3
            R[t, 1, 1] = r4
            R[t, 1, 2] = r5
            R[t, 2, 0] = r6
            R[t, 2, 1] = r7
            R[t, 2, 2] = r8
            d0, d1, d2, d3, d4 = j0 - r0, j1 - r1, j2 - r2, j3 - r3, j4 - r4
            d5, d6, d7, d8 = j5 - r5, j6 - r6, j7 - r7, j8 - r8
            e = (d0 * d0 + d1 * d1 + d2 * d2 + d3 * d3 + d4 * d4 + d5 * d5
                 + d6 * d6 + d7 * d7 + d8 * d8)
            paper += volume[t] * e
            if similarity != 0.0:
                tr = (r0 * j0 + r1 * j1 + r2 * j2 + r3 * j3 + r4 * j4 + r5 * j5
                      + r6 * j6 + r7 * j7 + r8 * j8)
                asap_sum += volume[t] * ((1.0 - similarity) * e
                                         + similarity * (n2 - tr * tr / 3.0))
            if mu != 0.0:
                nc = (c0 * c0 + c1 * c1 + c2 * c2 + c3 * c3 + c4 * c4 + c5 * c5
                      + c6 * c6 + c7 * c7 + c8 * c8)
                inv2 = nc / (det * det)
                if inv2 > knee:
                    inv2 = knee * (1.0 + np.log(inv2 / knee))
                barrier += volume[t] * (inv2 - 3.0)
        return paper, asap_sum, barrier, nbad

    @njit(cache=True, nogil=True)
    def _has_bad_face_numba(U, F, G):
        # serial with an early exit: a rejected line-search trial stops at its first bad face
        for t in range(F.shape[0]):
            j0, j1, j2, j3, j4, j5, j6, j7, j8 = _jacobian3(U, F, G, t)
            det = _cofactors3(j0, j1, j2, j3, j4, j5, j6, j7, j8)[9]
            n2 = j0 * j0 + j1 * j1 + j2 * j2 + j3 * j3 + j4 * j4 + j5 * j5 + j6 * j6 + j7 * j7 + j8 * j8
            if not (det > 1e-14 * max((n2 / 3.0) ** 1.5, 1e-300)):
                return True
        return False

    @_jit
    def _rhs_faces_numba(J, R, G, wv, weights, use_weights, mu, similarity, knee, M):
        m = J.shape[0]
        for t in prange(m):
            j0, j1, j2 = J[t, 0, 0], J[t, 0, 1], J[t, 0, 2]
            j3, j4, j5 = J[t, 1, 0], J[t, 1, 1], J[t, 1, 2]
            j6, j7, j8 = J[t, 2, 0], J[t, 2, 1], J[t, 2, 2]
            s = 1.0
            if similarity != 0.0:
                tr = (R[t, 0, 0] * j0 + R[t, 0, 1] * j1 + R[t, 0, 2] * j2
                      + R[t, 1, 0] * j3 + R[t, 1, 1] * j4 + R[t, 1, 2] * j5
                      + R[t, 2, 0] * j6 + R[t, 2, 1] * j7 + R[t, 2, 2] * j8)
                s = 1.0 - similarity + similarity * tr / 3.0
            # half gradient H = J - s R - mu J^{-T} J^{-1} J^{-T}
            h0 = j0 - s * R[t, 0, 0]
            h1 = j1 - s * R[t, 0, 1]
            h2 = j2 - s * R[t, 0, 2]
            h3 = j3 - s * R[t, 1, 0]
            h4 = j4 - s * R[t, 1, 1]
            h5 = j5 - s * R[t, 1, 2]
            h6 = j6 - s * R[t, 2, 0]
            h7 = j7 - s * R[t, 2, 1]
            h8 = j8 - s * R[t, 2, 2]
            if mu > 0.0:
                c0, c1, c2, c3, c4, c5, c6, c7, c8, det = _cofactors3(
                    j0, j1, j2, j3, j4, j5, j6, j7, j8)
                # A = J^{-T} = C / det; P = A A^T (symmetric); H -= mu P A
                c0 /= det
                c1 /= det
                c2 /= det
                c3 /= det
                c4 /= det
                c5 /= det
                c6 /= det
                c7 /= det
                c8 /= det
                p00 = c0 * c0 + c1 * c1 + c2 * c2
                p01 = c0 * c3 + c1 * c4 + c2 * c5
                p02 = c0 * c6 + c1 * c7 + c2 * c8
                p11 = c3 * c3 + c4 * c4 + c5 * c5
                p12 = c3 * c6 + c4 * c7 + c5 * c8
                p22 = c6 * c6 + c7 * c7 + c8 * c8
                pull = mu
                inv2 = p00 + p11 + p22          # ||J^{-1}||_F^2
                if inv2 > knee:
                    pull = mu * knee / inv2     # the log branch's derivative
                h0 -= pull * (p00 * c0 + p01 * c3 + p02 * c6)
                h1 -= pull * (p00 * c1 + p01 * c4 + p02 * c7)
                h2 -= pull * (p00 * c2 + p01 * c5 + p02 * c8)
                h3 -= pull * (p01 * c0 + p11 * c3 + p12 * c6)
                h4 -= pull * (p01 * c1 + p11 * c4 + p12 * c7)
                h5 -= pull * (p01 * c2 + p11 * c5 + p12 * c8)
                h6 -= pull * (p02 * c0 + p12 * c3 + p22 * c6)
                h7 -= pull * (p02 * c1 + p12 * c4 + p22 * c7)
                h8 -= pull * (p02 * c2 + p12 * c5 + p22 * c8)
            w = weights[t] if use_weights else 1.0
            t0, t1, t2 = j0 - h0 / w, j1 - h1 / w, j2 - h2 / w
            t3, t4, t5 = j3 - h3 / w, j4 - h4 / w, j5 - h5 / w
            t6, t7, t8 = j6 - h6 / w, j7 - h7 / w, j8 - h8 / w
            v = wv[t]
            g = G[t]
            for a in range(3):
                ga0, ga1, ga2 = g[a, 0], g[a, 1], g[a, 2]
                # M[a, c] = v * sum_b G[a, b] T[c, b]
                M[t, a, 0] = v * (ga0 * t0 + ga1 * t1 + ga2 * t2)
                M[t, a, 1] = v * (ga0 * t3 + ga1 * t4 + ga2 * t5)
                M[t, a, 2] = v * (ga0 * t6 + ga1 * t7 + ga2 * t8)

    @njit(cache=True, nogil=True)
    def _scatter_add_numba(F, M, B):
        for t in range(F.shape[0]):
            for a in range(3):
                v = F[t, a]
                B[v, 0] += M[t, a, 0]
                B[v, 1] += M[t, a, 1]
                B[v, 2] += M[t, a, 2]

    @_jit
    def _barrier_weights_numba(J, mu, cap, out):
        for t in prange(J.shape[0]):
            j0, j1, j2 = J[t, 0, 0], J[t, 0, 1], J[t, 0, 2]
            j3, j4, j5 = J[t, 1, 0], J[t, 1, 1], J[t, 1, 2]
            j6, j7, j8 = J[t, 2, 0], J[t, 2, 1], J[t, 2, 2]
            c0, c1, c2, c3, c4, c5, c6, c7, c8, det = _cofactors3(
                j0, j1, j2, j3, j4, j5, j6, j7, j8)
            inv2 = (c0 * c0 + c1 * c1 + c2 * c2 + c3 * c3 + c4 * c4 + c5 * c5
                    + c6 * c6 + c7 * c7 + c8 * c8) / (det * det)
            out[t] = min(1.0 + 3.0 * mu * inv2 * inv2, cap)


    @_jit
    def _csr_matmul_numba(indptr, indices, data, X, out):
        n, k = out.shape
        for r in prange(n):
            for j in range(k):
                out[r, j] = 0.0
            for p in range(indptr[r], indptr[r + 1]):
                c, d = indices[p], data[p]
                for j in range(k):
                    out[r, j] += d * X[c, j]


def evaluate(U, F, G, volume, mu=0.0, similarity=0.0, infeasible_fast=False, knee=np.inf):
    """Jacobians, rotations and energies of the map ``U``.

    Parameters
    ----------
    U : (n, 3) float64
    F : (m, 3) int64
    G : (m, 3, 3) float64
    volume : (m,) float64
    mu : float
        Barrier weight (0: no barrier).
    similarity : float
        ASAP weight beta.
    knee : float
        Where the barrier's per-face term s = ||J_t^{-1}||_F^2 turns logarithmic,
        knee (1 + ln(s / knee)) beyond it (:func:`.kernels_numpy.barrier_term`; inf: s throughout).

    Returns
    -------
    paper : float
        sum_t V_t ||J_t - R_t||^2 (Eq. 4).
    total : float
        (1 - beta) ARAP + beta ASAP + mu barrier; ``inf`` when mu > 0 and a
        triangle is flipped or degenerate.
    J, R : (m, 3, 3) float64
        With ``infeasible_fast``, mu > 0 and a flipped or degenerate face,
        both energies are ``inf`` and J, R are None: a rejected line-search
        trial stops at its first bad face (bunny_hr: 13 of the finest level's
        16 trials were rejected, 17 ms each with their rotations).
    """
    if infeasible_fast and mu != 0.0 and has_bad_face(U, F, G):
        return np.inf, np.inf, None, None
    m = len(F)
    J = np.empty((m, 3, 3))
    R = np.empty((m, 3, 3))
    bad = np.empty(m, dtype=np.bool_)
    paper, mixed, barrier, nbad = _evaluate_blocks(U, F, G, volume, float(mu), float(similarity),
                                                   float(knee), J, R, bad)
    if nbad and mu != 0.0 and infeasible_fast:
        return np.inf, np.inf, J, R
    if nbad:
        # flipped or degenerate triangles: signed polar by SVD (numpy path)
        Jb = J[bad]
        Rb = polar_rotations(Jb)
        R[bad] = Rb
        D = Jb - Rb
        e = np.einsum("mij,mij->m", D, D)
        vb = volume[bad]
        paper += float(np.dot(vb, e))
        if similarity:
            tr = np.einsum("mij,mij->m", Rb, Jb)
            n2 = np.einsum("mij,mij->m", Jb, Jb)
            mixed += float(np.dot(vb, (1.0 - similarity) * e + similarity * (n2 - tr * tr / 3.0)))
    total = mixed if similarity else paper
    if mu != 0.0:
        total = np.inf if nbad else total + mu * barrier
    return float(paper), float(total), J, R


def _evaluate_blocks(U, F, G, volume, mu, similarity, knee, J, R, bad):
    """:func:`_evaluate_numba` a block of faces at a time (:mod:`.blocks`); its sums added in order."""
    def work(b):
        return _evaluate_numba(U, F[b], G[b], volume[b], mu, similarity, knee, J[b], R[b], bad[b])
    return add_in_order(run_blocks(work, len(F)))


#: faces whose corner terms are held at once: 72 MB, where all of a 4.3M-face mesh's took
#: 310 MB at the loop's peak of memory (beside its J, R and K's factorization)
CORNER_CHUNK_FACES = 1 << 20


def corner_sums(F, n, corner_terms):
    """Per-corner terms summed at their vertices, face by face in order, (n, 3) float64.

    ``corner_terms(faces, M)`` writes the (k, 3, 3) terms of the faces ``F[faces]``
    (a slice) into M, corner by corner; it runs on blocks of faces on several threads
    (:mod:`.blocks`), and the sums are added serially in face order, as one pass would:
    the same bits whatever the blocks.
    """
    B = np.zeros((n, 3))
    for first in range(0, len(F), CORNER_CHUNK_FACES):
        chunk = slice(first, min(first + CORNER_CHUNK_FACES, len(F)))
        M = np.empty((chunk.stop - first, 3, 3))
        _chunk_terms(corner_terms, first, M)
        _scatter_add_numba(F[chunk], M, B)
    return B


def _chunk_terms(corner_terms, first, M):
    """corner_terms of the faces first, first + 1, ... into M, a block of them at a time."""
    run_split(lambda b: corner_terms(slice(first + b.start, first + b.stop), M[b]), len(M))


def rhs(J, R, G, F, n, volume, weights=None, mu=0.0, similarity=0.0, knee=np.inf):
    """Right-hand side B of the global step K U = B (Eq. 10), (n, 3) float64.

    ``weights`` (m,) are the proxy weights of the current factorization
    (None: all 1, the paper's matrix); the proxy's target is
    T_t = J_t - (dE_t / dJ_t) / (2 w_t V_t), so the proxy's gradient at the
    current map equals the energy's (with the barrier's ``knee`` as in :func:`evaluate`).
    """
    use_weights = weights is not None
    wv = volume if not use_weights else volume * weights
    w = weights if use_weights else np.empty(0)

    def corner_terms(b, M):
        _rhs_faces_numba(J[b], R[b], G[b], wv[b], w[b] if use_weights else w, use_weights,
                         float(mu), float(similarity), float(knee), M)
    return corner_sums(F, n, corner_terms)


def barrier_weights(J, mu, cap=1e30):
    """Per-face proxy stiffness 1 + 3 mu ||J^{-1}||_F^4, (m,) float64."""
    out = np.empty(len(J))
    _barrier_weights_numba(J, float(mu), float(cap), out)
    return out


def has_bad_face(U, F, G):
    """Whether some det J_t (J_t = U_t G_t) is at most 1e-14 ||J_t||^3 (flipped or degenerate): bool.

    Stops at the first such face (numba only).
    """
    return bool(_has_bad_face_numba(np.ascontiguousarray(U, dtype=np.float64),
                                    np.ascontiguousarray(F, dtype=np.int64), G))


def csr_matmul(indptr, indices, data, X):
    """The product of the compressed-row matrix (indptr, indices, data) with X (n,) or (n, k), float64."""
    X = np.ascontiguousarray(X, dtype=np.float64)
    block = X.reshape(len(X), -1)
    out = np.empty((len(indptr) - 1, block.shape[1]))
    _csr_matmul_numba(indptr, indices, data, block, out)
    return out.reshape((len(out),) + X.shape[1:])
