"""Initial sphere maps: validity, balancing and the Tutte fallback."""
import numpy as np
import pytest

from conftest import LARGE_CLEAN, MEDIUM_CLEAN, SMALL_CLEAN, icosphere
from meshlab_arap_sphere.core import faces, initial, metrics
from meshlab_arap_sphere.errors import InitialMapError
from test_metrics import load_clean

BUILDERS = {"tutte": initial.tutte_map, "conformal": initial.conformal_map,
            "harmonic": initial.harmonic_map}


def assert_valid_sphere_map(V, F, U):
    assert U.shape == V.shape and U.dtype == np.float64
    assert np.all(np.isfinite(U))
    assert np.abs(np.linalg.norm(U, axis=1) - 1.0).max() < 1e-12
    cert = metrics.certify(U, F)
    assert cert.flipped == 0, cert.reasons
    assert cert.degenerate == 0, cert.reasons
    assert cert.degree == pytest.approx(1.0, abs=1e-9)
    assert cert.certified, cert.reasons
    weights = initial.vertex_area_weights(V, F)
    assert np.linalg.norm(weights @ U) < 1e-6  # Möbius balanced


@pytest.fixture(scope="module")
def small_meshes():
    """The icosphere and the small clean meshes (from ../shared, else the shipped copies)."""
    meshes = {"icosphere": icosphere(3)}
    for name in SMALL_CLEAN:
        meshes[name] = load_clean(name)
    return meshes


def chord_area(U, F):
    """Area of the flat triangles spanned by the map's vertices: the polyhedron inscribed in the sphere."""
    normals = np.cross(U[F[:, 1]] - U[F[:, 0]], U[F[:, 2]] - U[F[:, 0]])
    return 0.5 * float(np.linalg.norm(normals, axis=1).sum())


@pytest.mark.parametrize("method", list(BUILDERS))
def test_method_gives_certified_balanced_map(small_meshes, method):
    for V, F in small_meshes.values():
        assert_valid_sphere_map(V, F, BUILDERS[method](V, F))


def test_icosphere_maps_close_to_identity_up_to_rotation():
    V, F = icosphere(3)
    for method in ("conformal", "harmonic"):
        U = BUILDERS[method](V, F)
        # a balanced conformal map of the round sphere is a rotation: rigid
        assert metrics.distortion_metrics(V, F, U)["D_rigidity"] < 0.02, method


@pytest.mark.parametrize("name", ["icosphere", "spot.obj"])
def test_harmonic_energy_decreases_from_start(small_meshes, name):
    V, F = small_meshes[name]
    start = initial.tutte_map(V, F)
    U, history = initial.harmonic_map(V, F, start=start, return_history=True)
    L = initial.cotan_laplacian(V, F)
    assert history[0] == pytest.approx(initial.harmonic_energy(L, start), rel=1e-12)   # the start's
    assert len(history) > 1
    assert all(b < a for a, b in zip(history, history[1:]))
    assert history[-1] < 0.99 * history[0]
    # The Dirichlet energy of a piecewise-linear map is >= the area of its image, here the chord
    # triangles of the map (on each face (s1^2 + s2^2) / 2 >= s1 s2): a polyhedron inscribed in the
    # unit sphere, whose area is below the sphere's 4 pi (that bound holds for smooth maps only).
    area = chord_area(U, F)
    assert area < 4 * np.pi
    assert initial.harmonic_energy(L, U) >= area * (1 - 1e-12)
    assert history[-1] >= area * (1 - 1e-12)        # the clamped Laplacian's energy is larger still
    if name == "icosphere":
        # the identity is conformal on every face, so its energy is its chord area exactly; the
        # flow from the Tutte start ends as low (at a rotation of it, up to rounding)
        assert initial.harmonic_energy(L, V) == pytest.approx(chord_area(V, F), rel=1e-12)
        assert history[-1] <= initial.harmonic_energy(L, V) * (1 + 1e-4)
    assert_valid_sphere_map(V, F, U)


def test_mobius_balance_centres_without_flipping():
    V, F = icosphere(3)
    skewed = initial._mobius_automorphism(V, np.array([0.1, -0.2, 0.85]))
    weights = initial.vertex_area_weights(V, F)
    assert np.linalg.norm(weights @ skewed) > 0.5
    balanced = initial.mobius_balance(skewed, F, weights)
    assert np.linalg.norm(weights @ balanced) < 1e-9
    assert not np.any(faces.flipped_faces(balanced, F))
    assert np.abs(np.linalg.norm(balanced, axis=1) - 1).max() < 1e-12
    # undoing a Möbius skew of the round sphere gives back a rotation of it
    assert metrics.distortion_metrics(V, F, balanced)["D_rigidity"] < 1e-8


def test_compiled_mobius_step_is_numpys_bit_for_bit():
    """The balancing's compiled automorphism (:mod:`.kernels_faces`) is the numpy one, exactly,
    so a start map is the same whichever path makes it; and balancing ends at the same map."""
    from meshlab_arap_sphere.core.compiled import jit

    V, F = icosphere(3)                     # under jit.COMPILED_MIN_FACES: numpy unless forced
    assert not jit.compiled_for(len(F))
    U = initial._mobius_automorphism(V, np.array([0.3, -0.1, 0.5]), len(F))
    rng = np.random.default_rng(3)
    balls = rng.normal(size=(20, 3)) * rng.uniform(1e-6, 0.3, size=(20, 1))
    expected = [initial._mobius_automorphism(U, c, len(F)) for c in balls]
    expected_balanced = initial.mobius_balance(U, F)
    with jit.forced():
        if jit.compiled_module("kernels_faces", len(F)) is None:
            pytest.skip("numba not installed")
        for c, numpy_image in zip(balls, expected):
            assert np.array_equal(initial._mobius_automorphism(U, c, len(F)), numpy_image)
        assert np.array_equal(initial.mobius_balance(U, F), expected_balanced)


def test_laplacians_are_symmetric_with_zero_row_sums():
    V, F = icosphere(2)
    for L in (initial.cotan_laplacian(V, F), initial.uniform_laplacian(F, len(V))):
        L = L.to_scipy()
        assert abs(L - L.T).max() < 1e-12
        assert np.abs(np.asarray(L.sum(axis=1))).max() < 1e-12
    # Dirichlet energy of the identity of the unit sphere ~ its area 4 pi
    assert initial.harmonic_energy(initial.cotan_laplacian(V, F), V) == pytest.approx(4 * np.pi, rel=0.05)


def _flipped_version(V, F):
    U = initial.tutte_map(V, F)
    i = F[0, 0]
    j = F[0, 1]
    moved = 2.0 * U[j] - U[i]
    U[i] = moved / np.linalg.norm(moved)
    assert np.any(faces.flipped_faces(U, F))
    return U


def test_initial_map_without_fallback():
    V, F = icosphere(3)
    U, info = initial.initial_map(V, F, "conformal")
    assert info["requested"] == info["used"] == "conformal"
    assert info["fallback_reason"] is None and info["flipped_before_fallback"] == 0
    assert info["seconds"] >= 0
    assert_valid_sphere_map(V, F, U)


def test_initial_map_falls_back_to_tutte(monkeypatch):
    V, F = icosphere(3)
    monkeypatch.setattr(initial, "conformal_map", lambda V, F: _flipped_version(V, F))
    U, info = initial.initial_map(V, F, "conformal")
    assert info["requested"] == "conformal" and info["used"] == "tutte"
    assert info["flipped_before_fallback"] > 0
    assert "flipped" in info["fallback_reason"] and "Tutte" in info["fallback_reason"]
    assert_valid_sphere_map(V, F, U)


def test_initial_map_raises_when_tutte_fails_too(monkeypatch):
    V, F = icosphere(2)
    bad = _flipped_version(V, F)
    monkeypatch.setattr(initial, "harmonic_map", lambda V, F: bad)
    monkeypatch.setattr(initial, "tutte_map", lambda V, F: bad)
    with pytest.raises(InitialMapError, match="flipped"):
        initial.initial_map(V, F, "harmonic")
    with pytest.raises(InitialMapError, match="Tutte"):
        initial.initial_map(V, F, "tutte")


def test_unknown_method():
    V, F = icosphere(1)
    with pytest.raises(ValueError, match="unknown initial map"):
        initial.initial_map(V, F, "spectral")


@pytest.mark.slow
@pytest.mark.parametrize("name", MEDIUM_CLEAN + LARGE_CLEAN)
def test_initial_maps_on_all_clean_meshes(name):
    V, F = load_clean(name)
    assert_valid_sphere_map(V, F, initial.tutte_map(V, F))
    for method in ("conformal", "harmonic"):
        U, info = initial.initial_map(V, F, method)
        assert_valid_sphere_map(V, F, U)
        if info["used"] != method:
            assert info["flipped_before_fallback"] > 0 and info["fallback_reason"]


@pytest.mark.parametrize("name, n_vertices, rigidity_bar", [
    ("fandisk.off", 606, 0.1426),          # the paper's size; its Table 3 gives D_rigidity 0.1426
    ("spot.obj", 800, None)])              # spot at 801 vertices: 4 conformal, 1 Tutte flip
def test_folded_tutte_fallback_is_re_embedded(load_shared, monkeypatch, name, n_vertices,
                                             rigidity_bar):
    """Decimated (fast-simplification) until the conformal and Tutte maps both flip slivers;
    the re-embedding repairs the Tutte map the fallback built (not a second one)."""
    import fast_simplification

    from meshlab_arap_sphere import parametrize
    from meshlab_arap_sphere.core import start
    from meshlab_arap_sphere.core.start import start_map
    from meshlab_arap_sphere.core.metrics import certify

    V, F = load_shared(name)
    Vd, Fd = fast_simplification.simplify(V.astype(np.float32), F.astype(np.int32),
                                          target_reduction=1 - n_vertices / len(V))
    Vd, Fd = np.asarray(Vd, np.float64), np.asarray(Fd, np.int64)
    with pytest.raises(InitialMapError, match="Tutte fallback has"):
        initial.initial_map(Vd, Fd, "conformal")
    built, tutte = [], initial.tutte_map
    counted = lambda *a, **k: built.append(1) or tutte(*a, **k)       # noqa: E731
    monkeypatch.setattr(initial, "tutte_map", counted)
    monkeypatch.setattr(start, "tutte_map", counted, raising=False)   # were start to build one
    U0, info = start_map(Vd, Fd, "conformal")
    monkeypatch.undo()
    assert len(built) == 1
    assert info["used"] == "tutte" and "re-embedded" in info["fallback_reason"]
    assert certify(U0, Fd).certified
    sphere = parametrize(Vd, Fd)
    assert sphere.certificate["certified"]
    if rigidity_bar is not None:
        assert sphere.metrics["D_rigidity"] <= rigidity_bar
