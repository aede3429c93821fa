"""Distortion measures and certificate: agreement with the independent checker."""
import importlib.util

import numpy as np
import pytest

from conftest import (HUMAN, LARGE_CLEAN, MEDIUM_CLEAN, REFERENCE_CHECKER, SMALL_CLEAN, SPHERE_EVAL,
                      data_mesh, icosphere, reference_evaluate, shared_mesh)
from meshlab_arap_sphere.core import faces, metrics
from meshlab_arap_sphere.core.initial import conformal_map, tutte_map

METRIC_KEYS = ["D_area", "D_angle", "D_rigidity", "D_rigidity_worst", "collapse_share",
               "area_ratio_min", "radius"]
INWARD_ORIENTED = {"moai.obj"}


def _sphere_eval_module():
    spec = importlib.util.spec_from_file_location("sphere_eval", SPHERE_EVAL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def checker():
    """The independent checker: ../shared/tools/sphere_eval.py, else conftest's reference_evaluate."""
    return _sphere_eval_module() if SPHERE_EVAL.exists() else REFERENCE_CHECKER


def load_clean(name):
    path = data_mesh(name) if name == HUMAN else shared_mesh(name)
    try:
        from meshlab_arap_sphere.mesh.io import load_mesh
        V, F = load_mesh(str(path))
    except ImportError:
        import pymeshlab
        ms = pymeshlab.MeshSet()
        ms.load_new_mesh(str(path))
        mesh = ms.current_mesh()
        V = np.asarray(mesh.vertex_matrix(), np.float64)
        F = np.asarray(mesh.face_matrix(), np.int64)
    if name in INWARD_ORIENTED:
        F = F[:, [0, 2, 1]]
    return V, F


def radial_map(V, radius=1.0):
    """Central projection of the centred mesh: cheap, usually has flipped faces."""
    P = V - V.mean(axis=0)
    return radius * P / np.linalg.norm(P, axis=1)[:, None]


def assert_close(ours, theirs, rel=1e-6):
    for key in METRIC_KEYS:
        assert ours[key] == pytest.approx(theirs[key], rel=rel, abs=1e-12), key


def check_against_checker(checker, V, F, U):
    reference = checker.evaluate(V, F, U)
    assert_close(metrics.distortion_metrics(V, F, U, area_matched=True), reference["area_matched"])
    assert_close(metrics.distortion_metrics(V, F, U, area_matched=False), reference["raw"])
    cert = metrics.certify(U, F)
    assert cert.flipped == reference["flipped"]
    assert cert.degenerate == reference["degenerate"]
    assert cert.degree == pytest.approx(reference["degree"], abs=1e-9)
    assert cert.radius_rel_spread == pytest.approx(reference["radius_rel_spread"], rel=1e-9, abs=1e-15)
    report = metrics.map_report(V, F, U)
    assert report["radius_mean"] == pytest.approx(reference["radius_mean"], rel=1e-12)
    assert_close(report["raw"], reference["raw"])
    return reference


@pytest.mark.parametrize("name", SMALL_CLEAN + [HUMAN])
def test_agrees_with_checker_small(checker, name):
    V, F = load_clean(name)
    for U in (conformal_map(V, F), 2.5 * tutte_map(V, F), radial_map(V, 0.3)):
        check_against_checker(checker, V, F, U)


def test_radial_map_exercises_flipped_faces(checker):
    V, F = load_clean("spot.obj")
    reference = check_against_checker(checker, V, F, radial_map(V))
    assert reference["flipped"] > 0  # the signed-s2 branch is really compared


def test_reference_checker_agrees_with_sphere_eval():
    """Extra, with ../shared: the fallback checker gives sphere_eval.py's figures (so the tests
    without ../shared check the maps as strictly)."""
    if not SPHERE_EVAL.exists():
        pytest.skip(f"{SPHERE_EVAL} not available")
    theirs = _sphere_eval_module()
    for name in SMALL_CLEAN + [HUMAN]:
        V, F = load_clean(name)
        U_bad = radial_map(V, 0.3)
        a, b, c = F[0]
        U_bad[c] = 0.5 * (U_bad[a] + U_bad[b])              # a degenerate (flat) face too
        for U in (conformal_map(V, F), 2.5 * tutte_map(V, F), U_bad):
            ref, ours = theirs.evaluate(V, F, U), reference_evaluate(V, F, U)
            for key in ("vertices", "faces", "flipped", "degenerate"):
                assert ours[key] == ref[key], (name, key)
            for key in ("degree", "radius_mean", "radius_rel_spread"):
                assert ours[key] == pytest.approx(ref[key], rel=1e-9, abs=1e-12), (name, key)
            for kind in ("raw", "area_matched"):
                assert ours[kind].keys() == ref[kind].keys()
                assert_close(ours[kind], ref[kind], rel=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("name", MEDIUM_CLEAN + LARGE_CLEAN)
def test_agrees_with_checker_all(checker, name):
    V, F = load_clean(name)
    for U in (conformal_map(V, F), radial_map(V, 7.0)):
        check_against_checker(checker, V, F, U)


def test_identity_map_of_icosphere():
    V, F = icosphere(3)
    report = metrics.map_report(V, F, V)
    assert report["D_rigidity"] < 1e-20
    assert report["D_area"] == pytest.approx(2.0, abs=1e-12)
    assert report["D_angle"] == pytest.approx(2.0, abs=1e-12)
    assert report["certified"] and report["reasons"] == []
    assert report["degree"] == pytest.approx(1.0, abs=1e-12)
    assert report["flipped"] == 0 and report["degenerate"] == 0
    assert np.nanmax(metrics.per_face_rigidity(V, F, V)) < 1e-20


def test_vertex_moved_across_its_neighbour_is_not_certified():
    V, F = icosphere(3)
    U = V.copy()
    i = 40
    j = F[np.flatnonzero((F == i).any(axis=1))[0]]
    j = j[j != i][0]
    moved = 2.0 * U[j] - U[i]  # reflect vertex i through its neighbour j
    U[i] = moved / np.linalg.norm(moved)
    cert = metrics.certify(U, F)
    assert not cert.certified
    assert cert.flipped > 0
    assert any("flipped" in r for r in cert.reasons)
    assert np.sum(faces.flipped_faces(U, F)) == cert.flipped
    assert cert.degree == pytest.approx(1.0, abs=1e-9)  # still a degree-one covering
    s1, s2, _ = metrics.per_face_singular_values(V, F, U)
    assert np.all(s2[faces.flipped_faces(U, F)] < 0)


def _rotation_taking_to_north(d):
    d = d / np.linalg.norm(d)
    axis = np.cross(d, [0.0, 0.0, 1.0])
    s, c = np.linalg.norm(axis), d[2]
    k = axis / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K


def test_degree_of_double_cover_is_two():
    V, F = icosphere(3)
    V = V @ _rotation_taking_to_north(V[0]).T  # branch points at vertices 0 and its antipode
    theta = np.arccos(np.clip(V[:, 2], -1, 1))
    phi = np.arctan2(V[:, 1], V[:, 0])
    U = np.c_[np.sin(theta) * np.cos(2 * phi), np.sin(theta) * np.sin(2 * phi), np.cos(theta)]
    assert metrics.map_degree(U, F) == pytest.approx(2.0, abs=1e-9)
    cert = metrics.certify(U, F)
    assert not cert.certified
    assert any("degree" in r for r in cert.reasons)


def test_off_centre_sphere_is_not_certified():
    V, F = icosphere(2)
    cert = metrics.certify(V + [0.1, 0.0, 0.0], F)
    assert not cert.certified
    assert any("centre" in r for r in cert.reasons)
    assert metrics.certify(3.0 * V, F).certified


def test_degenerate_face_is_reported():
    V, F = icosphere(2)
    U = V.copy()
    a, b, c = F[0]
    U[c] = U[a]  # collapse face 0 (and its neighbours across edge ca)
    mask = faces.degenerate_faces(U, F)
    assert mask[0]
    cert = metrics.certify(U, F)
    assert not cert.certified and cert.degenerate == int(mask.sum())
    assert any("degenerate" in r for r in cert.reasons)


def _bad_maps():
    """(name, U, F): certified, a vertex across its neighbour, a double cover, collapsed faces."""
    V, F = icosphere(3)
    across = V.copy()
    j = [k for k in F[np.flatnonzero((F == 40).any(axis=1))[0]] if k != 40][0]
    across[40] = (2.0 * V[j] - V[40]) / np.linalg.norm(2.0 * V[j] - V[40])
    W = V @ _rotation_taking_to_north(V[0]).T
    theta, phi = np.arccos(np.clip(W[:, 2], -1, 1)), np.arctan2(W[:, 1], W[:, 0])
    double = np.c_[np.sin(theta) * np.cos(2 * phi), np.sin(theta) * np.sin(2 * phi), np.cos(theta)]
    collapsed = V.copy()
    collapsed[F[0, 2]] = collapsed[F[0, 0]]
    return [("certified", V, F), ("across", across, F), ("double", double, F),
            ("collapsed", collapsed, F)]


@pytest.mark.parametrize("case", range(4))
def test_compiled_face_tests_count_as_numpy(case):
    """The certificate's one compiled pass (:mod:`.kernels_faces`) gives numpy's counts and degree."""
    from meshlab_arap_sphere.core.compiled import jit
    name, U, F = _bad_maps()[case]
    F = np.asarray(F)
    with jit.forced():
        if jit.compiled_module("kernels_faces", len(F)) is None:
            pytest.skip("numba not installed")
        compiled = metrics.certify(U, F)
        compiled_bad = faces.has_bad_faces(U, F)
        compiled_flipped = faces.flipped_count(U, F)
    expected = metrics.certify(U, F)
    assert compiled_flipped == faces.flipped_count(U, F) == expected.flipped
    assert (compiled.flipped, compiled.degenerate) == (expected.flipped, expected.degenerate)
    assert compiled.degree == pytest.approx(expected.degree, abs=1e-12)
    assert compiled.certified == expected.certified == (name == "certified")
    assert compiled_bad == bool(faces.bad_faces(U, F).any()) == (name in ("across", "collapsed"))


def _fish_maps():
    """The fish with a conformal map, a radial map (flipped faces) and one with a collapsed face."""
    V, F = load_clean("fish_low_resolution.obj")
    collapsed = conformal_map(V, F)
    a, b, c = F[0]
    collapsed[c] = 0.5 * (collapsed[a] + collapsed[b])
    return V, F, [conformal_map(V, F), radial_map(V, 0.3), collapsed]


@pytest.mark.parametrize("case", range(3))
def test_compiled_measures_give_numpy_figures(case):
    """The measures' compiled passes (:mod:`.kernels_measures`) give numpy's per-face values
    (the same bits for the areas and circumradii) and its sums to rounding."""
    from meshlab_arap_sphere.core.compiled import jit
    from meshlab_arap_sphere.core.geometry import topology
    V, F, maps = _fish_maps()
    U = maps[case]
    expected = (metrics.map_report(V, F, U), metrics.per_face_singular_values(V, F, U),
                faces.doubled_areas(U, F), faces.circumradii(V, F), topology.signed_volume(V, F))
    with jit.forced():
        if jit.compiled_module("kernels_measures", len(F)) is None:
            pytest.skip("numba not installed")
        found = (metrics.map_report(V, F, U), metrics.per_face_singular_values(V, F, U),
                 faces.doubled_areas(U, F), faces.circumradii(V, F), topology.signed_volume(V, F))
    report, singular, areas, circles, volume = found
    assert list(report) == list(expected[0]) and list(report["raw"]) == list(expected[0]["raw"])
    for kind in (None, "raw"):
        ours, theirs = (report, expected[0]) if kind is None else (report["raw"], expected[0]["raw"])
        for key in METRIC_KEYS + ["stretch_L2", "stretch_Linf"]:
            assert ours[key] == pytest.approx(theirs[key], rel=1e-12, abs=1e-15), (kind, key)
    for ours, theirs in zip(singular, expected[1]):
        np.testing.assert_allclose(ours, theirs, rtol=1e-12, atol=0)
    assert np.array_equal(areas, expected[2])
    assert all(np.array_equal(x, y) for x, y in zip(circles, expected[3]))
    assert volume == pytest.approx(expected[4], rel=1e-12)
    if case:
        assert expected[0]["flipped"] + expected[0]["degenerate"] > 0     # the bad branches ran


def test_metrics_invariant_under_similarity_of_mesh():
    V, F = load_clean("fish_low_resolution.obj")
    U = conformal_map(V, F)
    rng = np.random.default_rng(7)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    moved = 3.7 * V @ Q.T + rng.normal(size=3) * 10
    before = metrics.distortion_metrics(V, F, U)
    after = metrics.distortion_metrics(moved, F, U)
    # area-matched: invariant under rotation, translation, scale (the radius
    # is in unit-bounding-box units, which depend on the rotation)
    for key in METRIC_KEYS[:-1]:
        assert after[key] == pytest.approx(before[key], rel=1e-9), key
    # raw uses the bounding box: invariant under translation and axis permutations
    raw = metrics.distortion_metrics(V, F, U, area_matched=False)
    raw_moved = metrics.distortion_metrics(V[:, [2, 0, 1]] + [5.0, -2.0, 1.0], F, U[:, [2, 0, 1]],
                                           area_matched=False)
    for key in METRIC_KEYS:
        assert raw_moved[key] == pytest.approx(raw[key], rel=1e-9), key


def test_per_face_rigidity_averages_to_D_rigidity():
    V, F = load_clean("spot.obj")
    U = tutte_map(V, F)
    rigidity = metrics.per_face_rigidity(V, F, U)
    _, _, weights = metrics.per_face_singular_values(V, F, U)
    assert rigidity.shape == (len(F),)
    assert np.nansum(weights * rigidity) == pytest.approx(
        metrics.distortion_metrics(V, F, U)["D_rigidity"], rel=1e-12)


def test_face_orientation_is_determinant():
    V, F = icosphere(1)
    det = np.linalg.det(np.stack([V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]], axis=1))
    assert np.allclose(faces.face_orientation(V, F), det, atol=1e-15)
    assert np.all(det > 0)
    assert metrics.certify(V, F).as_dict()["certified"] is True
