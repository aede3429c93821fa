"""Factor-once sparse symmetric positive definite solves.

The ARAP global step (paper Eq. 10) solves one SPD system with the same
matrix for the x, y and z coordinates, and the matrix depends only on the
reference geometry and the radius.  We factor it once and back-substitute
every iteration.  cholespy (a supernodal sparse Cholesky with wheels) is used
when it is installed; scipy's SuperLU is the fallback.
"""
import numpy as np

from .sparse import triplets_of


class SPDSolver:
    """Factorization of a sparse SPD matrix, reusable for many right-hand sides.

    Parameters
    ----------
    K : (n, n) :class:`.sparse.CsrMatrix` or scipy.sparse matrix, float64
        Symmetric positive definite.
    backend : {'auto', 'cholespy', 'scipy'}
        'auto' uses cholespy when importable, else scipy.
    """

    def __init__(self, K, backend="auto"):
        rows, cols, values = triplets_of(K)
        self.n = K.shape[0]
        self.backend = None
        if backend in ("auto", "cholespy"):
            try:
                from cholespy import CholeskySolverD, MatrixType
            except ImportError:
                if backend == "cholespy":
                    raise
            else:
                self._solver = CholeskySolverD(
                    self.n,
                    np.ascontiguousarray(rows, dtype=np.int32),
                    np.ascontiguousarray(cols, dtype=np.int32),
                    np.ascontiguousarray(values, dtype=np.float64),
                    MatrixType.COO,
                )
                self.backend = "cholespy"
        if self.backend is None:
            import scipy.sparse as sp
            from scipy.sparse.linalg import splu

            K = sp.csc_matrix((values, (rows, cols)), shape=(self.n, self.n))
            self._lu = splu(K, permc_spec="MMD_AT_PLUS_A")
            self.backend = "scipy"

    def solve(self, B):
        """Solve K X = B.

        Parameters
        ----------
        B : (n,) or (n, k) float64

        Returns
        -------
        X : same shape as B, float64
        """
        B = np.ascontiguousarray(B, dtype=np.float64)
        if self.backend == "cholespy":
            rhs = B.reshape(self.n, -1).copy()
            X = np.empty_like(rhs)
            self._solver.solve(rhs, X)
            return X.reshape(B.shape)
        return self._lu.solve(B)


def preconditioned_cg(K, B, precondition, x0=None, rtol=1e-2, max_iterations=30):
    """Conjugate gradients on K X = B, (n, k) columns at once, preconditioned.

    Parameters
    ----------
    K : (n, n) float64 SPD, anything with ``K @ X`` (:class:`.sparse.CsrMatrix`, scipy.sparse)
    B : (n, k) float64
    precondition : callable((n, k) float64) -> (n, k) float64
        Applies an approximation of K^{-1} (e.g. a factorization of an earlier K).
    x0 : (n, k) float64, optional
        Start (default zero): every iterate lowers the quadratic from there,
        so an inexact solve is still a descent step.
    rtol : float
        Each column stops at this residual relative to its start's (and at
        1e-13 of |B|).
    max_iterations : int

    Returns
    -------
    X : (n, k) float64
    iterations : int
    converged : bool
        Whether every column reached its target.
    """
    X = np.zeros_like(B) if x0 is None else np.array(x0, dtype=np.float64)
    Rk = B - K @ X
    r0 = np.linalg.norm(Rk, axis=0)
    target = np.maximum(rtol * r0, 1e-13 * np.linalg.norm(B, axis=0))
    Z = precondition(Rk)
    Pk = Z.copy()
    rz = np.einsum("ij,ij->j", Rk, Z)
    done = r0 <= target
    k = 0
    for k in range(1, max_iterations + 1):
        KP = K @ Pk
        pkp = np.einsum("ij,ij->j", Pk, KP)
        alpha = np.where(done, 0.0, rz / np.where(pkp > 0, pkp, 1.0))
        X += alpha * Pk
        Rk -= alpha * KP
        done |= np.linalg.norm(Rk, axis=0) <= target
        if done.all():
            break
        Z = precondition(Rk)
        rz_new = np.einsum("ij,ij->j", Rk, Z)
        beta = rz_new / np.where(rz > 0, rz, 1.0)
        Pk = Z + beta * Pk
        rz = rz_new
    return X, k, bool(done.all())
