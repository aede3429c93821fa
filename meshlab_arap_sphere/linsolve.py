"""Factor-once sparse symmetric positive definite solves.

The ARAP global step (paper Eq. 10) solves one SPD system with the same
matrix for the x, y and z coordinates, and the matrix depends only on the
reference geometry and the radius.  We factor it once and back-substitute
every iteration.  cholespy (a supernodal sparse Cholesky with wheels) is used
when it is installed; scipy's SuperLU is the fallback.
"""
import numpy as np
import scipy.sparse as sp


class SPDSolver:
    """Factorization of a sparse SPD matrix, reusable for many right-hand sides.

    Parameters
    ----------
    K : (n, n) scipy.sparse matrix, float64
        Symmetric positive definite.
    backend : {'auto', 'cholespy', 'scipy'}
        'auto' uses cholespy when importable, else scipy.
    """

    def __init__(self, K, backend="auto"):
        K = sp.coo_matrix(K, dtype=np.float64)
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
                    np.ascontiguousarray(K.row, dtype=np.int32),
                    np.ascontiguousarray(K.col, dtype=np.int32),
                    np.ascontiguousarray(K.data, dtype=np.float64),
                    MatrixType.COO,
                )
                self.backend = "cholespy"
        if self.backend is None:
            from scipy.sparse.linalg import splu

            self._lu = splu(K.tocsc(), permc_spec="MMD_AT_PLUS_A")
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
