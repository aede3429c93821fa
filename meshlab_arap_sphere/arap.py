"""As-rigid-as-possible spherical parametrization (Wang, Liu, Liu), Sections 5-6.

Every triangle t of the mesh is laid isometrically on the sphere of radius r
(its vertices at distance r from the origin) and the origin is added as the
fourth vertex of a tetrahedron (paper Fig. 4).  With X_t the 3x3 matrix whose
columns are that reference tetrahedron's three surface vertices and U_t the
matrix of the mapped vertices, the Jacobian is J_t = U_t X_t^{-1} and the
energy is (Eq. 4)

    E(U, R) = sum_t V_t || J_t - R_t ||_F^2 ,       |u_i| = r .

The local step takes R_t = polar(J_t) with det R_t > 0 (Eq. 8); the global
step solves the sparse SPD system K P = B(R) of Eq. 10 (same K for x, y, z,
factored once per radius) and projects onto the sphere.

Certified mode (the default) adds a vanishing barrier
mu * sum_t V_t (||J_t^{-1}||_F^2 - 3), which is infinite on a flipped or
collapsed triangle (det J_t = det U_t / det X_t and det U_t > 0 exactly when
the triangle is not flipped on the sphere).  Its gradient only changes the
target of the global step (R_t -> R_t + mu J_t^{-T} J_t^{-1} J_t^{-T}); the
matrix is the paper's K, except that strongly compressed triangles get a larger
proxy weight (SLIM-style, refactored only when the weights change by more
than 2x).  Every step is followed by a line search that keeps all triangles positively oriented and the energy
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


def reference_tetrahedra(V, F, radius):
    """Each triangle laid isometrically on the sphere, apex at the origin.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    radius : float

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
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = b - a, c - a
    l1 = np.linalg.norm(e1, axis=1)
    cross = np.linalg.norm(np.cross(e1, e2), axis=1)
    x2 = np.einsum("ij,ij->i", e2, e1) / l1
    y2 = cross / l1
    P = np.zeros((len(F), 2, 3))          # 2D corners as columns
    P[:, 0, 1] = l1
    P[:, 0, 2] = x2
    P[:, 1, 2] = y2
    # circumcentre of (0,0), (l1,0), (x2,y2)
    cx = 0.5 * l1
    cy = (x2 * x2 + y2 * y2 - x2 * l1) / (2.0 * y2)
    rho2 = cx * cx + cy * cy
    gx, gy = (l1 + x2) / 3.0, y2 / 3.0
    rg2 = ((P[:, 0, :] - gx[:, None]) ** 2 + (P[:, 1, :] - gy[:, None]) ** 2).mean(axis=1)
    r2 = radius * radius
    use_circ = rho2 <= 0.25 * r2
    centre_x = np.where(use_circ, cx, gx)
    centre_y = np.where(use_circ, cy, gy)
    h = np.where(use_circ, np.sqrt(np.maximum(r2 - rho2, 0.0)),
                 np.sqrt(np.maximum(r2 - rg2, 0.25 * r2)))
    X = np.empty((len(F), 3, 3))
    X[:, 0, :] = P[:, 0, :] - centre_x[:, None]
    X[:, 1, :] = P[:, 1, :] - centre_y[:, None]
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

    Examples
    --------
    >>> solver = ArapSphereSolver(V, F)
    >>> result = solver.run(U0)            # U0 on any sphere, bijective
    >>> U, r = result.U, result.radius
    """

    def __init__(self, V, F, radius=None, backend="auto"):
        self.V = np.ascontiguousarray(V, dtype=np.float64)
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        self.n = len(self.V)
        self.m = len(self.F)
        self.backend = backend
        a, b, c = self.V[self.F[:, 0]], self.V[self.F[:, 1]], self.V[self.F[:, 2]]
        self.face_area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
        self.r0 = float(np.sqrt(self.face_area.sum() / (4.0 * np.pi)))
        # Scatter matrix: (n x 3m), rows = vertices, columns = face corners.
        self._scatter = sp.csr_matrix(
            (np.ones(3 * self.m), (self.F.reshape(-1), np.arange(3 * self.m))),
            shape=(self.n, 3 * self.m))
        ii = np.repeat(self.F, 3, axis=1).reshape(-1)
        jj = np.tile(self.F, (1, 3)).reshape(-1)
        self._coo_rows, self._coo_cols = ii, jj
        self.factorizations = 0
        self.trials = 0
        self.converged = False
        self.radius = None
        self.set_radius(self.r0 if radius is None else float(radius))

    # -- geometry that depends on the radius ---------------------------------
    def set_radius(self, radius):
        """Rebuild reference tetrahedra and refactor K (Eq. 10) for ``radius``."""
        self.radius = float(radius)
        X, self.volume = reference_tetrahedra(self.V, self.F, self.radius)
        self.G = _inverse3(X)                          # J = U_t G
        self._GG = self.G @ self.G.transpose(0, 2, 1)
        self.weights = None
        self._factor()

    def _update_weights(self, w, threshold=2.0, min_age=3, force=False):
        """Refactor K with new proxy weights only when it pays.

        Faces with w < threshold count as 1.  Any SPD proxy gives a descent
        direction (the targets carry the exact gradient), so a stale
        factorization costs step quality, not correctness: while faces
        decompress their weights fall, the stale proxy is stiffer than needed
        and the steps merely shorter.  So the factor is refreshed only when a
        weight changed by more than ``threshold`` and the factor is at least
        ``min_age`` iterations old, or when ``force`` (the last step had to
        backtrack).
        """
        self._factor_age += 1
        w = np.where(w < threshold, 1.0, w)
        if not np.any(w > 1.0):
            if self.weights is not None:
                self._factor(None)
            return
        old = np.ones_like(w) if self.weights is None else self.weights
        if (np.max(np.abs(np.log(w / old))) > np.log(threshold)
                and (force or self._factor_age >= min_age or self.weights is None)):
            self._factor(w)

    def _factor(self, weights=None):
        """Factor K = sum_t w_t V_t G_t G_t^T (w = 1: the paper's matrix)."""
        wv = self.volume if weights is None else self.volume * weights
        K = sp.coo_matrix(((self._GG * wv[:, None, None]).reshape(-1),
                           (self._coo_rows, self._coo_cols)),
                          shape=(self.n, self.n)).tocsr()
        self.K = K
        self._solver = SPDSolver(K, backend=self.backend)
        self.weights = weights
        self.factorizations += 1
        self._factor_age = 0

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

    def global_step(self, J, R, mu=0.0, similarity=0.0):
        """One global step (Eq. 10): the minimiser of the quadratic proxy.

        With per-face weights w_t (current factorization) the proxy is
        sum_t w_t V_t ||U_t G_t - T_t||^2 whose gradient at the current map
        equals the gradient of the energy, i.e.
        T_t = J_t - (dE_t/dJ_t) / (2 w_t V_t).  For w = 1, mu = 0 and
        similarity = 0 this is exactly the paper's step with T_t = R_t.

        Returns
        -------
        P : (n, 3) float64, unprojected positions.
        """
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
        return self._solver.solve(B)

    def barrier_weights(self, J, mu, cap=1e30):
        """Per-face proxy stiffness 1 + 3 mu ||J^{-1}||_F^4.

        This bounds the barrier's largest curvature 1 + 3 mu / sigma_min^4
        from above (SLIM-style reweighting with one weight per face, so the
        matrix stays the same for x, y and z): the proxy step cannot
        overshoot on compressed faces, and the line search rarely backtracks.
        """
        C = _cofactor3(J)
        d = _det3(J)
        inv2 = np.einsum("mij,mij->m", C, C) / (d * d)
        return np.minimum(1.0 + 3.0 * mu * inv2 * inv2, cap)

    def project(self, P):
        return self.radius * P / np.linalg.norm(P, axis=1)[:, None]

    # -- radius step (Sec. 6.2) -----------------------------------------------
    def optimal_radius(self, U, bounds=(0.67, 1.5), limits=(0.5, 2.0)):
        """Radius that lowers the paper energy with the directions of U fixed.

        With the rotations R_t of the current map held fixed, the energy
        E_R(r) = sum_t V_t(r) ||r D_t G_t(r) - R_t||^2 (D: unit directions;
        reference tetrahedra and volumes depend on r) bounds the true energy
        from above and touches it at the current radius, so minimising E_R
        over r can only lower E: a majorize-minimize radius step, instead of
        the paper's S_{k+1}/S_k rule (Eq. 11), which can drift and fold.
        """
        D = U / np.linalg.norm(U, axis=1)[:, None]
        D_t = D[self.F].transpose(0, 2, 1)
        R = polar_rotations(self.jacobians(U))

        def energy_at(log_r):
            r = self.radius * np.exp(log_r)
            X, vol = reference_tetrahedra(self.V, self.F, r)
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
                similarity=0.0, max_stages=40):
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
        for _stage in range(max_stages):
            stage_converged = False
            while it < max_iterations:
                if certified and reweight:
                    self._update_weights(self.barrier_weights(J, mu), force=alpha < 1.0)
                P = self.global_step(J, R, mu, similarity)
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
                if abs(rel) < tolerance:
                    stage_converged = True
                    break
            if it >= max_iterations:
                break
            # ---- radius step (Sec. 6.2), then lower the barrier ----
            changed = False
            if optimize_radius:
                r_new = self.optimal_radius(U)
                if abs(r_new - self.radius) > 1e-4 * self.radius:
                    U = U * (r_new / self.radius)
                    self.set_radius(r_new)
                    changed = True
            if certified and mu > mu_end:
                mu = max(mu * mu_decay, mu_end)
                changed = True
            if not changed:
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
