"""Small meshes are mapped with numpy and a global start, without importing numba or scipy;
the numpy sparse helpers agree with scipy and with the compiled kernels."""
import subprocess
import sys

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components as scipy_components

from conftest import HUMAN, REPO, data_mesh, icosphere
from meshlab_arap_sphere.core import jit, kernels, polish, start
from meshlab_arap_sphere.core.parametrize import parametrize
from meshlab_arap_sphere.core.sparse import CsrMatrix, connected_components, csr_pattern
from meshlab_arap_sphere.mesh.io import load_mesh

FISH = REPO / "samples" / "fish.obj"


def test_the_size_decides_the_kernels_and_forced_overrides_it():
    small, large = jit.COMPILED_MIN_FACES - 1, jit.COMPILED_MIN_FACES
    if not jit.numba_installed():
        assert not jit.compiled_for(large)
        return
    assert not jit.compiled_for(small) and jit.compiled_for(large)
    with jit.forced():
        assert jit.compiled_for(small)
    assert not jit.compiled_for(small)
    assert start.auto_start(small) == start.SMALL_AUTO_START
    assert start.auto_start(large) == start.AUTO_START


_NO_HEAVY_IMPORTS = """
import sys
from meshlab_arap_sphere.cli.main import main
code = main(["run", {mesh!r}, "-o", {out!r}])
heavy = sorted({{m.split(".")[0] for m in sys.modules}} & {{"numba", "scipy", "pymeshlab"}})
print("heavy:", ",".join(heavy))
sys.exit(code)
"""


def test_a_small_mesh_is_mapped_without_numba_scipy_or_pymeshlab(tmp_path):
    """The whole run on the 1886-face fish (a plain OBJ) imports none of the three (0.45 s,
    0.25 s and 0.3-0.5 s a process) and still writes a certified map."""
    mesh, out = FISH, tmp_path / "fish_sphere.ply"
    code = _NO_HEAVY_IMPORTS.format(mesh=str(mesh), out=str(out))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "heavy: \n" in proc.stdout or proc.stdout.rstrip().endswith("heavy:")
    assert "certified" in proc.stdout
    V, F = load_mesh(mesh)
    U, F_out = load_mesh(out)
    assert np.array_equal(F_out, F) and len(U) == len(V)


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba not installed")
def test_numpy_and_compiled_paths_give_the_same_map_quality():
    """The fish from its Tutte start with numpy, and from the progressive start with the
    compiled kernels: both certified, the same measures to 1 %."""
    V, F = load_mesh(FISH)
    small = parametrize(V, F)
    with jit.forced():
        compiled = parametrize(V, F)
    assert small.init["used"] == start.SMALL_AUTO_START
    assert compiled.init["used"] == "progressive"
    for sphere in (small, compiled):
        assert sphere.certificate["certified"]
    a, b = small.metrics["D_rigidity"], compiled.metrics["D_rigidity"]
    assert a == pytest.approx(b, rel=1e-2)


def test_a_small_start_the_polish_cannot_use_falls_back_to_the_progressive_start(monkeypatch):
    """The shipped 4000-face woman's Tutte map has a triangle at 1e-11 of the largest (its legs
    crushed): mapped on the numpy path anyway, 'auto' takes the progressive start instead."""
    V, F = load_mesh(data_mesh(HUMAN))
    monkeypatch.setattr(jit, "COMPILED_MIN_FACES", 10 ** 9)
    sphere = parametrize(V, F)
    assert sphere.init["used"] == "progressive"
    assert "crushed" in sphere.init["fallback_reason"]
    assert sphere.certificate["certified"] and sphere.metrics["D_rigidity"] < 1.05


def test_a_polish_that_refuses_its_start_gets_a_second_start():
    """Asked for the Tutte start, whose crushed legs the polish cannot start from, the woman
    gets the progressive start's map, and the report says what happened to the first."""
    V, F = load_mesh(data_mesh(HUMAN))
    sphere = parametrize(V, F, init="tutte")
    assert sphere.init["used"] == "progressive"
    assert sphere.init["first_start"]["used"] == "tutte"
    assert sphere.init["first_start"]["stop_reason"] == polish.REFUSED_START
    assert sphere.certificate["certified"] and sphere.metrics["D_rigidity"] < 1.05


def _random_graph(rng, n, k):
    return rng.integers(0, n, k), rng.integers(0, n, k)


#: the numpy rounds (a graph of a small mesh) and the compiled union-find (of a large one)
COMPONENT_PATHS = [0, pytest.param(10 ** 6, marks=pytest.mark.skipif(
    not kernels.HAVE_NUMBA, reason="numba not installed"))]


@pytest.mark.parametrize("n_faces", COMPONENT_PATHS)
@pytest.mark.parametrize("seed", range(4))
def test_connected_components_match_scipy(seed, n_faces):
    rng = np.random.default_rng(seed)
    n = 2000
    tails, heads = _random_graph(rng, n, [300, 1500, 2500, 6000][seed])
    ours = connected_components(n, tails, heads, n_faces)
    graph = sp.coo_matrix((np.ones(len(tails)), (tails, heads)), shape=(n, n)).tocsr()
    theirs = scipy_components(graph, directed=False)
    assert ours[0] == theirs[0]
    assert np.array_equal(ours[1], theirs[1])


@pytest.mark.parametrize("n_faces", COMPONENT_PATHS)
def test_connected_components_of_a_long_path_and_of_nothing(n_faces):
    n = 5000
    order = np.random.default_rng(0).permutation(n)       # a path visiting nodes in random order
    count, labels = connected_components(n, order[:-1], order[1:], n_faces)
    assert count == 1 and not labels.any()
    count, labels = connected_components(3, np.zeros(0, np.int64), np.zeros(0, np.int64), n_faces)
    assert count == 3 and list(labels) == [0, 1, 2]


def _face_pattern_entries():
    V, F = icosphere(3)
    rows = np.repeat(F, 3, axis=1).reshape(-1)
    cols = np.tile(F, (1, 3)).reshape(-1)
    return len(V), rows, cols


def test_csr_matrix_products_and_triplets_match_scipy():
    n, rows, cols = _face_pattern_entries()
    values = np.random.default_rng(1).normal(size=len(rows))
    indices, indptr, slot = csr_pattern(rows, cols, n)
    K = CsrMatrix(np.bincount(slot, weights=values, minlength=len(indices)), indices, indptr)
    reference = sp.coo_matrix((values, (rows, cols)), shape=(n, n)).tocsr()
    X = np.random.default_rng(2).normal(size=(n, 3))
    assert np.allclose(K @ X, reference @ X, rtol=0, atol=1e-12)
    assert np.allclose(K @ X[:, 0], reference @ X[:, 0], rtol=0, atol=1e-12)
    assert abs(K.to_scipy() - reference).max() < 1e-12
    r, c, v = K.triplets()
    assert len(set(zip(r.tolist(), c.tolist()))) == len(r)       # no duplicates


def _bipyramid(sides):
    """A closed mesh whose two apexes have ``sides`` neighbours: (n, F)."""
    ring = np.arange(sides)
    nxt = (ring + 1) % sides
    top, bottom = sides, sides + 1
    F = np.r_[np.c_[ring, nxt, np.full(sides, top)], np.c_[nxt, ring, np.full(sides, bottom)]]
    return sides + 2, F


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba not installed")
@pytest.mark.parametrize("mesh", ["icosphere", "bipyramid"])
def test_the_compiled_pattern_and_product_equal_numpys(mesh):
    """K's pattern made from the faces (kernels_graph.face_pattern, rings past its first buffer
    at the bipyramid's apexes) is numpy's of the faces' 9 entries each, slot for slot."""
    from meshlab_arap_sphere.core.compiled import kernels_graph
    if mesh == "icosphere":
        V, F = icosphere(3)
        n = len(V)
    else:
        n, F = _bipyramid(40)
    rows, cols = np.repeat(F, 3, axis=1).reshape(-1), np.tile(F, (1, 3)).reshape(-1)
    ours = csr_pattern(rows, cols, n)
    compiled = kernels_graph.face_pattern(F, n)
    for a, b in zip(ours, compiled):
        assert np.array_equal(a, b)
    indices, indptr, _ = ours
    data = np.random.default_rng(3).normal(size=len(indices))
    X = np.random.default_rng(4).normal(size=(n, 3))
    assert np.allclose(kernels.csr_matmul(indptr, indices, data, X),
                       CsrMatrix(data, indices, indptr) @ X, rtol=0, atol=1e-12)


def test_the_start_option_help_states_the_threshold():
    """The option's help (command line, plugin) names the face count jit decides by."""
    from meshlab_arap_sphere.options import MappingOptions

    init = {spec.name: spec for spec in MappingOptions.specs()}["init"]
    assert f"{jit.COMPILED_MIN_FACES} faces" in init.help
