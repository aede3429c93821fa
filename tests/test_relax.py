"""Re-placing the needles of a coarse-to-fine start (core/start_map/relax.py)."""
import numpy as np
import pytest

from meshlab_arap_sphere.core.geometry.faces import folded_faces
from meshlab_arap_sphere.core.products.resample import icosphere
from meshlab_arap_sphere.core.start_map import progressive
from meshlab_arap_sphere.core.compiled import jit
from meshlab_arap_sphere.core.start_map.relax import (NEEDLE_ANGLE_DEGREES, _corner_angles,
                                                      needle_faces, relax_needles)


def _smallest_angle_degrees(U, F):
    return np.degrees(_corner_angles(U, F).min())


def _pinched(level=3, vertex=0, toward=0.97):
    """An icosphere and its own map with one vertex pushed most of the way to a neighbour:
    still certified, with needles around it."""
    V, F = icosphere(level)
    U = V.copy()
    neighbour = F[np.flatnonzero((F == vertex).any(axis=1))[0]]
    neighbour = neighbour[neighbour != vertex][0]
    moved = (1 - toward) * U[vertex] + toward * U[neighbour]
    U[vertex] = moved / np.linalg.norm(moved)
    return V, F, U, vertex


def test_a_pinched_vertex_goes_back_to_its_place():
    V, F, U, vertex = _pinched()
    assert not folded_faces(U, F).any() and _smallest_angle_degrees(U, F) < NEEDLE_ANGLE_DEGREES
    relaxed, moved = relax_needles(U, V, F)
    assert moved > 0 and not folded_faces(relaxed, F).any()
    assert np.allclose(np.linalg.norm(relaxed, axis=1), 1.0)
    assert np.linalg.norm(relaxed[vertex] - V[vertex]) < 0.1 * np.linalg.norm(U[vertex] - V[vertex])
    assert _smallest_angle_degrees(relaxed, F) > 20.0
    # only the needles' vertices and their neighbours move
    near = np.zeros(len(V), dtype=bool)
    needles = _corner_angles(U, F).min(axis=1) < np.radians(NEEDLE_ANGLE_DEGREES)
    near[F[needles].ravel()] = True
    near[F[near[F].any(axis=1)].ravel()] = True
    assert np.array_equal(relaxed[~near], U[~near])


@pytest.mark.parametrize("level", [3, 4])
def test_the_compiled_needle_test_finds_numpys_needles(level):
    """The needle test in one compiled pass (kernels_measures) marks numpy's faces, on an
    icosphere under and over the size the compiled kernels start at."""
    _, F, U, _ = _pinched(level)
    limit = np.radians(NEEDLE_ANGLE_DEGREES)
    expected = _corner_angles(U, F).min(axis=1) < limit
    with jit.forced():
        if jit.compiled_module("kernels_measures", len(F)) is None:
            pytest.skip("numba not installed")
        found = needle_faces(U, F, limit)
        from meshlab_arap_sphere.core.compiled import kernels_measures
        smallest = kernels_measures.smallest_corner_angles(U, F)
    assert expected.sum() > 0 and np.array_equal(found, expected)
    np.testing.assert_allclose(smallest, _corner_angles(U, F).min(axis=1), rtol=1e-13, atol=1e-15)


def test_a_map_without_needles_is_returned_as_it_is():
    V, F = icosphere(3)
    U, moved = relax_needles(V, 2.0 * V, F)
    assert moved == 0 and U is V


def test_a_move_that_would_fold_goes_back():
    """With the surface's weights asking for a place across the ring (a mirrored surface),
    nothing may fold: the sweeps keep only what stays certified."""
    V, F, U, vertex = _pinched()
    mirrored = V.copy()
    mirrored[:, 0] *= -1.0                      # the surface's weights of another vertex order
    relaxed, _ = relax_needles(U, mirrored, F)
    assert not folded_faces(relaxed, F).any()


@pytest.fixture(scope="module")
def thin_ellipsoid():
    V, F = icosphere(4)
    return V * np.array([1.0, 1.0, 10.0]), F


def test_the_start_of_a_thin_shape_is_relaxed_and_maps_no_worse(thin_ellipsoid, monkeypatch):
    from meshlab_arap_sphere import parametrize

    V, F = thin_ellipsoid
    relaxed = parametrize(V, F, init="progressive")
    assert relaxed.certificate["certified"] and relaxed.init["relaxed"] > 0
    monkeypatch.setattr(progressive, "relax_needles", lambda U, V, F: (U, 0))
    plain = parametrize(V, F, init="progressive")
    assert plain.init["relaxed"] == 0
    assert relaxed.metrics["D_rigidity"] <= 1.03 * plain.metrics["D_rigidity"]


def _numpy_only(monkeypatch):
    real = jit.compiled_module
    monkeypatch.setattr(jit, "compiled_module",
                        lambda name, n, use_kernels=None: None if name == "kernels_faces"
                        else real(name, n, use_kernels))


@pytest.mark.parametrize("spread", [0.05, 0.3])
def test_the_compiled_sweep_sends_back_numpys_vertices_bit_for_bit(monkeypatch, spread):
    """A sweep whose targets fold many faces (random neighbours' weights): the compiled
    rounds of sending back (kernels_faces.revert_folds) keep numpy's vertices, to the bit."""
    from meshlab_arap_sphere.core.start_map import relax

    V, F = icosphere(4)
    rng = np.random.default_rng(7)
    n = len(V)                                  # the icosphere is its own certified map
    cols = rng.integers(0, n, size=(n, 3))
    W = (np.r_[np.repeat(np.arange(n), 3), np.arange(n)], np.r_[cols.ravel(), np.arange(n)],
         np.r_[rng.random(3 * n), np.full(n, 1.0 / spread)])      # (rows, cols, weights)
    active = rng.random(n) < 0.5
    with jit.forced():
        if jit.compiled_module("kernels_faces", len(F)) is None:
            pytest.skip("numba not installed")
        compiled = relax._sweep(V, W, F, active)
        _numpy_only(monkeypatch)
        plain = relax._sweep(V, W, F, active)
    assert not folded_faces(compiled, F).any()
    assert np.array_equal(compiled, plain)
    kept = np.all(compiled == V, axis=1)
    assert np.any(~kept) and np.any(kept[active])         # moved, and some sent back


def test_the_compiled_relaxation_of_a_thin_shape_is_numpys_bit_for_bit(thin_ellipsoid,
                                                                        monkeypatch):
    V, F = thin_ellipsoid
    calls = []
    real = progressive.relax_needles
    monkeypatch.setattr(progressive, "relax_needles",
                        lambda U, V, F: calls.append((U.copy(), V, F)) or real(U, V, F))
    with jit.forced():
        if jit.compiled_module("kernels_faces", len(F)) is None:
            pytest.skip("numba not installed")
        from meshlab_arap_sphere import parametrize
        parametrize(V, F, init="progressive", max_iterations=1)
        U, Vs, Fs = calls[0]
        compiled, moved = real(U, Vs, Fs)
        _numpy_only(monkeypatch)
        plain, plain_moved = real(U, Vs, Fs)
    assert moved > 0 and moved == plain_moved and np.array_equal(compiled, plain)


@pytest.mark.parametrize("share", [1.0, 0.3])
def test_the_mean_value_rows_are_scipys_row_normalised_product_bit_for_bit(share):
    """The sweeps' weights (numpy, no scipy.sparse on the mapping path) give the bits of
    scipy's diags(1 / W.sum(axis=1)) @ W @ U, which they replaced, on all or part of a
    mesh's faces (rows of vertices with only some of their faces, rows with none)."""
    import scipy.sparse as sp
    from meshlab_arap_sphere.core.start_map.relax import (_surface_mean_value_rows,
                                                          _weighted_rows)

    V, F = icosphere(3)
    rng = np.random.default_rng(3)
    V = V * rng.uniform(0.5, 2.0, size=3) + 0.01 * rng.normal(size=V.shape)
    n = len(V)
    faces = np.flatnonzero(rng.random(len(F)) < share)
    W = _surface_mean_value_rows(V, F, faces, n)
    Fs = F[faces]
    half_tan = np.tan(0.5 * _corner_angles(V, Fs))
    rows, cols, weights = [], [], []
    for k in range(3):
        for other in (Fs[:, (k + 1) % 3], Fs[:, (k + 2) % 3]):
            rows.append(Fs[:, k])
            cols.append(other)
            weights.append(half_tan[:, k] / np.linalg.norm(V[other] - V[Fs[:, k]], axis=1))
    S = sp.csr_matrix((np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(n, n))
    total = np.asarray(S.sum(axis=1)).ravel()
    S = sp.diags(np.where(total > 0, 1.0 / np.where(total > 0, total, 1.0), 0.0)) @ S
    U = rng.normal(size=(n, 3))
    assert np.array_equal(_weighted_rows(W, U), S @ U)
    assert len(W[0]) == S.nnz and (share == 1.0) == bool(np.all(total > 0))
