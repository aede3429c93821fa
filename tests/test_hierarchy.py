"""Coarse-to-fine starts: prolongation, Tutte re-embedding, the whole hierarchy."""
import numpy as np
import pytest

from conftest import HUMAN, data_mesh, icosphere
from meshlab_arap_sphere.core import faces
from meshlab_arap_sphere.errors import HierarchyError
from meshlab_arap_sphere.core import hierarchy as H
from meshlab_arap_sphere.core import reembed
from meshlab_arap_sphere import parametrize
from meshlab_arap_sphere.core.start import hierarchy_levels
from meshlab_arap_sphere.core.arap import ArapSphereSolver
from meshlab_arap_sphere.core.initial import initial_map


def _unit(U):
    return U / np.linalg.norm(U, axis=1)[:, None]


def test_level_sizes_are_geometric_and_refuse_tiny_meshes():
    assert H.level_sizes(30000, 2) == [3000, 30000]
    sizes = H.level_sizes(300000, 3)
    assert sizes[0] == 3000 and sizes[-1] == 300000
    assert sizes[1] == pytest.approx(30000, rel=1e-3)        # same ratio per level
    assert H.level_sizes(2000, 2) == [1000, 2000]             # each level at least halves
    with pytest.raises(HierarchyError, match="too few"):
        H.level_sizes(150, 2)
    with pytest.raises(ValueError):
        H.level_sizes(10000, 1)


def test_hierarchy_setting_parsing():
    assert hierarchy_levels("off", 10 ** 6) == 1
    assert hierarchy_levels("auto", 4000) == 1
    assert hierarchy_levels("auto", 8000) == 2
    assert hierarchy_levels("auto", 30000) == 2
    assert hierarchy_levels("auto", 120000) == 2
    assert hierarchy_levels("auto", 480000) == 1
    assert hierarchy_levels(3, 10) == 3
    for bad in ("two", 0, -1, "2.5"):
        with pytest.raises(ValueError):
            hierarchy_levels(bad, 1000)


def test_closest_points_match_brute_force():
    V, F = icosphere(2)
    rng = np.random.default_rng(1)
    P = rng.normal(size=(300, 3)) * 0.7
    face, bary = H.closest_points_on_mesh(V, F, P, k=len(F))     # all faces: exact
    Q = np.einsum("pi,pid->pd", bary, V[F[face]])
    assert np.all(bary >= -1e-12) and np.allclose(bary.sum(axis=1), 1.0)
    # brute force: the closest point of every face
    best = np.full(len(P), np.inf)
    for f in range(len(F)):
        b, d = H._closest_point_barycentrics(P, *(np.repeat(V[F[f, i]][None], len(P), 0)
                                                  for i in range(3)))
        best = np.minimum(best, d)
    assert np.allclose(np.sum((P - Q) ** 2, axis=1), best, atol=1e-12)
    # points on the surface are their own closest points
    on = np.einsum("pi,pid->pd", rng.dirichlet([1, 1, 1], size=50), V[F[:50]])
    face, bary = H.closest_points_on_mesh(V, F, on)
    assert np.allclose(np.einsum("pi,pid->pd", bary, V[F[face]]), on, atol=1e-12)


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


def test_crushed_share_tells_crushed_starts(load_shared):
    V, F = icosphere(3)
    assert H.crushed_share(V, F, V) == 0.0
    V, F = load_shared("spot.obj")
    U, _ = initial_map(V, F, "conformal")
    assert H.crushed_share(V, F, U) > H.DEFAULT_AUTO_CRUSHED     # the ears: 0.04 measured


def test_hierarchy_start_is_certified_and_as_good(load_shared):
    """Two levels on a crushed start: certified, within 2 % of the single-level rigidity."""
    V, F = load_shared("spot.obj")
    single = parametrize(V, F, hierarchy="off")
    two = parametrize(V, F, hierarchy=2)
    assert "hierarchy" in two.init and "hierarchy_fallback" not in two.init
    levels = two.init["hierarchy"]["levels"]
    assert [level["vertices"] for level in levels] == [len(V) // 2, len(V)]
    assert two.certificate["certified"]
    assert two.metrics["D_rigidity"] <= 1.02 * single.metrics["D_rigidity"]
    assert two.iterations < single.iterations


def test_hierarchy_failure_falls_back_and_says_why(load_shared, monkeypatch):
    V, F = load_shared("spot.obj")

    def broken(*_args, **_kwargs):
        raise HierarchyError("the decimated mesh is not valid: test")

    monkeypatch.setattr(H, "coarse_mesh", broken)
    sphere = parametrize(V, F, hierarchy=2)
    assert sphere.certificate["certified"]
    assert "not valid: test" in sphere.init["hierarchy_fallback"]
    assert "hierarchy" not in sphere.init


def test_auto_skips_the_hierarchy_when_the_start_does_not_crush(monkeypatch):
    monkeypatch.setattr("meshlab_arap_sphere.core.start.DEFAULT_AUTO_VERTICES", 100)
    V, F = icosphere(4)
    V = V * np.array([1.3, 1.0, 0.8])
    sphere = parametrize(V, F, hierarchy="auto")
    assert "crushes 0.0000" in sphere.init["hierarchy_skipped"]


@pytest.mark.slow
def test_bunny_hierarchy_within_two_percent_and_faster(load_shared):
    V, F = load_shared("bunny_hr.obj")
    single = parametrize(V, F, hierarchy="off")
    auto = parametrize(V, F)                          # 30k vertices, crushed ears: 2 levels
    assert "hierarchy" in auto.init
    assert auto.certificate["certified"]
    assert auto.metrics["D_rigidity"] <= 1.02 * single.metrics["D_rigidity"]
    assert auto.iterations < single.iterations / 2


def _flat_subdivided_cube(levels):
    V = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    for _ in range(levels):                       # midpoint subdivision, no smoothing
        edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(edges, axis=0, return_inverse=True)
        m = inv.reshape(3, -1).T + len(V)
        V = np.vstack([V, V[uniq].mean(axis=1)])
        a, b, c = F.T
        ab, bc, ca = m.T
        F = np.vstack([np.c_[a, ab, ca], np.c_[b, bc, ab], np.c_[c, ca, bc], np.c_[ab, bc, ca]])
    return V, F


def test_coarse_mesh_is_always_a_valid_mesh():
    """Flat regions in the decimation are retried, never returned."""
    from meshlab_arap_sphere.core.validation import check_mesh

    V, F = _flat_subdivided_cube(4)
    from meshlab_arap_sphere.core.validation import orient_outward
    F, _ = orient_outward(V, F)
    with pytest.raises(HierarchyError, match="zero area"):
        H.coarse_mesh(V, F, 100, retries=0)     # collinear vertices on a flat side
    Vc, Fc = H.coarse_mesh(V, F, 100)
    check_mesh(Vc, Fc)


@pytest.mark.parametrize("name, target", [(HUMAN, 1000), ("bimba.obj", 3000)])
def test_coarse_mesh_retries_a_pinched_decimation(load_shared, name, target):
    """The first decimation pinches edges (shared by more than 2 faces); the retries give a valid mesh."""
    from meshlab_arap_sphere.core.validation import check_mesh
    from meshlab_arap_sphere.mesh.io import load_mesh

    V, F = load_mesh(data_mesh(name)) if name == HUMAN else load_shared(name)
    with pytest.raises(HierarchyError, match="not valid: .*shared by more than 2 faces"):
        H.coarse_mesh(V, F, target, retries=0)
    Vc, Fc = H.coarse_mesh(V, F, target)
    check_mesh(Vc, Fc)
    assert target <= len(Vc) < len(V)
