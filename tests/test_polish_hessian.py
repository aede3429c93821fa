"""The polish's projected-Hessian H0 (core/solve/hessian.py, core/compiled/kernels_hessian.py)."""
import numpy as np
import pytest

from conftest import REPO
from meshlab_arap_sphere import parametrize
from meshlab_arap_sphere.core.arap import ArapSphereSolver
from meshlab_arap_sphere.core.metrics import certify
from meshlab_arap_sphere.core.polish import PolishObjective, polish_map
from meshlab_arap_sphere.core.solve import hessian
from meshlab_arap_sphere.mesh.io import load_mesh

pytest.importorskip("numba")
pytest.importorskip("cvxopt")


@pytest.fixture(scope="module")
def fish_loop():
    """(V, F, U) of the sample fish mapped by the ARAP loop alone (polish off)."""
    V, F = load_mesh(str(REPO / "samples" / "fish.obj"))
    sphere = parametrize(V, F, polish=False)
    return V, sphere.F, sphere.U / np.linalg.norm(sphere.U, axis=1)[:, None]


def test_blocks_match_the_second_derivative():
    """Summed over faces, the blocks' quadratic form is P's second derivative along the
    sphere at a polished map, but for the clamped negative parts and the scale held fixed."""
    V, F = load_mesh(str(REPO / "samples" / "fish.obj"))
    sphere = parametrize(V, F)
    F, U = sphere.F, sphere.U / np.linalg.norm(sphere.U, axis=1)[:, None]
    objective = PolishObjective(V, F, use_kernels=True)
    T = hessian.tangent_bases(U)
    assert np.allclose(np.einsum("nir,nis->nrs", T, T), np.eye(2))
    assert np.allclose(np.einsum("nir,ni->nr", T, U), 0.0)
    doubled = objective.kernels.polish_faces(U, objective.F, objective._g00, objective._g01,
                                             objective._g11)[:, 0]
    scale = np.sqrt(objective.total_area / (0.5 * doubled.sum()))
    from meshlab_arap_sphere.core.compiled import kernels_hessian
    blocks = kernels_hessian.face_blocks(
        U, T, objective.F, objective._g00, objective._g01, objective._g11,
        objective.reference_area, objective.weights, objective.density, scale,
        objective.angle_weight, objective.area_weight, 0.0)
    assert np.all(np.linalg.eigvalsh(blocks) > -1e-8 * np.abs(blocks).max())
    index = (2 * objective.F[:, :, None] + np.arange(2)).reshape(len(F), 6)
    rng = np.random.default_rng(3)
    for _ in range(3):
        a = rng.normal(size=(len(U), 2))
        xi = np.einsum("nir,nr->ni", T, a)
        quad = np.einsum("tp,tpq,tq->", a.reshape(-1)[index], blocks, a.reshape(-1)[index])
        def moved(e):
            W = U + e * xi
            return objective(W / np.linalg.norm(W, axis=1)[:, None], gradient=False)[0]

        h = 1e-4
        second = (moved(h) - 2.0 * moved(0.0) + moved(-h)) / h ** 2
        assert 0.95 * second < quad < 1.3 * second      # fish: 1.08-1.10


def test_hessian_polish_is_monotone_certified_and_faster(fish_loop):
    V, F, U = fish_loop
    solver = ArapSphereSolver(V, F, radius=1.0)
    runs = {after: polish_map(V, F, U, solve=solver.preconditioner_solve(), use_kernels=True,
                              hessian_after=after, max_iterations=400)
            for after in (None, 20)}
    for result in runs.values():
        assert np.all(np.diff(result.objective) <= 0)
        assert certify(result.U, F).certified
    with_k, with_h = runs[None], runs[20]
    assert with_h.objective[-1] <= with_k.objective[-1] * (1 + 1e-4)
    # faster: at K^-1's final P in fewer iterations (where each stops on the fish's slow tail
    # depends on the path: the projected Hessian may go on to a lower P)
    reached = np.flatnonzero(np.array(with_h.objective) <= with_k.objective[-1] * (1 + 1e-6))
    assert len(reached) and reached[0] < with_k.iterations


def test_short_polishes_are_unchanged(fish_loop):
    V, F, U = fish_loop
    solver = ArapSphereSolver(V, F, radius=1.0)
    a, b = (polish_map(V, F, U, solve=solver.preconditioner_solve(), use_kernels=True,
                       max_iterations=hessian.HESSIAN_AFTER, hessian_after=after)
            for after in (hessian.HESSIAN_AFTER, None))
    assert a.iterations == b.iterations and np.array_equal(a.U, b.U)


def test_the_sampling_objective_keeps_k():
    V, F = load_mesh(str(REPO / "samples" / "fish.obj"))
    assert not hessian.available(PolishObjective(V, F, stretch_weight=0.1, use_kernels=True))
    assert not hessian.available(PolishObjective(V, F, use_kernels=False))
