"""Polish a certified sphere map on the paper's own distortion measures.

The local/global loop (:mod:`.arap`) minimises the paper's energy on
tetrahedra (Eq. 4) at the radius of its own radius step.  The paper judges
maps with different numbers (Sec. 8.1, :mod:`.metrics`): every triangle and
its image are flattened, and the area-weighted terms of the 2x2 Jacobian's
singular values are summed, with the sphere scaled to the mesh's area.  The
loop's fixed point is not the minimiser of those measures: on bimba a
direct descent of D_rigidity from it goes from 0.515 to 0.475.

This stage minimises, over maps on the sphere,

    P(U) = D_rigidity(U) + w_angle D_angle(U) + w_area D_area*(U)

all three area matched, starting from a certified map and never leaving the
set of certified maps.  D_area* is D_area with each face's image area
measured along its centroid direction, (n_t . c_t / |c_t|) / 2 (equal to the
area for the small faces of a fine map, and zero when the face stands on a
great circle, where it is about to turn over): with D_angle (which grows as
``1 / area`` for a squeezed face) it is the barrier that keeps every face
positively oriented and non-degenerate, and it stops fingers and ears from
being squeezed to buy angle (``collapse_share``).  Default weights
(docs/results.md "Polish"): w_angle = 0.3 lowers D_angle where the loop leaves
it high at a small rigidity cost, w_area = 0.02 leaves D_rigidity nearly untouched
and keeps collapse_share at zero (w_area = 0.001 let hand_closed squeeze 5 %).

The sampling objective (:mod:`.sampling`) adds w_stretch (1/s1^2 + 1/s2^2) / 2, the
inverse map's squared stretch (Sander et al. 2001; Praun-Hoppe's remeshing energy), in
a per-face target metric A of determinant 1 (tr(A (J^T J)^-1) / 2; A = I is the plain
stretch), and measures it and D_area* against a per-face target density instead of 1.

The minimiser is L-BFGS on the unit sphere (steps in the tangent planes,
then radial projection) whose initial inverse Hessian is the inverse of the
ARAP matrix K of Eq. 10, the Gauss-Newton Hessian of the same rigidity
energy (the loop's factorization, see
:meth:`~meshlab_arap_sphere.arap.ArapSphereSolver.preconditioner_solve`).
The line search rejects every trial with a flipped or degenerate face, so P
decreases monotonically through certified maps; it starts short of the first
step at which a face would turn (:mod:`.turning`), not at the full step.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ...options import MappingOptions
from ..compiled import jit
from ..compiled.blocks import uses_threads
from . import hessian, turning
from ..geometry.faces import DEGENERATE_REL, POLISH_AREA_MARGIN, SOURCE_DEGENERATE_REL
from .lbfgs import Pairs, tangent
from ..geometry.linalg3 import cross_columns, dot_columns
from ..geometry.metrics import normalised_mesh
from .stopping import CONVERGED, early_stop

#: weights of D_angle and of the area barrier D_area* (MappingOptions; docs/results.md "Polish")
DEFAULT_ANGLE_WEIGHT = MappingOptions().polish_angle_weight
DEFAULT_AREA_WEIGHT = MappingOptions().polish_area_weight
#: cap on polish iterations; good starts converge in 10-250, but where the loop
#: stalls far from the optimum the polish finishes its job (hand_closed
#: decimated to 4000 vertices: the loop leaves D_rigidity 2.13, 400 polish
#: iterations 0.84, convergence after 795 iterations 0.543)
DEFAULT_POLISH_ITERATIONS = 2000
#: the polish stops when P fell by less than this (relative) in 10 iterations; measured on
#: the 15 shared meshes against 1e-6: D_rigidity the same to 0.01 %, 10-35 % fewer iterations
#: where the polish is long (human_woman 700 -> 540, plane 176 -> 114, cat 117 -> 76)
DEFAULT_POLISH_TOLERANCE = 1e-5
#: the stop reasons after which parametrize tries a second start (with stopping.CRAWLING)
ITERATION_CAP = "iteration cap"
REFUSED_START = "start has a flipped or degenerate face"
_BACKTRACKS = 40


def _reference_triangles(V, F, use_kernels=None):
    """(doubled areas, |e1|, e2 . e1) of the faces of ``V`` (n, 3) on ``F`` (m, 3), e_k = p_k - p0,
    (m,) float64 each; one compiled pass (numpy's bits) for the meshes numba maps."""
    compiled = jit.compiled_module("kernels_measures", len(F), use_kernels)
    if compiled is not None:
        return compiled.flat_references(V, F)
    a, b, c = (V[F[:, k]] for k in range(3))
    e1, e2 = b - a, c - a
    return (np.linalg.norm(np.cross(e1, e2), axis=1), np.linalg.norm(e1, axis=1),
            np.einsum("ij,ij->i", e2, e1))


class PolishObjective:
    """The polish objective P and its gradient on the unit sphere.

    Parameters
    ----------
    V : (n, 3) float64
        Mesh vertices (any placement and scale: the mesh is scaled to a unit
        bounding box like the measures).
    F : (m, 3) int64
        Triangles, outward oriented.
    angle_weight, area_weight, stretch_weight : float
        w_angle, w_area and w_stretch of the module docstring.
    density : (m,) float64, optional
        Target sphere area per unit of mesh area of each face, area-weighted
        mean 1, against which D_area* and the stretch are measured (None: 1).
    metric : (m, 3) float64, optional
        (A00, A01, A11) of each face's target metric in its reference frame
        (first axis along its first edge), in which the stretch is measured
        (None: the identity).
    stretch_power : float
        The stretch term sums each face's squared stretch to this power (1: the
        L2 stretch; above 1 the worst faces weigh more, towards the L-infinity stretch).
    use_kernels : bool or None
        Use the compiled kernels (True, when numba is installed) or numpy
        (False; the same results to rounding, tested); None: as
        :func:`.jit.compiled_for` decides by the size.
    """

    def __init__(self, V, F, angle_weight=DEFAULT_ANGLE_WEIGHT, area_weight=DEFAULT_AREA_WEIGHT,
                 stretch_weight=0.0, density=None, metric=None, stretch_power=1.0,
                 use_kernels=None):
        self.kernels = jit.compiled_module("kernels_polish", len(F), use_kernels)
        self.use_kernels = self.kernels is not None
        V_unit, _ = normalised_mesh(np.asarray(V, dtype=np.float64))
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        self._corners = None if self.use_kernels else tuple(   # the numpy objective's gathers
            np.ascontiguousarray(self.F[:, k]) for k in range(3))
        self._corner_slots = None         # numpy gradient's scatter, built on first use
        self.n, self.m = len(V_unit), len(self.F)
        self.angle_weight = float(angle_weight)
        self.area_weight = float(area_weight)
        self.stretch_weight = float(stretch_weight)
        doubled, l1, e2_dot_e1 = _reference_triangles(V_unit, self.F, use_kernels)
        # Flattened reference triangle X_t = [[l1, x2], [0, y2]] (columns =
        # edges), the measures' convention; faces the measures ignore get
        # weight 0 (their orientation is still enforced).
        used = doubled > SOURCE_DEGENERATE_REL * doubled.max()
        x2 = e2_dot_e1 / np.where(l1 > 0, l1, 1.0)
        y2 = doubled / np.where(l1 > 0, l1, 1.0)
        safe = np.where(used, 1.0, 0.0)
        l1s, y2s = np.where(used, l1, 1.0), np.where(used, y2, 1.0)
        # G_t = X_t^{-1} = [[1/l1, -x2/(l1 y2)], [0, 1/y2]]
        self._g00, self._g01, self._g11 = 1.0 / l1s, -x2 * safe / (l1s * y2s), 1.0 / y2s
        self.reference_area = np.where(used, 0.5 * doubled, 1.0)
        self.total_area = float(0.5 * doubled.sum())
        self.weights = np.where(used, 0.5 * doubled, 0.0) / (0.5 * doubled[used].sum())
        self.density = (np.ones(self.m) if density is None
                        else np.ascontiguousarray(density, dtype=np.float64))
        self.metric = None if metric is None else np.ascontiguousarray(metric, dtype=np.float64)
        self.stretch_power = float(stretch_power)
        if self.stretch_power != 1.0 and self.metric is None:   # the powered term's path
            self.metric = np.tile([1.0, 0.0, 1.0], (self.m, 1))

    def feasible(self, U):
        """Whether every face of ``U`` (unit sphere) is positively oriented and not degenerate."""
        return self._evaluate(U, gradient=False)[0] < np.inf

    def __call__(self, U, gradient=True):
        """P(U) and its gradient.

        Parameters
        ----------
        U : (n, 3) float64
            Unit vectors.
        gradient : bool

        Returns
        -------
        value : float
            ``inf`` when a face is flipped or degenerate.
        grad : (n, 3) float64 or None
            Gradient in the tangent planes of the unit sphere.
        """
        return self._evaluate(U, gradient)

    def measures(self, U):
        """The terms of P at ``U`` (unit sphere): a dict.

        ``D_rigidity``, ``D_angle`` (as :func:`~meshlab_arap_sphere.metrics.distortion_metrics`
        computes them), ``D_area_toward`` (D_area*), ``stretch_L2`` (the square root of the
        stretch term: the inverse map's L2 stretch against the density and metric when
        ``stretch_power`` is 1) and ``objective`` (P).

        Raises
        ------
        ValueError
            A face of ``U`` is flipped or degenerate (P is infinite there).
        """
        parts = self._evaluate(U, gradient=False, parts=True)
        if not isinstance(parts, dict):
            raise ValueError("the map has a flipped or degenerate face: its polish terms are infinite")
        return parts

    def trial(self, U, direction, step):
        """The point U + step direction projected to the unit sphere, P there and its gradient.

        Parameters
        ----------
        U, direction : (n, 3) float64
        step : float

        Returns
        -------
        trial : (n, 3) float64
        value : float
            ``inf`` when a face of the trial is flipped or degenerate (the
            compiled pass stops at the first turned face).
        grad : (n, 3) float64 or None
        """
        if not self.use_kernels:
            trial = U + step * direction
            trial /= np.sqrt((trial * trial).sum(axis=1))[:, None]    # as the compiled trial
            return (trial, *self._evaluate(trial, gradient=True))
        trial, geometry = self.kernels.polish_trial(
            np.ascontiguousarray(U, dtype=np.float64),
            np.ascontiguousarray(direction, dtype=np.float64), step, self.F,
            self._g00, self._g01, self._g11, POLISH_AREA_MARGIN * DEGENERATE_REL)
        if geometry is None:
            return trial, np.inf, None
        return (trial, *self._evaluate(trial, gradient=True, geometry=geometry))

    def safe_halvings(self, U, direction, step, max_halvings):
        """Halvings of ``step`` that stop short of the first turning face, or None
        (:func:`.turning.safe_halvings`)."""
        source = self.kernels if self.use_kernels else turning
        return source.safe_halvings(np.ascontiguousarray(U), np.ascontiguousarray(direction),
                                    self.F, step, max_halvings)

    def _evaluate(self, U, gradient, parts=False, geometry=None):
        if self.use_kernels:
            return self._evaluate_compiled(U, gradient, parts, geometry)
        return self._evaluate_numpy(U, gradient, parts)

    @staticmethod
    def _infeasible(doubled, toward):
        """A face turned (n . c <= 0) or degenerate (a doubled area within the margin)."""
        largest = doubled.max() if len(doubled) else 0.0
        return not (np.all(toward > 0)
                    and np.all(doubled > POLISH_AREA_MARGIN * DEGENERATE_REL * largest))

    def _evaluate_compiled(self, U, gradient, parts, geometry):
        F = self.F
        U = np.ascontiguousarray(U, dtype=np.float64)
        if geometry is None:                    # else the trial kernel checked feasibility
            geometry = self.kernels.polish_faces(U, F, self._g00, self._g01, self._g11)
            if self._infeasible(geometry[:, 0], geometry[:, 1]):
                return np.inf, None
        doubled, toward, frob = geometry.T
        total_image = 0.5 * doubled.sum()
        scale = np.sqrt(self.total_area / total_image)
        metric_frob = None if self.metric is None else self.kernels.metric_frob(
            U, F, self._g00, self._g01, self._g11, self.metric)
        terms = self.kernels.polish_terms(
            np.ascontiguousarray(doubled), np.ascontiguousarray(toward),
            np.ascontiguousarray(frob), self.reference_area, self.weights, scale,
            self.angle_weight, self.area_weight, self.stretch_weight, self.density, metric_frob,
            self.stretch_power)
        sums, d_frob, k_area, k_tow = terms[:4]
        value, rig, ang, area, stretch, d_scale = sums
        if parts:
            return {"D_rigidity": rig, "D_angle": ang, "D_area_toward": area,
                    "stretch_L2": float(np.sqrt(stretch)), "objective": value}
        if not gradient:
            return value, None
        grad = self.kernels.polish_gradient(U, F, self._g00, self._g01, self._g11, d_frob,
                                            k_area, 0.5 * d_scale * (-0.5 * scale / total_image),
                                            k_tow)
        if self.metric is not None:
            self.kernels.metric_gradient(U, F, self._g00, self._g01, self._g11, self.metric,
                                         terms[4], grad)
        return value, grad

    def _evaluate_numpy(self, U, gradient, parts):
        # coordinate-major (3, m) arrays: each coordinate of the faces' corners a contiguous row
        UT = np.ascontiguousarray(U.T)
        u0, u1, u2 = (UT.take(corner, axis=1) for corner in self._corners)
        e1, e2 = u1 - u0, u2 - u0
        normal = cross_columns(e1, e2)
        doubled = np.sqrt(dot_columns(normal, normal))
        centroid = u0 + u1 + u2
        centroid_norm = np.sqrt(dot_columns(centroid, centroid))
        toward = dot_columns(normal, centroid) / np.maximum(centroid_norm, 1e-300)
        if self._infeasible(doubled, toward):
            return np.inf, None
        # J_t = [e1 e2] G_t: columns j0 = e1 g00, j1 = e1 g01 + e2 g11, (3, m) each
        j0 = e1 * self._g00
        j1 = e1 * self._g01 + e2 * self._g11
        frob = dot_columns(j0, j0) + dot_columns(j1, j1)
        image_area = 0.5 * doubled
        total_image = image_area.sum()
        scale = np.sqrt(self.total_area / total_image)          # area matching
        det = image_area / self.reference_area                   # s1 s2 before scaling
        rho = self.density
        det_toward = 0.5 * toward / (self.reference_area * rho)
        sum_sv = np.sqrt(frob + 2.0 * det)                       # s1 + s2 before scaling
        s2_ = scale * scale
        rigidity = s2_ * frob - 2.0 * scale * sum_sv + 2.0       # (c s1 - 1)^2 + (c s2 - 1)^2
        angle = frob / det                                       # s1/s2 + s2/s1
        area_c = s2_ * det_toward
        area = area_c + 1.0 / area_c
        # the inverse map's squared L2 stretch (1/s1^2 + 1/s2^2) / 2, area matched; in the
        # target metric A: tr(A adj(J^T J)) / det^2 in place of frob / det^2
        metric_frob = frob if self.metric is None else (
            self.metric[:, 0] * dot_columns(j1, j1) - 2.0 * self.metric[:, 1] * dot_columns(j0, j1)
            + self.metric[:, 2] * dot_columns(j0, j0))
        stretch = 0.5 * rho * metric_frob / (s2_ * det * det)
        # its power p: the term is stretch^p, whose partials are p stretch^(p-1) times stretch's
        power = self.stretch_power
        if power != 1.0:
            slope = power * stretch ** (power - 1.0)
            stretch, stretch_slope = stretch ** power, slope * stretch
        else:
            slope, stretch_slope = 1.0, stretch
        w = self.weights
        wa, wr, ws = self.angle_weight, self.area_weight, self.stretch_weight
        value = float(np.dot(w, rigidity + wa * angle + wr * area + ws * stretch))
        if parts:
            return {"D_rigidity": float(np.dot(w, rigidity)), "D_angle": float(np.dot(w, angle)),
                    "D_area_toward": float(np.dot(w, area)),
                    "stretch_L2": float(np.sqrt(np.dot(w, stretch))), "objective": value}
        if not gradient:
            return value, None
        # partial derivatives per face
        if self.metric is None:
            d_stretch = None
            d_frob = w * (s2_ - scale / sum_sv + wa / det + ws * 0.5 * rho / (s2_ * det * det))
        else:
            d_stretch = slope * w * ws * 0.5 * rho / (s2_ * det * det)   # d/d(metric_frob)
            d_frob = w * (s2_ - scale / sum_sv + wa / det)
        d_det = w * (-2.0 * scale / sum_sv - wa * frob / det ** 2 - ws * 2.0 * stretch_slope / det)
        d_toward_area = w * wr * (s2_ - 1.0 / (s2_ * det_toward ** 2))   # d/d(det_toward)
        d_scale = float(np.dot(w, 2.0 * scale * frob - 2.0 * sum_sv
                               + wr * (2.0 * scale * det_toward - 2.0 / (scale ** 3 * det_toward))
                               - ws * 2.0 * stretch_slope / scale))
        d_total_image = d_scale * (-0.5 * scale / total_image)
        k_area = (d_det / self.reference_area + d_total_image) * 0.5
        k_tow = d_toward_area * 0.5 / (self.reference_area * rho)
        grad = self._numpy_gradient(e1, e2, j0, j1, normal, doubled, centroid,
                                    centroid_norm, toward, d_frob, k_area, k_tow, d_stretch)
        # the objective is scale invariant in U: its gradient is tangent
        # already; the projection removes rounding
        grad -= UT * dot_columns(grad, UT)
        return value, np.ascontiguousarray(grad.T)

    def _numpy_gradient(self, e1, e2, j0, j1, normal, doubled, centroid, centroid_norm,
                        toward, d_frob, k_area, k_tow, d_stretch=None):
        """P's gradient (3, n) from the faces' (3, m) columns and partials (m,)."""
        # frob = |j0|^2 + |j1|^2 with j0 = e1 g00, j1 = e1 g01 + e2 g11
        if d_stretch is None:
            g_e1 = 2.0 * d_frob * (j0 * self._g00 + j1 * self._g01)
            g_e2 = 2.0 * d_frob * (j1 * self._g11)
        else:                               # metric_frob = A00 |j1|^2 - 2 A01 j0.j1 + A11 |j0|^2
            A00, A01, A11 = (2.0 * d_stretch * a for a in self.metric.T)
            g_j0 = 2.0 * d_frob * j0 + A11 * j0 - A01 * j1
            g_j1 = 2.0 * d_frob * j1 + A00 * j1 - A01 * j0
            g_e1 = g_j0 * self._g00 + g_j1 * self._g01
            g_e2 = g_j1 * self._g11
        # image area |n|/2: d/de1 = (e2 x n^)/2, d/de2 = (n^ x e1)/2; toward = n . c^:
        # d/de1 = e2 x c^, d/de2 = c^ x e1, d/dc = (n - (n.c^)c^)/|c|; both cross products
        # are linear in their second factor, so one a = k_area n^ + k_tow c^ serves both
        c_hat = centroid / centroid_norm
        a = k_area * (normal / doubled) + k_tow * c_hat
        g_e1 += cross_columns(e2, a)
        g_e2 += cross_columns(a, e1)
        g_c = (k_tow / centroid_norm) * (normal - c_hat * toward)
        corners = np.empty((3, 3, self.m))
        np.subtract(g_c, g_e1, out=corners[:, 0])
        corners[:, 0] -= g_e2
        np.add(g_c, g_e1, out=corners[:, 1])
        np.add(g_c, g_e2, out=corners[:, 2])
        if self._corner_slots is None:      # (coordinate, corner, face) -> coordinate, vertex
            self._corner_slots = (np.arange(3)[:, None, None] * self.n + self.F.T).reshape(-1)
        return np.bincount(self._corner_slots, weights=corners.reshape(-1),
                           minlength=3 * self.n).reshape(3, self.n)


@dataclass
class PolishResult:
    """Outcome of :func:`polish_map`.

    U : (n, 3) float64 -- the polished map on the sphere of the start's radius.
    iterations : int
    objective : list of float -- P per iteration (index 0: the start).
    converged : bool -- the relative decrease test was met.
    seconds : float
    """

    U: np.ndarray
    iterations: int
    objective: list = field(default_factory=list)
    converged: bool = False
    seconds: float = 0.0
    stop_reason: str = ""


def polish_map(V, F, U0, *, solve, angle_weight=DEFAULT_ANGLE_WEIGHT,
               area_weight=DEFAULT_AREA_WEIGHT, max_iterations=DEFAULT_POLISH_ITERATIONS,
               tolerance=DEFAULT_POLISH_TOLERANCE, log=None, use_kernels=None, objective=None,
               stop_when_crawling=False, hessian_after=hessian.HESSIAN_AFTER):
    """Lower P (module docstring) from a certified map, through certified maps only.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
        Outward oriented.
    U0 : (n, 3) float64
        Certified start (vertices on a sphere centred at the origin).
    solve : callable((n, 3) float64) -> (n, 3) float64
        Applies K^{-1} for an ARAP matrix K (Eq. 10; any radius, unit or proxy
        weights), the preconditioner: ``ArapSphereSolver.preconditioner_solve()``.
    angle_weight, area_weight : float
    max_iterations : int
    tolerance : float
        Stop when P fell under ``tolerance * P`` in 10 iterations (:func:`.stopping.early_stop`).
    log : callable(str), optional
    use_kernels : bool or None
        As :class:`PolishObjective`'s.
    objective : PolishObjective, optional
        P of (V, F) with these weights, when the caller has built it already.
    stop_when_crawling : bool
        Stop (:data:`~.stopping.CRAWLING`) when P falls slowly and steadily, far from a minimum.
    hessian_after : int or None
        Iterations before H0 may become a projected Hessian (:class:`.hessian.Switch`).

    Returns
    -------
    PolishResult
        ``U`` has the start's radius.  If the start is not feasible (a face
        flipped or degenerate) it is returned unchanged with 0 iterations.
    """
    t_start = time.perf_counter()
    U0 = np.asarray(U0, dtype=np.float64)
    radius = float(np.linalg.norm(U0, axis=1).mean())
    if objective is None:
        objective = PolishObjective(V, F, angle_weight, area_weight, use_kernels=use_kernels)
    U = U0 / np.linalg.norm(U0, axis=1)[:, None]
    value, grad = objective(U)
    if not np.isfinite(value):
        return PolishResult(U=U0.copy(), iterations=0, objective=[], converged=False,
                            seconds=time.perf_counter() - t_start, stop_reason=REFUSED_START)
    edge = U[objective.F[:, 1]] - U[objective.F[:, 0]]
    step_cap = 2.0 * float(np.linalg.norm(edge, axis=1).mean())   # per-vertex move per trial

    # K^{-1} is linear, so K^{-1} q of the two-loop recursion is K^{-1} grad minus the same combination
    # of the pairs' K^{-1} y = K^{-1} (grad_new - grad_old): one back-solve per iteration, not two.
    pairs = Pairs(len(U), kernels=objective.kernels,
                  overlap=objective.use_kernels and uses_threads(len(objective.F)))
    K_grad = solve(grad)
    switch = hessian.Switch(objective, hessian_after)
    history = [value]
    converged, reason, it = False, ITERATION_CAP, 0
    while it < max_iterations:
        direction = pairs.direction(grad, K_grad, U)
        slope = pairs.dot(grad, direction)
        if not slope < 0:                      # lost descent: restart from K^{-1}
            pairs.clear()
            direction = -tangent(K_grad, U)
            slope = pairs.dot(grad, direction)
        biggest = float(np.abs(direction).max())
        t = min(1.0, step_cap / biggest) if biggest > 0 else 0.0
        found = _armijo(objective, U, direction, value, slope, t)
        if found is None:
            reason = "line search found no decrease"
            break
        trial, new_value, new_grad, skipped = found
        new_K_grad = pairs.record_solving(U, trial, grad, new_grad, K_grad, solve)
        U, value, grad, K_grad = trial, new_value, new_grad, new_K_grad
        it += 1
        history.append(value)
        stop = early_stop(history, tolerance, stop_when_crawling)
        if stop is not None:
            converged, reason = stop == CONVERGED, stop
            break
        solve, K_grad = switch.update(it, skipped, U, grad, solve, K_grad, pairs)
    if log is not None:
        log(f"polish: {it} iterations, objective {history[0]:.6g} -> {history[-1]:.6g} ({reason})")
    return PolishResult(U=radius * U, iterations=it, objective=[float(v) for v in history],
                        converged=converged, seconds=time.perf_counter() - t_start,
                        stop_reason=reason)


def _armijo(objective, U, direction, value, slope, t):
    """Backtracking on the sphere from short of the first turning face (:mod:`.turning`):
    (trial, value, gradient, halvings the turning check skipped) of the first sufficient
    decrease (infeasible trials have value inf), or None when there is none in _BACKTRACKS
    halvings of ``t``.

    The check is a pass over the faces (18 ms at 328k faces) in every search: checking only
    after a search that the check shortened or in which a trial turned let the sliver-ridden
    Y.off's second polish stop at P 4.77 (D_rigidity 3.18) instead of 1.58 (0.667).
    """
    skipped = objective.safe_halvings(U, direction, t, _BACKTRACKS)
    if skipped is None:
        return None
    t *= 0.5 ** skipped
    for _ in range(_BACKTRACKS - skipped):
        trial, new_value, new_grad = objective.trial(U, direction, t)
        if new_value <= value + 1e-4 * t * slope:
            return trial, new_value, new_grad, skipped
        t *= 0.5
    return None
