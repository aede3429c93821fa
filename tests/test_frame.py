"""The sphere's frame (core/geometry/frame.py): one shape gives one sphere and one remesh.

Shipped meshes only (tests/data/spot.ply), no ../shared.
"""
import numpy as np
import pytest

from meshlab_arap_sphere import parametrize
from meshlab_arap_sphere.core.frame import model_alignment, principal_frame
from meshlab_arap_sphere.core.resample import icosphere, resample_through_sphere
from meshlab_arap_sphere.mesh.io import load_mesh

from conftest import DATA


def _rotation(seed):
    Q, R = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    Q *= np.sign(np.diag(R))
    return Q if np.linalg.det(Q) > 0 else -Q


def _moved(V, F, seed):
    """(V', F', Q, t): V rotated by Q, translated by t, vertices and faces reordered."""
    rng = np.random.default_rng(seed)
    perm = rng.permutation(len(V))
    Q, t = _rotation(seed), rng.normal(size=3) * 5.0
    return V[perm] @ Q.T + t, np.argsort(perm)[F][rng.permutation(len(F))], Q, t


@pytest.fixture(scope="module")
def spot():
    return load_mesh(str(DATA / "spot.ply"))


def test_principal_frame_is_right_handed_and_turns_with_the_model(spot):
    V, F = spot
    centre, axes, ties = principal_frame(V, F)
    assert np.allclose(axes @ axes.T, np.eye(3), atol=1e-12) and np.linalg.det(axes) > 0
    assert ties == [2]          # the cow is mirror-symmetric: its side axis by the right hand
    Vm, Fm, Q, t = _moved(V, F, 3)
    centre_m, axes_m, _ = principal_frame(Vm, Fm)
    assert np.allclose(centre_m, Q @ centre + t, atol=1e-9)
    assert np.allclose(axes_m, axes @ Q.T, atol=1e-9)


def test_a_symmetric_shape_reports_its_sign_ties():
    V, F = icosphere(3)
    _, axes, ties = principal_frame(V * np.array([3.0, 2.0, 1.0]), F)
    assert ties == [0, 1, 2] and np.linalg.det(axes) > 0
    assert np.allclose(np.abs(axes), np.eye(3), atol=1e-9)


def test_the_written_sphere_faces_like_the_model():
    V, F = icosphere(3)
    sphere = parametrize(V @ _rotation(1).T, F)            # a sphere maps to itself, turned
    U = sphere.U / np.linalg.norm(sphere.U, axis=1)[:, None]
    assert np.abs(U - V @ _rotation(1).T).max() < 1e-6
    assert sphere.frame["frame"] == "model" and sphere.frame["residual_degrees"] < 1e-4
    start = parametrize(V @ _rotation(1).T, F, frame="start")
    assert start.frame == {"frame": "start"}
    R, residual = model_alignment(V @ _rotation(1).T, F, start.U)
    assert residual < 1e-4
    assert np.allclose(start.U @ R.T, sphere.U, atol=1e-9)
    assert start.metrics["D_rigidity"] == pytest.approx(sphere.metrics["D_rigidity"], rel=1e-9)


@pytest.mark.parametrize("objective", ["rigidity", "sampling"])
def test_remesh_turns_with_the_model(spot, objective):
    """Rotation, translation and vertex order change nothing but the remesh's placement."""
    V, F = spot
    diagonal = np.linalg.norm(V.max(axis=0) - V.min(axis=0))
    base = parametrize(V, F, objective=objective)
    remesh, _ = resample_through_sphere(V, base.F, base.U, 3)
    Vm, Fm, Q, t = _moved(V, F, 5)
    moved = parametrize(Vm, Fm, objective=objective)
    remesh_m, _ = resample_through_sphere(Vm, moved.F, moved.U, 3)
    distance = np.linalg.norm((remesh_m - t) @ Q - remesh, axis=1) / diagonal
    # the sampling objective is flat near its minimum, and its polish stops (relative
    # decrease 1e-5) at points 0.03-0.14 % apart over three motions of spot (rigidity:
    # 0.001-0.004 %); issue 26's bar for a moved copy is 0.5 %
    bound = 1e-3 if objective == "rigidity" else 2.5e-3
    assert np.sqrt(np.mean(distance ** 2)) < bound


def test_remesh_of_a_retriangulated_copy_corresponds(spot):
    """The issue's invariance bar: another connectivity (the level-5 remesh), moved and
    reordered, remeshes within 0.5 % of the bounding-box diagonal (RMS), vertex for vertex."""
    V, F = spot
    diagonal = np.linalg.norm(V.max(axis=0) - V.min(axis=0))
    base = parametrize(V, F, objective="sampling")
    remesh, _ = resample_through_sphere(V, base.F, base.U, 3)
    V_copy, F_copy = resample_through_sphere(V, base.F, base.U, 5)
    Vm, Fm, Q, t = _moved(V_copy, F_copy, 9)
    copy = parametrize(Vm, Fm, objective="sampling")
    remesh_m, _ = resample_through_sphere(Vm, copy.F, copy.U, 3)
    distance = np.linalg.norm((remesh_m - t) @ Q - remesh, axis=1) / diagonal
    assert np.sqrt(np.mean(distance ** 2)) < 5e-3


def test_without_the_canonical_frame_the_remesh_depends_on_the_start(spot):
    """The test above can fail: the icosphere as it is, on the start's frame, does not
    follow the model."""
    V, F = spot
    base = parametrize(V, F, frame="start")
    remesh, _ = resample_through_sphere(V, base.F, base.U, 3, canonical=False)
    Vm, Fm, Q, t = _moved(V, F, 5)
    moved = parametrize(Vm, Fm, frame="start")
    remesh_m, _ = resample_through_sphere(Vm, moved.F, moved.U, 3, canonical=False)
    diagonal = np.linalg.norm(V.max(axis=0) - V.min(axis=0))
    distance = np.linalg.norm((remesh_m - t) @ Q - remesh, axis=1) / diagonal
    assert np.sqrt(np.mean(distance ** 2)) > 0.05
