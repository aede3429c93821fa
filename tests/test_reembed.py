"""Re-embedding the folds of a nearly bijective map (the Tutte start's last fallback)."""
import numpy as np
import pytest

from conftest import icosphere
from meshlab_arap_sphere.core import faces, reembed
from meshlab_arap_sphere.core.arap import ArapSphereSolver
from meshlab_arap_sphere.core.initial import initial_map
from meshlab_arap_sphere.errors import HierarchyError


def _unit(U):
    return U / np.linalg.norm(U, axis=1)[:, None]


def test_reembedding_reproduces_a_fold_free_map_exactly(load_shared):
    V, F = load_shared("spot.obj")
    U0, _ = initial_map(V, F, "tutte")
    U = _unit(ArapSphereSolver(V, F).run(U0, max_iterations=30).U)
    U_new, info = reembed.tutte_reembed(U, F)
    assert info["folded_before"] == 0 and info["passes"] == 0
    assert np.allclose(U_new, U, atol=1e-12)


def _fold(U, F, vertex, towards):
    """Move ``vertex`` past its neighbour ``towards``: its ring folds."""
    U = U.copy()
    U[vertex] = _unit((2.0 * U[towards] - U[vertex])[None])[0]
    return U


def test_reembedding_removes_folds_and_keeps_the_rest():
    V, F = icosphere(4)
    U = _unit(V)
    rng = np.random.default_rng(0)
    U = _unit(U + 0.002 * rng.normal(size=U.shape))
    assert not faces.folded_faces(U, F).any()
    folded_map = U
    for vertex in (10, 500, 1500):
        neighbour = F[np.flatnonzero((F == vertex).any(axis=1))[0]]
        neighbour = neighbour[neighbour != vertex][0]
        folded_map = _fold(folded_map, F, vertex, neighbour)
    before = faces.folded_faces(folded_map, F)
    assert before.sum() >= 3
    U_new, info = reembed.tutte_reembed(folded_map, F)
    assert not faces.folded_faces(U_new, F).any()
    assert info["folded_before"] == before.sum()
    # isolated folds: the local fix suffices and nothing else moves
    assert info["passes"] == 0 and 0 < info["patch_vertices"] < 100
    moved = np.linalg.norm(U_new - folded_map, axis=1) > 0
    assert moved.sum() == info["patch_vertices"]
    # the global re-embedding (what the local fix falls back to) also unfolds
    # it, moving the map more
    monkey_free = reembed._gnomonic_patch_repair
    try:
        reembed._gnomonic_patch_repair = lambda U, *args, **kwargs: (U, 0)
        U_global, info = reembed.tutte_reembed(folded_map, F)
    finally:
        reembed._gnomonic_patch_repair = monkey_free
    assert not faces.folded_faces(U_global, F).any() and info["passes"] >= 1


def test_reembedding_gives_up_with_a_typed_error_when_everything_is_folded():
    V, F = icosphere(2)
    with pytest.raises(HierarchyError, match="could not all be removed"):
        reembed.tutte_reembed(_unit(V), F[:, ::-1])          # every face folded: no pole
    with pytest.raises(HierarchyError, match="not tried above 100 vertices"):
        reembed.tutte_reembed(_unit(V), F[:, ::-1], max_global_vertices=100)
