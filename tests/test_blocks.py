"""Large meshes' per-face kernels in blocks of faces on several threads (:mod:`.blocks`): the
blocks are set by the face count alone, the threads change no bit, and the blocks agree
with one pass to rounding."""
import multiprocessing
import os

import numpy as np
import pytest

from conftest import HUMAN, data_mesh
from meshlab_arap_sphere.mesh.io import load_mesh
from meshlab_arap_sphere.core.compiled import blocks
from meshlab_arap_sphere.core.compiled.jit import numba_installed
from meshlab_arap_sphere import parametrize
from meshlab_arap_sphere.core.solve.polish import PolishObjective
from meshlab_arap_sphere.core.solve.sampling import polish_objective
from meshlab_arap_sphere.options import MappingOptions

needs_numba = pytest.mark.skipif(not numba_installed(), reason="numba not installed")


@pytest.mark.parametrize("m", [0, 1, 59_999, 120_000, 479_999, 10_000_001])
def test_face_slices_cover_the_faces_in_order(m):
    parts = blocks.face_slices(m)
    assert parts[0].start == 0 and parts[-1].stop == m
    assert all(a.stop == b.start for a, b in zip(parts, parts[1:]))
    assert 1 <= len(parts) <= blocks.MAX_BLOCKS
    if len(parts) > 1:
        assert min(p.stop - p.start for p in parts) >= blocks.MIN_BLOCK_FACES
    assert len(parts) == 1 or m >= 2 * blocks.MIN_BLOCK_FACES


def test_thread_count_follows_numba_num_threads(monkeypatch):
    monkeypatch.setenv("NUMBA_NUM_THREADS", "1")
    assert blocks.thread_count() == 1
    monkeypatch.delenv("NUMBA_NUM_THREADS")
    assert 1 <= blocks.thread_count() <= blocks.MAX_BLOCKS


def test_add_in_order_adds_numbers_and_tuples():
    assert blocks.add_in_order([(1.0, 2), (0.5, 3)]) == (1.5, 5)
    assert blocks.add_in_order([0.1, 0.2, 0.3]) == (0.1 + 0.2) + 0.3


def _blocks_in_a_child(queue):
    blocks.MIN_BLOCK_FACES = 10
    queue.put(sum(blocks.run_blocks(lambda b: b.stop - b.start, 100)))


@pytest.mark.skipif(not hasattr(os, "fork"), reason="no fork on this platform")
def test_a_forked_child_runs_blocks_on_threads_of_its_own(monkeypatch):
    """The pool's threads are not copied by fork: a child that used them would wait forever."""
    monkeypatch.setattr(blocks, "MIN_BLOCK_FACES", 10)
    monkeypatch.setattr(blocks, "thread_count", lambda: 2)
    assert sum(blocks.run_blocks(lambda b: b.stop - b.start, 100)) == 100    # the parent's pool
    context = multiprocessing.get_context("fork")
    queue = context.Queue()
    child = context.Process(target=_blocks_in_a_child, args=(queue,))
    child.start()
    child.join(60)
    assert child.exitcode == 0 and queue.get(timeout=5) == 100


@pytest.fixture(scope="module")
def human_map():
    V, F = load_mesh(data_mesh(HUMAN))
    U0 = parametrize(V, F).U
    U = U0 / np.linalg.norm(U0, axis=1)[:, None]
    direction = np.random.default_rng(1).normal(scale=1e-3, size=U.shape)
    direction -= U * np.einsum("ij,ij->i", direction, U)[:, None]
    return V, F, U, direction


def _polish_outcome(objective, U, direction):
    value, grad = objective._evaluate(U, gradient=True)
    parts = objective._evaluate(U, gradient=False, parts=True)
    trial, trial_value, trial_grad = objective.trial(U, 1e-3 * direction, 1.0)
    halvings = objective.safe_halvings(U, 50 * direction, 1.0, 30)
    return value, grad, parts, trial, trial_value, trial_grad, halvings


@needs_numba
@pytest.mark.parametrize("objective_name", ["rigidity", "sampling"])
def test_polish_kernels_in_blocks_agree_with_one_pass_and_threads_change_no_bit(
        monkeypatch, human_map, objective_name):
    V, F, U, direction = human_map
    objective = polish_objective(V, F, MappingOptions(objective=objective_name), use_kernels=True)
    assert isinstance(objective, PolishObjective) and objective.use_kernels
    one_pass = _polish_outcome(objective, U, direction)
    monkeypatch.setattr(blocks, "MIN_BLOCK_FACES", 500)
    assert len(blocks.face_slices(len(F))) == blocks.MAX_BLOCKS
    outcomes = []
    for threads in (1, 2):
        monkeypatch.setattr(blocks, "thread_count", lambda: threads)
        outcomes.append(_polish_outcome(objective, U, direction))
    serial, threaded = outcomes
    assert serial[0] == threaded[0] and np.array_equal(serial[1], threaded[1])
    assert serial[2] == threaded[2] and np.array_equal(serial[3], threaded[3])
    assert serial[4] == threaded[4] and serial[6] == threaded[6]
    assert np.isclose(serial[0], one_pass[0], rtol=1e-12)
    assert np.allclose(serial[1], one_pass[1], rtol=1e-10, atol=1e-12 * np.abs(one_pass[1]).max())
    assert all(np.isclose(serial[2][k], one_pass[2][k], rtol=1e-12) for k in one_pass[2])
    assert np.array_equal(serial[3], one_pass[3]) and serial[6] == one_pass[6]
    assert np.isfinite(one_pass[4]) and np.isclose(serial[4], one_pass[4], rtol=1e-12)


@needs_numba
def test_a_turned_trial_is_rejected_in_blocks(monkeypatch, human_map):
    V, F, U, direction = human_map
    objective = polish_objective(V, F, MappingOptions(), use_kernels=True)
    monkeypatch.setattr(blocks, "MIN_BLOCK_FACES", 500)
    flip = np.zeros_like(U)
    last = F[-1]                                   # a face of the last block only
    flip[last[0]] = -2.0 * U[last[0]] + 0.5 * (U[last[1]] + U[last[2]])
    trial, value, grad = objective.trial(U, flip, 1.0)
    assert value == np.inf and grad is None


def test_a_rounds_placement_in_blocks_is_one_pass_bit_for_bit(monkeypatch):
    """A round's re-inserted vertices are independent: blocks of them on two threads give the
    one pass's positions, statuses and margins to the last bit."""
    from meshlab_arap_sphere.core.start_map.decimate import decimate
    from meshlab_arap_sphere.core.start_map.placement import place_vertices
    from meshlab_arap_sphere.core.start_map.progressive import progressive_start

    V, F = load_mesh(data_mesh(HUMAN))
    U, _ = progressive_start(V, F)
    H = decimate(V, F)
    placed = []
    for smallest in (10**9, 10):
        monkeypatch.setattr(blocks, "MIN_BLOCK_FACES", smallest)
        monkeypatch.setattr(blocks, "thread_count", lambda: 2)
        out = U.copy()
        placed.append((out, *place_vertices(out, V, H, 0)))
    assert len(blocks.face_slices(H.round_ptr[1] - H.round_ptr[0])) > 1
    for one, many in zip(*placed):
        assert np.array_equal(one, many)


@needs_numba
def test_the_reference_tetrahedra_in_blocks_are_one_pass_bit_for_bit(monkeypatch, human_map):
    """The layouts, the reference inverses and the radius step's terms are per-face outputs:
    in blocks on two threads they are the one pass's bits."""
    from meshlab_arap_sphere.core.compiled import kernels_tetra
    from meshlab_arap_sphere.core.geometry.linalg3 import polar_rotations

    V, F, U, _ = human_map
    F = np.asarray(F, dtype=np.int64)
    rotations = polar_rotations(np.random.default_rng(2).normal(size=(len(F), 3, 3)))
    outputs = []
    for smallest in (10**9, 10):
        monkeypatch.setattr(blocks, "MIN_BLOCK_FACES", smallest)
        monkeypatch.setattr(blocks, "thread_count", lambda: 2)
        layout = kernels_tetra.triangle_layouts(V, F)
        G, volume = kernels_tetra.reference_inverses(layout, 0.9)
        outputs.append((layout, G, volume, kernels_tetra.radius_terms(U, F, layout, rotations)))
    assert len(blocks.face_slices(len(F))) > 1
    for one, many in zip(*outputs):
        assert np.array_equal(one, many)


@pytest.mark.parametrize("m", [0, 1, 15_999, 16_000, 119_999, 120_000])
def test_run_split_covers_the_faces_in_order(monkeypatch, m):
    monkeypatch.setattr(blocks, "thread_count", lambda: 2)
    parts = blocks.run_split(lambda part: part, m)
    assert parts[0].start == 0 and parts[-1].stop == m
    assert all(a.stop == b.start for a, b in zip(parts, parts[1:]))
    if blocks.MIN_SPLIT_FACES <= m < 2 * blocks.MIN_BLOCK_FACES:
        assert len(parts) == 2
    else:
        assert parts == blocks.face_slices(m)


def test_run_split_runs_its_first_part_in_the_calling_thread(monkeypatch):
    import threading

    monkeypatch.setattr(blocks, "thread_count", lambda: 2)
    names = blocks.run_split(lambda part: threading.current_thread().name, 20_000)
    assert names[0] == threading.current_thread().name
    assert names[1].startswith("arap-faces")


@needs_numba
def test_order_free_kernels_split_on_two_threads_are_one_pass_bit_for_bit(monkeypatch, human_map):
    """Per-face outputs, and the smallest or largest of them, do not depend on the cut: the
    polish's geometry, trial, gradient and turning check, the Hessian's blocks and the
    measures split on two threads are the one pass's bits."""
    from meshlab_arap_sphere.core.compiled import kernels_measures
    from meshlab_arap_sphere.core.solve.hessian import HessianPreconditioner

    V, F, U, direction = human_map
    objective = polish_objective(V, F, MappingOptions(), use_kernels=True)
    outcomes = []
    for smallest in (10**9, 100):
        monkeypatch.setattr(blocks, "MIN_SPLIT_FACES", smallest)
        monkeypatch.setattr(blocks, "thread_count", lambda: 2)
        hessian_solve = HessianPreconditioner(objective).solve_at(U)
        outcomes.append((*_polish_outcome(objective, U, direction), hessian_solve(direction),
                         *kernels_measures.singular_values(V, U, F, kernels_measures.doubled_areas(
                             V, F), np.ones(len(F), dtype=bool)),
                         kernels_measures.smallest_corner_angles(U, F)))
    assert len(blocks.face_slices(len(F))) == 1 and len(F) >= 100
    for one, split in zip(*outcomes):
        if isinstance(one, dict):
            assert one == split
        else:
            assert np.array_equal(one, split)


def test_start_beside_runs_the_work_on_another_thread_before_returning(monkeypatch):
    import threading

    monkeypatch.setattr(blocks, "thread_count", lambda: 2)
    running = []
    future = blocks.start_beside(lambda: running.append(threading.current_thread().name) or 7)
    assert future.result(timeout=10) == 7
    assert running[0].startswith("arap-faces") and running[0] != threading.current_thread().name


@pytest.mark.parametrize("uses_threads", [False, True])
def test_uses_threads_follows_the_split_threshold_and_the_cores(monkeypatch, uses_threads):
    monkeypatch.setattr(blocks, "thread_count", lambda: 2 if uses_threads else 1)
    assert blocks.uses_threads(blocks.MIN_SPLIT_FACES) is uses_threads
    assert blocks.uses_threads(blocks.MIN_SPLIT_FACES - 1) is False


@needs_numba
def test_the_polish_with_its_first_loop_beside_the_solve_is_the_same_polish(monkeypatch,
                                                                              human_map):
    """The next direction's first loop runs during the back-substitution (lbfgs.Pairs.
    record_solving): every iterate is the serial polish's, to the bit, with K^{-1} and
    with the projected-Hessian H0 (switched to after 20 iterations here)."""
    from meshlab_arap_sphere.core.solve import lbfgs, polish
    from meshlab_arap_sphere.core.solve.arap import ArapSphereSolver

    V, F, _, _ = human_map
    U = parametrize(V, F, polish=False).U           # the loop's map: a long polish ahead
    solver = ArapSphereSolver(V, F, radius=float(np.linalg.norm(U, axis=1).mean()),
                              use_kernels=True)
    overlapped = []
    real_record = lbfgs.Pairs.record_solving

    def counting(self, *args):
        overlapped.append(self.overlap)
        return real_record(self, *args)
    monkeypatch.setattr(lbfgs.Pairs, "record_solving", counting)
    monkeypatch.setattr(blocks, "thread_count", lambda: 2)
    results = []
    for smallest in (10**9, 100):                  # serial, then beside the solve
        monkeypatch.setattr(blocks, "MIN_SPLIT_FACES", smallest)
        results.append(polish.polish_map(V, F, U, solve=solver.preconditioner_solve(),
                                         max_iterations=60, use_kernels=True,
                                         hessian_after=20))
    serial, beside = results
    assert any(overlapped) and not all(overlapped)
    assert beside.iterations == serial.iterations > 20
    assert beside.objective == serial.objective and np.array_equal(beside.U, serial.U)
