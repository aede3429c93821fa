"""Snapping a remesh's samples onto the surface points it would miss (core/products/snapping.py)."""
import json

import numpy as np
import pytest

from conftest import shared_mesh
from meshlab_arap_sphere.core.geometry.closest import closest_points
from meshlab_arap_sphere.core.products.resample import (icosphere, locate_points_on_sphere_map,
                                                        resample_through_sphere)
from meshlab_arap_sphere.core.products.snapping import snap_samples
from meshlab_arap_sphere.mesh.hausdorff import hausdorff_report


def box(n=12, size=(1.0, 0.8, 0.6)):
    """A closed box of six n x n grids, outward, corners shared: (V, F)."""
    t = np.linspace(-1.0, 1.0, n + 1)
    a, b = np.meshgrid(t, t, indexing="ij")
    a, b = a.ravel(), b.ravel()
    points, faces = [], []
    quads = np.array([[i * (n + 1) + j, (i + 1) * (n + 1) + j, (i + 1) * (n + 1) + j + 1,
                       i * (n + 1) + j + 1] for i in range(n) for j in range(n)])
    for axis in range(3):
        for sign in (-1.0, 1.0):
            P = np.zeros((len(a), 3))
            u, v = (axis + 1) % 3, (axis + 2) % 3
            P[:, axis], P[:, u], P[:, v] = sign, a, b
            q = quads if sign > 0 else quads[:, ::-1]
            base = sum(len(p) for p in points)
            faces.append(base + np.r_[q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
            points.append(P)
    V = np.vstack(points)
    keys = np.round(V * 1e6).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    F = inverse.reshape(-1)[np.vstack(faces)]
    return V[first] * np.asarray(size), F


@pytest.fixture(scope="module")
def box_map():
    V, F = box()
    return V, F, V / np.linalg.norm(V, axis=1)[:, None]   # star-shaped: the radial map is bijective


def _pulled_back(V, F, U, level):
    S, F_ico = icosphere(level)
    face, bary = locate_points_on_sphere_map(U, F, S)
    return S, F_ico, np.einsum("pi,pid->pd", bary, V[F[face]])


def _dets(S, F_ico):
    return np.einsum("ij,ij->i", S[F_ico[:, 0]], np.cross(S[F_ico[:, 1]], S[F_ico[:, 2]]))


def test_the_box_map_is_a_bijection(box_map):
    V, F, U = box_map
    assert _dets(U, F).min() > 0


def test_snapped_remesh_passes_through_the_box_corners(box_map):
    V, F, U = box_map
    S, F_ico, X = _pulled_back(V, F, U, 3)
    corners = np.flatnonzero(np.all(np.isclose(np.abs(V), np.abs(V).max(axis=0)), axis=1))
    assert len(corners) == 8
    _, _, before = closest_points(X, F_ico, V[corners], k=len(F_ico))
    assert before.min() > 1e-3                     # the plain pull-back cuts every corner
    S_new, X_new, moved = snap_samples(V, F, U, S, F_ico, X)
    _, _, after = closest_points(X_new, F_ico, V[corners], k=len(F_ico))
    assert np.all(after < 1e-12)
    assert _dets(S_new, F_ico).min() > 0.25 * _dets(S, F_ico).min()   # fold-free, no sliver
    assert np.allclose(np.linalg.norm(S_new, axis=1), 1.0)
    assert np.array_equal(S_new[~moved], S[~moved]) and np.array_equal(X_new[~moved], X[~moved])
    at_vertex = closest_points(V, F, X_new[moved], k=len(F))[2]
    assert np.all(at_vertex < 1e-12)               # every moved sample is on a surface vertex


def test_snapping_lowers_the_box_remesh_error(box_map):
    V, F, U = box_map
    plain = hausdorff_report(V, F, *resample_through_sphere(V, F, U, 3))
    V_new, F_new, info = resample_through_sphere(V, F, U, 3, snap=True, return_info=True)
    snapped = hausdorff_report(V, F, V_new, F_new)
    assert info["snapped"] >= 8
    assert snapped["max_rel"] < 0.75 * plain["max_rel"]     # 0.64: the edges stay cut
    assert snapped["rms_rel"] < plain["rms_rel"]


@pytest.fixture(scope="module")
def fish_sphere():
    from meshlab_arap_sphere import parametrize
    from meshlab_arap_sphere.mesh.cleaning import clean_mesh
    from meshlab_arap_sphere.mesh.io import load_mesh

    V, F = load_mesh(str(shared_mesh("fish_low_resolution.obj")))
    V, F, _ = clean_mesh(V, F)
    sphere = parametrize(V, F, objective="sampling")
    return V, sphere.F, sphere.U


def test_snapping_lowers_the_fish_remesh_error_and_keeps_it_fold_free(fish_sphere):
    V, F, U = fish_sphere
    plain = hausdorff_report(V, F, *resample_through_sphere(V, F, U, 4))
    V_new, F_new, info = resample_through_sphere(V, F, U, 4, snap=True, return_info=True)
    snapped = hausdorff_report(V, F, V_new, F_new)
    assert info["snapped"] > 0
    assert snapped["rms_rel"] < plain["rms_rel"] and snapped["max_rel"] < plain["max_rel"]
    # the samples, moved as snap_samples moved them, are still a fold-free triangulation
    S, F_ico, X = _pulled_back(V, F, U, 4)
    S_new, _, moved = snap_samples(V, F, U, S, F_ico, X)
    assert moved.any() and _dets(S_new, F_ico).min() > 0


def test_snapped_remesh_turns_with_the_model(fish_sphere):
    V, F, U = fish_sphere
    rng = np.random.default_rng(3)
    R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R *= np.sign(np.linalg.det(R))
    order = rng.permutation(len(V))
    inverse = np.argsort(order)
    V_moved, F_moved, U_moved = V[order] @ R.T + 5.0, inverse[F], U[order] @ R.T
    remesh, _, info = resample_through_sphere(V, F, U, 4, snap=True, return_info=True)
    remesh_moved, _, info_moved = resample_through_sphere(V_moved, F_moved, U_moved, 4, snap=True,
                                                          return_info=True)
    assert info["snapped"] == info_moved["snapped"]
    assert np.abs((remesh_moved - 5.0) @ R - remesh).max() < 1e-9 * np.ptp(V)


def test_cli_remesh_snaps_unless_told_not_to(fish_sphere, tmp_path):
    from meshlab_arap_sphere.cli.main import main
    from meshlab_arap_sphere.mesh.io import save_mesh

    V, F, U = fish_sphere
    save_mesh(str(tmp_path / "fish.ply"), V, F)
    save_mesh(str(tmp_path / "fish.sphere.ply"), U, F)
    reports = {}
    for flag in ("--snap", "--no-snap"):
        report = tmp_path / f"{flag}.json"
        assert main(["remesh", str(tmp_path / "fish.ply"), "-o", str(tmp_path / f"{flag}.ply"),
                     "--sphere", str(tmp_path / "fish.sphere.ply"), "--level", "4",
                     "--report", str(report), flag]) == 0
        reports[flag] = json.loads(report.read_text())
    assert reports["--snap"]["location"]["snapped"] > 0
    assert "snapped" not in reports["--no-snap"]["location"]
    assert reports["--snap"]["hausdorff"]["max_rel"] < reports["--no-snap"]["hausdorff"]["max_rel"]
