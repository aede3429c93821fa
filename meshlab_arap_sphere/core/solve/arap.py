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
matrix is the paper's K, except that strongly compressed triangles get a larger proxy weight
(SLIM-style).  K keeps its sparsity pattern, so a new weight or radius only rebuilds its
values; the solve is conjugate gradients preconditioned with the last factorization, refreshed
only when CG has cost about as much as a factorization.  Every step is followed by a line
search that keeps all triangles positively oriented and the energy decreasing, and mu is
lowered geometrically, an interior-point path whose limit is the paper's energy.  From a
bijective map the loop therefore never folds a triangle: the paper's loop (mode='paper') can
fold ears, fingers and fins, which then need flip repair.

The radius step replaces the paper's rule r_{k+1} = sqrt(S_{k+1}/S_k) r_k (Eq. 11),
which read literally drifts and can fold the map, by a majorize-minimize step in r
(:meth:`ArapSphereSolver.optimal_radius`): the energy cannot rise.
"""
import dataclasses
import time

import numpy as np

from ...options import MappingOptions
from ..compiled import jit, kernels_numpy
from ..geometry.bounded import minimize_bounded
from ..geometry.linalg3 import cofactor3, det3
from ..geometry.linsolve import SPDSolver, preconditioned_cg
from .kpattern import KPattern
from .shortloop import iterate_accelerated

#: the loop's defaults are the chain's (MappingOptions)
_DEFAULTS = MappingOptions()
#: barrier weight at the last stage, and the smallest first-stage weight
MU_END = 1e-4
MU_FLOOR = 1e-3
#: halvings of a step in the line search before a stage ends
MAX_BACKTRACKS = 10
#: cap on stages (radius or barrier changes)
MAX_STAGES = 40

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
    backend : {'auto', 'cvxopt', 'cholespy', 'scipy'}
        Sparse Cholesky backend (:class:`.linsolve.SPDSolver`).
    use_kernels : bool or None
        Use the compiled kernels of :mod:`.kernels` (True, when numba is
        installed) or the vectorised numpy code (False; same results to
        rounding); None: as :func:`.jit.compiled_for` decides by the size.

    Examples
    --------
    >>> solver = ArapSphereSolver(V, F)
    >>> result = solver.run(U0)            # U0 on any sphere, bijective
    >>> U, r = result.U, result.radius
    """

    def __init__(self, V, F, radius=None, backend="auto", use_kernels=None):
        self.V = np.ascontiguousarray(V, dtype=np.float64)
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        self.n = len(self.V)
        self.m = len(self.F)
        self.backend = backend
        compiled = jit.compiled_module("kernels", self.m, use_kernels)
        self.compiled = compiled is not None
        self._terms = compiled or kernels_numpy
        self._tetra = jit.compiled_module("kernels_tetra", self.m, True) if compiled else kernels_numpy
        self.layout = self._tetra.triangle_layouts(self.V, self.F)
        self.face_area = 0.5 * self.layout[:, 9]        # the layout's doubled areas
        self.r0 = float(np.sqrt(self.face_area.sum() / (4.0 * np.pi)))
        self._pattern = KPattern(self.F, self.n, self._terms if self.compiled else None)
        self.factorizations = 0
        self.cg_rtol = 1e-2             # CG stops at this residual relative to the start's
        self.refactor_budget = None     # None: the backend's linsolve.SOLVES_PER_FACTORIZATION
        self.converged = False
        self.radius = None
        self._precond = None
        self.weights = self._K = self._K_radius = None
        self.set_radius(self.r0 if radius is None else float(radius))

    def release_assembly(self):
        """Free K, its pattern, G and G G^T (a third of the polish's memory at 2M vertices),
        keeping K's last factorization; each is rebuilt when needed."""
        self._K = self._G = self._GG = self._pattern = None

    @property
    def K(self):
        """K (Eq. 10) at the current radius and proxy weights, assembled when first needed (the
        loops replace the start's radius before their first solve)."""
        if self._K is None:
            if self._pattern is None:                   # after release_assembly
                self._pattern = KPattern(self.F, self.n, self._terms if self.compiled else None)
            if self._GG is None:
                self._GG = kernels_numpy.gram(self.G)
            wv = self.volume if self.weights is None else self.volume * self.weights
            self._K = self._pattern.matrix(self._GG, wv)
        return self._K

    @property
    def G(self):
        """X_t^{-1} (Eq. 4), (m, 3, 3), made with ``volume`` when first needed at a radius."""
        return self._reference()[0]

    @property
    def volume(self):
        """The reference tetrahedra's volumes V_t (Eq. 4), (m,) float64, made with ``G``."""
        return self._reference()[1]

    def _reference(self):
        if self._G is None:
            self._G, self._volume = self._tetra.reference_inverses(self.layout, self.radius)
        return self._G, self._volume

    # -- geometry that depends on the radius ---------------------------------
    def set_radius(self, radius):
        """Use ``radius``: the reference tetrahedra (G = X^{-1}, Eq. 4) and K (Eq. 10) follow."""
        self.radius = float(radius)
        self._G = self._GG = None                   # rebuilt for the new radius
        self.set_weights(None)

    def set_weights(self, weights):
        """Use proxy weights w_t (None: all 1, the paper's matrix) in K."""
        if weights is None and self.weights is None and self._K_radius == self.radius:
            return
        self._K, self._K_radius, self.weights = None, self.radius, weights
        self._precond_exact = False

    def _update_weights(self, w):
        """Put the proxy weights of :meth:`barrier_weights` into K (None when all are 1).

        Rounding them (under 2 to 1, or to powers of two) so that K changes less often was
        measured and not kept: bunny_hr took 108 and 130 iterations instead of 98, no faster.
        """
        if not np.any(w > 1.0):
            if self.weights is not None:
                self.set_weights(None)
            return
        self.set_weights(w)

    def preconditioner_solve(self, max_weight=2.0, release=False):
        """A callable applying K^{-1} for a K close to the paper's matrix (the polish's preconditioner).

        The last factorization (of the current K or one from a few iterations earlier, see
        :meth:`solve`) is reused when every proxy weight is at most ``max_weight`` (no strongly
        compressed triangle: refactoring the unit-weight K saves nothing); else the paper's K
        (unit weights, Eq. 10) is factored: the loop's weights of up to hundreds on compressed
        faces made the polish take half as many iterations again (docs/results.md).
        ``release``: one made here is made after :meth:`release_assembly` (:mod:`.beside`).

        Returns
        -------
        callable((n, k) float64) -> (n, k) float64
        """
        current = 1.0 if self.weights is None else float(np.max(self.weights))
        if self._precond is None or current > max_weight:
            self.set_weights(None)
            self._refactor(release)
        return self._precond.solve

    def _refactor(self, release=False):
        K = self.K
        if release:
            self.release_assembly()
        self._precond = SPDSolver(K, backend=self.backend, coordinates=self.V)
        self._precond_exact = True
        self.factorizations += 1
        self._cg_since_factor = 0

    def solve(self, B, x0, rtol=None, max_cg=30):
        """Solve K X = B, (n, 3), by conjugate gradients preconditioned with a factorization.

        The factorization is of an earlier K (other proxy weights or radius)
        and is used directly when it is of the current K.  It is refreshed
        when the CG iterations since the last factorization exceed
        ``refactor_budget`` (default: about the cost of one factorization
        in back-substitutions with its backend: rent-or-buy, never more than
        twice the best choice in hindsight; a count, not a clock, so that runs
        are reproducible), or
        when CG does not reach ``rtol`` (the residual relative to the start's)
        in ``max_cg`` iterations.  CG starts
        at ``x0`` (the current map), so every iterate lowers the quadratic
        proxy from there: an inexact solve is still a descent step.
        """
        if self._precond is None:
            self._refactor()
        if self._precond_exact:
            return self._precond.solve(B)
        rtol = self.cg_rtol if rtol is None else rtol
        X, k, converged = preconditioned_cg(self.K, B, self._precond.solve, x0, rtol, max_cg)
        self._cg_since_factor += k
        if not converged:
            self._refactor()
            return self._precond.solve(B)
        if self._cg_since_factor > (self.refactor_budget or self._precond.solves_per_factorization):
            self._refactor()
        return X

    # -- energies ------------------------------------------------------------
    def jacobians(self, U, G=None):
        """J_t = U_t X_t^{-1}, (m, 3, 3); U_t has the mapped corners as columns."""
        return kernels_numpy.jacobians(U, self.F, self.G if G is None else G)

    def energies(self, U, mu=0.0, G=None, volume=None, similarity=0.0, trial=False, knee=np.inf):
        """Paper energy and the energy minimised, for the map U.

        Parameters
        ----------
        U : (n, 3) float64
        mu : float
            Barrier weight.
        similarity : float in [0, 1)
            Weight beta of the as-similar-as-possible term: the minimised energy is
            (1 - beta) ARAP + beta ASAP + mu barrier, where ASAP(J) = min_{s, R} ||J - s R||^2
            (the ARAP/ASAP hybrid of Liu et al. 2008, trading rigidity for angle
            preservation).  0: the paper.
        trial : bool
            A line-search trial: with mu > 0 and a flipped or degenerate face both energies
            are ``inf`` (the trial is rejected whatever its paper energy) and J, R are None.
        knee : float
            Where the barrier's per-face term turns logarithmic (kernels' ``evaluate``).

        Returns
        -------
        paper : float
            The paper's energy (Eq. 4).
        total : float
            The minimised energy; ``inf`` when a triangle is flipped or degenerate and mu > 0.
        J, R : (m, 3, 3) float64
        """
        return self._terms.evaluate(U, self.F, self.G if G is None else G,
                                    self.volume if volume is None else volume, mu, similarity,
                                    infeasible_fast=trial, knee=knee)

    def global_step(self, J, R, mu=0.0, similarity=0.0, x0=None):
        """One global step (Eq. 10): the minimiser of the quadratic proxy.

        With per-face weights w_t (current factorization) the proxy is
        sum_t w_t V_t ||U_t G_t - T_t||^2 whose gradient at the current map equals the gradient
        of the energy, i.e. T_t = J_t - (dE_t/dJ_t) / (2 w_t V_t).  For w = 1, mu = 0 and
        similarity = 0 this is exactly the paper's step with T_t = R_t.

        Parameters
        ----------
        J, R : (m, 3, 3) float64
            Jacobians and rotations of the current map.
        x0 : (n, 3) float64, optional
            The current map: CG's start when the factorization is of an older K (:meth:`solve`).

        Returns
        -------
        P : (n, 3) float64, unprojected positions.
        """
        return self.solve(self.right_hand_side(J, R, mu, similarity), x0)

    def right_hand_side(self, J, R, mu=0.0, similarity=0.0, knee=np.inf):
        """B of the global step K U = B (Eq. 10) with the current proxy weights, (n, 3) float64."""
        return self._terms.rhs(J, R, self.G, self.F, self.n, self.volume, self.weights, mu,
                               similarity, knee)

    def barrier_weights(self, J, mu, cap=1e30):
        """Per-face proxy stiffness 1 + 3 mu ||J^{-1}||_F^4.

        This bounds the barrier's largest curvature 1 + 3 mu / sigma_min^4 from above (SLIM-style
        reweighting, one weight per face so that K is the same for x, y and z): the proxy step
        cannot overshoot on compressed faces, and the line search rarely backtracks.
        """
        return self._terms.barrier_weights(J, mu, cap)

    def project(self, P):
        return self.radius * P / np.linalg.norm(P, axis=1)[:, None]

    # -- radius step (Sec. 6.2) -----------------------------------------------
    def optimal_radius(self, U, R=None, bounds=(0.67, 1.5), limits=(0.5, 2.0)):
        """Radius that lowers the paper energy with the directions of U fixed.

        With the rotations R_t of the current map held fixed, the energy
        E_R(r) = sum_t V_t(r) ||r D_t G_t(r) - R_t||^2 (D: unit directions; reference tetrahedra
        and volumes depend on r) bounds the true energy from above and touches it at the current
        radius, so minimising E_R over r can only lower E: a majorize-minimize radius step,
        instead of the paper's S_{k+1}/S_k rule (Eq. 11), which can drift and fold.

        Parameters
        ----------
        U : (n, 3) float64
        R : (m, 3, 3) float64, optional
            Rotations of U at the current radius (computed when omitted).
        """
        R = self.energies(U)[3] if R is None else R
        D = U / np.linalg.norm(U, axis=1)[:, None]
        terms = self._tetra.radius_terms(D, self.F, self.layout, R)   # then each r is cheap

        def energy_at(log_r):
            return self._tetra.radius_energy(terms, self.layout, self.radius * np.exp(log_r))

        # one step searches bounds x the current radius, the radius never leaves limits x r0: on
        # meshes of sphere-sized triangles the energy asks for ever smaller spheres, crushing it
        low = max(np.log(bounds[0]), np.log(limits[0] * self.r0 / self.radius))
        high = min(np.log(bounds[1]), np.log(limits[1] * self.r0 / self.radius))
        if high <= low:
            return self.radius
        best, value = minimize_bounded(energy_at, low, high, xatol=2e-4)
        if value < energy_at(0.0):
            return float(self.radius * np.exp(best))
        return self.radius

    # -- main loop -----------------------------------------------------------
    def iterate(self, U0, mode=_DEFAULTS.mode, max_iterations=_DEFAULTS.max_iterations,
                tolerance=_DEFAULTS.tolerance, mu_decay=0.25, optimize_radius=True,
                similarity=_DEFAULTS.similarity):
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
        mu_decay : float
            Factor of the barrier weight between stages (certified mode); the
            weight starts where the barrier is a tenth of the start's paper
            energy, clamped to [MU_FLOOR, 1], and ends at MU_END.
        optimize_radius : bool
            Run the radius step after each stage (else r stays r0).
        similarity : float
            ASAP weight beta (0: the paper's energy), see :meth:`energies`.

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
        mu = self.start_barrier(U) if certified else 0.0
        paper, total, J, R = self.energies(U, mu, similarity=similarity)
        self.converged = False
        yield {"iteration": 0, "U": U, "energy": paper, "total_energy": total,
               "radius": self.radius, "mu": mu, "step": 0.0}
        it = 0
        for _stage in range(MAX_STAGES):
            stage_converged = False
            while it < max_iterations:
                if certified:
                    self._update_weights(self.barrier_weights(J, mu))
                P = self.global_step(J, R, mu, similarity, x0=U)
                if certified:
                    step = self._line_search(U, P - U, total, mu, similarity)
                    if step is None:
                        stage_converged = True
                        break
                    alpha, (Un, pn, tn, Jn, Rn) = step
                else:
                    alpha, Un = 1.0, self.project(P)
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
            U, mu, changed = self._next_stage(U, R, mu, certified, optimize_radius, mu_decay)
            if not changed:
                self.converged = stage_converged
                break
            paper, total, J, R = self.energies(U, mu, similarity=similarity)

    def require_bijective(self, U):
        """ValueError if a det J_t of ``U`` is not positive (certified mode's start)."""
        if self.compiled and not self._terms.has_bad_face(U, self.F, self.G):
            return                                  # one compiled pass, no (m, 3, 3) arrays
        det0 = det3(self.jacobians(U))
        if np.any(det0 <= 0):
            raise ValueError(f"start map has {int(np.sum(det0 <= 0))} flipped or "
                             "degenerate triangles; certified mode needs a bijective start")

    def start_barrier(self, U):
        """Barrier weight mu of the first stage; ValueError if ``U`` is not bijective."""
        self.require_bijective(U)
        paper0, _, J0, _ = self.energies(U)
        C0 = cofactor3(J0)
        barrier0 = float(np.dot(self.volume, np.einsum("mij,mij->m", C0, C0)
                                / det3(J0) ** 2 - 3.0))
        return float(np.clip(0.1 * paper0 / max(barrier0, 1e-300), MU_FLOOR, 1.0))

    def _line_search(self, U, step, total, mu, similarity):
        """Halve ``step`` until the energy (with barrier) does not rise.

        Returns ``(alpha, (U, paper, total, J, R))`` of the accepted trial, or
        None after MAX_BACKTRACKS halvings (the stage ends).
        """
        alpha = 1.0
        for _ in range(MAX_BACKTRACKS):
            Un = self.project(U + alpha * step)
            pn, tn, Jn, Rn = self.energies(Un, mu, similarity=similarity, trial=True)
            if np.isfinite(tn) and tn <= total:
                return alpha, (Un, pn, tn, Jn, Rn)
            alpha *= 0.5
        return None

    def _next_stage(self, U, R, mu, certified, optimize_radius, mu_decay):
        """Radius step (Sec. 6.2), then a lower barrier; returns (U, mu, anything changed)."""
        changed = False
        if optimize_radius:
            r_new = self.optimal_radius(U, R)
            if abs(r_new - self.radius) > 1e-4 * self.radius:
                U = U * (r_new / self.radius)
                self.set_radius(r_new)
                changed = True
        if certified and mu > MU_END:
            mu = max(mu * mu_decay, MU_END)
            changed = True
        return U, mu, changed

    def run(self, U0, callback=None, short=False, **options):
        """Iterate to convergence; see :meth:`iterate` for the options.

        Parameters
        ----------
        U0 : (n, 3) float64
        callback : callable(iteration, U, paper_energy, total_energy, radius), optional
        short : bool
            The short accelerated loop that hands over to the polish
            (:func:`~meshlab_arap_sphere.core.shortloop.iterate_accelerated`;
            options ``max_iterations``, ``tolerance``, ``similarity``,
            ``handover``).

        Returns
        -------
        ArapResult
        """
        t_start = time.perf_counter()
        energy, total_energy, radius_hist = [], [], []
        state = None
        states = (iterate_accelerated(self, U0, MU_END, **options) if short
                  else self.iterate(U0, **options))
        for state in states:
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
