"""Factor-once sparse symmetric positive definite solves.

The ARAP global step (paper Eq. 10) solves one SPD system with the same
matrix for the x, y and z coordinates, and the matrix depends only on the
reference geometry and the radius.  We factor it once and back-substitute
every iteration.  cholespy (CHOLMOD with wheels) is used when it is
installed, and for large matrices CHOLMOD's supernodal code through cvxopt
when that is installed; scipy's SuperLU is the fallback.  Given the unknowns'
positions (a mesh's vertices), cvxopt's CHOLMOD factors in a geometric
nested-dissection order (:func:`fill_reducing_order`) instead of its AMD one.
"""
import numpy as np

from ..compiled import jit
from .sparse import triplets_of

#: from this many unknowns 'auto' factors with cvxopt's CHOLMOD, supernodal on OpenBLAS
#: (docs/results.md: 0.42-0.46 s against 1.5-1.6 s for cholespy's at igea's 134k rows, 2.5 s
#: against 9-13 s at 537k; cholespy's is CHOLMOD's simplicial one and also tries METIS
#: orderings).  Its back-solves of x, y, z cost about twice cholespy's (57 ms against 28 ms at
#: 134k), so with the 16-17 solves of a default run it is faster from about 50k rows (70k: 0.54 s
#: against 0.77 s for the factorization and solves), and slower at 30k (bunny_hr, 34 solves:
#: 0.63 s against 0.38 s)
SUPERNODAL_MIN_SIZE = 50_000

#: after this many solves with one cvxopt factorization, the matrix is factored again with
#: cholespy when importable (rent-or-buy: from 70k to 134k rows about 40 solves' extra cost
#: equal cholespy's factorization, 77 at 537k, so a long polish costs at most about twice
#: the best choice; a default run makes 16-17 solves at the input level)
SUPERNODAL_SOLVES = 40

#: a factorization's cost in back-solves (of x, y, z), by backend: what conjugate gradients
#: preconditioned with an older factorization may spend before it pays to refactor (measured:
#: cholespy 38 at 30k rows, 66 at 134k; cvxopt 8 at 70k and 134k, 10 at 537k; SuperLU 62 at
#: 134k)
SOLVES_PER_FACTORIZATION = {"cvxopt": 8, "cholespy": 40, "scipy": 40}

#: the nested dissection's parts are cut down to this many vertices (docs/results.md: 16 and 32
#: factor alike, 64 and more slower)
DISSECTION_LEAF = 16


def _backend_for(backend, n):
    """The backend 'auto' means for an (n, n) matrix, the first importable of its candidates."""
    if backend != "auto":
        return backend
    candidates = ("cvxopt", "cholespy") if n >= SUPERNODAL_MIN_SIZE else ("cholespy",)
    return next((name for name in candidates if _importable(name)), "scipy")


def _importable(module):
    try:
        __import__(module)
    except ImportError:
        return False
    return True


class SPDSolver:
    """Factorization of a sparse SPD matrix, reusable for many right-hand sides.

    Parameters
    ----------
    K : (n, n) :class:`.sparse.CsrMatrix` or scipy.sparse matrix, float64
        Symmetric positive definite.
    backend : {'auto', 'cvxopt', 'cholespy', 'scipy'}
        'auto': cvxopt for matrices of at least :data:`SUPERNODAL_MIN_SIZE`
        rows when importable, else cholespy when importable, else scipy.
        A cvxopt factorization is replaced by cholespy's after
        :data:`SUPERNODAL_SOLVES` solves (its solves cost about twice cholespy's).
    coordinates : (n, 3) float64, optional
        Positions of the unknowns: cvxopt's factorization then uses
        :func:`fill_reducing_order` (when numba is installed; else CHOLMOD's AMD).
    """

    def __init__(self, K, backend="auto", coordinates=None):
        self.n = K.shape[0]
        self.backend = _backend_for(backend, self.n)
        self._solves = 0
        if self.backend == "cvxopt":
            order = None if coordinates is None else fill_reducing_order(K, coordinates)
            self._lower = self._factor_cvxopt(K, order)
        elif self.backend == "cholespy":
            self._factor_cholespy(*triplets_of(K))
        elif self.backend == "scipy":
            import scipy.sparse as sp
            from scipy.sparse.linalg import splu

            rows, cols, values = triplets_of(K)
            K = sp.csc_matrix((values, (rows, cols)), shape=(self.n, self.n))
            self._lu = splu(K, permc_spec="MMD_AT_PLUS_A")
        else:
            raise ValueError(f"unknown sparse Cholesky backend {backend!r}: "
                             "expected 'auto', 'cvxopt', 'cholespy' or 'scipy'")

    @property
    def solves_per_factorization(self):
        """About what one factorization costs in back-solves with the current backend, int."""
        return SOLVES_PER_FACTORIZATION[self.backend]

    def _factor_cholespy(self, rows, cols, values):
        from cholespy import CholeskySolverD, MatrixType

        self._solver = CholeskySolverD(
            self.n,
            np.ascontiguousarray(rows, dtype=np.int32),
            np.ascontiguousarray(cols, dtype=np.int32),
            np.ascontiguousarray(values, dtype=np.float64),
            MatrixType.COO,
        )

    def _factor_cvxopt(self, K, order=None):
        """Factor K with cvxopt's CHOLMOD (in ``order``, (n,) int64, if given; else AMD's);
        returns the lower triangle it read (a cvxopt spmatrix), kept for a later switch to
        cholespy (which reads only it) in place of K's own arrays, so that K can be freed
        (:meth:`.ArapSphereSolver.release_assembly`)."""
        from cvxopt import cholmod, matrix, spmatrix

        rows, cols, values = triplets_of(K)
        lower = rows >= cols                  # CHOLMOD reads the lower triangle
        A = spmatrix(np.ascontiguousarray(values[lower], dtype=np.float64),
                     np.ascontiguousarray(rows[lower], dtype=np.int64),
                     np.ascontiguousarray(cols[lower], dtype=np.int64), (self.n, self.n))
        del rows, cols, values, lower         # the copies cvxopt made are all it reads (memory)
        if order is None:
            self._factor = cholmod.symbolic(A)
        else:
            self._factor = _symbolic_in_order(cholmod, A, matrix(order))
        try:
            cholmod.numeric(A, self._factor)
        except ArithmeticError as exc:         # the ValueError cholespy raises
            raise ValueError(f"Matrix is not positive definite! (CHOLMOD stopped at column {exc})") \
                from None
        return A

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
        self._solves += 1
        if self.backend == "cvxopt" and self._solves > SUPERNODAL_SOLVES and _importable("cholespy"):
            A, self._factor, self._lower = self._lower, None, None   # freed first: the two
            self._factor_cholespy(*(np.array(x).ravel() for x in (A.I, A.J, A.V)))  # never at once
            self.backend = "cholespy"
        if self.backend == "cvxopt":
            from cvxopt import cholmod, matrix, sparse

            # spsolve hands CHOLMOD the columns in blocks (one pass over the factor for x, y
            # and z); cvxopt's dense solve loops over them (537k: 0.24-0.44 s against 0.38-0.56 s)
            X = cholmod.spsolve(self._factor, sparse(matrix(B.reshape(self.n, -1))))
            return np.array(matrix(X)).reshape(B.shape)
        if self.backend == "cholespy":
            rhs = B.reshape(self.n, -1).copy()
            X = np.empty_like(rhs)
            self._solver.solve(rhs, X)
            return X.reshape(B.shape)
        return self._lu.solve(B)


def fill_reducing_order(K, coordinates):
    """A nested-dissection elimination order of K's unknowns, (n,) int64, or None without numba.

    K : (n, n) :class:`.sparse.CsrMatrix` (its pattern is read as it is) or scipy.sparse
    coordinates : (n, 3) float64
    """
    kernels_graph = jit.compiled_module("kernels_graph", 0, use_kernels=True)
    if kernels_graph is None:
        return None
    jit.prepare()
    if not hasattr(K, "indptr"):      # scipy's coo; a symmetric csc's pattern is its csr's
        K = K.tocsr()
    return kernels_graph.nested_dissection(coordinates, K.indptr, K.indices, DISSECTION_LEAF)


def _symbolic_in_order(cholmod, A, order):
    """CHOLMOD's analysis in the given order only (its default also runs AMD and keeps the
    better of the two: 4-5 s more at 2.15M rows)."""
    saved = cholmod.options.get("nmethods")
    cholmod.options["nmethods"] = 1
    try:
        return cholmod.symbolic(A, p=order)
    finally:
        if saved is None:
            cholmod.options.pop("nmethods", None)
        else:
            cholmod.options["nmethods"] = saved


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
