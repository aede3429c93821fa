"""A large mesh's loop solver, factored beside the start: the same map on any core count, used
by the loop without a factorization of its own, no thread left behind, maps as good."""
import threading

import numpy as np
import pytest

import meshlab_arap_sphere as mas
from conftest import data_mesh
from meshlab_arap_sphere.core.solve import beside, parametrize as stages
from meshlab_arap_sphere.errors import InitialMapError
from meshlab_arap_sphere.options import MappingOptions


@pytest.fixture(scope="module")
def spot():
    from meshlab_arap_sphere.mesh.io import load_mesh

    return load_mesh(str(data_mesh("spot.ply")))


def _beside_threads():
    return [t for t in threading.enumerate() if t.name.startswith("arap-loop-solver")]


def _map(V, F, monkeypatch, threads, min_vertices=0):
    monkeypatch.setattr(beside, "BESIDE_MIN_VERTICES", min_vertices)
    monkeypatch.setattr(beside, "thread_count", lambda: threads)
    return mas.parametrize(V, F)


def test_the_map_does_not_depend_on_where_the_solver_is_factored(spot, monkeypatch):
    one, two = (_map(*spot, monkeypatch, threads) for threads in (1, 2))
    assert np.array_equal(one.U, two.U)
    assert (one.iterations, one.polish["iterations"]) == (two.iterations, two.polish["iterations"])
    assert one.certificate["certified"] and two.certificate["certified"]


def test_the_loop_uses_the_factorization_made_while_the_start_ran(spot, monkeypatch):
    seen, made = {}, []
    start_stage, solve_stage = stages.start_stage, stages.solve_stage
    loop_solver_beside = stages.loop_solver_beside

    def spied_beside(*args, **kwargs):
        made.append(loop_solver_beside(*args, **kwargs))
        return made[-1]

    def spied_start(*args, **kwargs):
        seen["thread during the start"] = made[-1]._future is not None   # started before it
        return start_stage(*args, **kwargs)

    def spied_solve(*args, solver=None, **kwargs):
        seen["factorizations before"] = solver.factorizations
        outcome = solve_stage(*args, solver=solver, **kwargs)
        seen["factorizations after"] = outcome.solver.factorizations
        return outcome

    monkeypatch.setattr(stages, "loop_solver_beside", spied_beside)
    monkeypatch.setattr(stages, "start_stage", spied_start)
    monkeypatch.setattr(stages, "solve_stage", spied_solve)
    sphere = _map(*spot, monkeypatch, threads=2)
    assert sphere.certificate["certified"]
    assert seen == {"thread during the start": True, "factorizations before": 1,
                    "factorizations after": 1}


@pytest.mark.parametrize("solver_fails_too", [False, True])
def test_a_failed_start_leaves_no_thread_behind(spot, monkeypatch, solver_fails_too):
    def failing_start(*_args, **_kwargs):
        raise InitialMapError("no start map (test)")

    def failing_solver(*_args, **_kwargs):
        raise ValueError("Matrix is not positive definite! (test)")

    monkeypatch.setattr(stages, "start_stage", failing_start)
    if solver_fails_too:                    # the start's error is the one raised
        monkeypatch.setattr(beside, "ArapSphereSolver", failing_solver)
    with pytest.raises(InitialMapError, match="no start map"):
        _map(*spot, monkeypatch, threads=2)
    assert not _beside_threads()


def test_maps_are_as_good_with_the_solver_factored_at_the_mesh_radius(spot, monkeypatch):
    V, F = spot
    at_start_radius = _map(V, F, monkeypatch, threads=2, min_vertices=len(V) + 1)
    at_mesh_radius = _map(V, F, monkeypatch, threads=2)
    assert not np.array_equal(at_start_radius.U, at_mesh_radius.U)     # the path did change
    assert at_mesh_radius.certificate["certified"]
    before, after = (s.metrics["D_rigidity"] for s in (at_start_radius, at_mesh_radius))
    assert after <= 1.03 * before


@pytest.mark.parametrize("change", [dict(polish=False), dict(mode="paper")])
def test_only_the_default_loop_of_a_large_mesh_is_factored_beside(spot, monkeypatch, change):
    V, F = spot
    monkeypatch.setattr(beside, "BESIDE_MIN_VERTICES", 0)
    assert beside.loop_solver_beside(V, F, MappingOptions(**change)) is None
    monkeypatch.setattr(beside, "BESIDE_MIN_VERTICES", len(V) + 1)
    assert beside.loop_solver_beside(V, F, MappingOptions()) is None


def test_an_error_in_the_thread_is_raised_where_the_solver_is_taken(monkeypatch):
    def broken(*_args, **_kwargs):
        raise ValueError("Matrix is not positive definite! (test)")

    monkeypatch.setattr(beside, "ArapSphereSolver", broken)
    for threads in (1, 2):
        pending = beside.LoopSolverBeside(np.zeros((4, 3)), np.zeros((4, 3), dtype=np.int64),
                                          threads=threads)
        with pytest.raises(ValueError, match="not positive definite"):
            pending.result()
