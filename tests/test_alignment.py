"""Aligning sphere maps (core/products/alignment.py, registration.py, procrustes.py):
correspondences with known ground truth.

Shipped meshes only (samples/fish.obj, tests/data), no ../shared.  A mesh and a smoothly
deformed copy with the same connectivity (tests/deformations.py), or the mesh and its
midpoint subdivision (whose first vertices are the mesh's), are mapped independently; the
copy's sphere is aligned to the mesh's remesh (rotation), then registered to it
(non-rigid warp of the sphere); the error is the angle between a vertex's two sphere
positions, each turned into the icosphere's frame, the copy's carried by the warp.  The bars
are the issue's (deformed: median <= 3 deg, 90th percentile <= 5 deg; resolutions: 0.5 and
1.5 deg), asserted on the registered spheres (the rotation alone met them on 8 of 12 deformed
pairs and 1 of 5 resolution pairs: docs/results.md).
"""
import numpy as np
import pytest
from scipy.spatial import cKDTree

import deformations as d
from meshlab_arap_sphere import parametrize
from meshlab_arap_sphere.core.geometry.validation import check_mesh
from meshlab_arap_sphere.core.products.alignment import (
    ALIGN_LEVEL, SphereLocator, align_sphere, apply_transform, canonical_rotation, closest_points,
    icosphere_weights, pull_back, rotation_between, similarity_transform)
from meshlab_arap_sphere.core.products.procrustes import generalized_procrustes, principal_modes
from meshlab_arap_sphere.core.products.registration import (
    register_sphere, warp_directions, warped_samples)
from meshlab_arap_sphere.mesh.io import load_mesh

from conftest import DATA, HARD, REPO

MESHES = {"fish": REPO / "samples" / "fish.obj", "spot": DATA / "spot.ply",
          "human": DATA / "human_woman_2k.ply", "cat": DATA / "cat_1500.ply"}
_CACHE = {}


def _mapped(name):
    if name not in _CACHE:
        V, F = load_mesh(str(MESHES[name]))
        _CACHE[name] = (V, F, parametrize(V, F, objective="sampling").U)
    return _CACHE[name]


def _errors(base, V, F, U_other, vertices=None):
    """Angles (degrees) between corresponding vertices of the aligned spheres (rotation alone,
    then registered), and the registration's result."""
    Vb, Fb, Ub = base
    S, _, _ = icosphere_weights(ALIGN_LEVEL)
    Qb = canonical_rotation(Vb, Fb, Ub)
    template = pull_back(Vb, Fb, Ub, Qb, S)
    found = align_sphere(V, F, U_other, template)
    registered = register_sphere(V, F, U_other, found["rotation"], template)
    n = len(Vb) if vertices is None else vertices
    moving = (U_other[:n] if np.ndim(n) == 0 else U_other[n]) @ found["rotation"]
    warped = warp_directions(registered["samples"], registered["level"], moving)
    return (d.angles_degrees(Ub @ Qb, moving), d.angles_degrees(Ub @ Qb, warped)), registered


def _report(label, errors, found):
    (rotated, registered) = errors
    print(f"{label}: rotation {np.median(rotated):.2f} / {np.percentile(rotated, 90):.2f} deg, "
          f"registered {np.median(registered):.3f} / {np.percentile(registered, 90):.3f} deg, "
          f"residual {found['model_residual_before']:.4f} -> {found['model_residual_after']:.4f}, "
          f"largest displacement {found['max_angle']:.2f} deg")
    assert not found["folded"]
    return np.median(registered), np.percentile(registered, 90)


DEFORMED = [
    pytest.param("fish", lambda V: d.twist(V, 0.5, axis=2), id="fish-twist"),
    pytest.param("fish", lambda V: d.stretch(V, (1.2, 0.9, 1.0)), id="fish-nonuniform-scale"),
    pytest.param("fish", lambda V: d.bend(V, 0.4, axis=2, up=1), id="fish-bend"),
    pytest.param("fish", lambda V: d.stretch(d.twist(d.bend(V, 0.4), 0.5), (1.2, 0.9, 1.0)),
                 id="fish-bend-twist-scale"),
    pytest.param("spot", lambda V: d.bend(V, 0.4, axis=2, up=1), id="spot-bend"),
    pytest.param("spot", lambda V: d.twist(V, 0.5, axis=2), id="spot-twist"),
    pytest.param("human", lambda V: d.raise_arms(V, 0.4), id="human-arms-raised"),
    pytest.param("human", lambda V: d.bend(V, 0.4, axis=1, up=2), id="human-bend"),
]


@pytest.mark.parametrize("name, deform", DEFORMED)
def test_a_deformed_copy_corresponds(name, deform):
    base = _mapped(name)
    V = deform(base[0])
    U = parametrize(V, base[1], objective="sampling").U
    errors, found = _errors(base, V, base[1], U)
    median, p90 = _report(name, errors, found)
    assert median <= 3.0 and p90 <= 5.0, (median, p90)


@pytest.mark.parametrize("name", ["spot", "fish", "cat"])
def test_two_resolutions_correspond(name):
    base = _mapped(name)
    V, F = d.midpoint_subdivision(base[0], base[1])
    U = parametrize(V, F, objective="sampling").U
    errors, found = _errors(base, V, F, U, vertices=len(base[0]))
    median, p90 = _report(f"{name} subdivided", errors, found)
    assert median <= 0.5 and p90 <= 1.5, (median, p90)


def test_a_scan_at_two_resolutions_corresponds():
    """tests/data/human_woman_2k against the 6890-vertex ../shared mesh it was decimated from
    (decimation kept the vertices' positions: the nearest original vertex is the truth)."""
    path = HARD / "human_woman.obj"
    if not path.exists():
        pytest.skip(f"{path} not available")
    base = _mapped("human")
    W, G = load_mesh(str(path))
    _, nearest = cKDTree(W).query(base[0])
    U = parametrize(W, G, objective="sampling").U
    errors, found = _errors(base, W, G, U, vertices=nearest)
    median, p90 = _report("human_woman_2k against human_woman", errors, found)
    assert median <= 0.5 and p90 <= 1.5, (median, p90)


def test_a_mesh_against_its_own_remesh_is_not_displaced():
    V, F, U = _mapped("spot")
    S, _, _ = icosphere_weights(ALIGN_LEVEL)
    Q = canonical_rotation(V, F, U)
    for degree in (0, 2):
        found = register_sphere(V, F, U, Q, pull_back(V, F, U, Q, S), degree=degree)
        assert found["max_angle"] < 1e-4 and not found["folded"]
        assert found["model_residual_after"] < 1e-6 and found["residual_after"] < 1e-6
        warped = warp_directions(found["samples"], found["level"], U @ Q)
        assert np.max(d.angles_degrees(U @ Q, warped)) < 1e-4


def test_the_warp_is_fold_free_and_carries_the_sphere_onto_itself():
    """A large deformation (fish bent by 0.8 rad): every icosphere triangle stays positively
    oriented, also interpolated onto a finer icosphere, and the moving mesh's own faces
    carried vertex by vertex keep their orientation but for a sliver or two (1 of 1,886
    measured, where the warp compresses faces larger than the icosphere's; the remesh pulls
    back through the map itself and never sees those)."""
    V, F, _ = _mapped("fish")
    W = d.bend(V, 0.8)
    U = parametrize(W, F, objective="sampling").U
    errors, found = _errors(_mapped("fish"), W, F, U)
    _report("fish bend 0.8", errors, found)
    S, F_ico, _ = icosphere_weights(found["level"])
    q = found["samples"]
    assert np.all(np.linalg.det(q[F_ico]) > 0) and found["max_angle"] < 30
    Q = align_sphere(W, F, U, pull_back(*_mapped("fish")[:2], _mapped("fish")[2],
                                        canonical_rotation(*_mapped("fish")), S))["rotation"]
    warped = warp_directions(q, found["level"], U @ Q)
    assert np.sum(np.linalg.det(warped[F]) <= 0) <= 2
    assert np.allclose(np.linalg.norm(warped, axis=1), 1.0)
    fine = warped_samples(q, found["level"], found["level"] + 1)
    _, F_fine, _ = icosphere_weights(found["level"] + 1)
    assert np.all(np.linalg.det(fine[F_fine]) > 0) and np.allclose(fine[:len(q)], q)


def test_a_turned_sphere_is_turned_back():
    """The same map turned by any rotation: found exactly, whatever the start."""
    V, F, U = _mapped("fish")
    S, _, _ = icosphere_weights(ALIGN_LEVEL)
    Q = canonical_rotation(V, F, U)
    template = pull_back(V, F, U, Q, S)
    turn = d.random_rotation(4)
    found = align_sphere(V, F, U @ turn.T, template, Q=d.random_rotation(9))
    assert np.degrees(np.linalg.norm(found["rotation"] - turn @ Q, 2)) < 0.05
    assert found["residual"] < 1e-4


def test_procrustes_pieces_recover_known_motions():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(200, 3))
    w = rng.uniform(0.5, 1.5, 200)
    w /= w.sum()
    R, t = d.random_rotation(2), np.array([1.0, -2.0, 3.0])
    fit = similarity_transform(X, 2.5 * X @ R.T + t, w)
    assert fit["scale"] == pytest.approx(2.5) and np.allclose(fit["rotation"], R)
    assert np.allclose(fit["translation"], t)
    assert similarity_transform(X, 2.5 * X @ R.T + t, w, scale=False)["scale"] == 1.0
    assert np.allclose(apply_transform(X, fit), 2.5 * X @ R.T + t)
    assert np.allclose(rotation_between(X, X @ R.T, w), R)


def test_closest_points_match_brute_force():
    V, F, _ = _mapped("fish")
    P = V[F].mean(axis=1)[::40] + np.random.default_rng(3).normal(scale=0.05, size=(48, 3))
    face, bary, distance = closest_points(V, F, P, k=len(F))
    points = np.einsum("pi,pid->pd", bary, V[F[face]])
    assert np.allclose(np.linalg.norm(points - P, axis=1), distance)
    # no vertex and no edge midpoint is nearer than the closest point found
    samples = np.vstack([V, 0.5 * (V[F[:, 0]] + V[F[:, 1]]), V[F].mean(axis=1)])
    nearest = np.min(np.linalg.norm(P[:, None] - samples[None], axis=2), axis=1)
    assert np.all(distance <= nearest + 1e-12)


def test_generalized_procrustes_on_three_copies():
    V, F, U = _mapped("fish")
    maps = [(V, F, U)]
    for deform in (lambda X: d.stretch(X, (1.1, 0.95, 1.0)), lambda X: 2.0 * d.twist(X, 0.3)):
        W = deform(V)
        maps.append((W, F, parametrize(W, F, objective="sampling").U @ d.random_rotation(7).T))
    out = generalized_procrustes(maps, level=3, modes=4)
    n = 10 * 4 ** 3 + 2
    assert out["correspondence"].shape == (3, n, 3) and out["remeshes"].shape == (3, n, 3)
    assert out["converged"] and out["rounds"] <= 5
    assert np.all(out["residuals"] < 0.02)
    scales = [t["scale"] for t in out["transforms"]]
    assert scales[2] / scales[0] == pytest.approx(0.5, rel=0.03)    # the copy twice the size
    check_mesh(out["mean"], out["faces"])                 # closed, genus 0, no degenerate face
    assert out["modes"]["modes"].shape == (2, n, 3) and len(out["modes"]["variances"]) == 2
    assert len(out["registrations"]) == 3 and not any(r["folded"] for r in out["registrations"])
    assert all(r["model_residual_after"] < r["model_residual_before"]
               for r in out["registrations"][1:])
    rigid = generalized_procrustes(maps, level=3, scale=False, register=False)
    # rigidly, the copy twice the size stays far off: over 2.5x the bound with scale above
    assert rigid["transforms"][2]["scale"] == 1.0 and rigid["residuals"][2] > 0.05
    assert rigid["registrations"] is None
    S, _, _ = icosphere_weights(3)
    assert np.allclose(rigid["samples"], S)


def test_principal_modes_of_a_known_family():
    rng = np.random.default_rng(0)
    base, direction = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    direction /= np.linalg.norm(direction)
    shapes = np.array([base + c * direction for c in (-2.0, -1.0, 0.0, 1.0, 2.0)])
    modes = principal_modes(shapes, 3)
    assert modes["explained"][0] == pytest.approx(1.0)
    assert abs(np.sum(modes["modes"][0] * direction)) == pytest.approx(1.0)
    assert np.allclose(modes["mean"], base)


def test_the_cached_locator_locates_as_the_remesher_does():
    from meshlab_arap_sphere.core.products.resample import locate_points_on_sphere_map

    V, F, U = _mapped("spot")
    S, _, _ = icosphere_weights(5)
    P = S @ d.random_rotation(11).T
    face, bary = locate_points_on_sphere_map(U, F, P)
    face_c, bary_c = SphereLocator(U, F).locate(P)
    assert np.allclose(np.einsum("pi,pid->pd", bary, V[F[face]]),
                       np.einsum("pi,pid->pd", bary_c, V[F[face_c]]), atol=1e-12)
