"""End-to-end tests of the pipeline through the command line (subprocesses).

* every file tests/bad_inputs.py writes (the kinds of
  ../shared/tools/make_bad_inputs.py), judged by its prefix
  (reject_* / clean_* / any_*), with ../shared/tools/sphere_eval.py, or
  conftest's reference_evaluate without ../shared, as the independent check of
  the maps;
* awkward meshes made by tests/bad_inputs.py (genus 4, a valid mesh with two
  coincident vertices, a pinched vertex) and their real counterparts in
  ../shared/meshes/dirty (fertility.off, cow.off, cow.obj; those skip without
  ../shared); a real mesh with unreferenced vertices from pymeshlab's samples;
  the large dirty meshes Y.off and stanford-bunny.obj (slow, ../shared);
* the hard shipped meshes (thin limbs; slow);
* map_file's all-or-nothing contract (in-process, failures injected);
* the JSON report of samples/fish.obj.
"""
import json
import math
import os
import pathlib

import numpy as np
import pytest

import bad_inputs
from conftest import (CAT, HUMAN, REPO, assert_bijective_files, data_mesh, icosphere, pymeshlab_sample,
                      shared_mesh)
from conftest import run_cli as conftest_run_cli
from meshlab_arap_sphere import errors
from meshlab_arap_sphere.apps import pipeline
from meshlab_arap_sphere.core.start import auto_start

FISH = REPO / "samples" / "fish.obj"

#: Everything bad_inputs.py writes (test_generator_writes_exactly_these notices a new file).
BAD_INPUTS = [
    "reject_genus1_torus.obj", "reject_open_cap.obj", "reject_two_components.obj",
    "reject_nan_vertex.obj", "reject_empty.obj", "reject_garbage.ply", "any_bad_index.obj",
    "reject_nonmanifold_vertex.obj", "clean_inverted_sphere.obj", "clean_triangle_soup.obj",
    "clean_small_hole.obj", "clean_with_debris.obj", "clean_unreferenced_vertex.obj",
]
#: What the one ``error:`` line must mention for each reject_* file.
REJECT_MESSAGE = {
    "reject_genus1_torus.obj": "genus 1",
    "reject_open_cap.obj": "not closed",
    "reject_two_components.obj": "2 connected components",
    "reject_nan_vertex.obj": "not finite",
    "reject_empty.obj": "empty",
    "reject_garbage.ply": "cannot be read",
    "reject_nonmanifold_vertex.obj": "connected components",
}
REPORT_TIMINGS = ("load", "clean", "init", "arap", "repair", "save", "total")
REPORT_METRICS = ("D_area", "D_angle", "D_rigidity", "D_rigidity_worst", "collapse_share")


# ---------------------------------------------------------------- helpers


def run_cli(*args, timeout=600):
    return conftest_run_cli(*args, cwd=REPO, timeout=timeout)


def map_into(input_path, out_dir, *extra):
    """Run ``run INPUT -o out/sphere.ply --report out/report.json --cleaned out/cleaned.ply``.

    Returns (CompletedProcess, {'output', 'report', 'cleaned'} paths).
    """
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"output": out_dir / "sphere.ply", "report": out_dir / "report.json",
             "cleaned": out_dir / "cleaned.ply"}
    result = run_cli("run", input_path, "-o", paths["output"], "--report", paths["report"],
                     "--cleaned", paths["cleaned"], *extra)
    return result, paths


def assert_no_traceback(result):
    assert "Traceback" not in result.stderr and "Traceback" not in result.stdout, result.stderr[-3000:]


def assert_rejected(result, out_dir, mentions=None):
    """Exit 1, exactly one stderr line ``error: ...``, nothing (not even a temp file) written."""
    assert_no_traceback(result)
    assert result.returncode == 1, (result.returncode, result.stdout, result.stderr[-3000:])
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    if mentions is not None:
        assert mentions in lines[0], lines[0]
    assert os.listdir(out_dir) == []
    return lines[0]


def assert_certified(result, paths):
    """Exit 0, the three files (and nothing else) written, the report certified."""
    assert_no_traceback(result)
    assert result.returncode == 0, (result.returncode, result.stdout, result.stderr[-3000:])
    assert sorted(os.listdir(paths["output"].parent)) == ["cleaned.ply", "report.json", "sphere.ply"]
    report = json.loads(paths["report"].read_text())
    assert report["certificate"]["certified"] is True, report["certificate"]
    return report


def assert_bijective(paths):
    """The independent checker on (cleaned mesh, sphere mesh): no flip, no degenerate face, degree 1."""
    return assert_bijective_files(paths["cleaned"], paths["output"])


def pymeshlab_load(path):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(path))
    m = ms.current_mesh()
    return np.array(m.vertex_matrix(), dtype=np.float64), np.array(m.face_matrix(), dtype=np.int64)


# ---------------------------------------------------------------- bad inputs


@pytest.fixture(scope="module")
def bad_dir(bad_input_dirs):
    """Directory with bad_inputs.py's files, coordinates written as make_bad_inputs.py does with numpy 2."""
    return bad_input_dirs["numpy2"]


def test_generator_writes_exactly_these(bad_dir):
    assert sorted(os.listdir(bad_dir)) == sorted(BAD_INPUTS)


@pytest.mark.parametrize("name", BAD_INPUTS)
def test_bad_input_end_to_end(bad_dir, name, tmp_path):
    out = tmp_path / "out"
    result, paths = map_into(bad_dir / name, out)
    if name.startswith("reject_"):
        assert_rejected(result, out, REJECT_MESSAGE[name])
    elif name.startswith("clean_"):
        assert_certified(result, paths)
        assert_bijective(paths)
    else:  # any_*: either outcome, but clean
        assert name.startswith("any_")
        assert_no_traceback(result)
        assert result.returncode in (0, 1), (result.returncode, result.stderr[-3000:])
        if result.returncode == 1:
            assert_rejected(result, out)
        else:
            assert_certified(result, paths)
            assert_bijective(paths)


def test_bad_index_names_the_face(bad_dir, tmp_path):
    """any_bad_index.obj (np.float64(...) coordinates) is read by meshio's own parser: the bad face is named."""
    result, _ = map_into(bad_dir / "any_bad_index.obj", tmp_path)
    line = assert_rejected(result, tmp_path)
    assert "face 1281" in line and "vertex 692" in line and "642" in line


# ---------------------------------------------------------------- awkward and real dirty meshes


def _awkward_input(tmp_path, kind, source):
    """(input path, expected vertices of the map or None): the generated mesh or its ../shared original."""
    if source == "shared":
        name, n_vertices = {"genus4": ("fertility.off", None), "coincident": ("cow.off", 2762),
                            "pinched": ("cow.obj", 2904)}[kind]
        return shared_mesh(name, "dirty"), n_vertices
    if kind == "genus4":
        V, F = bad_inputs.genus_surface(4)
    elif kind == "coincident":
        V, F, _ = bad_inputs.coincident_trap()
    else:
        V, F = bad_inputs.pinched_sphere()
    path = tmp_path / "in" / f"{kind}.obj"
    path.parent.mkdir()
    bad_inputs.write_obj(path, V, F)
    return path, len(V) + (kind == "pinched")


@pytest.mark.parametrize("source", ["generated", "shared"])
def test_genus_4_rejected(tmp_path, source):
    src, _ = _awkward_input(tmp_path, "genus4", source)
    result, _ = map_into(src, tmp_path / "out")
    assert_rejected(result, tmp_path / "out", "genus 4")


@pytest.mark.parametrize("source", ["generated", "shared"])
def test_coincident_vertices_left_intact(tmp_path, source):
    """A valid mesh with two vertices at one position (cow.off: 621/2761) must not be merged:
    OUTPUT has exactly the input's faces."""
    src, n_vertices = _awkward_input(tmp_path, "coincident", source)
    result, paths = map_into(src, tmp_path / "out")
    report = assert_certified(result, paths)
    assert report["cleaning"]["changed"] is False and report["cleaning"]["steps"] == []
    V0, F0 = pymeshlab_load(src)
    U, G = pymeshlab_load(paths["output"])
    assert len(V0) == len(U) == n_vertices
    np.testing.assert_array_equal(G, F0)
    assert_bijective(paths)


@pytest.mark.parametrize("source", ["generated", "shared"])
def test_pinched_vertex_split(tmp_path, source):
    src, n_vertices = _awkward_input(tmp_path, "pinched", source)
    result, paths = map_into(src, tmp_path / "out")
    report = assert_certified(result, paths)
    assert report["vertices"] == n_vertices
    assert len(pymeshlab_load(paths["output"])[0]) == n_vertices
    assert [s["step"] for s in report["cleaning"]["steps"]] == ["split_non_manifold_vertices"]
    assert_bijective(paths)
    if source == "shared":      # the split's two vertices at one point no longer spoil the start
        assert report["init"]["used"] == "progressive" and "first_start" not in report["init"]


def test_real_mesh_with_unreferenced_vertices(tmp_path):
    """pymeshlab's bone.ply: 359 of its 1872 vertices are used by no face."""
    result, paths = map_into(pymeshlab_sample("bone.ply"), tmp_path)
    report = assert_certified(result, paths)
    assert report["vertices"] == 1513 and report["input"]["vertices"] == 1872
    steps = [(s["step"], s["count"]) for s in report["cleaning"]["steps"]]
    assert steps == [("remove_unreferenced_vertices", 359)]
    assert assert_bijective(paths)["vertices"] == 1513


def test_real_dirty_shark(tmp_path):
    """Inward oriented, with 4 zero-area faces (shipped; ../shared's when present)."""
    result, paths = map_into(shared_mesh("shark.ply", "dirty"), tmp_path)
    report = assert_certified(result, paths)
    assert report["vertices"] == 2560 and report["cleaning"]["changed"] is True
    assert "reorient" in [s["step"] for s in report["cleaning"]["steps"]]
    assert assert_bijective(paths)["vertices"] == 2560


def test_real_dirty_target_needs_a_larger_hole_limit(tmp_path):
    """6 holes, the largest 1.72 x sqrt(area) long: refused by default, closed and mapped with
    --max-hole-size 2."""
    src = shared_mesh("target.ply", "dirty")
    result, _ = map_into(src, tmp_path / "default")
    line = assert_rejected(result, tmp_path / "default", "34 edges")
    assert "--max-hole-size" in line
    result, paths = map_into(src, tmp_path / "raised", "--max-hole-size", "2")
    report = assert_certified(result, paths)
    assert "close_holes" in [s["step"] for s in report["cleaning"]["steps"]]
    assert report["vertices"] >= 1715
    assert_bijective(paths)


@pytest.mark.slow
@pytest.mark.parametrize("name", [HUMAN, CAT])
def test_hard_shipped_meshes(name, tmp_path):
    """Thin limbs (decimated SMPL woman, cat): the conformal start crushes them; still certified."""
    result, paths = map_into(data_mesh(name), tmp_path)
    report = assert_certified(result, paths)
    assert report["cleaning"]["changed"] is False
    ev = assert_bijective(paths)
    assert ev["area_matched"]["collapse_share"] <= 0.05, ev["area_matched"]


@pytest.mark.slow
@pytest.mark.parametrize("name, n_vertices, rigidity_limit, start", [
    # 67 % of its area in huge triangles beside 0.004-degree slivers: the progressive
    # start's map is poor (objective 60), the harmonic one gives 0.667 (it did as the
    # third start after two polishes stalled, 35 s; 1.61 with the backtracking from the
    # full step, 3.18 checking for turning faces only now and then)
    ("Y.off", 16166, 1.0, "harmonic"),
    ("stanford-bunny.obj", 34834, 0.26, "progressive")])    # measured 0.2413
def test_large_dirty_meshes(name, n_vertices, rigidity_limit, start, tmp_path):
    result, paths = map_into(shared_mesh(name, "dirty"), tmp_path)
    report = assert_certified(result, paths)
    assert report["init"]["used"] == start
    assert report["vertices"] == n_vertices
    assert report["cleaning"]["changed"] is True
    # a stopping rule that gives up early on slowly converging meshes shows here
    assert report["metrics"]["D_rigidity"] <= rigidity_limit
    ev = assert_bijective(paths)
    assert ev["vertices"] == n_vertices


# ---------------------------------------------------------------- all or nothing (in-process)


@pytest.fixture
def small_input(tmp_path):
    """An inward-oriented icosphere (cleaning re-orients it) in its own folder."""
    from meshlab_arap_sphere.mesh.io import save_mesh

    V, F = icosphere(2)
    path = tmp_path / "in" / "ico.ply"
    path.parent.mkdir()
    save_mesh(path, V * 2.0, F[:, ::-1])
    return path


@pytest.mark.parametrize("exc", [errors.MeshInputError("disk full (injected)"), KeyboardInterrupt()])
def test_failed_second_save_leaves_nothing(small_input, tmp_path, monkeypatch, exc):
    out = tmp_path / "out"
    out.mkdir()
    real_save = pipeline.save_mesh
    saved = []

    def flaky_save(path, *args, **kwargs):
        if saved:
            raise exc
        real_save(path, *args, **kwargs)
        saved.append(path)

    monkeypatch.setattr(pipeline, "save_mesh", flaky_save)
    with pytest.raises(type(exc)):
        pipeline.map_file(str(small_input), str(out / "sphere.ply"), cleaned_path=str(out / "cleaned.ply"),
                          report_path=str(out / "report.json"))
    assert len(saved) == 1 and pathlib.Path(saved[0]).name == "sphere.ply"   # the first save did happen
    assert os.listdir(out) == []
    assert os.listdir(small_input.parent) == ["ico.ply"]


def test_failed_report_write_removes_the_meshes(small_input, tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()

    def failing_write(path, value):
        raise errors.ArapSphereError(f"{path}: cannot write (injected)")

    monkeypatch.setattr(pipeline, "write_json", failing_write)
    with pytest.raises(errors.ArapSphereError, match="injected"):
        pipeline.map_file(str(small_input), str(out / "sphere.ply"), cleaned_path=str(out / "cleaned.ply"),
                          report_path=str(out / "report.json"))
    assert os.listdir(out) == []


def test_map_file_success_in_process(small_input, tmp_path):
    """The same input without injected failures: all three files, certified (the control case)."""
    out = tmp_path / "out"
    out.mkdir()
    report = pipeline.map_file(str(small_input), str(out / "sphere.ply"), cleaned_path=str(out / "cleaned.ply"),
                               report_path=str(out / "report.json"))
    assert report["certificate"]["certified"] is True and report["mesh_changed_by_cleaning"] is True
    assert [s["step"] for s in report["cleaning"]["steps"]] == ["reorient"]
    assert sorted(os.listdir(out)) == ["cleaned.ply", "report.json", "sphere.ply"]


# ---------------------------------------------------------------- the report


@pytest.fixture(scope="module")
def fish_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("fish")
    result, paths = map_into(FISH, out)
    return result, paths


def _finite(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def test_fish_report_contents(fish_run):
    result, paths = fish_run
    report = assert_certified(result, paths)
    for key in ("input", "cleaning", "init", "radius", "iterations", "energy_history", "timings",
                "metrics", "certificate"):
        assert key in report, key
    assert report["input"]["path"] == str(FISH) and report["input"]["vertices"] > 0
    assert report["input"]["faces"] > 0
    assert isinstance(report["cleaning"]["changed"], bool) and isinstance(report["cleaning"]["steps"], list)
    assert report["options"]["init"] == "auto"
    assert report["init"]["requested"] == "auto"
    assert report["init"]["used"] == auto_start(report["input"]["faces"])
    assert _finite(report["radius"]) and report["radius"] > 0
    assert isinstance(report["iterations"], int) and report["iterations"] >= 0
    history = report["energy_history"]
    assert len(history) > 0 and all(_finite(e) for e in history)
    for key in REPORT_TIMINGS:
        assert _finite(report["timings"][key]) and report["timings"][key] >= 0, key
    assert report["timings"]["total"] >= report["timings"]["load"]
    for key in REPORT_METRICS:
        assert _finite(report["metrics"][key]), key
    assert 0 <= report["metrics"]["collapse_share"] <= 1
    assert report["certificate"]["certified"] is True


def test_fish_output_radius_matches_report(fish_run):
    result, paths = fish_run
    report = assert_certified(result, paths)
    U, _ = pymeshlab_load(paths["output"])
    r = np.linalg.norm(U, axis=1)
    np.testing.assert_allclose(r, report["radius"], rtol=1e-9)


def test_unit_sphere(tmp_path):
    result, paths = map_into(FISH, tmp_path, "--unit-sphere", "--init", "tutte")
    report = assert_certified(result, paths)
    assert report["init"]["requested"] == "tutte" and report["options"]["unit_sphere"] is True
    U, _ = pymeshlab_load(paths["output"])
    np.testing.assert_allclose(np.linalg.norm(U, axis=1), 1.0, atol=1e-12)
    assert report["radius"] == pytest.approx(1.0)
