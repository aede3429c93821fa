"""The short certified ARAP loop that runs before the polish: one factorization, accelerated steps.

When the polish (:mod:`.polish`, L-BFGS on the paper's measures
preconditioned by the ARAP matrix K of Eq. 10) follows, the loop on the
input mesh only takes the steps that are cheap and large, then hands over:

* the radius step (Sec. 6.2, majorize-minimize) first, then one stage with
  the barrier at its final, small weight (the full loop's first weight,
  a tenth of the energy, makes the barrier so stiff under the paper's K
  that no step can be placed: bimba from the progressive start rises even
  at a hundredth of the step; at the small weight a quarter step lowers the
  energy by 2.6 %);
* that barrier with a bounded pull at needles: its per-face term
  s = ||J^{-1}||^2 turns logarithmic beyond ``BARRIER_KNEE`` (still infinite
  at a collapse).  The plain term's pull grows like 1 / sigma_min^3, so a few
  needles the start leaves on a large mesh dominate the right-hand side,
  K^{-1} spreads their push over a wide region, and every halving of the
  step turns faces over: the loop then takes no step and the polish is
  turning-limited (docs/results.md, the loop at 2.15M vertices);
* the paper's K factored once (the polish then reuses the factorization);
  each step is the tangent-projected gradient step in the K metric,
  U - K^{-1} P_T (K U - B): K U - B is half the gradient of the energy with
  barrier, for any proxy weights, so this is a descent direction;
* Anderson acceleration (Peng et al. 2018) of the fixed point
  U -> project(step(U)), its candidate kept only when every face stays
  positively oriented and the energy does not rise; else the plain step with
  a short line search, and the acceleration restarts;
* stop when the energy falls by less than ``tolerance`` (relative) in one
  step, when the line search cannot place a step, or after
  ``max_iterations``;
* and, given the polish's objective P (``handover``), before a step after
  the first that raises P: the loop lowers the ARAP energy on tetrahedra, not
  P, and beyond its first step it can move away from the polish's optimum
  (bunny_hr: P 1.0466 after one step, 1.0882 after two, 1.1122 after three,
  and the polish then needs 31, 39 and 43 iterations to the same P).  The
  first step is always taken: handing over the start itself, whose P is lower
  still on bunny_hr and igea, cost the polish more there (33 and 19 iterations
  instead of 31 and 12; spot 24 instead of 27).

Measured on the shared meshes (docs/results.md): 0-7 iterations where the
full loop took 19-281, and the same final measures after the polish.
"""
import numpy as np

#: at most this many iterations, and a stop at this relative energy decrease (the polish
#: does the rest: docs/results.md)
MAX_ITERATIONS = 40
TOLERANCE = 1e-3
#: Anderson history depth
ANDERSON_DEPTH = 5
#: step halvings before the loop hands over to the polish
MAX_BACKTRACKS = 5
#: ||J^{-1}||_F^2 beyond which the barrier's term is logarithmic (3 at a rigid face; 100 is
#: a face compressed about tenfold)
BARRIER_KNEE = 100.0


def iterate_accelerated(solver, U0, mu, max_iterations=MAX_ITERATIONS, tolerance=TOLERANCE,
                        similarity=0.0, depth=ANDERSON_DEPTH, max_backtracks=MAX_BACKTRACKS,
                        handover=None):
    """The short loop from the bijective start ``U0``, one state per step.

    Parameters
    ----------
    solver : ArapSphereSolver
        Fresh (its factorization, of the paper's K, is made here and kept).
    U0 : (n, 3) float64
        Bijective start map (any radius).
    mu : float
        Barrier weight (the full loop's last one, see the module docstring).
    max_iterations : int
    tolerance : float
        Relative energy decrease below which the loop stops.
    similarity : float
        ASAP weight beta (0: the paper's energy).
    handover : callable((n, 3) float64) -> float, optional
        The objective of the stage that follows (the polish's P, ``inf`` where
        it cannot start): after the first step the loop stops before a step
        that raises it (module docstring).

    Yields
    ------
    dict
        As :meth:`ArapSphereSolver.iterate`: ``iteration``, ``U``, ``energy``,
        ``total_energy``, ``radius``, ``mu``, ``step`` (-1 for an accelerated step).
    """
    U = solver.project(np.asarray(U0, dtype=np.float64))
    solver.require_bijective(U)
    r_new = solver.optimal_radius(U)
    if abs(r_new - solver.radius) > 1e-4 * solver.radius:
        U = U * (r_new / solver.radius)
        solver.set_radius(r_new)
    solve = solver.preconditioner_solve()
    paper, total, J, R = solver.energies(U, mu, similarity=similarity, knee=BARRIER_KNEE)
    solver.converged = False
    yield _state(0, U, paper, total, solver, mu, 0.0)
    history = _Anderson(depth)
    handover_value = None
    H = _tangent_residual(solver, U, J, R, mu, similarity) if max_iterations >= 1 else None
    J = R = None                # (m, 3, 3) each: held only until the next residual is made (memory)
    for it in range(1, max_iterations + 1):
        P = U - solve(H)
        G = solver.project(P)
        H, found, alpha = None, None, -1.0
        candidate = history.candidate(U, G, solver)
        if candidate is not None:
            energies = solver.energies(candidate, mu, similarity=similarity, trial=True,
                                       knee=BARRIER_KNEE)
            if np.isfinite(energies[1]) and energies[1] <= total:
                found = (candidate, energies)
            energies = None
        if found is None:
            history.reset()
            found, alpha = _line_search(solver, U, P, G, total, mu, similarity, max_backtracks,
                                        tolerance)
            if found is None:
                solver.converged = True
                return
        (U_new, (paper_new, total_new, J, R)), found = found, None
        relative = (total - total_new) / max(abs(total), 1e-300)
        last = abs(relative) < tolerance or it == max_iterations
        if not last:            # before the handover's per-face terms, so J, R are not beside them
            H = _tangent_residual(solver, U_new, J, R, mu, similarity)
        J = R = None
        if handover is not None:
            new_value = handover(U_new)
            if handover_value is not None and new_value > handover_value:
                solver.converged = True
                return
            handover_value = new_value
        U, paper, total = U_new, paper_new, total_new
        yield _state(it, U, paper, total, solver, mu, alpha)
        if abs(relative) < tolerance:
            solver.converged = True
            return


def _state(it, U, paper, total, solver, mu, step):
    return {"iteration": it, "U": U, "energy": paper, "total_energy": total,
            "radius": solver.radius, "mu": mu, "step": step}


def _tangent_residual(solver, U, J, R, mu, similarity):
    """P_T (K U - B), (n, 3): U - K^{-1} of it is the gradient step in the K metric."""
    H = solver.K @ U - solver.right_hand_side(J, R, mu, similarity, knee=BARRIER_KNEE)
    H -= U * (np.einsum("ij,ij->i", H, U) / np.einsum("ij,ij->i", U, U))[:, None]
    return H


def _line_search(solver, U, P, G, total, mu, similarity, max_backtracks, tolerance):
    """Halve the plain step until the energy does not rise: ((U, energies), alpha) or (None, 0).

    A full step whose rise is under ``tolerance`` (relative) is not
    backtracked: nothing worth the work is left.
    """
    alpha, step = 1.0, P - U
    for _ in range(max_backtracks):
        trial = G if alpha == 1.0 else solver.project(U + alpha * step)
        energies = None         # the last trial's per-face arrays freed before the next's
        energies = solver.energies(trial, mu, similarity=similarity, trial=True,
                                   knee=BARRIER_KNEE)
        if np.isfinite(energies[1]) and energies[1] <= total:
            return (trial, energies), alpha
        if alpha == 1.0 and np.isfinite(energies[1]) and energies[1] - total <= tolerance * abs(total):
            break
        alpha *= 0.5
    return None, 0.0


class _Anderson:
    """Anderson acceleration (type II) of the fixed point U -> G(U), ``depth`` differences."""

    def __init__(self, depth):
        self.depth = depth
        self.reset()

    def reset(self):
        self.d_residual, self.d_value = [], []
        self.last = None

    def candidate(self, U, G, solver):
        """The accelerated point (projected onto the sphere), or None without history."""
        residual, value = (G - U).reshape(-1), G.reshape(-1)
        if self.last is not None:
            self.d_residual.append(residual - self.last[0])
            self.d_value.append(value - self.last[1])
            if len(self.d_residual) > self.depth:
                del self.d_residual[0], self.d_value[0]
        self.last = (residual, value)
        if not self.d_residual or self.depth == 0:
            return None
        dF = np.stack(self.d_residual, axis=1)
        gram = dF.T @ dF
        gram[np.diag_indices_from(gram)] *= 1.0 + 1e-10
        try:
            gamma = np.linalg.solve(gram, dF.T @ residual)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(gamma)):
            return None
        return solver.project((value - np.stack(self.d_value, axis=1) @ gamma).reshape(-1, 3))
