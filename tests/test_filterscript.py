"""Filter scripts: safe parsing, validation before running, presets, the `script` subcommand."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

pymeshlab = pytest.importorskip("pymeshlab")

import bad_inputs  # noqa: E402
from conftest import check_sphere_files, pymeshlab_sample, shared_mesh  # noqa: E402

from meshlab_arap_sphere.errors import FilterScriptError  # noqa: E402
from meshlab_arap_sphere.meshlab.scriptfile import native_python_name, parse_filter_script  # noqa: E402
from meshlab_arap_sphere.presets import PRESETS, preset_path  # noqa: E402

HEAD = "<!DOCTYPE FilterScript>\n<FilterScript>\n"
BAD_SCRIPTS = {
    "billion_laughs": ('<?xml version="1.0"?>\n<!DOCTYPE lolz [\n <!ENTITY lol "lol">\n'
                       ' <!ENTITY lol2 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">\n]>\n'
                       "<FilterScript><filter name=\"&lol2;\"/></FilterScript>\n", "line 2"),
    "external_entity": ('<?xml version="1.0"?>\n<!DOCTYPE FilterScript [\n <!ENTITY x SYSTEM "file:///etc/passwd">\n]>\n'
                        "<FilterScript><filter name=\"&x;\"/></FilterScript>\n", "line 2"),
    "unknown_native": (HEAD + ' <filter name="Remove Duplicate Faces"/>\n <filter name="Make It Pretty"/>\n'
                       "</FilterScript>\n", "line 4"),
    "unknown_ours": (HEAD + ' <pyfilter name="generate_spherical_parametrization_magic"/>\n</FilterScript>\n',
                     "line 3"),
    "ours_as_filter": (HEAD + ' <filter name="generate_spherical_parametrization_arap"/>\n</FilterScript>\n',
                       "line 3"),
    "wrong_type_ours": (HEAD + ' <pyfilter name="generate_spherical_parametrization_arap">\n'
                        '  <Param name="max_iterations" type="RichInt" value="many"/>\n </pyfilter>\n'
                        "</FilterScript>\n", "line 4"),
    "wrong_type_native": (HEAD + ' <filter name="Close Holes">\n'
                          '  <Param name="MaxHoleSize" type="RichInt" value="3.5e"/>\n </filter>\n'
                          "</FilterScript>\n", "line 4"),
    "unknown_param": (HEAD + ' <filter name="Close Holes">\n'
                      '  <Param name="MaxHolez" type="RichInt" value="3"/>\n </filter>\n</FilterScript>\n',
                      "line 4"),
    "not_xml": (HEAD + ' <filter name="Close Holes">\n</FilterScript>\n', "line 4"),
    "wrong_root": ("<Script/>\n", "root"),
}


@pytest.mark.parametrize("kind", sorted(BAD_SCRIPTS))
def test_bad_scripts_refused_with_line(tmp_path, kind):
    text, where = BAD_SCRIPTS[kind]
    path = tmp_path / f"{kind}.mlx"
    path.write_text(text)
    with pytest.raises(FilterScriptError, match=where):
        parse_filter_script(path)


def test_missing_and_oversized_scripts(tmp_path):
    with pytest.raises(FilterScriptError, match="no such file"):
        parse_filter_script(tmp_path / "nope.mlx")
    big = tmp_path / "big.mlx"
    big.write_text(HEAD + "<!--" + "x" * (1 << 20) + "-->\n</FilterScript>\n")
    with pytest.raises(FilterScriptError, match="refused"):
        parse_filter_script(big)


@pytest.mark.parametrize("kind", ["billion_laughs", "external_entity", "unknown_native", "wrong_type_ours",
                                  "missing"])
def test_cli_refuses_bad_script_and_writes_nothing(tmp_path, kind):
    script = tmp_path / f"{kind}.mlx"
    if kind != "missing":
        script.write_text(BAD_SCRIPTS[kind][0])
    out = tmp_path / "out.ply"
    proc = subprocess.run([sys.executable, "-m", "meshlab_arap_sphere", "script", str(script),
                           str(shared_mesh("fish_low_resolution.obj")), "-o", str(out),
                           "--report", str(tmp_path / "r.json")], capture_output=True, text=True)
    assert proc.returncode == 1
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, proc.stderr
    assert sorted(os.listdir(tmp_path)) == ([script.name] if kind != "missing" else [])


def test_display_names_resolve_like_pymeshlab_writes_them(tmp_path):
    names = ["meshing_remove_duplicate_vertices", "meshing_remove_duplicate_faces", "meshing_remove_null_faces",
             "meshing_remove_connected_component_by_face_number", "meshing_close_holes",
             "meshing_re_orient_faces_coherently", "meshing_repair_non_manifold_edges",
             "get_topological_measures"]
    ms = pymeshlab.MeshSet()
    ms.create_sphere(subdiv=2)
    for name in names:
        ms.apply_filter(name)
    ms.save_filter_script(str(tmp_path / "n.mlx"))
    steps = parse_filter_script(tmp_path / "n.mlx")        # pymeshlab's own output is accepted
    assert [s.python_name for s in steps] == ["create_sphere"] + names
    assert native_python_name("Make It Pretty") is None


def test_presets_shipped_and_valid():
    for name in PRESETS:
        assert os.path.isfile(preset_path(name))
        parse_filter_script(preset_path(name))
        native = pymeshlab.MeshSet()          # MeshLab's own loader accepts them (skips <pyfilter>)
        native.load_filter_script(preset_path(name))


def _preset_input(tmp_path, mesh, kind):
    if kind == "pymeshlab":
        return pymeshlab_sample(mesh)
    if kind == "generated":
        path = tmp_path / "in" / mesh
        path.parent.mkdir()
        bad_inputs.write_obj(path, *bad_inputs.pinched_sphere())
        return path
    return shared_mesh(mesh, kind)


def _run_preset(tmp_path, preset, src_mesh):
    """Run ``script PRESET MESH``; check the report, and the map with the independent checker."""
    out, src, rep = tmp_path / "s.ply", tmp_path / "m.ply", tmp_path / "r.json"
    cmd = [sys.executable, "-m", "meshlab_arap_sphere", "script", preset, str(src_mesh),
           "-o", str(out), "--report", str(rep)]
    if preset != "clean_only.mlx":
        cmd += ["--cleaned", str(src)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(rep.read_text())
    if preset == "clean_only.mlx":
        assert report["certificate"] is None and out.exists()
        return out
    assert report["certificate"]["certified"]
    ev = check_sphere_files(src, out)
    assert ev["flipped"] == 0 and abs(ev["degree"] - 1) < 1e-6
    return src


@pytest.mark.parametrize("preset,mesh,kind", [("sphere_full_chain.mlx", "fish_low_resolution.obj", "clean"),
                                              ("sphere_raw_scan.mlx", "bone.ply", "pymeshlab"),
                                              ("sphere_raw_scan.mlx", "cow.obj", "dirty"),
                                              ("clean_only.mlx", "pinched.obj", "generated")])
def test_presets_on_real_and_generated_meshes(tmp_path, preset, mesh, kind):
    """fish (clean), pymeshlab's bone.ply (359 unreferenced vertices), cow.obj (../shared; a pinched
    vertex) and a generated pinched vertex: each preset cleans what it must and maps when it should."""
    from meshlab_arap_sphere.core.validation import check_mesh
    from meshlab_arap_sphere.mesh.io import load_mesh

    path = _preset_input(tmp_path, mesh, kind)
    V0, F0 = load_mesh(path)
    V, F = load_mesh(_run_preset(tmp_path, preset, path))      # the cleaned mesh
    check_mesh(V, F)
    expected = {"clean": len(V0), "pymeshlab": len(np.unique(F0)), "dirty": len(V0) + 1,
                "generated": len(V0) + 1}[kind]                 # unused vertices dropped, pinches split
    assert len(V) == expected


@pytest.mark.slow
def test_full_chain_on_dirty_Y(tmp_path):
    _run_preset(tmp_path, "sphere_full_chain.mlx", shared_mesh("Y.off", "dirty"))
