"""Remeshing through the sphere, point location, lon/lat wedge UVs (issue 6).

Spheres are computed once per module: the fish with the real (certified) ARAP
map, the shipped decimated woman and cat, spot, and bimba/blob (../shared)
with the instant Tutte map (bijective and certified by ``initial_map``, with
slivers and heavily crowded regions: ideal for testing the point location).
"""
import json

import numpy as np
import pytest

from conftest import CAT, HUMAN, REPO, data_mesh, shared_mesh
from meshlab_arap_sphere.cli import main
from meshlab_arap_sphere.core.resample import (icosphere, icosphere_level_for,
                                               locate_points_on_sphere_map, resample_through_sphere)
from meshlab_arap_sphere.errors import SphereMismatchError
from meshlab_arap_sphere.mesh.hausdorff import hausdorff_report
from meshlab_arap_sphere.core.uv import lonlat_uv, sphere_wedge_uv
from meshlab_arap_sphere.mesh.uvfile import write_uv_obj
from meshlab_arap_sphere.core.validation import check_mesh


def _unit(X):
    return X / np.linalg.norm(X, axis=1)[:, None]


def brute_force_scores(U, F, P):
    """(p, m) min gnomonic barycentric of every point in every face (-inf behind)."""
    U = _unit(U)
    P = _unit(P)
    a, b, c = U[F[:, 0]], U[F[:, 1]], U[F[:, 2]]
    raw = np.stack([P @ np.cross(b, c).T, P @ np.cross(c, a).T, P @ np.cross(a, b).T], axis=2)
    total = raw.sum(axis=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        score = np.where(total > 0, raw.min(axis=2) / total, -np.inf)
    return score


def _tutte(V, F):
    from meshlab_arap_sphere.core.initial import initial_map

    U, info = initial_map(V, F, "tutte")
    assert info["used"] == "tutte"
    return U


@pytest.fixture(scope="module")
def fish_map():
    from meshlab_arap_sphere import parametrize
    from meshlab_arap_sphere.mesh.io import load_mesh

    V, F = load_mesh(str(shared_mesh("fish_low_resolution.obj")))
    # the map remesh computes itself (polish off: evener sampling); ~2-3 s,
    # an early-stopped map is too area-distorted
    sphere = parametrize(V, F, polish=False)
    return V, sphere.F, sphere.U


@pytest.fixture(scope="module")
def tutte_maps():
    """name -> (V, F, Tutte map), computed on first use (bimba and blob skip without ../shared)."""
    from meshlab_arap_sphere.mesh.io import load_mesh

    cache = {}

    def get(name):
        if name not in cache:
            V, F = load_mesh(str(data_mesh(name) if name in (HUMAN, CAT) else shared_mesh(name)))
            cache[name] = (V, F, _tutte(V, F))
        return cache[name]

    return get


# --------------------------------------------------------------------------
# icosphere
# --------------------------------------------------------------------------
@pytest.mark.parametrize("level", [0, 1, 3, 6])
def test_icosphere_counts_and_topology(level):
    V, F = icosphere(level)
    assert len(V) == 10 * 4 ** level + 2
    assert len(F) == 20 * 4 ** level
    np.testing.assert_allclose(np.linalg.norm(V, axis=1), 1.0, atol=1e-12)
    facts = check_mesh(V, F)
    assert facts.genus == 0
    normal = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    assert np.all(np.einsum("ij,ij->i", normal, V[F].mean(axis=1)) > 0)   # outward


def test_icosphere_level_for():
    assert icosphere_level_for(1) == 0
    assert icosphere_level_for(42) == 1
    assert icosphere_level_for(43) == 2
    assert icosphere_level_for(40962) == 6
    assert icosphere_level_for(40963) == 7


# --------------------------------------------------------------------------
# point location
# --------------------------------------------------------------------------
def _check_location(U, F, P, face, bary, tol=1e-9):
    """Located face contains the point, and barycentrics reproduce its direction."""
    score = brute_force_scores(U, F, P)
    assert np.all(score[np.arange(len(P)), face] >= -tol)
    # the best face by brute force is no better than the located one (up to ties on edges)
    assert np.all(score.max(axis=1) <= score[np.arange(len(P)), face] + 1e-9 + 1e-7)
    Un = _unit(U)
    Q = np.einsum("pi,pid->pd", bary, Un[F[face]])
    np.testing.assert_allclose(_unit(Q), _unit(P), atol=1e-7)
    np.testing.assert_allclose(bary.sum(axis=1), 1.0, atol=1e-12)
    assert bary.min() >= 0


@pytest.mark.parametrize("name", [HUMAN, CAT, "bimba.obj", "blob.off"])
def test_locate_against_brute_force_slivers(tutte_maps, name):
    V, F, U = tutte_maps(name)
    rng = np.random.default_rng(1)
    P = np.vstack([rng.normal(size=(150, 3)), _unit(U[F[rng.choice(len(F), 50)]].mean(axis=1))])
    face, bary, info = locate_points_on_sphere_map(U, F, P, return_info=True)
    _check_location(U, F, P, face, bary)
    assert info["knn_hits"] + info["fallback"] == len(P)


def _crowding(U, F):
    """Share of the sphere covered by the smaller half of the faces."""
    a = np.sort(np.linalg.norm(np.cross(U[F[:, 1]] - U[F[:, 0]], U[F[:, 2]] - U[F[:, 0]]), axis=1))
    return a[: len(a) // 2].sum() / a.sum()


@pytest.mark.parametrize("name", [HUMAN, "spot.obj", "bimba.obj"])
def test_locate_crowded_sphere_uses_exact_fallback(tutte_maps, name):
    """A Tutte map crowds vertices into small regions (rotated here so the densest
    one is at the north pole, where lon/lat coordinates also degenerate): huge
    faces elsewhere, whose centroids are far from most points inside them,
    defeat the k nearest centroids, and the exact fallback must take over."""
    from scipy.spatial.transform import Rotation

    V, F, U = tutte_maps(name)
    Un = _unit(U)
    small = np.argsort(np.linalg.norm(np.cross(Un[F[:, 1]] - Un[F[:, 0]], Un[F[:, 2]] - Un[F[:, 0]]),
                                      axis=1))[: len(F) // 2]
    dense = _unit(Un[F[small]].mean(axis=(0, 1))[None])[0]
    rot, _ = Rotation.align_vectors([[0.0, 0.0, 1.0]], [dense])
    Un = rot.apply(Un)
    assert _crowding(Un, F) < 0.1          # half of the faces cover under 10 % of the sphere
    rng = np.random.default_rng(2)
    w = rng.dirichlet(np.ones(3), size=300)
    pick = rng.choice(len(F), size=300, replace=False)
    P = np.vstack([np.einsum("pi,pid->pd", w, Un[F[pick]]),            # interiors of known faces
                   rng.normal(size=(300, 3)),                             # uniform
                   0.5 * (Un[F[pick[:100], 0]] + Un[F[pick[:100], 1]]),   # on edges
                   [[0, 0, 1.0], [0, 0, -1.0]]])                          # the poles
    face, bary, info = locate_points_on_sphere_map(Un, F, P, k=4, return_info=True)
    assert info["fallback"] > 0, "the test should exercise the exact fallback"
    _check_location(Un, F, P, face, bary)
    np.testing.assert_array_equal(face[:300], pick)


def test_resample_through_a_crowded_sphere_is_still_closed(tutte_maps):
    V, F, U = tutte_maps("spot.obj")
    V_new, F_new = resample_through_sphere(V, F, U, 4)
    assert check_mesh(V_new, F_new).genus == 0


def test_locate_points_at_vertices(tutte_maps):
    V, F, U = tutte_maps("spot.obj")
    sub = np.arange(0, len(U), 7)
    face, bary = locate_points_on_sphere_map(U, F, U[sub])
    corner = F[face] == sub[:, None]
    assert corner.any(axis=1).all()
    np.testing.assert_allclose(bary[corner], 1.0, atol=1e-6)


def test_locate_rejects_a_non_bijective_map(fish_map):
    from meshlab_arap_sphere.errors import CertificationError

    V, F, U = fish_map
    U_bad = U.copy()
    U_bad[:, 2] = np.abs(U_bad[:, 2])               # fold the southern hemisphere up
    with pytest.raises(CertificationError, match="no triangle"):
        locate_points_on_sphere_map(U_bad, F, np.array([[0.0, 0.0, -1.0], [0.1, 0.2, -0.9]]))


# --------------------------------------------------------------------------
# resampling
# --------------------------------------------------------------------------
def test_resample_fish_level5(fish_map):
    V, F, U = fish_map
    V_new, F_new, info = resample_through_sphere(V, F, U, 5, return_info=True)
    assert len(V_new) == 10242 and len(F_new) == 20480
    facts = check_mesh(V_new, F_new)
    assert facts.genus == 0
    hd = hausdorff_report(V, F, V_new, F_new, samples=20000)
    assert hd["rms_rel"] < 0.005 and hd["max_rel"] < 0.03, hd
    # the icosphere's orientation is preserved: positive volume like the input
    from meshlab_arap_sphere.core.validation import signed_volume

    assert signed_volume(V_new, F_new) > 0


def test_resample_identity_on_a_sphere():
    """Remeshing a sphere through itself gives points on that sphere."""
    S, FS = icosphere(3)
    V_new, F_new = resample_through_sphere(2.0 * S, FS, S, 4)
    r = np.linalg.norm(V_new, axis=1)
    assert r.max() <= 2.0 + 1e-9 and r.min() > 2.0 * 0.98     # chords lie just inside


# --------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def fish_files(tmp_path_factory, fish_map):
    from meshlab_arap_sphere.mesh.io import save_mesh

    d = tmp_path_factory.mktemp("fish")
    V, F, U = fish_map
    save_mesh(str(d / "fish.sphere.ply"), U, F)
    save_mesh(str(d / "fish.cleaned.ply"), V, F)
    return d


def test_cli_remesh_with_sphere(fish_files, capsys):
    d = fish_files
    out, rep = d / "fish.remesh.ply", d / "fish.remesh.json"
    code = main(["remesh", str(shared_mesh("fish_low_resolution.obj")), "-o", str(out),
                 "--level", "4", "--sphere", str(d / "fish.sphere.ply"), "--report", str(rep)])
    assert code == 0
    line = capsys.readouterr().out.strip()
    assert "2562 vertices" in line and "genus 0" in line and "Hausdorff RMS" in line
    from meshlab_arap_sphere.mesh.io import load_mesh

    V2, F2 = load_mesh(str(out))
    assert len(V2) == 2562
    check_mesh(V2, F2)
    report = json.loads(rep.read_text())
    assert report["vertices"] == 2562 and report["sphere"].endswith("fish.sphere.ply")
    assert report["hausdorff"]["rms_rel"] < 0.005


def test_cli_remesh_vertices_option(fish_files, capsys):
    d = fish_files
    out = d / "fish.remesh_v.obj"
    code = main(["remesh", str(d / "fish.cleaned.ply"), "-o", str(out), "--vertices", "600",
                 "--sphere", str(d / "fish.sphere.ply")])
    assert code == 0
    assert "642 vertices" in capsys.readouterr().out


def test_cli_remesh_rejects_a_foreign_sphere(fish_files, tmp_path, capsys):
    from meshlab_arap_sphere.mesh.io import save_mesh

    S, FS = icosphere(2)
    save_mesh(str(tmp_path / "other.ply"), S, FS)
    code = main(["remesh", str(fish_files / "fish.cleaned.ply"), "-o", str(tmp_path / "o.ply"),
                 "--sphere", str(tmp_path / "other.ply")])
    assert code == 1
    assert "vertices" in capsys.readouterr().err
    assert not (tmp_path / "o.ply").exists()
    assert issubclass(SphereMismatchError, Exception)


def test_cli_remesh_bad_level_is_a_usage_error(fish_files, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["remesh", str(fish_files / "fish.cleaned.ply"), "-o", "x.ply", "--level", "12"])
    assert exc.value.code == 2


# --------------------------------------------------------------------------
# texture coordinates
# --------------------------------------------------------------------------
def test_wedge_uv_no_face_stretches_across_the_texture(fish_map):
    V, F, U = fish_map
    wedge, info = sphere_wedge_uv(U, F, return_info=True)
    span = np.ptp(wedge[:, :, 0], axis=1)
    assert info["seam_faces"] > 0
    assert info["pole_interior_faces"] <= 2
    # no face goes the long way round: only the (at most two) faces containing a
    # pole span more than half the texture; without the seam cut many would
    assert np.sum(span > 0.5) <= info["pole_interior_faces"]
    naive = np.ptp(lonlat_uv(U)[0][F, 0], axis=1)
    assert np.sum(naive > 0.5) >= info["seam_faces"] > 0
    assert wedge[:, :, 0].min() >= 0 and wedge[:, :, 0].max() < 2
    assert wedge[:, :, 1].min() >= 0 and wedge[:, :, 1].max() <= 1


def test_wedge_uv_pole_corner_takes_mean_u():
    from scipy.spatial.transform import Rotation

    S, FS = icosphere(2)
    rot, _ = Rotation.align_vectors([[0.0, 0.0, 1.0]], [S[0]])
    S = rot.apply(S)                                   # vertex 0 (and its antipode) at the poles
    wedge, info = sphere_wedge_uv(S, FS, return_info=True)
    _, at_pole = lonlat_uv(S)
    assert at_pole.sum() == 2 and info["pole_corner_faces"] == 10
    pole = at_pole[FS]
    faces = np.flatnonzero(pole.any(axis=1))
    u = wedge[faces, :, 0]
    others = np.where(pole[faces], np.nan, u)
    np.testing.assert_allclose(u[pole[faces]], np.nanmean(others, axis=1), atol=1e-12)
    assert np.ptp(wedge[:, :, 0], axis=1).max() < 0.25


def test_write_uv_obj_reloads_with_wedge_uv_and_texture(fish_map, tmp_path):
    import pymeshlab

    V, F, U = fish_map
    path = tmp_path / "fish_uv.obj"
    info = write_uv_obj(str(path), V, F, U, texture="checker", return_info=True)
    assert (tmp_path / "fish_uv.mtl").exists() and (tmp_path / "fish_uv_checker.png").exists()
    text = path.read_text()
    assert "mtllib fish_uv.mtl" in text and "usemtl sphere_uv" in text
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(path))
    m = ms.current_mesh()
    assert m.vertex_number() == len(V) and m.face_number() == len(F)
    assert m.has_wedge_tex_coord()
    assert list(m.textures().keys()) == ["fish_uv_checker.png"]
    np.testing.assert_allclose(m.wedge_tex_coord_matrix(), sphere_wedge_uv(U, F).reshape(-1, 2),
                               atol=1e-6)                 # pymeshlab stores float32
    np.testing.assert_allclose(m.vertex_matrix(), V, rtol=1e-12, atol=1e-12)
    assert info["texcoords"] < 3 * len(F)


def test_write_uv_obj_without_texture_and_errors(fish_map, tmp_path):
    from meshlab_arap_sphere.errors import MeshInputError

    V, F, U = fish_map
    write_uv_obj(str(tmp_path / "plain.obj"), V, F, U)
    assert "mtllib" not in (tmp_path / "plain.obj").read_text()
    assert not list(tmp_path.glob("*.mtl"))
    with pytest.raises(MeshInputError, match=r"\.obj"):
        write_uv_obj(str(tmp_path / "x.ply"), V, F, U)
    with pytest.raises(MeshInputError, match="not found"):
        write_uv_obj(str(tmp_path / "y.obj"), V, F, U, texture=str(tmp_path / "missing.png"))


def test_checker_png_is_valid(tmp_path):
    from meshlab_arap_sphere.core.uv import checker_image
    from meshlab_arap_sphere.mesh.uvfile import write_png

    img = checker_image(64, 32, columns=4, rows=2)
    write_png(str(tmp_path / "c.png"), img)
    data = (tmp_path / "c.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    mpl_image = pytest.importorskip("matplotlib.image")
    back = mpl_image.imread(str(tmp_path / "c.png"))
    np.testing.assert_array_equal((back[..., :3] * 255).round().astype(np.uint8), img)


# --------------------------------------------------------------------------
# slow: the done-when figures on the large meshes
# --------------------------------------------------------------------------
@pytest.mark.slow
def test_remesh_igea_with_precomputed_sphere(tmp_path):
    """Done-when figures on the 134k igea (its speed is measured by
    scripts/benchmark_remesh.py, not asserted here)."""
    from meshlab_arap_sphere.apps.pipeline import map_file

    src = shared_mesh("igea.ply")
    sphere = tmp_path / "igea.sphere.ply"
    map_file(str(src), str(sphere))
    code = main(["remesh", str(src), "-o", str(tmp_path / "igea.remesh.ply"), "--level", "6",
                 "--sphere", str(sphere), "--report", str(tmp_path / "r.json")])
    assert code == 0
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["vertices"] == 40962
    assert report["hausdorff"]["rms_rel"] < 0.005 and report["hausdorff"]["max_rel"] < 0.03


@pytest.mark.parametrize("objective", [None, "rigidity"])
def test_remesh_reports_the_map_and_its_objective(tmp_path, capsys, objective):
    """Without --sphere the map is made for sampling (or as asked) and the report says so."""
    out, rep = tmp_path / "fish.remesh.ply", tmp_path / "fish.remesh.json"
    flags = [] if objective is None else ["--objective", objective]
    code = main(["remesh", str(REPO / "samples" / "fish.obj"), "-o", str(out), "--level", "3",
                 "--report", str(rep), *flags])
    assert code == 0
    line = capsys.readouterr().out.strip()
    report = json.loads(rep.read_text())
    expected = objective or "sampling"
    assert report["objective"] == expected and f"{expected} map: D_rigidity" in line
    measures = report["map"]
    assert set(measures) >= {"D_rigidity", "D_angle", "D_area", "stretch_L2", "stretch_Linf",
                             "collapse_share"}
    assert measures["collapse_share"] == 0.0 and measures["stretch_Linf"] >= measures["stretch_L2"]
    if expected == "sampling":      # made for sampling: far less inverse stretch than run's map
        assert measures["stretch_L2"] < 2.0
    else:
        assert measures["D_rigidity"] < 0.45
