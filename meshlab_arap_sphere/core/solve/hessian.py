"""A projected-Hessian initial inverse Hessian for long polishes (issue 27, thin shapes).

K^{-1} (the ARAP matrix of Eq. 10) is a poor preconditioner of P where faces
are needles or stand nearly on a great circle: the stiff directions of P
there are its angle term and its area barrier, which K does not see
(docs/results.md "Thin shapes": the generalised eigenvalues of (H, K) run from
-19.9 to 4.1e6 on the sword's 114-vertex level).  This module assembles
M = sum over faces of their positive semidefinite tangent Hessian blocks of P
(:mod:`..compiled.kernels_hessian`; the area matching scale held fixed) plus
1e-3 of the rigidity's Gauss-Newton block, in 2n tangent coordinates (an
orthonormal basis T_i of each vertex's tangent plane), and factors it with
CHOLMOD through cvxopt: the symbolic analysis once per polish (the pattern is
the vertex adjacency's, K's, in 2 x 2 blocks), the numeric factorization at
each rebuild.  The operator g -> T M^{-1} T^T g is linear, as L-BFGS's H0 must
be between rebuilds.

Used only by the compiled polish with w_stretch = 0 (the sampling objective's
stretch keeps K^{-1}), when cvxopt is installed.
"""
import numpy as np

#: iterations with K^{-1} before a polish switches to the projected-Hessian H0, and between its
#: rebuilds (docs/results.md "Polish preconditioner"): polishes converging sooner are unchanged
#: (the shared meshes but four converge in 12-101); the first build costs about as much as 60-70
#: iterations (0.25-0.3 s at 8k vertices), so at 50 cat's 68 and plane's 101 iterations became
#: 62 and 65 but took longer
HESSIAN_AFTER = 120
HESSIAN_REBUILD = 50
#: ... but not when the turning check sets the steps: from this many skipped halvings per line
#: search (mean over the last HESSIAN_REBUILD iterations) the polish keeps its H0 (sword 5.6,
#: spheretext 5.5 over their polishes: the Hessian's longer steps hit turning faces, the sword's
#: polish reached P 12.43 at 1,000 iterations against 11.60; human_woman 0.56, plane 0.42, cat 0.15)
TURNING_LIMITED = 2.0
#: the multiple of the rigidity's Gauss-Newton block (the K-like cotangent part) added to the
#: clamped blocks: makes M definite where the clamped Hessian is singular (the prototype's
#: 1e-3 of K, docs/results.md "Thin shapes")
REGULARISE = 1e-3

#: relative diagonal shift (of the mean diagonal) for vertices whose faces all have weight 0
DIAGONAL_SHIFT = 1e-10


def available(objective):
    """Whether a :class:`HessianPreconditioner` can serve ``objective`` (a PolishObjective), bool."""
    if not objective.use_kernels or objective.stretch_weight != 0.0 or objective.metric is not None:
        return False
    try:
        import cvxopt.cholmod  # noqa: F401
    except ImportError:
        return False
    return True


def tangent_bases(U):
    """(n, 3, 2) float64 orthonormal bases of the tangent planes at the unit vectors U (n, 3)."""
    helper = np.zeros_like(U)
    along_x = np.abs(U[:, 0]) < 0.9
    helper[along_x, 0] = 1.0
    helper[~along_x, 1] = 1.0
    t1 = helper - U * np.einsum("ij,ij->i", helper, U)[:, None]
    t1 /= np.sqrt(np.einsum("ij,ij->i", t1, t1))[:, None]
    t2 = np.cross(U, t1)
    return np.stack([t1, t2], axis=2)


class HessianPreconditioner:
    """The pattern and symbolic factorization of M for one mesh; :meth:`solve_at` per rebuild.

    Parameters
    ----------
    objective : PolishObjective
        With compiled kernels and no stretch term (:func:`available`).
    """

    def __init__(self, objective):
        from ..compiled import kernels_hessian

        self.objective, self.kernels = objective, kernels_hessian
        F = objective.F
        self.n = objective.n
        size = 2 * self.n
        # entry (t, 2p + r, 2q + s) of a face block -> (row 2 F[t, p] + r, column 2 F[t, q] + s)
        local = 2 * F[:, :, None] + np.arange(2)                      # (m, 3, 2)
        index = local.reshape(len(F), 6)
        rows = np.broadcast_to(index[:, :, None], (len(F), 6, 6)).reshape(-1)
        cols = np.broadcast_to(index[:, None, :], (len(F), 6, 6)).reshape(-1)
        self._lower = rows >= cols                                    # CHOLMOD reads the lower part
        keys, self._slot = np.unique(rows[self._lower] * size + cols[self._lower],
                                     return_inverse=True)
        diagonal = np.arange(size) * (size + 1)
        self._diagonal_slot = np.searchsorted(keys, diagonal)
        self._rows, self._cols = keys // size, keys % size
        self._entries = len(keys)
        self._factor = None

    def _matrix(self, values):
        from cvxopt import spmatrix

        size = 2 * self.n
        return spmatrix(values, self._rows, self._cols, (size, size))

    def solve_at(self, U):
        """The operator g -> T M^{-1} T^T g with M assembled at U, or None if M is not definite.

        Parameters
        ----------
        U : (n, 3) float64
            Unit vectors, a feasible map.

        Returns
        -------
        callable((n, 3) float64) -> (n, 3) float64 or None
        """
        from cvxopt import cholmod, matrix

        obj = self.objective
        U = np.ascontiguousarray(U, dtype=np.float64)
        T = tangent_bases(U)
        doubled = obj.kernels.polish_faces(U, obj.F, obj._g00, obj._g01, obj._g11)[:, 0]
        scale = np.sqrt(obj.total_area / (0.5 * doubled.sum()))
        blocks = self.kernels.face_blocks(U, T, obj.F, obj._g00, obj._g01, obj._g11,
                                          obj.reference_area, obj.weights, obj.density, scale,
                                          obj.angle_weight, obj.area_weight, REGULARISE)
        values = np.bincount(self._slot, weights=blocks.reshape(-1)[self._lower],
                             minlength=self._entries)
        diagonal = values[self._diagonal_slot]
        values[self._diagonal_slot] += DIAGONAL_SHIFT * max(float(diagonal.mean()), 1e-300)
        if not np.all(np.isfinite(values)):
            return None
        A = self._matrix(values)
        try:
            if self._factor is None:
                self._factor = cholmod.symbolic(A)
            cholmod.numeric(A, self._factor)
        except (ArithmeticError, ValueError):
            return None
        factor, n = self._factor, self.n
        t1, t2 = np.ascontiguousarray(T[:, :, 0]), np.ascontiguousarray(T[:, :, 1])

        def solve(G):
            b = np.empty((n, 2))
            b[:, 0] = np.einsum("ij,ij->i", t1, G)
            b[:, 1] = np.einsum("ij,ij->i", t2, G)
            rhs = matrix(b.reshape(-1))
            cholmod.solve(factor, rhs)
            x = np.array(rhs).reshape(n, 2)
            return t1 * x[:, :1] + t2 * x[:, 1:]

        return solve


class Switch:
    """When a polish (:func:`.polish.polish_map`) rebuilds its H0 as a projected Hessian.

    Parameters
    ----------
    objective : PolishObjective
    after : int or None
        The first rebuild's iteration (None: never); then every :data:`HESSIAN_REBUILD`,
        each skipped where the last iterations were turning-limited (:data:`TURNING_LIMITED`).
    """

    def __init__(self, objective, after):
        self.objective, self.after, self.built = objective, after, None
        self.skipped = []                  # halvings the turning check skipped, per search

    def update(self, it, skipped, U, grad, solve, K_grad, pairs):
        """(solve, H0 grad) after iteration ``it`` whose search skipped ``skipped`` halvings:
        the given ones, or a new H0's (and then ``pairs`` cleared: their H0 y are stale)."""
        self.skipped.append(skipped)
        new_solve = self.solve_at(it, U)
        if new_solve is None:
            return solve, K_grad
        pairs.clear()
        return new_solve, new_solve(grad)

    def solve_at(self, it, U):
        """The new H0's solve at U (n, 3) if iteration ``it`` rebuilds it, else None."""
        if self.after is None or it < self.after or (it - self.after) % HESSIAN_REBUILD:
            return None
        window = self.skipped[-HESSIAN_REBUILD:]
        if sum(window) > TURNING_LIMITED * len(window):   # the turning check sets the steps
            return None
        if self.built is None:             # cvxopt and the kernels are imported only here
            if not available(self.objective):
                self.after = None
                return None
            self.built = HessianPreconditioner(self.objective)
        return self.built.solve_at(U)
