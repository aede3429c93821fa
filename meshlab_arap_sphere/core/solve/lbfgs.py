"""The polish's L-BFGS memory: pairs in ring buffers and the two-loop recursion.

The initial inverse Hessian is gamma K^{-1}, K the ARAP matrix of Eq. 10 (see
:mod:`.polish`), projected to the tangent planes of the unit sphere.
"""
import numpy as np

from ..compiled.blocks import start_beside

#: pairs kept
MEMORY = 10
#: from this many vertices the pairs are stored in float32 (their dots still sum in float64):
#: the three buffers of 11 (n, 3) rows are 1.7 GB in float64 at 2.15M vertices, the polish's
#: largest arrays; under it every map is the float64 polish's, bit for bit
SINGLE_PRECISION_MIN_VERTICES = 1_000_000


#: OpenBLAS computes a dot product of up to 10,000 elements on one thread (measured: CPU
#: time / wall time 1.0-1.2 at 9,000 elements, 2.1 at 12,000)
BLAS_SERIAL_DOT_MAX = 8192


def dot(a, b):
    """Sum of a * b without BLAS: numpy's dot wakes OpenBLAS threads that, on 2 cores between
    the polish's serial kernels and back-substitutions, made the polish up to 5x slower and
    its time erratic (bunny_hr 2.1-12 s)."""
    return float(np.einsum("ij,ij->", a, b, dtype=np.float64))


def serial_blas_dot(a, b):
    """Sum of a * b by BLAS on one thread, faster than :func:`dot` for small arrays, up to
    :data:`BLAS_SERIAL_DOT_MAX` elements (:func:`dot` above).  The numpy path's dot products;
    the compiled path keeps :func:`dot`: with BLAS's rounding its polishes take other paths
    (the sword's 1,588 iterations became 1,681-1,939; docs/results.md)."""
    if a.size <= BLAS_SERIAL_DOT_MAX:
        return float(np.dot(a.reshape(-1), b.reshape(-1)))
    return dot(a, b)


def tangent(Z, U):
    """Z projected to the tangent planes of the unit sphere at U: (n, 3)."""
    return Z - U * np.einsum("ij,ij->i", Z, U)[:, None]


class Pairs:
    """The last ``memory`` L-BFGS pairs s, y, K^{-1} y and 1 / (y . s), in ring buffers.

    ``S, Y, KY`` : (memory + 1, n, 3) float64, float32 from
    :data:`SINGLE_PRECISION_MIN_VERTICES` vertices; ``rows`` the rows in use, oldest
    first; a spare row takes the next pair in place (no copies of (n, 3) arrays).
    """

    def __init__(self, n, memory=MEMORY, kernels=None, overlap=False):
        dtype = np.float32 if n >= SINGLE_PRECISION_MIN_VERTICES else np.float64
        self.S, self.Y, self.KY = (np.empty((memory + 1, n, 3), dtype=dtype) for _ in range(3))
        self.rho = np.empty(memory + 1)
        self.memory = memory
        self.rows = []
        self.kernels = kernels
        self.dot = dot if kernels is not None else serial_blas_dot
        # the next direction's first loop, run during a solve: (grad, rows, its result)
        self.overlap = overlap and kernels is not None
        self._first = None

    def clear(self):
        self.rows = []
        self._first = None

    def _spare_row(self):
        return min(set(range(self.memory + 1)) - set(self.rows))

    def spare(self):
        """Views (s, y, ky), (n, 3) each, of the row the next pair is written into."""
        row = self._spare_row()
        return self.S[row], self.Y[row], self.KY[row]

    def keep_spare(self, rho):
        """Keep the pair written into :meth:`spare`'s row, dropping the oldest beyond ``memory``."""
        row = self._spare_row()
        self.rho[row] = rho
        self.rows.append(row)
        if len(self.rows) > self.memory:
            del self.rows[0]

    def _take_pair(self, U, trial, grad, new_grad):
        """Write s = trial - U and y = new_grad - grad into the spare row, and keep it if
        s . y > 0 (relative to |s| |y|): that row's K^{-1} y view (n, 3) to fill in, or None."""
        s, y, ky = self.spare()
        np.subtract(trial, U, out=s)
        np.subtract(new_grad, grad, out=y)
        sy = self.dot(s, y)
        if not sy > 1e-10 * np.sqrt(self.dot(s, s) * self.dot(y, y)):
            return None
        self.keep_spare(1.0 / sy)
        return ky

    def record(self, U, trial, grad, new_grad, K_grad, new_K_grad):
        """Keep s = trial - U, y = new_grad - grad, K^{-1} y (written in place) if s . y > 0."""
        ky = self._take_pair(U, trial, grad, new_grad)
        if ky is not None:
            np.subtract(new_K_grad, K_grad, out=ky)

    def record_solving(self, U, trial, grad, new_grad, K_grad, solve):
        """:meth:`record` with ``new_K_grad = solve(new_grad)``, which it returns (n, 3).

        With ``overlap``, the next direction's first loop (which needs no K^{-1}) runs on
        another thread during the solve; :meth:`direction` at ``new_grad`` then only runs the
        second.  The same operations in the same order as :meth:`record` then
        :meth:`direction`: the same bits.
        """
        if not self.overlap:
            new_K_grad = solve(new_grad)
            self.record(U, trial, grad, new_grad, K_grad, new_K_grad)
            return new_K_grad
        ky = self._take_pair(U, trial, grad, new_grad)
        order = np.array(self.rows, dtype=np.int64)
        first = start_beside(lambda: self.kernels.lbfgs_first_loop(new_grad, self.S, self.Y,
                                                                   self.rho, order))
        new_K_grad = solve(new_grad)
        if ky is not None:                     # the first loop does not read K^{-1} y
            np.subtract(new_K_grad, K_grad, out=ky)
        self._first = (new_grad, tuple(self.rows), first.result())
        return new_K_grad

    def push(self, s, y, ky, rho):
        """Keep the pair (s, y, ky, rho), copied."""
        S, Y, KY = self.spare()
        S[...], Y[...], KY[...] = s, y, ky
        self.keep_spare(rho)

    def direction(self, grad, K_grad, U):
        """-H grad, (n, 3) float64 (see :func:`lbfgs_direction`)."""
        if self.kernels is not None:
            order = np.array(self.rows, dtype=np.int64)
            first, self._first = self._first, None
            if first is not None and first[0] is grad and first[1] == tuple(self.rows):
                return self.kernels.lbfgs_second_loop(K_grad, U, self.S, self.Y, self.KY,
                                                      self.rho, order, first[2])
            return self.kernels.lbfgs_two_loop(grad, K_grad, U, self.S, self.Y, self.KY,
                                                 self.rho, order)
        rows = self.rows
        return lbfgs_direction(grad, K_grad, [self.S[r] for r in rows],
                                [self.Y[r] for r in rows], [self.rho[r] for r in rows],
                                [self.KY[r] for r in rows], U)


def lbfgs_direction(grad, K_grad, S, Y, RHO, KY, U):
    """-H grad by the two-loop recursion with H0 = gamma K^{-1} (tangent-projected at U).

    ``K_grad`` = K^{-1} grad and ``KY`` the pairs' K^{-1} y: K^{-1} q is their
    combination, so no back-solve is needed here.
    """
    q, K_q = grad.copy(), K_grad.copy()
    alphas = []
    for s, y, rho, ky in zip(reversed(S), reversed(Y), reversed(RHO), reversed(KY)):
        a = rho * serial_blas_dot(s, q)
        alphas.append(a)
        q -= a * y
        K_q -= a * ky
    z = tangent(K_q, U)
    if S:
        z *= serial_blas_dot(S[-1], Y[-1]) / serial_blas_dot(Y[-1], tangent(KY[-1], U))
    for s, y, rho, a in zip(S, Y, RHO, reversed(alphas)):
        z += (a - rho * serial_blas_dot(y, z)) * s
    return -z
