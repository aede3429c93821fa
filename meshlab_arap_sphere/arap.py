"""As-rigid-as-possible spherical parametrization (Wang, Liu, Liu), Sections 5-6.

Every triangle t of the mesh is laid isometrically on the sphere of radius r
(its vertices at distance r from the origin) and the origin is added as the
fourth vertex of a tetrahedron (paper Fig. 4).  With X_t the 3x3 matrix whose
columns are that reference tetrahedron's three surface vertices and U_t the
matrix of the mapped vertices, the Jacobian is J_t = U_t X_t^{-1} and the
energy is (Eq. 4)

    E(U, R) = sum_t V_t || J_t - R_t ||_F^2 ,       |u_i| = r .

The local step takes R_t = polar(J_t) with det R_t > 0 (Eq. 8); the global
step solves the sparse SPD system K P = B(R) of Eq. 10 (same K for x, y, z)
and projects onto the sphere.  The per-triangle work runs in the compiled
kernels of :mod:`.kernels` when numba is installed.

Certified mode (the default) adds a vanishing barrier
mu * sum_t V_t (||J_t^{-1}||_F^2 - 3), which is infinite on a flipped or
collapsed triangle (det J_t = det U_t / det X_t and det U_t > 0 exactly when
the triangle is not flipped on the sphere).  Its gradient only changes the
target of the global step (R_t -> R_t + mu J_t^{-T} J_t^{-1} J_t^{-T}); the
matrix is the paper's K, except that strongly compressed triangles get a larger
proxy weight (SLIM-style).  K keeps its sparsity pattern, so a new weight or
radius only rebuilds its values; the solve is conjugate gradients
preconditioned with the last factorization, refreshed only when CG has cost
about as much as a factorization.  Every step is followed by a line search that keeps all triangles positively oriented and the energy
decreasing, and mu is lowered geometrically, an interior-point path whose
limit is the paper's energy.  Starting from a bijective map the loop
therefore never folds a triangle: the paper's loop (mode='paper') can fold
ears, fingers and fins, which then need flip repair.

The radius step replaces the paper's update rule r_{k+1} = sqrt(S_{k+1}/S_k)
r_k (Eq. 11), which read literally drifts and can fold the map, by a
one-dimensional minimisation over r of an upper bound of the same energy (the
map's directions and the rotations fixed) that touches it at the current r:
the energy cannot rise (majorize-minimize).
"""
import dataclasses
import time

import numpy as np
import scipy.sparse as sp
from scipy.optimize import minimize_scalar

from . import kernels
from .linsolve import SPDSolver

# ---------------------------------------------------------------------------
# Batched 3x3 linear algebra


def _det3(A):
    return (A[:, 0, 0] * (A[:, 1, 1] * A[:, 2, 2] - A[:, 1, 2] * A[:, 2, 1])
            - A[:, 0, 1] * (A[:, 1, 0] * A[:, 2, 2] - A[:, 1, 2] * A[:, 2, 0])
            + A[:, 0, 2] * (A[:, 1, 0] * A[:, 2, 1] - A[:, 1, 1] * A[:, 2, 0]))


def _cofactor3(A):
    """Cofactor matrices C with A^{-T} = C / det(A), for (m, 3, 3) A."""
    C = np.empty_like(A)
    C[:, 0, 0] = A[:, 1, 1] * A[:, 2, 2] - A[:, 1, 2] * A[:, 2, 1]
    C[:, 0, 1] = A[:, 1, 2] * A[:, 2, 0] - A[:, 1, 0] * A[:, 2, 2]
    C[:, 0, 2] = A[:, 1, 0] * A[:, 2, 1] - A[:, 1, 1] * A[:, 2, 0]
    C[:, 1, 0] = A[:, 0, 2] * A[:, 2, 1] - A[:, 0, 1] * A[:, 2, 2]
    C[:, 1, 1] = A[:, 0, 0] * A[:, 2, 2] - A[:, 0, 2] * A[:, 2, 0]
    C[:, 1, 2] = A[:, 0, 1] * A[:, 2, 0] - A[:, 0, 0] * A[:, 2, 1]
    C[:, 2, 0] = A[:, 0, 1] * A[:, 1, 2] - A[:, 0, 2] * A[:, 1, 1]
    C[:, 2, 1] = A[:, 0, 2] * A[:, 1, 0] - A[:, 0, 0] * A[:, 1, 2]
    C[:, 2, 2] = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0]
    return C


def _inverse3(A):
    """Inverses of (m, 3, 3) matrices via cofactors (faster than numpy's LAPACK loop)."""
    return _cofactor3(A).transpose(0, 2, 1) / _det3(A)[:, None, None]


def _cofactor_rows(X):
    """Cofactors of 3x3 matrices stored as rows of a (9, k) array (row-major entries)."""
    x0, x1, x2, x3, x4, x5, x6, x7, x8 = X
    C = np.empty_like(X)
    C[0] = x4 * x8 - x5 * x7
    C[1] = x5 * x6 - x3 * x8
    C[2] = x3 * x7 - x4 * x6
    C[3] = x2 * x7 - x1 * x8
    C[4] = x0 * x8 - x2 * x6
    C[5] = x1 * x6 - x0 * x7
    C[6] = x1 * x5 - x2 * x4
    C[7] = x2 * x3 - x0 * x5
    C[8] = x0 * x4 - x1 * x3
    return C


def polar_rotations(J, iterations=40, tol=1e-13):
    """Rotation factor R (det R = +1) of the polar decomposition J = R S.

    Parameters
    ----------
    J : (m, 3, 3) float64

    Returns
    -------
    R : (m, 3, 3) float64
        The rotation nearest to each J in the Frobenius norm (signed SVD:
        for det J < 0 the smallest singular direction is reflected).

    Notes
    -----
    Scaled Newton iteration X <- (g X + X^{-T} / g) / 2 (Higham 1986), run on
    all matrices at once with the nine entries stored as contiguous rows.  It
    converges quadratically for det J > 0 and needs no SVD; matrices with
    det J <= 0 use numpy's SVD.
    """
    J = np.asarray(J, dtype=np.float64)
    m = len(J)
    flat = J.reshape(m, 9)
    scale = np.sqrt(np.einsum("mi,mi->m", flat, flat) / 3.0)
    det = _det3(J)
    good = det > 1e-14 * np.maximum(scale, 1e-300) ** 3
    X = np.ascontiguousarray((flat[good] / scale[good, None]).T)       # (9, k)
    for _ in range(iterations):
        C = _cofactor_rows(X)
        d = X[0] * C[0] + X[1] * C[1] + X[2] * C[2]
        C /= d                                                       # X^{-T}
        g = np.sqrt(np.sqrt(np.einsum("ik,ik->k", C, C) / np.einsum("ik,ik->k", X, X)))
        Xn = 0.5 * (g * X + C / g)
        change = np.abs(Xn - X).max() if Xn.size else 0.0
        X = Xn
        if change < tol:
            break
    R = np.empty_like(J)
    R[good] = X.T.reshape(-1, 3, 3)
    bad = ~good
    if bad.any():
        Ub, _, Vt = np.linalg.svd(J[bad])
        sign = np.sign(_det3(Ub @ Vt))
        sign[sign == 0] = 1.0
        Ub[:, :, 2] *= sign[:, None]
        R[bad] = Ub @ Vt
    return R


# ---------------------------------------------------------------------------
# Reference tetrahedra (paper Sec. 5, Fig. 4)


def triangle_layouts(V, F):
    """Planar layout of every triangle, the radius-independent part of Fig. 4.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64

    Returns
    -------
    layout : (m, 10) float64
        Columns ``l1, x2, y2`` (corners at (0, 0), (l1, 0), (x2, y2)),
        ``cx, cy, rho2`` (circumcentre and squared circumradius),
        ``gx, gy, rg2`` (centroid and mean squared corner distance to it) and
        ``cross`` (twice the area).
    """
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = b - a, c - a
    l1 = np.linalg.norm(e1, axis=1)
    cross = np.linalg.norm(np.cross(e1, e2), axis=1)
    x2 = np.einsum("ij,ij->i", e2, e1) / l1
    y2 = cross / l1
    # circumcentre of (0,0), (l1,0), (x2,y2)
    cx = 0.5 * l1
    cy = (x2 * x2 + y2 * y2 - x2 * l1) / (2.0 * y2)
    rho2 = cx * cx + cy * cy
    gx, gy = (l1 + x2) / 3.0, y2 / 3.0
    rg2 = ((gx * gx + gy * gy) + ((l1 - gx) ** 2 + gy * gy) + ((x2 - gx) ** 2 + (y2 - gy) ** 2)) / 3.0
    return np.stack([l1, x2, y2, cx, cy, rho2, gx, gy, rg2, cross], axis=1)


def reference_tetrahedra(V, F, radius, layout=None):
    """Each triangle laid isometrically on the sphere, apex at the origin.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    radius : float
    layout : (m, 10) float64, optional
        :func:`triangle_layouts` of (V, F), when already computed.

    Returns
    -------
    X : (m, 3, 3) float64
        Columns are the reference positions of the triangle's three corners
        (in a local frame: the frame does not matter, R absorbs it).
    volume : (m,) float64
        Volume of the tetrahedron (triangle, origin), the weight V_T of Eq. 4.

    Notes
    -----
    The triangle's circumcentre lies on the axis through the origin, at height
    h = sqrt(r^2 - rho^2) (rho the circumradius), so its corners are at
    distance r.  A sliver's circumcentre is far outside the triangle; when
    rho > r / 2 the centroid is put on the axis instead (corners then at about
    distance r), which keeps the tetrahedron well shaped.
    """
    L = triangle_layouts(V, F) if layout is None else layout
    l1, x2, y2, cx, cy, rho2, gx, gy, rg2, cross = L.T
    r2 = radius * radius
    use_circ = rho2 <= 0.25 * r2
    centre_x = np.where(use_circ, cx, gx)
    centre_y = np.where(use_circ, cy, gy)
    h = np.where(use_circ, np.sqrt(np.maximum(r2 - rho2, 0.0)),
                 np.sqrt(np.maximum(r2 - rg2, 0.25 * r2)))
    X = np.empty((len(F), 3, 3))
    X[:, 0, 0] = -centre_x
    X[:, 0, 1] = l1 - centre_x
    X[:, 0, 2] = x2 - centre_x
    X[:, 1, 0] = -centre_y
    X[:, 1, 1] = -centre_y
    X[:, 1, 2] = y2 - centre_y
    X[:, 2, :] = h[:, None]
    volume = h * cross / 6.0              # (1/3) * base area (cross/2) * height
    return X, volume


# ---------------------------------------------------------------------------
# The solver


@dataclasses.dataclass
class ArapResult:
    """Outcome of :meth:`ArapSphereSolver.run`.

    Attributes
    ----------
    U : (n, 3) float64
        Vertex positions on the sphere of radius ``radius`` about the origin.
    radius : float
    iterations : int
        Local/global iterations performed.
    energy : list of float
        Paper energy E (Eq. 4) after every iteration (index 0: the start).
    total_energy : list of float
        Energy minimised (paper energy + barrier), same indexing.
    radius_history : list of float
        Radius in force at every iteration.
    converged : bool
    mode : str
    seconds : float
    """

    U: np.ndarray
    radius: float
    iterations: int
    energy: list
    total_energy: list
    radius_history: list
    converged: bool
    mode: str
    seconds: float
    factorizations: int = 0


class ArapSphereSolver:
    """Local/global ARAP sphere solver that factors its matrix once per radius.

    Parameters
    ----------
    V : (n, 3) float64
        Mesh positions (closed, genus 0, outward oriented).
    F : (m, 3) int64
    radius : float, optional
        Start radius; default r0 = sqrt(sum A_t / 4 pi) (paper Sec. 6.2).
    backend : {'auto', 'cholespy', 'scipy'}
        Sparse Cholesky backend.
    use_kernels : bool
        Use the compiled per-triangle kernels of :mod:`.kernels` when numba
        is installed (False: the vectorised numpy code, same results).

    Examples
    --------
    >>> solver = ArapSphereSolver(V, F)
    >>> result = solver.run(U0)            # U0 on any sphere, bijective
    >>> U, r = result.U, result.radius
    """

    def __init__(self, V, F, radius=None, backend="auto", use_kernels=True):
        self.V = np.ascontiguousarray(V, dtype=np.float64)
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        self.n = len(self.V)
        self.m = len(self.F)
        self.backend = backend
        self.use_kernels = use_kernels
        a, b, c = self.V[self.F[:, 0]], self.V[self.F[:, 1]], self.V[self.F[:, 2]]
        self.face_area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
        self.r0 = float(np.sqrt(self.face_area.sum() / (4.0 * np.pi)))
        self.layout = triangle_layouts(self.V, self.F)
        # Scatter matrix: (n x 3m), rows = vertices, columns = face corners.
        self._scatter = sp.csr_matrix(
            (np.ones(3 * self.m), (self.F.reshape(-1), np.arange(3 * self.m))),
            shape=(self.n, 3 * self.m))
        # Pattern of K (Eq. 10): entry (F[t,a], F[t,b]) gets w_t V_t (G_t G_t^T)[a, b].
        # The pattern is fixed, so rebuilding K for new weights or a new radius
        # is one bincount, and the solve reuses an older factorization as a
        # preconditioner (conjugate gradients) instead of refactoring.
        ii = np.repeat(self.F, 3, axis=1).reshape(-1)
        jj = np.tile(self.F, (1, 3)).reshape(-1)
        pattern = sp.csr_matrix((np.arange(1, len(ii) + 1, dtype=np.float64), (ii, jj)),
                                shape=(self.n, self.n))
        pattern.sum_duplicates()
        pattern.sort_indices()
        key = ii * self.n + jj
        csr_keys = (np.repeat(np.arange(self.n), np.diff(pattern.indptr)) * self.n
                    + pattern.indices)
        self._slot = np.searchsorted(csr_keys, key)
        self._indptr, self._indices = pattern.indptr, pattern.indices
        self.factorizations = 0
        self.cg_rtol = 1e-2             # CG stops at this residual relative to the start's
        self.refactor_budget = 40       # measured: factorization / back-solve = 38 (30k), 66 (134k)
        self.cg_iterations = 0
        self.solves = 0
        self.trials = 0
        self.converged = False
        self.radius = None
        self._precond = None
        self.weights = None
        self.set_radius(self.r0 if radius is None else float(radius))

    def is_bijective_start(self, U0):
        """Whether certified mode accepts ``U0`` (every det J_t > 0 once projected)."""
        return bool(np.all(_det3(self.jacobians(self.project(np.asarray(U0, float)))) > 0))

    # -- geometry that depends on the radius ---------------------------------
    def set_radius(self, radius):
        """Rebuild reference tetrahedra and K (Eq. 10) for ``radius``."""
        self.radius = float(radius)
        X, self.volume = reference_tetrahedra(self.V, self.F, self.radius, self.layout)
        self.G = _inverse3(X)                          # J = U_t G
        self._GG = (self.G @ self.G.transpose(0, 2, 1)).reshape(-1)
        self.set_weights(None)

    def set_weights(self, weights):
        """Use proxy weights w_t (None: all 1, the paper's matrix) in K."""
        if weights is None and self.weights is None and getattr(self, "K", None) is not None \
                and self._K_radius == self.radius:
            return
        self._K_radius = self.radius
        self.weights = weights
        wv = self.volume if weights is None else self.volume * weights
        data = np.bincount(self._slot, weights=self._GG * np.repeat(wv, 9),
                           minlength=len(self._indices))
        self.K = sp.csr_matrix((data, self._indices, self._indptr), shape=(self.n, self.n))
        self._precond_exact = False

    def _update_weights(self, w):
        """Put the proxy weights of :meth:`barrier_weights` into K (None when all are 1).

        Measured and not kept: rounding weights under 2 to 1, or to powers
        of two, so that K changes less often (bunny_hr: 108 and 130
        iterations instead of 98, no faster).
        """
        if not np.any(w > 1.0):
            if self.weights is not None:
                self.set_weights(None)
            return
        self.set_weights(w)

    def preconditioner_solve(self, max_weight=2.0):
        """A callable applying K^{-1} for a K close to the paper's matrix (the polish's preconditioner).

        The last factorization (of the current K or one from a few iterations
        earlier, see :meth:`solve`) is reused when the current proxy weights
        are all at most ``max_weight`` (within that factor of the paper's K,
        Eq. 10: the map has no strongly compressed triangles):
        refactoring the unit-weight K after the certified loop would cost
        1.2 s on igea (weights <= 1.03) and save nothing.  Otherwise the
        paper's K (unit weights) is factored: the loop leaves weights up to
        80-570 on 10-30 % of the faces of bunny_hr, hand_closed and the fish,
        and the polish then needed 50 % more iterations.

        Returns
        -------
        callable((n, k) float64) -> (n, k) float64
        """
        current = 1.0 if self.weights is None else float(np.max(self.weights))
        if self._precond is None or current > max_weight:
            self.set_weights(None)
            self._refactor()
        return self._precond.solve

    def _refactor(self):
        self._precond = SPDSolver(self.K, backend=self.backend)
        self._precond_exact = True
        self.factorizations += 1
        self._cg_since_factor = 0

    def solve(self, B, x0, rtol=None, max_cg=30):
        """Solve K X = B, (n, 3), by conjugate gradients preconditioned with a factorization.

        The factorization is of an earlier K (other proxy weights or radius)
        and is used directly when it is of the current K.  It is refreshed
        when the CG iterations since the last factorization exceed
        ``refactor_budget`` (about the cost of one factorization in
        back-substitutions: rent-or-buy, never more than twice the best choice
        in hindsight; a count, not a clock, so that runs are reproducible), or
        when CG does not reach ``rtol`` (the residual relative to the start's)
        in ``max_cg`` iterations.  CG starts
        at ``x0`` (the current map), so every iterate lowers the quadratic
        proxy from there: an inexact solve is still a descent step.
        """
        self.solves += 1
        if self._precond is None:
            self._refactor()
        if self._precond_exact:
            return self._precond.solve(B)
        K, M = self.K, self._precond
        X = np.zeros_like(B) if x0 is None else np.array(x0, dtype=np.float64)
        Rk = B - K @ X
        r0 = np.linalg.norm(Rk, axis=0)
        rtol = self.cg_rtol if rtol is None else rtol
        target = np.maximum(rtol * r0, 1e-13 * np.linalg.norm(B, axis=0))
        Z = M.solve(Rk)
        Pk = Z.copy()
        rz = np.einsum("ij,ij->j", Rk, Z)
        done = r0 <= target
        for k in range(1, max_cg + 1):
            KP = K @ Pk
            pkp = np.einsum("ij,ij->j", Pk, KP)
            alpha = np.where(done, 0.0, rz / np.where(pkp > 0, pkp, 1.0))
            X += alpha * Pk
            Rk -= alpha * KP
            done |= np.linalg.norm(Rk, axis=0) <= target
            if done.all():
                break
            Z = M.solve(Rk)
            rz_new = np.einsum("ij,ij->j", Rk, Z)
            beta = rz_new / np.where(rz > 0, rz, 1.0)
            Pk = Z + beta * Pk
            rz = rz_new
        self.cg_iterations += k
        self._cg_since_factor += k
        if not done.all():
            self._refactor()
            return self._precond.solve(B)
        if self._cg_since_factor > self.refactor_budget:
            self._refactor()
        return X

    # -- energies ------------------------------------------------------------
    def jacobians(self, U, G=None):
        """J_t = U_t X_t^{-1}, (m, 3, 3); U_t has the mapped corners as columns."""
        G = self.G if G is None else G
        return np.matmul(U[self.F].transpose(0, 2, 1), G)

    def energies(self, U, mu=0.0, G=None, volume=None, similarity=0.0):
        """Paper energy and the energy minimised, for the map U.

        Parameters
        ----------
        U : (n, 3) float64
        mu : float
            Barrier weight.
        similarity : float in [0, 1)
            Weight beta of the as-similar-as-possible term: the minimised
            energy is (1 - beta) ARAP + beta ASAP + mu barrier, where
            ASAP(J) = min_{s, R} ||J - s R||^2 (the ARAP/ASAP hybrid of Liu et
            al. 2008, trading rigidity for angle preservation).  0: the paper.

        Returns
        -------
        paper : float
            The paper's energy (Eq. 4).
        total : float
            The minimised energy; ``inf`` when a triangle is flipped or
            degenerate and mu > 0.
        J, R : (m, 3, 3) float64
        """
        volume = self.volume if volume is None else volume
        if kernels.HAVE_NUMBA and self.use_kernels:
            return kernels.evaluate(U, self.F, self.G if G is None else G, volume,
                                    mu, similarity)
        J = self.jacobians(U, G)
        R = polar_rotations(J)
        D = J - R
        per_face = np.einsum("mij,mij->m", D, D)
        paper = float(np.dot(volume, per_face))
        total = paper
        if similarity:
            trace = np.einsum("mij,mij->m", R, J)
            asap = np.einsum("mij,mij->m", J, J) - trace * trace / 3.0
            total = float(np.dot(volume, (1.0 - similarity) * per_face + similarity * asap))
        if mu == 0.0:
            return paper, total, J, R
        det = _det3(J)
        if np.any(det <= 0):
            return paper, np.inf, J, R
        C = _cofactor3(J)
        inv_norm2 = np.einsum("mij,mij->m", C, C) / (det * det)
        total += mu * float(np.dot(volume, inv_norm2 - 3.0))
        return paper, total, J, R

    def global_step(self, J, R, mu=0.0, similarity=0.0, x0=None):
        """One global step (Eq. 10): the minimiser of the quadratic proxy.

        With per-face weights w_t (current factorization) the proxy is
        sum_t w_t V_t ||U_t G_t - T_t||^2 whose gradient at the current map
        equals the gradient of the energy, i.e.
        T_t = J_t - (dE_t/dJ_t) / (2 w_t V_t).  For w = 1, mu = 0 and
        similarity = 0 this is exactly the paper's step with T_t = R_t.

        Parameters
        ----------
        J, R : (m, 3, 3) float64
            Jacobians and rotations of the current map.
        x0 : (n, 3) float64, optional
            The current map: start of the conjugate-gradient solve when the
            factorization is of an older matrix (see :meth:`solve`).

        Returns
        -------
        P : (n, 3) float64, unprojected positions.
        """
        if kernels.HAVE_NUMBA and self.use_kernels:
            return self.solve(kernels.rhs(J, R, self.G, self.F, self.n, self.volume,
                                          self.weights, mu, similarity), x0)
        if similarity:
            scale = np.einsum("mij,mij->m", R, J) / 3.0
            target = R * (1.0 - similarity + similarity * scale)[:, None, None]
        else:
            target = R
        half_grad = J - target
        if mu > 0.0:
            Jinv_T = _cofactor3(J) / _det3(J)[:, None, None]
            # d/dJ ||J^{-1}||^2 = -2 J^{-T} J^{-1} J^{-T}
            half_grad = half_grad - mu * (Jinv_T @ Jinv_T.transpose(0, 2, 1) @ Jinv_T)
        if self.weights is None:
            T = J - half_grad
            wv = self.volume
        else:
            T = J - half_grad / self.weights[:, None, None]
            wv = self.volume * self.weights
        M = (self.G @ T.transpose(0, 2, 1)) * wv[:, None, None]
        B = self._scatter @ M.reshape(-1, 3)
        return self.solve(B, x0)

    def barrier_weights(self, J, mu, cap=1e30):
        """Per-face proxy stiffness 1 + 3 mu ||J^{-1}||_F^4.

        This bounds the barrier's largest curvature 1 + 3 mu / sigma_min^4
        from above (SLIM-style reweighting with one weight per face, so the
        matrix stays the same for x, y and z): the proxy step cannot
        overshoot on compressed faces, and the line search rarely backtracks.
        """
        if kernels.HAVE_NUMBA and self.use_kernels:
            return kernels.barrier_weights(J, mu, cap)
        C = _cofactor3(J)
        d = _det3(J)
        inv2 = np.einsum("mij,mij->m", C, C) / (d * d)
        return np.minimum(1.0 + 3.0 * mu * inv2 * inv2, cap)

    def project(self, P):
        return self.radius * P / np.linalg.norm(P, axis=1)[:, None]

    # -- radius step (Sec. 6.2) -----------------------------------------------
    def optimal_radius(self, U, R=None, bounds=(0.67, 1.5), limits=(0.5, 2.0)):
        """Radius that lowers the paper energy with the directions of U fixed.

        With the rotations R_t of the current map held fixed, the energy
        E_R(r) = sum_t V_t(r) ||r D_t G_t(r) - R_t||^2 (D: unit directions;
        reference tetrahedra and volumes depend on r) bounds the true energy
        from above and touches it at the current radius, so minimising E_R
        over r can only lower E: a majorize-minimize radius step, instead of
        the paper's S_{k+1}/S_k rule (Eq. 11), which can drift and fold.

        Parameters
        ----------
        U : (n, 3) float64
        R : (m, 3, 3) float64, optional
            Rotations of U at the current radius (computed when omitted).
        """
        D = U / np.linalg.norm(U, axis=1)[:, None]
        if R is None:
            R = self.energies(U)[3]
        if kernels.HAVE_NUMBA and self.use_kernels:
            def energy_at(log_r):
                return kernels.radius_energy(D, self.F, self.layout, R,
                                             self.radius * np.exp(log_r))
        else:
            D_t = D[self.F].transpose(0, 2, 1)

            def energy_at(log_r):
                r = self.radius * np.exp(log_r)
                X, vol = reference_tetrahedra(self.V, self.F, r, self.layout)
                E = r * (D_t @ _inverse3(X)) - R
                return float(np.dot(vol, np.einsum("mij,mij->m", E, E)))

        # one step searches bounds x the current radius, and the radius never
        # leaves limits x r0: on meshes whose triangles are as large as the
        # sphere (no isometric placement exists) the energy can keep asking
        # for a smaller sphere, which only crushes the map.
        low = max(np.log(bounds[0]), np.log(limits[0] * self.r0 / self.radius))
        high = min(np.log(bounds[1]), np.log(limits[1] * self.r0 / self.radius))
        if high <= low:
            return self.radius
        res = minimize_scalar(energy_at, bounds=(low, high),
                              method="bounded", options={"xatol": 2e-4})
        if res.fun < energy_at(0.0):
            return float(self.radius * np.exp(res.x))
        return self.radius

    # -- main loop -----------------------------------------------------------
    def iterate(self, U0, mode="certified", max_iterations=300, tolerance=1e-4,
                mu_start=None, mu_end=1e-4, mu_decay=0.25, mu_floor=1e-3,
                optimize_radius=True, reweight=True, max_backtracks=10,
                similarity=0.0, max_stages=40, loose_factor=1.0):
        """Local/global iterations from the start map ``U0``, one state per step.

        Parameters
        ----------
        U0 : (n, 3) float64
            Start map, any radius, centred at the origin; must be flip-free in
            certified mode.
        mode : {'certified', 'paper'}
            'paper': the paper's loop exactly (local, global, project).
            'certified': the same steps with the vanishing barrier and a line
            search that never flips a triangle.
        max_iterations : int
            Cap on local/global iterations (all stages together).
        tolerance : float
            A stage (fixed radius, fixed barrier weight) ends when the relative
            decrease of the minimised energy in one iteration is below this.
        mu_start, mu_end, mu_decay, mu_floor : float
            Barrier weight schedule (certified mode): start (default: the
            barrier is a tenth of the start's paper energy, clamped to
            [mu_floor, 1]), end, factor between stages.
        optimize_radius : bool
            Run the radius step after each stage (else r stays r0).
        reweight : bool
            Per-face proxy weights for the barrier (refactors when they change).
        max_backtracks : int
            Halvings of the step in the line search before a stage ends.
        similarity : float
            ASAP weight beta (0: the paper's energy), see :meth:`energies`.
        max_stages : int
            Cap on stages (radius or barrier changes).
        loose_factor : float
            Stages before the final one stop at ``loose_factor * tolerance``
            (default 1: every stage to ``tolerance``).  10 saves a third of
            the iterations on bunny_hr and igea but stops slowly converging
            meshes early (the dirty Y.off: D_rigidity 18.2 instead of 3.7).

        Yields
        ------
        dict
            ``iteration``, ``U`` (n, 3), ``energy`` (paper), ``total_energy``,
            ``radius``, ``mu``, ``step`` (line-search step length).
        """
        if mode not in ("certified", "paper"):
            raise ValueError(f"mode must be 'certified' or 'paper', got {mode!r}")
        U = self.project(np.asarray(U0, dtype=np.float64))
        certified = mode == "certified"
        mu = 0.0
        if certified:
            det0 = _det3(self.jacobians(U))
            if np.any(det0 <= 0):
                raise ValueError(f"start map has {int(np.sum(det0 <= 0))} flipped or "
                                 "degenerate triangles; certified mode needs a bijective start")
            if mu_start is None:
                paper0, _, J0, _ = self.energies(U)
                C0 = _cofactor3(J0)
                barrier0 = float(np.dot(self.volume, np.einsum("mij,mij->m", C0, C0)
                                        / _det3(J0) ** 2 - 3.0))
                mu_start = float(np.clip(0.1 * paper0 / max(barrier0, 1e-300), mu_floor, 1.0))
            mu = mu_start
        paper, total, J, R = self.energies(U, mu, similarity=similarity)
        self.converged = False
        yield {"iteration": 0, "U": U, "energy": paper, "total_energy": total,
               "radius": self.radius, "mu": mu, "step": 0.0}
        it = 0
        alpha = 1.0
        # Stages before the last (the radius or the barrier still changing)
        # may stop at loose_factor x tolerance.
        tight = loose_factor <= 1.0
        for _stage in range(max_stages):
            stage_converged = False
            while it < max_iterations:
                if certified and reweight:
                    self._update_weights(self.barrier_weights(J, mu))
                P = self.global_step(J, R, mu, similarity, x0=U)
                alpha = 1.0
                if certified:
                    step, accepted = P - U, False
                    for _ in range(max_backtracks):
                        self.trials += 1
                        Un = self.project(U + alpha * step)
                        pn, tn, Jn, Rn = self.energies(Un, mu, similarity=similarity)
                        if np.isfinite(tn) and tn <= total:
                            accepted = True
                            break
                        alpha *= 0.5
                    if not accepted:
                        stage_converged = True
                        break
                else:
                    Un = self.project(P)
                    pn, tn, Jn, Rn = self.energies(Un, 0.0, similarity=similarity)
                it += 1
                rel = (total - tn) / max(abs(total), 1e-300)
                U, J, R, paper, total = Un, Jn, Rn, pn, tn
                yield {"iteration": it, "U": U, "energy": paper, "total_energy": total,
                       "radius": self.radius, "mu": mu, "step": alpha}
                if abs(rel) < (tolerance if tight else loose_factor * tolerance):
                    stage_converged = True
                    break
            if it >= max_iterations:
                break
            # ---- radius step (Sec. 6.2), then lower the barrier ----
            changed = False
            if optimize_radius:
                r_new = self.optimal_radius(U, R)
                if abs(r_new - self.radius) > 1e-4 * self.radius:
                    U = U * (r_new / self.radius)
                    self.set_radius(r_new)
                    changed = True
            if certified and mu > mu_end:
                mu = max(mu * mu_decay, mu_end)
                changed = True
            if not changed:
                if not tight and loose_factor > 1.0 and stage_converged:
                    tight = True             # same radius and barrier: finish to tolerance
                    continue
                self.converged = stage_converged
                break
            paper, total, J, R = self.energies(U, mu, similarity=similarity)

    def run(self, U0, callback=None, **options):
        """Iterate to convergence; see :meth:`iterate` for the options.

        Parameters
        ----------
        U0 : (n, 3) float64
        callback : callable(iteration, U, paper_energy, total_energy, radius), optional

        Returns
        -------
        ArapResult
        """
        t_start = time.perf_counter()
        energy, total_energy, radius_hist = [], [], []
        state = None
        for state in self.iterate(U0, **options):
            energy.append(state["energy"])
            total_energy.append(state["total_energy"])
            radius_hist.append(state["radius"])
            if callback is not None and state["iteration"] > 0:
                callback(state["iteration"], state["U"], state["energy"],
                         state["total_energy"], state["radius"])
        return ArapResult(U=state["U"], radius=self.radius, iterations=state["iteration"],
                          energy=energy, total_energy=total_energy, radius_history=radius_hist,
                          converged=self.converged, mode=options.get("mode", "certified"),
                          seconds=time.perf_counter() - t_start,
                          factorizations=self.factorizations)
