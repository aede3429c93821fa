"""The polish stage: objective, gradient, monotone descent through certified maps."""
import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO, icosphere
from meshlab_arap_sphere import parametrize
from meshlab_arap_sphere.core.arap import ArapSphereSolver
from meshlab_arap_sphere.mesh.io import load_mesh
from meshlab_arap_sphere.core.metrics import certify, distortion_metrics
from meshlab_arap_sphere.core.polish import PolishObjective, polish_map

SAMPLE = REPO / "samples" / "fish.obj"


@pytest.fixture(scope="module")
def fish_loop():
    """(V, F, U) of the sample fish mapped by the ARAP loop alone (polish off)."""
    V, F = load_mesh(str(SAMPLE))
    sphere = parametrize(V, F, polish=False)
    return V, sphere.F, sphere.U


def _unit(U):
    return U / np.linalg.norm(U, axis=1)[:, None]


def test_objective_parts_are_the_measures(fish_loop):
    V, F, U = fish_loop
    objective = PolishObjective(V, F, angle_weight=0.3, area_weight=0.02)
    parts = objective.measures(_unit(U))
    reference = distortion_metrics(V, F, U)
    assert parts["D_rigidity"] == pytest.approx(reference["D_rigidity"], rel=1e-9)
    assert parts["D_angle"] == pytest.approx(reference["D_angle"], rel=1e-9)
    # the barrier's area is measured along the centroid: a little under D_area's
    assert parts["D_area_toward"] == pytest.approx(reference["D_area"], rel=2e-2)
    value, _ = objective(_unit(U), gradient=False)
    assert value == pytest.approx(parts["D_rigidity"] + 0.3 * parts["D_angle"]
                                  + 0.02 * parts["D_area_toward"], rel=1e-12)


@pytest.mark.parametrize("weights", [(0.0, 0.02), (0.3, 0.02), (1.0, 0.5), (0.3, 0.5, 2.0)])
@pytest.mark.parametrize("use_kernels", [True, False])
def test_gradient_matches_central_differences(fish_loop, weights, use_kernels):
    V, F, U = fish_loop
    objective = PolishObjective(V, F, *weights, use_kernels=use_kernels)
    U = _unit(U)
    _, grad = objective(U)
    rng = np.random.default_rng(1)
    for _ in range(3):
        D = rng.normal(size=U.shape)
        D -= U * np.einsum("ij,ij->i", D, U)[:, None]
        D *= 1e-6 / np.abs(D).max()
        plus, _ = objective(_unit(U + D), gradient=False)
        minus, _ = objective(_unit(U - D), gradient=False)
        assert (plus - minus) / 2 == pytest.approx(np.sum(grad * D), rel=1e-4)


def test_kernels_match_numpy(fish_loop):
    from meshlab_arap_sphere.core import kernels
    if not kernels.HAVE_NUMBA:
        pytest.skip("numba not installed")
    V, F, U = fish_loop
    U = _unit(U)
    fast, slow = PolishObjective(V, F, use_kernels=True), PolishObjective(V, F, use_kernels=False)
    assert fast.use_kernels and not slow.use_kernels
    value_fast, grad_fast = fast(U)
    value_slow, grad_slow = slow(U)
    assert value_fast == pytest.approx(value_slow, rel=1e-12)
    assert np.allclose(grad_fast, grad_slow, rtol=1e-9, atol=1e-12 * np.abs(grad_slow).max())


def test_compiled_trial_matches_numpy(fish_loop):
    """A line-search trial: same point, value and gradient on both paths, and both reject a
    step that turns faces over (the compiled pass stops at the first one)."""
    from meshlab_arap_sphere.core import kernels
    if not kernels.HAVE_NUMBA:
        pytest.skip("numba not installed")
    V, F, U = fish_loop
    U = _unit(U)
    fast, slow = PolishObjective(V, F, use_kernels=True), PolishObjective(V, F, use_kernels=False)
    _, grad = slow(U)
    for step, feasible in ((1e-3, True), (1.0, False)):
        direction = -grad / np.abs(grad).max()
        tf, vf, gf = fast.trial(U, direction, step)
        ts, vs, gs = slow.trial(U, direction, step)
        assert np.array_equal(tf, ts)
        assert np.isfinite(vs) == feasible
        if feasible:
            assert vf == pytest.approx(vs, rel=1e-12) and vf == fast(tf)[0]
            assert np.allclose(gf, gs, rtol=1e-9, atol=1e-12 * np.abs(gs).max())
        else:
            assert vf == np.inf and gf is None and gs is None


def test_compiled_lbfgs_recursion_matches_numpy():
    """The two-loop recursion of the compiled kernel equals the numpy one, also after the
    ring buffers wrapped around and after a restart."""
    from meshlab_arap_sphere.core import kernels
    from meshlab_arap_sphere.core import kernels_polish
    from meshlab_arap_sphere.core.lbfgs import MEMORY as _MEMORY, Pairs as _Pairs
    if not kernels.HAVE_NUMBA:
        pytest.skip("numba not installed")
    rng = np.random.default_rng(3)
    n = 500
    U = _unit(rng.normal(size=(n, 3)))
    fast, slow = _Pairs(n, kernels=kernels_polish), _Pairs(n)
    grad, K_grad = rng.normal(size=(2, n, 3))
    for count in (0, 3, _MEMORY + 4):
        for pairs in (fast, slow):
            pairs.clear()
        for _ in range(count):
            s, y, ky = rng.normal(size=(3, n, 3))
            rho = 1.0 / abs(np.sum(s * y))
            fast.push(s, y, ky, rho)
            slow.push(s, y, ky, rho)
        assert len(fast.rows) == min(count, _MEMORY) and len(set(fast.rows)) == len(fast.rows)
        a, b = fast.direction(grad, K_grad, U), slow.direction(grad, K_grad, U)
        assert np.allclose(a, b, rtol=1e-10, atol=1e-12 * np.abs(b).max())
        if count == 0:           # no pairs: minus the tangent part of K^{-1} grad
            assert np.allclose(a, -(K_grad - U * np.sum(K_grad * U, axis=1)[:, None]))


def _serial_two_loop(grad, K_grad, U, pairs):
    """The two-loop recursion in plain Python floats, one pass per dot and per update, every
    sum in index order: the bits the polish's course was measured with."""
    q, K_q = list(grad.ravel()), list(K_grad.ravel())
    u = U.ravel()
    rows = [(list(pairs.S[r].ravel()), list(pairs.Y[r].ravel()), list(pairs.KY[r].ravel()),
             float(pairs.rho[r])) for r in pairs.rows]
    alphas = []
    for s, y, ky, rho in reversed(rows):
        a = 0.0
        for v in range(len(q)):
            a += s[v] * q[v]
        a *= rho
        alphas.append(a)
        for v in range(len(q)):
            q[v] -= a * y[v]
            K_q[v] -= a * ky[v]
    gamma = 1.0
    if rows:
        s, y, ky, _ = rows[-1]
        sy = yky = 0.0
        for v in range(0, len(q), 3):
            d = ky[v] * u[v] + ky[v + 1] * u[v + 1] + ky[v + 2] * u[v + 2]
            for c in range(3):
                sy += s[v + c] * y[v + c]
                yky += y[v + c] * (ky[v + c] - d * u[v + c])
        gamma = sy / yky
    z = [0.0] * len(q)
    for v in range(0, len(q), 3):
        d = K_q[v] * u[v] + K_q[v + 1] * u[v + 1] + K_q[v + 2] * u[v + 2]
        for c in range(3):
            z[v + c] = gamma * (K_q[v + c] - d * u[v + c])
    for (s, y, _, rho), a in zip(rows, reversed(alphas)):
        b = 0.0
        for v in range(len(z)):
            b += y[v] * z[v]
        b = a - rho * b
        for v in range(len(z)):
            z[v] += b * s[v]
    return -np.array(z).reshape(grad.shape)


def test_compiled_lbfgs_recursion_is_the_serial_recursion_bit_for_bit():
    """The kernel fuses each update into the next dot's pass: the same operations in the same
    order, so the same bits as one pass per dot (a reassociated sum would fail this)."""
    from meshlab_arap_sphere.core import kernels
    from meshlab_arap_sphere.core import kernels_polish
    from meshlab_arap_sphere.core.lbfgs import MEMORY as _MEMORY, Pairs as _Pairs
    if not kernels.HAVE_NUMBA:
        pytest.skip("numba not installed")
    rng = np.random.default_rng(5)
    # 900 entries: one block of the second loop; 4,500: two full blocks and a partial one
    for n, counts in ((300, (0, 1, 2, _MEMORY + 3)), (1500, (1, _MEMORY + 3))):
        U = _unit(rng.normal(size=(n, 3)))
        pairs = _Pairs(n, kernels=kernels_polish)
        grad, K_grad = rng.normal(size=(2, n, 3))
        for count in counts:
            pairs.clear()
            for _ in range(count):
                s, y, ky = rng.normal(size=(3, n, 3))
                pairs.push(s, y, ky, 1.0 / abs(np.sum(s * y)))
            assert np.array_equal(pairs.direction(grad, K_grad, U),
                                  _serial_two_loop(grad, K_grad, U, pairs))


def test_flipped_face_is_infeasible(fish_loop):
    V, F, U = fish_loop
    objective = PolishObjective(V, F)
    U = _unit(U).copy()
    assert objective.feasible(U)
    # move one vertex across its neighbourhood: its faces turn over
    i = F[0, 0]
    U[i] = _unit(-U[i][None])[0]
    assert not objective.feasible(U)
    value, grad = objective(U)
    assert value == np.inf and grad is None
    with pytest.raises(ValueError, match="flipped or degenerate"):
        objective.measures(U)


def test_polish_descends_monotonically_and_stays_certified(fish_loop):
    V, F, U = fish_loop
    solver = ArapSphereSolver(V, F, radius=float(np.linalg.norm(U, axis=1).mean()))
    result = polish_map(V, F, U, solve=solver.preconditioner_solve())
    assert result.iterations > 5
    history = np.array(result.objective)
    assert np.all(np.diff(history) <= 0)
    assert history[-1] < history[0] - 0.01          # fish: 1.72 -> 1.21
    assert certify(result.U, F).certified
    assert np.allclose(np.linalg.norm(result.U, axis=1), np.linalg.norm(U, axis=1).mean())


def test_polish_with_a_given_objective_is_the_same_polish(fish_loop):
    """parametrize hands the short loop's P to the polish: the same map as building it anew."""
    V, F, U = fish_loop
    solver = ArapSphereSolver(V, F, radius=float(np.linalg.norm(U, axis=1).mean()))
    built = polish_map(V, F, U, solve=solver.preconditioner_solve(), max_iterations=30)
    given = polish_map(V, F, U, solve=solver.preconditioner_solve(), max_iterations=30,
                       objective=PolishObjective(V, F))
    assert given.iterations == built.iterations and np.array_equal(given.U, built.U)


def test_icosphere_is_a_fixed_point():
    V, F = icosphere(3)
    U = 2.5 * V                      # the identity map up to scale: every measure is optimal
    solver = ArapSphereSolver(V, F)
    result = polish_map(V, F, U, solve=solver.preconditioner_solve())
    assert np.abs(_unit(result.U) - V).max() < 1e-3
    m = distortion_metrics(V, F, result.U)
    assert m["D_rigidity"] < 1e-5 and m["D_angle"] < 2 + 1e-5


def test_infeasible_start_is_returned_unchanged(fish_loop):
    V, F, U = fish_loop
    U = U.copy()
    U[F[0, 0]] *= -1
    solver = ArapSphereSolver(V, F)
    result = polish_map(V, F, U, solve=solver.preconditioner_solve())
    assert result.iterations == 0 and np.array_equal(result.U, U)
    assert "flipped" in result.stop_reason


def test_parametrize_polish_lowers_the_objective_and_reports_it(fish_loop):
    V, F, U_loop = fish_loop
    sphere = parametrize(V, F)
    assert sphere.certificate["certified"]
    assert sphere.polish["used"] and sphere.polish["iterations"] == len(sphere.history["polish"]) - 1
    objective = PolishObjective(V, F)
    after, _ = objective(_unit(sphere.U), gradient=False)
    assert sphere.polish["objective_after"] == pytest.approx(after, rel=1e-9)
    assert sphere.polish["objective_after"] < sphere.polish["objective_before"]
    # the polished map is better on the polish's measures than the loop's own map
    loop, _ = objective(_unit(U_loop), gradient=False)
    assert after < loop
    off = parametrize(V, F, polish=False)
    assert off.polish is None and off.history["polish"] == []
    assert np.allclose(off.U, U_loop)


@pytest.mark.parametrize("kwargs", [{"polish_angle_weight": -0.1}, {"polish_area_weight": 0.0},
                                    {"polish_area_weight": float("inf")}])
def test_parametrize_rejects_bad_polish_weights(kwargs):
    V, F = icosphere(1)
    with pytest.raises(ValueError, match="polish_"):
        parametrize(V, F, **kwargs)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "meshlab_arap_sphere", *args],
                          capture_output=True, text=True, cwd=REPO)


def test_cli_polish_options(tmp_path):
    out, report = tmp_path / "s.ply", tmp_path / "r.json"
    done = _cli("run", str(SAMPLE), "-o", str(out), "--report", str(report), "--polish", "off")
    assert done.returncode == 0, done.stderr
    data = json.loads(report.read_text())
    assert data["polish"] is None and data["options"]["polish"] is False
    done = _cli("run", str(SAMPLE), "-o", str(out), "--report", str(report),
                "--polish-angle-weight", "0", "--polish-area-weight", "0.05")
    assert done.returncode == 0, done.stderr
    data = json.loads(report.read_text())
    assert data["polish"]["used"] and data["polish"]["angle_weight"] == 0.0
    assert data["polish_history"][-1] <= data["polish_history"][0]


def test_cli_rejects_zero_area_weight(tmp_path):
    out = tmp_path / "s.ply"
    done = _cli("run", str(SAMPLE), "-o", str(out), "--polish-area-weight", "0")
    assert done.returncode != 0
    assert "--polish-area-weight" in done.stderr and "Traceback" not in done.stderr
    assert not out.exists()


def test_preconditioner_reuses_a_near_unit_factorization(fish_loop):
    V, F, U = fish_loop
    solver = ArapSphereSolver(V, F)
    near = np.full(len(F), 1.5)
    solver.set_weights(near)
    solver._refactor()
    count = solver.factorizations
    solver.preconditioner_solve()                  # weights <= 2: reused
    assert solver.factorizations == count and solver.weights is near
    far = np.ones(len(F))
    far[0] = 50.0
    solver.set_weights(far)
    solve = solver.preconditioner_solve()          # a compressed face: the paper's K is factored
    assert solver.factorizations == count + 1 and solver.weights is None
    B = np.random.default_rng(0).normal(size=(len(V), 3))
    assert np.allclose(solver.K @ solve(B), B, atol=1e-8 * np.abs(B).max())


def test_released_assembly_keeps_the_factorization_and_is_rebuilt_alike(fish_loop):
    """The polish frees K and its pattern: K^{-1} still solves, and K comes back the same."""
    V, F, U = fish_loop
    solver = ArapSphereSolver(V, F)
    solve = solver.preconditioner_solve()
    K_before, G_before = solver.K.to_scipy().toarray(), solver.G.copy()
    count = solver.factorizations
    solver.release_assembly()
    assert solver._K is None                           # freed; the property rebuilds it
    assert np.array_equal(solver.G, G_before)           # rebuilt when asked for
    B = np.random.default_rng(1).normal(size=(len(V), 3))
    X = solve(B)
    assert np.allclose(K_before @ X, B, atol=1e-8 * np.abs(B).max())
    assert solver.preconditioner_solve() is not None and solver.factorizations == count
    solver.set_weights(np.full(len(F), 1.5))            # needs K again: rebuilt
    assert np.allclose(solver.K.to_scipy().toarray(), 1.5 * K_before, rtol=1e-12, atol=1e-12)
    assert np.allclose(solver.solve(B, x0=X), np.linalg.solve(1.5 * K_before, B), atol=1e-6)


@pytest.mark.parametrize("use_kernels", [False, True])
def test_single_precision_pairs_give_the_same_polish(fish_loop, monkeypatch, use_kernels):
    """From SINGLE_PRECISION_MIN_VERTICES the L-BFGS pairs are float32: the same descent."""
    from meshlab_arap_sphere.core.solve import lbfgs
    V, F, U = fish_loop
    solver = ArapSphereSolver(V, F, radius=float(np.linalg.norm(U, axis=1).mean()))
    double = polish_map(V, F, U, solve=solver.preconditioner_solve(), use_kernels=use_kernels)
    monkeypatch.setattr(lbfgs, "SINGLE_PRECISION_MIN_VERTICES", 1)
    assert lbfgs.Pairs(len(V)).S.dtype == np.float32
    single = polish_map(V, F, U, solve=solver.preconditioner_solve(), use_kernels=use_kernels)
    assert single.converged and double.converged and certify(single.U, F).certified
    assert np.all(np.diff(single.objective) <= 0)
    # the same descent: float32 pairs reach float64's final P as soon (within 20 %) and end no
    # higher (where each stops on the fish's slow tail depends on the path: 124 and 150
    # iterations on the compiled path, the float32 polish 2.4e-4 lower)
    soon = single.objective[:int(1.2 * double.iterations) + 1]
    assert min(soon) < double.objective[-1] * (1 + 1e-4)
    assert single.objective[-1] < double.objective[-1] * (1 + 1e-4)


def test_plugin_polish_filter_lowers_the_objective_and_refuses_folded_maps():
    from meshlab_arap_sphere.errors import FilterScriptError
    from meshlab_arap_sphere import MeshSet
    from meshlab_arap_sphere.meshlab.layers import SPHERE_ATTRIBUTE, set_point_attribute

    ms = MeshSet()
    ms.load_new_mesh(str(SAMPLE))
    ms.compute_spherical_initial_map()
    ms.compute_spherical_parametrization_arap()
    V = np.asarray(ms.current_mesh().vertex_matrix())
    F = np.asarray(ms.current_mesh().face_matrix())
    before = distortion_metrics(V, F, ms.current_mesh().vertex_custom_point_attribute_matrix(
        SPHERE_ATTRIBUTE))
    result = ms.apply_spherical_measure_polish()
    assert result["certified"] and result["iterations"] > 0
    objective = PolishObjective(V, F)
    assert (result["D_rigidity"] + 0.3 * result["D_angle"]
            < before["D_rigidity"] + 0.3 * before["D_angle"])
    U = ms.current_mesh().vertex_custom_point_attribute_matrix(SPHERE_ATTRIBUTE)
    assert objective.feasible(_unit(U))
    U = U.copy()
    U[F[0, 0]] *= -1
    set_point_attribute(ms, SPHERE_ATTRIBUTE, U)
    with pytest.raises(FilterScriptError, match="not certified"):
        ms.apply_spherical_measure_polish()


# ---------------------------------------------------------------- a second start when the polish stalls


def _stages_from_start(V, F, U0, **option_values):
    """(loop, polished) of the short loop and the polish from ``U0``, as parametrize runs them."""
    from meshlab_arap_sphere.core.parametrize import polish_stage, solve_stage
    from meshlab_arap_sphere.core.validation import orient_outward
    from meshlab_arap_sphere.options import MappingOptions

    options = MappingOptions.merged(None, **option_values)
    F, _ = orient_outward(V, np.asarray(F, dtype=np.int64))
    loop = solve_stage(V, F, U0, {"used": "progressive"}, options)
    return F, options, loop, polish_stage(V, F, loop, options)


def test_stalled_polish_tries_a_global_start_and_keeps_the_better_map(fish_loop):
    from meshlab_arap_sphere.core.parametrize import second_start_stage
    from meshlab_arap_sphere.core.initial import initial_map

    V, F, _ = fish_loop
    rough, _ = initial_map(V, F, "tutte")          # a certified but distorted start
    F, options, loop, polished = _stages_from_start(V, F, rough, polish=True)
    polished.U = loop.U                            # as if the polish had stalled at once
    polished.info["stop_reason"] = "iteration cap"
    kept_loop, kept = second_start_stage(V, F, loop, polished, options)
    assert kept is not polished
    assert kept_loop.init["used"] == "conformal"
    assert kept_loop.init["first_start"]["used"] == "progressive"
    assert kept_loop.result.iterations > 40        # the full loop, not the short one
    objective = PolishObjective(V, F, options.polish_angle_weight, options.polish_area_weight)
    before = objective(_unit(loop.U), gradient=False)[0]
    after = objective(_unit(kept.U), gradient=False)[0]
    assert after < before
    assert certify(kept.U, F).certified


def test_converged_polish_needs_no_second_start(fish_loop, monkeypatch):
    from meshlab_arap_sphere.core import parametrize as stages

    V, F, U = fish_loop
    F, options, loop, polished = _stages_from_start(V, F, _unit(U), polish=True)
    assert polished.info["stop_reason"] == "converged"
    monkeypatch.setattr(stages, "start_map", lambda *a: pytest.fail("second start built"))
    assert stages.second_start_stage(V, F, loop, polished, options) == (loop, polished)


def test_second_start_that_fails_keeps_the_first_map(fish_loop, monkeypatch):
    from meshlab_arap_sphere.core import parametrize as stages
    from meshlab_arap_sphere.errors import InitialMapError

    V, F, U = fish_loop
    F, options, loop, polished = _stages_from_start(V, F, _unit(U), polish=True)
    polished.info["stop_reason"] = "iteration cap"

    def crushed(*_args):
        raise InitialMapError("the conformal map has 700 degenerate faces (injected)")

    monkeypatch.setattr(stages, "start_map", crushed)
    assert stages.second_start_stage(V, F, loop, polished, options) == (loop, polished)
    assert "injected" in loop.init["second_start"]["reason"]


def test_crawling_is_a_steady_slow_fall_after_1000_iterations():
    from meshlab_arap_sphere.core.stopping import CRAWL_FROM, _crawling

    k = np.arange(1201, dtype=float)
    crawl = 20.0 - 0.01 * k                        # about 0.1 / 10 = 1 % per 100 iterations
    settling = 2.0 + np.exp(-k / 150.0)            # its fall shrinks 7x every 300 iterations
    tiny = 1.0 - 1e-7 * k                          # steady, but under 1e-3 per 100
    assert _crawling(list(crawl[:CRAWL_FROM + 1]))
    assert not _crawling(list(crawl[:CRAWL_FROM]))             # before the check
    assert not _crawling(list(crawl[:CRAWL_FROM + 51]))        # checked every 100 only
    assert not _crawling(list(settling[:CRAWL_FROM + 1]))
    assert not _crawling(list(tiny[:CRAWL_FROM + 1]))


def test_a_polish_stops_once_its_objective_stops_moving():
    """Converged after 10 iterations that fell under tolerance * P, or 3 under a hundredth
    of it (a stall: 10 more iterations would only confirm it); a steady fall goes on."""
    from meshlab_arap_sphere.core.stopping import CONVERGED, early_stop

    tolerance = 1e-5
    settled = [2.0, 1.5, 1.2, 1.1, 1.1 - 1e-8, 1.1 - 2e-8, 1.1 - 3e-8]
    steady = list(1.0 - 9e-7 * np.arange(30))        # 9e-7 per iteration: 9e-6 per 10
    assert early_stop(settled[:6], tolerance, False) is None       # 3 iterations fell 0.1
    assert early_stop(settled, tolerance, False) == CONVERGED      # 3 fell 3e-8 < 1.1e-7
    assert all(early_stop(steady[:k], tolerance, False) is None for k in range(2, 11))
    assert early_stop(steady[:11], tolerance, False) == CONVERGED  # 10 fell 9e-6 < 1e-5 P


def test_a_stalled_polish_ends_without_ten_confirming_iterations():
    """A start near the optimum (the icosphere's identity, nudged) converges to rounding in a
    few iterations; the polish stops then, not WINDOW iterations later."""
    from meshlab_arap_sphere.core.stopping import WINDOW

    V, F = icosphere(3)
    rng = np.random.default_rng(5)
    U = _unit(V + 1e-3 * rng.normal(size=V.shape))
    solver = ArapSphereSolver(V, F)
    result = polish_map(V, F, U, solve=solver.preconditioner_solve())
    h = result.objective
    assert result.converged and result.iterations < WINDOW
    assert h[-4] - h[-1] < 1e-7 * h[-1]
    assert h[0] - h[-1] > 1e3 * (h[-4] - h[-1])            # it did fall first


def test_a_crawling_polish_is_replaced_only_by_a_map_it_could_not_reach(fish_loop, monkeypatch):
    from meshlab_arap_sphere.core import parametrize as stages
    from meshlab_arap_sphere.core.stopping import CRAWLING

    V, F, U = fish_loop
    F, options, loop, polished = _stages_from_start(V, F, _unit(U), polish=True)
    objective = PolishObjective(V, F, options.polish_angle_weight, options.polish_area_weight)
    loop.objective = objective
    high, low = (objective(_unit(W), gradient=False)[0] for W in (loop.U, polished.U))
    assert 0.5 * high < low < high                  # the second start lands between
    resumed = stages.PolishOutcome(U=polished.U, info=dict(polished.info), history=[],
                                   optimal_radius=1.0)
    second = stages.PolishOutcome(U=polished.U, info=dict(polished.info), history=[],
                                  optimal_radius=1.0)
    calls = []

    def fake_polish(*_args, resume=None, **_kw):
        calls.append("resume" if resume is not None else "second")
        return resumed if resume is not None else second

    monkeypatch.setattr(stages, "start_map", lambda *a: (loop.U, {"used": "conformal"}))
    monkeypatch.setattr(stages, "polish_stage", fake_polish)
    for fall, expected in ((0.05, ["second", "resume"]), (1e-6, ["second"])):
        # the crawling first polish stands at ``high`` after 1000 iterations and fell by
        # ``fall`` (relative) in the last 100: 5 % a hundred could take it under ``low``
        first = stages.PolishOutcome(U=loop.U, info=dict(polished.info, stop_reason=CRAWLING,
                                                         iterations=1000),
                                     history=[high * (1 + fall)] * 101 + [high],
                                     optimal_radius=1.0)
        calls.clear()
        _, kept = stages.second_start_stage(V, F, loop, first, options)
        assert calls == expected
        assert kept is (resumed if fall > 0.01 else second)   # equal P: the resumed first stays


def test_a_crawling_polish_without_a_second_map_goes_on(fish_loop, monkeypatch):
    from meshlab_arap_sphere.core import parametrize as stages
    from meshlab_arap_sphere.core.stopping import CRAWLING
    from meshlab_arap_sphere.errors import InitialMapError

    V, F, U = fish_loop
    F, options, loop, polished = _stages_from_start(V, F, _unit(U), polish=True)
    polished.info.update(stop_reason=CRAWLING, iterations=1000)

    def crushed(*_args):
        raise InitialMapError("the conformal map has 700 degenerate faces (injected)")

    resumed = stages.PolishOutcome(U=polished.U, info={}, history=[], optimal_radius=1.0)
    monkeypatch.setattr(stages, "start_map", crushed)
    monkeypatch.setattr(stages, "polish_stage", lambda *a, resume=None, **k:
                        resumed if resume is polished else pytest.fail("not a resume"))
    assert stages.second_start_stage(V, F, loop, polished, options) == (loop, resumed)


def test_no_third_start_after_a_global_start_without_a_map(fish_loop, monkeypatch):
    """A second global start that made no map is not followed by a third: the conformal
    and harmonic starts failed on the same shared meshes (the sword's harmonic cost 7.8 s)."""
    from meshlab_arap_sphere.core import parametrize as stages
    from meshlab_arap_sphere.errors import InitialMapError

    V, F, U = fish_loop
    F, options, loop, polished = _stages_from_start(V, F, _unit(U), polish=True)
    polished.info.update(stop_reason="iteration cap", iterations=2000)
    loop.init["used"] = "progressive"
    asked = []

    def crushed(_V, _F, method):
        asked.append(method)
        raise InitialMapError(f"the {method} map has 700 degenerate faces (injected)")

    monkeypatch.setattr(stages, "start_map", crushed)
    kept_loop, kept = stages.second_start_stage(V, F, loop, polished, options)
    assert asked == ["conformal"]
    assert (kept_loop, kept) == (loop, polished)
    assert loop.init["second_start"]["used"] is None and "third_start" not in loop.init


def test_a_resumed_polish_counts_on_from_where_it_stopped(fish_loop):
    from meshlab_arap_sphere.core import parametrize as stages
    from meshlab_arap_sphere.core.polish import DEFAULT_POLISH_ITERATIONS

    V, F, U = fish_loop
    F, options, loop, _ = _stages_from_start(V, F, _unit(U), polish=True)
    done = DEFAULT_POLISH_ITERATIONS - 7
    stopped = stages.PolishOutcome(U=loop.U, info={"iterations": done}, history=[5.0, 4.0],
                                   optimal_radius=1.0)
    resumed = stages.polish_stage(V, F, loop, options, resume=stopped)
    assert done < resumed.info["iterations"] <= DEFAULT_POLISH_ITERATIONS
    assert resumed.history[:2] == [5.0, 4.0]
    assert len(resumed.history) == 2 + resumed.info["iterations"] - done
    assert certify(resumed.U, F).certified


def test_a_third_start_when_the_second_stalls_too(fish_loop, monkeypatch):
    """When the second start's polish stalls as well, the next global start is tried and
    the lowest objective kept (Y.off on an AMD EPYC: conformal 3.11, harmonic 0.667)."""
    from meshlab_arap_sphere.core import parametrize as stages
    from meshlab_arap_sphere.core.initial import initial_map

    V, F, _ = fish_loop
    rough, _ = initial_map(V, F, "tutte")
    F, options, loop, polished = _stages_from_start(V, F, rough, polish=True)
    polished.U = loop.U
    polished.info["stop_reason"] = "iteration cap"
    real_polish_stage, built = stages.polish_stage, []

    def stalling_polish_stage(V_, F_, loop_, options_, *args, **kwargs):
        outcome = real_polish_stage(V_, F_, loop_, options_, *args, **kwargs)
        built.append(loop_.init.get("used"))
        if loop_.init.get("used") == "conformal":        # the second start stalls too
            outcome.info["stop_reason"] = "iteration cap"
        return outcome

    monkeypatch.setattr(stages, "polish_stage", stalling_polish_stage)
    kept_loop, kept = stages.second_start_stage(V, F, loop, polished, options)
    assert built == ["conformal", "harmonic"]
    assert kept_loop.init["used"] in ("conformal", "harmonic")
    assert certify(kept.U, F).certified
    objective = PolishObjective(V, F, options.polish_angle_weight, options.polish_area_weight)
    assert objective(_unit(kept.U), gradient=False)[0] < objective(_unit(loop.U), gradient=False)[0]


# ---------------------------------------------------------------- a poor start raced by the harmonic one


def test_a_poor_progressive_start_is_replaced_by_a_better_harmonic_one(fish_loop, monkeypatch):
    """A progressive start whose short-loop map is far from a minimum (here the crushed Tutte
    map: P over 10^5) is raced by the harmonic start; the lower P is kept (the harmonic map
    stands in for one that is good, the fish's own loop map)."""
    from meshlab_arap_sphere.core import parametrize as stages
    from meshlab_arap_sphere.core.initial import initial_map

    V, F, U = fish_loop
    rough, _ = initial_map(V, F, "tutte")
    F, options, loop, _ = _stages_from_start(V, F, rough, polish=True)
    first = loop.objective(_unit(loop.U), gradient=False)[0]
    assert first > stages.POOR_START_OBJECTIVE
    monkeypatch.setattr(stages, "start_map", lambda V_, F_, method: (
        _unit(U), {"used": method}))
    timings = {}
    kept = stages.poor_start_stage(V, F, loop, options, timings=timings)
    assert kept is not loop
    assert kept.init["used"] == "harmonic"
    assert kept.init["first_start"] == {"used": "progressive", "objective": first, "kept": False,
                                        "stop_reason": "poor start"}
    assert kept.result.iterations <= 40                 # the short loop, as for the first start
    assert kept.objective(_unit(kept.U), gradient=False)[0] < first
    assert certify(kept.U, F).certified
    assert timings["poor_start"] > 0


def test_a_harmonic_start_no_better_keeps_the_first(fish_loop):
    from meshlab_arap_sphere.core import parametrize as stages
    from meshlab_arap_sphere.core.initial import initial_map

    V, F, _ = fish_loop
    rough, _ = initial_map(V, F, "tutte")
    F, options, loop, _ = _stages_from_start(V, F, rough, polish=True)
    first = loop.objective(_unit(loop.U), gradient=False)[0]
    assert stages.poor_start_stage(V, F, loop, options) is loop   # the fish's harmonic is worse
    assert loop.init["harmonic_start"]["used"] == "harmonic"
    assert loop.init["harmonic_start"]["objective"] >= first


def test_a_fair_or_requested_start_is_not_raced(fish_loop, monkeypatch):
    from meshlab_arap_sphere.core import parametrize as stages
    from meshlab_arap_sphere.core.initial import initial_map

    V, F, U = fish_loop
    monkeypatch.setattr(stages, "start_map", lambda *a: pytest.fail("harmonic start built"))
    F, options, loop, _ = _stages_from_start(V, F, _unit(U), polish=True)
    assert loop.objective(_unit(loop.U), gradient=False)[0] <= stages.POOR_START_OBJECTIVE
    assert stages.poor_start_stage(V, F, loop, options) is loop
    # the sampling objective's stretch barrier can be huge at a fair start (human_woman's
    # progressive start: 1.5e6): the start is judged by the rigidity objective
    F, options, loop, _ = _stages_from_start(V, F, _unit(U), polish=True, objective="sampling")
    loop.objective = lambda *_a, **_k: (1e6, None)
    assert stages.poor_start_stage(V, F, loop, options) is loop
    rough, _ = initial_map(V, F, "tutte")
    for values in ({"init": "progressive"}, {"polish": False}, {"mode": "paper"}):
        F, options, loop, _ = _stages_from_start(V, F, rough, **values)
        assert stages.poor_start_stage(V, F, loop, options) is loop, values


def test_a_harmonic_start_that_fails_keeps_the_poor_one(fish_loop, monkeypatch):
    from meshlab_arap_sphere.core import parametrize as stages
    from meshlab_arap_sphere.core.initial import initial_map
    from meshlab_arap_sphere.errors import InitialMapError

    V, F, _ = fish_loop
    rough, _ = initial_map(V, F, "tutte")
    F, options, loop, _ = _stages_from_start(V, F, rough, polish=True)

    def crushed(*_args):
        raise InitialMapError("the harmonic map has 90 degenerate faces (injected)")

    monkeypatch.setattr(stages, "start_map", crushed)
    assert stages.poor_start_stage(V, F, loop, options) is loop
    assert loop.init["harmonic_start"]["kept"] is False
    assert "injected" in loop.init["harmonic_start"]["reason"]


def test_the_compiled_reference_triangles_are_numpys_bits(monkeypatch):
    """The polish's reference triangles in one compiled pass (kernels_measures) give the numpy
    objective's weights and inverses to the last bit, so the maps do not move."""
    from conftest import HUMAN, data_mesh
    from meshlab_arap_sphere.core.compiled import jit

    V, F = load_mesh(data_mesh(HUMAN))
    compiled = PolishObjective(V, F, use_kernels=True)
    if not compiled.use_kernels:
        pytest.skip("numba not installed")
    real = jit.compiled_module
    monkeypatch.setattr(jit, "compiled_module", lambda name, n, use=None:
                        None if name == "kernels_measures" else real(name, n, use))
    plain = PolishObjective(V, F, use_kernels=True)
    for name in ("_g00", "_g01", "_g11", "reference_area", "weights"):
        assert np.array_equal(getattr(compiled, name), getattr(plain, name)), name
    assert compiled.total_area == plain.total_area
