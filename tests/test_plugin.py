"""meshlab_arap_sphere.MeshSet: native filters unchanged, our filters, layers, attributes, scripts."""
import shutil

import numpy as np
import pytest

pymeshlab = pytest.importorskip("pymeshlab")

import bad_inputs  # noqa: E402
from conftest import CLEAN, assert_bijective_files, icosphere, shared_mesh  # noqa: E402

from meshlab_arap_sphere import MeshSet, filter_list, print_filter_parameter_list  # noqa: E402
from meshlab_arap_sphere.errors import FilterScriptError  # noqa: E402
from meshlab_arap_sphere.meshlab.layers import SPHERE_ATTRIBUTE
from meshlab_arap_sphere.mesh.plyattr import read_ply_vertex_attributes  # noqa: E402

FISH = "fish_low_resolution.obj"


def _arrays(mesh):
    mesh.compact()
    return np.array(mesh.vertex_matrix()), np.array(mesh.face_matrix())


@pytest.fixture(scope="module")
def fish_mapped():
    ms = MeshSet()
    ms.load_new_mesh(str(shared_mesh(FISH)))
    result = ms.generate_spherical_parametrization_arap()
    return ms, result


def test_is_a_pymeshlab_meshset_and_lists_our_filters():
    ms = MeshSet()
    assert isinstance(ms, pymeshlab.MeshSet)
    names = filter_list()
    assert "generate_spherical_parametrization_arap" in names
    assert {"meshing_clean_for_spherical_parametrization", "compute_spherical_initial_map",
            "compute_spherical_parametrization_arap", "apply_spherical_flip_repair"} <= set(names)
    assert not set(names) & set(pymeshlab.filter_list())
    for name in names:
        assert callable(getattr(ms, name))


def test_print_filter_parameter_list(capsys):
    print_filter_parameter_list("generate_spherical_parametrization_arap")
    out = capsys.readouterr().out
    assert "max_iterations : int = 300" in out
    assert "radius : PercentageValue = PureValue(0)" in out
    with pytest.raises(FilterScriptError):
        print_filter_parameter_list("no_such_filter")


def test_native_filters_unchanged_through_subclass():
    ms, ref = MeshSet(), pymeshlab.MeshSet()
    for m in (ms, ref):
        m.create_sphere(subdiv=3)
        m.meshing_remove_duplicate_vertices()
        m.meshing_decimation_quadric_edge_collapse(targetfacenum=300)
    topo = ms.get_topological_measures()
    assert isinstance(topo, dict) and topo["genus"] == 0 and topo["boundary_edges"] == 0
    assert topo == ref.get_topological_measures()
    V, F = _arrays(ms.current_mesh())
    V0, F0 = _arrays(ref.current_mesh())
    assert len(F) <= 300 and np.array_equal(F, F0) and np.array_equal(V, V0)
    with pytest.raises(pymeshlab.PyMeshLabException):
        ms.meshing_merge_close_vertices(threshold=0.1)      # bare float refused, as in pymeshlab


def test_apply_filter_and_method_forms_identical():
    V, F = icosphere(2)
    V = V * np.array([1.0, 0.7, 0.5])
    out = []
    for form in ("method", "apply"):
        ms = MeshSet()
        ms.add_mesh(pymeshlab.Mesh(V, F), "ico")
        kw = dict(init="tutte", max_iterations=30, texcoords=False)
        r = ms.generate_spherical_parametrization_arap(**kw) if form == "method" else \
            ms.apply_filter("generate_spherical_parametrization_arap", **kw)
        out.append((r, _arrays(ms.current_mesh())))
    (r1, (U1, F1)), (r2, (U2, F2)) = out
    assert r1 == r2 and np.array_equal(U1, U2) and np.array_equal(F1, F2)


def test_bad_parameters_refused():
    ms = MeshSet()
    ms.create_sphere(subdiv=1)
    with pytest.raises(FilterScriptError, match="unknown parameter"):
        ms.generate_spherical_parametrization_arap(iterations=3)
    with pytest.raises(FilterScriptError, match="PercentageValue"):
        ms.generate_spherical_parametrization_arap(radius=2.0)
    with pytest.raises(FilterScriptError, match="one of"):
        ms.compute_spherical_initial_map(method="spectral")
    with pytest.raises(FilterScriptError, match="compute_spherical_initial_map first"):
        ms.compute_spherical_parametrization_arap()     # needs compute_spherical_initial_map first


def test_generate_two_layers_certified_and_sphere_eval(fish_mapped, tmp_path):
    ms, result = fish_mapped
    assert ms.mesh_number() == 2
    assert result["certified"] and result["flipped"] == 0 and abs(result["degree"] - 1) < 1e-9
    assert result["iterations"] + result["polish_iterations"] >= 1 and result["radius"] > 0
    source_id, sphere_id = ms.sphere_layers()
    V, F = _arrays(ms.mesh(source_id))
    U, G = _arrays(ms.mesh(sphere_id))
    V_in, F_in = pymeshlab_load(shared_mesh(FISH))
    assert np.array_equal(V, V_in) and np.array_equal(F, G)
    r = np.linalg.norm(U, axis=1)
    assert np.ptp(r) / r.mean() < 1e-9
    assert np.array_equal(ms.mesh(source_id).vertex_custom_point_attribute_matrix(SPHERE_ATTRIBUTE), U)
    q = ms.mesh(sphere_id).face_scalar_array()
    assert len(q) == len(F) and np.all(q >= 0) and q.max() > 0
    assert ms.mesh(sphere_id).has_wedge_tex_coord()
    ms.set_current_mesh(source_id)
    ms.save_current_mesh(str(tmp_path / "mesh.ply"), save_wedge_texcoord=False)
    ms.set_current_mesh(sphere_id)
    ms.save_current_mesh(str(tmp_path / "sphere.ply"), save_wedge_texcoord=False)
    assert_bijective_files(tmp_path / "mesh.ply", tmp_path / "sphere.ply")


def pymeshlab_load(path):
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(path))
    return _arrays(ms.current_mesh())     # copy while ms is alive (meshes are references)


def test_sphere_attribute_survives_ply_round_trip(fish_mapped, tmp_path):
    ms, _ = fish_mapped
    source_id, sphere_id = ms.sphere_layers()
    ms.set_current_mesh(source_id)
    path = tmp_path / "with_attr.ply"
    ms.save_current_mesh(str(path), binary=True, **{f"__ca_vp__{SPHERE_ATTRIBUTE}": True})
    back = read_ply_vertex_attributes(path)
    U = ms.mesh(sphere_id).vertex_matrix()
    assert back[SPHERE_ATTRIBUTE].shape == U.shape
    assert np.array_equal(back[SPHERE_ATTRIBUTE], U)          # binary double: bit exact
    assert np.array_equal(np.c_[back["x"], back["y"], back["z"]], ms.mesh(source_id).vertex_matrix())


@pytest.mark.parametrize("source", ["pinched", "cow.obj"])
def test_stepwise_filters_certified(source, tmp_path):
    """A pinched vertex to split: generated (tests/bad_inputs.py), and the real cow.obj from ../shared."""
    if source == "pinched":
        path = tmp_path / "pinched.obj"
        bad_inputs.write_obj(path, *bad_inputs.pinched_sphere())
    else:
        path = shared_mesh(source, "dirty")
    ms = MeshSet()
    ms.load_new_mesh(str(path))
    n_before = ms.current_mesh().vertex_number()
    r = ms.meshing_clean_for_spherical_parametrization()
    assert r["changed"] and ms.get_topological_measures()["genus"] == 0
    assert ms.current_mesh().vertex_number() == n_before + 1           # the pinched vertex split
    assert ms.compute_spherical_initial_map(method="tutte")["method"] == "tutte"
    arap = ms.compute_spherical_parametrization_arap(max_iterations=20)
    assert arap["iterations"] >= 1
    rep = ms.apply_spherical_flip_repair()
    assert rep["flipped_after"] == 0 and rep["certified"]
    assert ms.mesh_number() == 1


def test_saved_script_replays_to_same_sphere(tmp_path):
    from meshlab_arap_sphere import run_filter_script

    path = str(shared_mesh(FISH))
    ms = MeshSet()
    ms.load_new_mesh(path)
    ms.meshing_remove_unreferenced_vertices()
    ms.generate_spherical_parametrization_arap(max_iterations=40)
    ms.get_topological_measures()
    script = tmp_path / "session.mlx"
    ms.save_filter_script(str(script))
    text = script.read_text()
    assert text.count("<pyfilter") == 1 and "Remove Unreferenced Vertices" in text
    assert "Delete Current Mesh" not in text                  # our layer bookkeeping is not recorded
    replay = MeshSet()
    replay.load_new_mesh(path)
    run_filter_script(str(script), replay)
    assert replay.mesh_number() == 2
    assert np.array_equal(replay.current_mesh().vertex_matrix(), ms.mesh(ms.sphere_layers()[1]).vertex_matrix())
    # MeshLab's own loader skips <pyfilter> and runs the native steps
    native = pymeshlab.MeshSet()
    native.load_new_mesh(path)
    native.load_filter_script(str(script))
    native.apply_filter_script()
    assert native.mesh_number() == 1


DOC_SECTIONS = ("## Use from pymeshlab", "## Filter scripts")


def _doc_blocks():
    """The ```python blocks of the pymeshlab and filter-script sections (README.md or docs/)."""
    import re

    from conftest import REPO
    for page in (REPO / "README.md", REPO / "docs" / "python.md", REPO / "docs" / "pymeshlab.md"):
        text = page.read_text(encoding="utf-8") if page.exists() else ""
        sections = "".join(text.split(title, 1)[1].split("\n## ", 1)[0] for title in DOC_SECTIONS
                           if title in text)
        blocks = re.findall(r"```python\n(.*?)```", sections, re.S)
        if blocks:
            return blocks
    return []


@pytest.mark.parametrize("index", [0, 1])
def test_doc_examples_run(index, tmp_path, monkeypatch):
    """The first examples of the pymeshlab sections run (each after those before it, as a reader
    would), in a folder holding a copy of samples/.  Examples that read
    $ARAP_SPHERE_SHARED/meshes/clean/fish_low_resolution.obj get a folder of that layout holding
    the shipped fish when ../shared is absent."""
    from conftest import REPO, SHARED
    shared = SHARED
    if not (CLEAN / FISH).exists():
        shared = tmp_path / "shared"
        (shared / "meshes" / "clean").mkdir(parents=True)
        shutil.copyfile(shared_mesh(FISH), shared / "meshes" / "clean" / FISH)
    monkeypatch.setenv("ARAP_SPHERE_SHARED", str(shared))
    work = tmp_path / "work"
    shutil.copytree(REPO / "samples", work / "samples")
    monkeypatch.chdir(work)
    blocks = _doc_blocks()
    assert len(blocks) >= 2
    namespace = {}
    for i, block in enumerate(blocks[:index + 1]):
        exec(compile(block, f"doc block {i}", "exec"), namespace)
    assert any(p.suffix in (".ply", ".mlx") for p in work.iterdir())      # the examples wrote their files


# --------------------------------------------------------------------------
# generate_resampled_icosphere_through_sphere
# --------------------------------------------------------------------------
REMESH = "generate_resampled_icosphere_through_sphere"


def test_remesh_filter_listed_with_parameters(capsys):
    assert REMESH in filter_list()
    print_filter_parameter_list(REMESH)
    out = capsys.readouterr().out
    assert "level : int = 6" in out and "vertices : int = 0" in out
    assert "objective : str = 'sampling'" in out      # the remesh filter maps for sampling
    ms = MeshSet()
    ms.create_sphere(subdiv=1)
    with pytest.raises(FilterScriptError, match="<= 9"):
        ms.apply_filter(REMESH, level=10)


def test_remesh_filter_new_closed_genus0_layer():
    from meshlab_arap_sphere.core.validation import check_mesh

    ms = MeshSet()
    ms.load_new_mesh(str(shared_mesh(FISH)))
    r = ms.generate_resampled_icosphere_through_sphere(level=3)      # no sphere yet: computed
    assert r["sphere"] == "computed" and ms.mesh_number() == 2
    assert ms.current_mesh_id() == r["remeshed_layer"]
    assert ms.current_mesh().label() == shared_mesh(FISH).name + "_remeshed"
    V, F = _arrays(ms.current_mesh())
    assert r["vertices"] == len(V) == 642 and r["faces"] == len(F) == 1280
    facts = check_mesh(V, F)
    assert facts.genus == 0
    assert 0 < r["hausdorff_rms"] < 0.01 and r["hausdorff_rms"] <= r["hausdorff_max"] < 0.06


def test_remesh_filter_reuses_sphere_and_replays(tmp_path):
    from meshlab_arap_sphere import run_filter_script

    path = str(shared_mesh(FISH))
    ms = MeshSet()
    ms.load_new_mesh(path)
    g = ms.generate_spherical_parametrization_arap()
    on_sphere = ms.generate_resampled_icosphere_through_sphere(level=3)   # current = sphere layer
    assert on_sphere["sphere"] == "sphere layer" and ms.mesh_number() == 3
    remeshed = _arrays(ms.current_mesh())
    script = tmp_path / "remesh.mlx"
    ms.save_filter_script(str(script))
    text = script.read_text()
    assert text.count("<pyfilter") == 2 and f'<pyfilter name="{REMESH}"' in text
    replay = MeshSet()
    replay.load_new_mesh(path)
    _, results = run_filter_script(str(script), replay)
    assert replay.mesh_number() == 3 and _same_remesh_result(results[-1], on_sphere)
    assert np.array_equal(replay.current_mesh().vertex_matrix(), remeshed[0])
    # the source layer's sphere_position attribute gives the same remesh
    ms.set_current_mesh(g["source_layer"])
    on_source = ms.apply_filter(REMESH, vertices=600)                     # level 3 via vertices
    assert on_source["sphere"] == "attribute" and on_source["level"] == 3
    assert np.allclose(_arrays(ms.current_mesh())[0], remeshed[0], rtol=0, atol=1e-9)


def _same_remesh_result(a, b):
    """Equal result dicts; pymeshlab's Hausdorff sampling is random, so those two only nearly."""
    keys = ("hausdorff_rms", "hausdorff_max")
    return ({k: v for k, v in a.items() if k not in keys} == {k: v for k, v in b.items() if k not in keys}
            and all(abs(a[k] - b[k]) <= 0.05 * b[k] for k in keys))


def test_remesh_filter_apply_and_method_forms_identical():
    out = []
    for form in ("method", "apply"):
        ms = MeshSet()
        ms.load_new_mesh(str(shared_mesh(FISH)))
        ms.generate_spherical_parametrization_arap()
        r = ms.generate_resampled_icosphere_through_sphere(level=3) if form == "method" else \
            ms.apply_filter(REMESH, level=3)
        out.append((r, _arrays(ms.current_mesh())))
    (r1, (V1, F1)), (r2, (V2, F2)) = out
    assert _same_remesh_result(r1, r2) and np.array_equal(V1, V2) and np.array_equal(F1, F2)
