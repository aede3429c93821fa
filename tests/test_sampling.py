"""The sampling objective (issue 24): a sphere made for remeshing.

Runs on the shipped meshes (samples/fish.obj, tests/data/human_woman_2k.ply,
tests/data/cat_1500.ply), no ../shared needed.
"""
import numpy as np
import pytest

from meshlab_arap_sphere import MappingOptions, parametrize
from meshlab_arap_sphere.core.metrics import distortion_metrics
from meshlab_arap_sphere.core.polish import PolishObjective
from meshlab_arap_sphere.core.resample import icosphere, resample_through_sphere
from meshlab_arap_sphere.core.sampling import (face_curvature, polish_objective, sampling_density,
                                               sampling_metric)
from meshlab_arap_sphere.mesh.hausdorff import hausdorff_report
from meshlab_arap_sphere.mesh.io import load_mesh
from meshlab_arap_sphere.options import SAMPLING_AREA_WEIGHT, SAMPLING_STRETCH_WEIGHT

from conftest import DATA, REPO


def _rotation(seed):
    Q, R = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    Q *= np.sign(np.diag(R))
    return Q if np.linalg.det(Q) > 0 else -Q


def _unit(U):
    return U / np.linalg.norm(U, axis=1)[:, None]


@pytest.fixture(scope="module")
def human():
    return load_mesh(str(DATA / "human_woman_2k.ply"))


@pytest.fixture(scope="module")
def human_maps(human):
    V, F = human
    return {objective: parametrize(V, F, objective=objective)
            for objective in ("rigidity", "sampling")}


def test_density_is_even_on_a_sphere_and_follows_the_curvature():
    V, F = icosphere(4)
    density = sampling_density(V, F)
    assert np.all(density > 0)
    assert np.abs(density - 1).max() < 0.02            # one curvature everywhere
    # a flattened sphere: its rim curves far more than its faces
    flat = V * np.array([1.0, 1.0, 0.2])
    density = sampling_density(flat, F)
    area = 0.5 * np.linalg.norm(np.cross(flat[F[:, 1]] - flat[F[:, 0]],
                                         flat[F[:, 2]] - flat[F[:, 0]]), axis=1)
    assert np.dot(area, density) / area.sum() == pytest.approx(1.0, rel=1e-12)
    rim = np.abs(flat[F].mean(axis=1)[:, 2]) < 0.03
    assert density[rim].mean() > 1.5 * density[~rim].mean()


def _major_axis_3d(V, F, A):
    """Unit 3-D direction of each face's larger metric eigenvalue."""
    e1 = V[F[:, 1]] - V[F[:, 0]]
    n = np.cross(e1, V[F[:, 2]] - V[F[:, 0]])
    t1 = e1 / np.linalg.norm(e1, axis=1)[:, None]
    t2 = np.cross(n / np.linalg.norm(n, axis=1)[:, None], t1)
    angle = 0.5 * np.arctan2(2 * A[:, 1], A[:, 0] - A[:, 2])
    return np.cos(angle)[:, None] * t1 + np.sin(angle)[:, None] * t2


def test_metric_is_even_on_a_sphere_and_runs_around_a_thin_part():
    V, F = icosphere(4)
    A = sampling_metric(V, F)
    assert np.allclose(A[:, 0] * A[:, 2] - A[:, 1] ** 2, 1.0, atol=1e-12)    # unimodular
    assert np.abs(A - [1.0, 0.0, 1.0]).max() < 0.05                          # isotropic
    # a cigar: it curves around its long axis, hardly along it; the metric asks for samples
    # close together around it, so its larger eigenvalue lies across the axis
    cigar = V * np.array([4.0, 0.25, 0.25])
    A = sampling_metric(cigar, F)
    middle = np.abs(cigar[F].mean(axis=1)[:, 0]) < 2.0
    ratio = (A[:, 0] + A[:, 2] + np.hypot(A[:, 0] - A[:, 2], 2 * A[:, 1])) / 2
    assert np.median(ratio[middle] ** 2) > 4.0
    along = np.abs(_major_axis_3d(cigar, F, A)[middle, 0])
    assert np.median(along) < 0.1
    assert np.allclose(sampling_metric(cigar * 3.0 + 1.0, F), A, atol=1e-9)   # scale-free


def test_identity_metric_gives_the_isotropic_stretch(human_maps, human):
    V, F = human
    U = _unit(human_maps["rigidity"].U)
    density = sampling_density(V, F)
    plain = PolishObjective(V, F, 0.3, 1.4, 0.2, density=density, use_kernels=False)
    for use_kernels in (False, True):
        metric = PolishObjective(V, F, 0.3, 1.4, 0.2, density=density,
                                 metric=np.tile([1.0, 0.0, 1.0], (len(F), 1)),
                                 use_kernels=use_kernels)
        assert metric(U)[0] == pytest.approx(plain(U)[0], rel=1e-12)
        assert np.allclose(metric(U)[1], plain(U)[1], rtol=1e-9,
                           atol=1e-12 * np.abs(plain(U)[1]).max())


def test_face_curvature_of_a_sphere_is_its_inverse_radius():
    V, F = icosphere(5)
    curvature = face_curvature(2.0 * V, F)
    assert np.median(curvature) == pytest.approx(0.5, rel=0.02)


@pytest.mark.parametrize("use_kernels", [True, False])
def test_sampling_gradient_matches_central_differences(human_maps, human, use_kernels):
    V, F = human
    sphere = human_maps["rigidity"]
    objective = polish_objective(V, sphere.F, MappingOptions(objective="sampling"),
                                 use_kernels=use_kernels)
    assert objective.stretch_weight == SAMPLING_STRETCH_WEIGHT
    U = _unit(sphere.U)
    _, grad = objective(U)
    rng = np.random.default_rng(3)
    for _ in range(3):
        D = rng.normal(size=U.shape)
        D -= U * np.einsum("ij,ij->i", D, U)[:, None]
        # 1e-7: the anisotropic stretch of the limbs' small faces curves enough that the
        # difference's own error at 1e-6 is 1.4e-4 (it falls as the step squared)
        D *= 1e-7 / np.abs(D).max()
        plus, _ = objective(_unit(U + D), gradient=False)
        minus, _ = objective(_unit(U - D), gradient=False)
        assert (plus - minus) / 2 == pytest.approx(np.sum(grad * D), rel=1e-4)


def test_sampling_kernels_match_numpy(human_maps, human):
    from meshlab_arap_sphere.core import kernels
    if not kernels.HAVE_NUMBA:
        pytest.skip("numba not installed")
    V, F = human
    sphere = human_maps["rigidity"]
    options = MappingOptions(objective="sampling")
    fast = polish_objective(V, sphere.F, options, use_kernels=True)
    slow = polish_objective(V, sphere.F, options, use_kernels=False)
    U = _unit(sphere.U)
    (value_fast, grad_fast), (value_slow, grad_slow) = fast(U), slow(U)
    assert value_fast == pytest.approx(value_slow, rel=1e-12)
    assert np.allclose(grad_fast, grad_slow, rtol=1e-9, atol=1e-12 * np.abs(grad_slow).max())
    assert fast.measures(U)["stretch_L2"] == pytest.approx(slow.measures(U)["stretch_L2"],
                                                           rel=1e-12)


def test_stretch_term_is_the_measured_inverse_stretch(human_maps, human):
    """With an even density the polish's stretch is the metrics' stretch_L2 (area matched)."""
    V, F = human
    sphere = human_maps["rigidity"]
    objective = PolishObjective(V, sphere.F, 0.3, 0.02, 1.0)
    parts = objective.measures(_unit(sphere.U))
    measured = distortion_metrics(V, sphere.F, sphere.U)
    assert parts["stretch_L2"] == pytest.approx(measured["stretch_L2"], rel=1e-9)
    assert measured["stretch_Linf"] >= measured["stretch_L2"] >= 1.0
    value, _ = objective(_unit(sphere.U), gradient=False)
    assert value == pytest.approx(parts["D_rigidity"] + 0.3 * parts["D_angle"]
                                  + 0.02 * parts["D_area_toward"] + parts["stretch_L2"] ** 2,
                                  rel=1e-12)


def test_rigidity_objective_is_unchanged_by_a_zero_stretch_weight(human_maps, human):
    V, F = human
    U = _unit(human_maps["rigidity"].U)
    plain = PolishObjective(V, human_maps["rigidity"].F, 0.3, 0.02)
    zero = PolishObjective(V, human_maps["rigidity"].F, 0.3, 0.02, 0.0,
                           density=np.ones(len(F)))
    assert plain(U)[0] == zero(U)[0]
    assert np.array_equal(plain(U)[1], zero(U)[1])


def test_sampling_map_of_a_limb_mesh_starves_no_part(human_maps):
    rigid, sampled = human_maps["rigidity"], human_maps["sampling"]
    assert sampled.certificate["certified"]
    assert sampled.polish["objective"] == "sampling"
    assert sampled.polish["area_weight"] == pytest.approx(0.02 + SAMPLING_AREA_WEIGHT)
    assert sampled.metrics["collapse_share"] == 0.0
    assert sampled.metrics["area_ratio_min"] > 0.01
    # the rigidity map lets the limbs shrink; the sampling map does not
    assert sampled.metrics["area_ratio_min"] > 3 * rigid.metrics["area_ratio_min"]
    assert sampled.metrics["stretch_L2"] < 0.7 * rigid.metrics["stretch_L2"]


def test_sampling_map_remeshes_closer_than_the_rigidity_map(human, human_maps):
    V, _ = human
    rms = {}
    for objective, sphere in human_maps.items():
        V_new, F_new = resample_through_sphere(V, sphere.F, sphere.U, 4)
        rms[objective] = hausdorff_report(V, sphere.F, V_new, F_new)["rms_rel"]
    assert rms["sampling"] < 0.75 * rms["rigidity"]


def test_sampling_map_is_invariant_under_vertex_order_and_rigid_motion():
    V, F = load_mesh(str(REPO / "samples" / "fish.obj"))
    base = parametrize(V, F, objective="sampling")
    rng = np.random.default_rng(5)
    perm = rng.permutation(len(V))
    V_perm = V[perm]
    F_perm = np.argsort(perm)[F][rng.permutation(len(F))]
    moved = V_perm @ _rotation(4).T * 0.5 + np.array([3.0, 1.0, -2.0])
    other = parametrize(moved, F_perm, objective="sampling")
    assert other.certificate["certified"]
    # the sampling objective is flatter than the rigidity one near its minimum: the
    # polish stops within 1 % of it from either start (rigidity: 1e-5)
    assert other.polish["objective_after"] == pytest.approx(base.polish["objective_after"],
                                                            rel=1e-2)
    for key in ("D_rigidity", "D_angle", "stretch_L2"):
        assert other.metrics[key] == pytest.approx(base.metrics[key], rel=3e-2)
