"""The per-mesh collection filters (meshlab/collection_filters.py): canonical rotation, harmonic
coefficients and reconstruction, through the MeshSet and through .mlx scripts; shipped meshes only."""
import numpy as np
import pytest

pymeshlab = pytest.importorskip("pymeshlab")

from conftest import REPO, icosphere  # noqa: E402

from meshlab_arap_sphere import MeshSet, filter_list, print_filter_parameter_list, run_filter_script  # noqa: E402
from meshlab_arap_sphere.core.geometry.frame import model_alignment, principal_frame  # noqa: E402
from meshlab_arap_sphere.core.geometry.metrics import certify  # noqa: E402
from meshlab_arap_sphere.core.products.harmonics import (harmonic_reconstruction_errors,  # noqa: E402
                                                         sphere_vertex_weights)
from meshlab_arap_sphere.errors import ArapSphereError, FilterScriptError, HarmonicDegreeError  # noqa: E402
from meshlab_arap_sphere.meshlab.layers import SPHERE_ATTRIBUTE  # noqa: E402

FISH = REPO / "samples" / "fish.obj"
ROTATE = "apply_spherical_canonical_rotation"
COEFFICIENTS = "get_spherical_harmonic_coefficients"
RECONSTRUCT = "generate_surface_reconstruction_spherical_harmonics"
#: a quick map in the start's frame (so that the rotation has something to do)
QUICK = dict(frame="start", polish=False, max_iterations=60)


def _arrays(mesh):
    mesh.compact()
    return np.array(mesh.vertex_matrix(), np.float64), np.array(mesh.face_matrix(), np.int64)


def _mapped(**options):
    ms = MeshSet()
    ms.load_new_mesh(str(FISH))
    ms.generate_spherical_parametrization_arap(**(QUICK | options))
    return ms


@pytest.fixture(scope="module")
def fish_start():
    """(V, F, U) of the fish's quick map in the start's frame."""
    ms = _mapped()
    source_id, sphere_id = ms.sphere_layers()
    V, F = _arrays(ms.mesh(source_id))
    return V, F, _arrays(ms.mesh(sphere_id))[0]


def test_listed_with_their_parameters(capsys):
    assert {ROTATE, COEFFICIENTS, RECONSTRUCT} <= set(filter_list())
    print_filter_parameter_list(COEFFICIENTS)
    out = capsys.readouterr().out
    assert "degree : int = 16" in out and "npz_path : str = ''" in out
    print_filter_parameter_list(RECONSTRUCT)
    assert "connectivity : str = 'icosphere' (one of 'icosphere', 'sphere')" in capsys.readouterr().out


@pytest.mark.parametrize("current", ["sphere layer", "source layer"])
def test_canonical_rotation_turns_both_copies_of_the_map(fish_start, current):
    V, F, U = fish_start
    ms = _mapped()
    source_id, sphere_id = ms.sphere_layers()
    ms.set_current_mesh(sphere_id if current == "sphere layer" else source_id)
    r = ms.apply_spherical_canonical_rotation()
    R, residual = model_alignment(V, F, U)
    assert np.allclose(r["rotation"], R, atol=1e-12) and r["residual_degrees"] == pytest.approx(residual)
    assert r["angle_degrees"] > 1.0 and r["frame"] == "model"
    new_source, new_sphere = ms.sphere_layers()
    assert (r["source_layer"], r["sphere_layer"]) == (new_source, new_sphere)
    assert ms.current_mesh_id() == (new_sphere if current == "sphere layer" else new_source)
    U2, F2 = _arrays(ms.mesh(new_sphere))
    assert np.array_equal(F2, F) and np.allclose(U2, U @ R.T, atol=1e-12)
    attribute = ms.mesh(new_source).vertex_custom_point_attribute_matrix(SPHERE_ATTRIBUTE)
    assert np.array_equal(attribute, U2) and np.array_equal(_arrays(ms.mesh(new_source))[0], V)
    assert certify(U2, F2).certified and ms.mesh(new_sphere).has_wedge_tex_coord()
    assert ms.mesh(new_sphere).face_scalar_array().max() > 0
    again = ms.apply_spherical_canonical_rotation()         # the rule's fixed point
    assert again["angle_degrees"] < 1e-6


def test_the_principal_frame_puts_the_axes_on_the_sphere_axes(fish_start):
    V, F, U = fish_start
    ms = _mapped()
    r = ms.apply_spherical_canonical_rotation(frame="principal")
    _, axes, ties = principal_frame(V, F)
    assert np.allclose(r["principal_axes"], axes) and r["frame_sign_ties"] == ties
    U2 = _arrays(ms.mesh(ms.sphere_layers()[1]))[0]
    # the model's principal axis k now points along the sphere's axis k
    R, _ = model_alignment(V, F, U2)
    assert np.allclose(R, axes.T, atol=1e-9)


def test_ties_of_a_symmetric_shape_are_reported():
    V, F = icosphere(3)
    ms = MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V * np.array([3.0, 2.0, 1.0]), F), "ellipsoid")
    ms.generate_spherical_parametrization_arap(**QUICK)
    r = ms.apply_spherical_canonical_rotation(frame="principal")
    assert r["frame_sign_ties"] == [0, 1, 2]


def test_coefficients_are_those_of_the_arrays_and_saved(fish_start, tmp_path):
    V, F, U = fish_start
    ms = _mapped()
    path = tmp_path / "fish.harmonics.npz"
    r = ms.get_spherical_harmonic_coefficients(degree=10, npz_path=str(path))
    report = harmonic_reconstruction_errors(V, U, 10, sphere_vertex_weights(U, F))
    assert r["coefficients"].shape == (121, 3) and np.array_equal(r["coefficients"], report.coefficients)
    assert np.array_equal(r["rms_error"], report.rms_error) and np.array_equal(r["max_error"], report.max_error)
    assert np.all(np.diff(r["rms_error"]) <= 1e-12) and r["rms_error"][10] < 0.3 * r["rms_error"][1]
    assert r["vertices"] == len(V) and r["sphere"] == "sphere layer"
    saved = np.load(path)
    assert np.array_equal(saved["coefficients"], report.coefficients) and int(saved["degree"]) == 10
    assert np.array_equal(saved["rms_error"], report.rms_error) and float(saved["diagonal"]) == report.diagonal
    assert ms.mesh_number() == 2                     # a get_ filter adds no layer


def test_principal_coefficients_do_not_move_with_the_model(fish_start):
    """The same map of a turned and moved copy: the same coefficients in the principal frame."""
    V, F, U = fish_start
    Q, _ = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 3)))
    Q *= np.sign(np.linalg.det(Q))
    out = []
    for positions in (V, V @ Q.T + np.array([5.0, -2.0, 0.5])):
        ms = MeshSet()
        ms.add_mesh(pymeshlab.Mesh(positions, F), "fish")
        ms.current_mesh().add_vertex_custom_point_attribute(np.ascontiguousarray(U), SPHERE_ATTRIBUTE)
        out.append([ms.get_spherical_harmonic_coefficients(degree=8, frame=frame)
                    for frame in ("layer", "principal")])
    (layer, principal), (moved_layer, moved_principal) = out
    assert principal["frame_sign_ties"] == [] and principal["sphere"] == "attribute"
    scale = np.abs(principal["coefficients"]).max()
    assert np.allclose(moved_principal["coefficients"], principal["coefficients"], atol=1e-9 * scale)
    assert not np.allclose(moved_layer["coefficients"], layer["coefficients"], atol=1e-3 * scale)
    # one fit, turned (each degree's functions turn among themselves); the box is the frame's
    assert np.allclose(principal["rms_error"] * principal["diagonal"],
                       layer["rms_error"] * layer["diagonal"], rtol=1e-9)
    assert np.allclose(moved_principal["rms_error"], principal["rms_error"], rtol=1e-9)


@pytest.mark.parametrize("connectivity", ["icosphere", "sphere"])
def test_reconstruction_is_a_new_layer_closer_at_higher_degree(fish_start, connectivity):
    V, F, U = fish_start
    ms = _mapped()
    source_id, _ = ms.sphere_layers()
    results = []
    for degree in (2, 10):
        ms.set_current_mesh(source_id)
        results.append(ms.generate_surface_reconstruction_spherical_harmonics(
            degree=degree, connectivity=connectivity, level=3))
    low, high = results
    assert ms.mesh_number() == 4 and ms.current_mesh().label() == "fish.obj_harmonics_10"
    V_new, F_new = _arrays(ms.current_mesh())
    if connectivity == "sphere":
        assert np.array_equal(F_new, F) and len(V_new) == len(V)
    else:
        assert len(V_new) == 642 and len(F_new) == 1280
    report = harmonic_reconstruction_errors(V, U, 10, sphere_vertex_weights(U, F))
    assert high["rms_error"] == pytest.approx(report.rms_error[10]) and high["sphere"] == "attribute"
    assert high["hausdorff_rms"] < low["hausdorff_rms"] and high["rms_error"] < low["rms_error"]


def test_without_a_certified_map_the_filters_say_what_the_layer_has():
    ms = MeshSet()
    ms.load_new_mesh(str(FISH))
    for name in (ROTATE, COEFFICIENTS, RECONSTRUCT):
        with pytest.raises(FilterScriptError, match=r"layer 'fish.obj' \(945 vertices, 1886 faces\) "
                                                     "has no certified sphere map: it has no 'sphere_position'"):
            ms.apply_filter(name)
    V, F = _arrays(ms.current_mesh())
    ms.current_mesh().add_vertex_custom_point_attribute(V - V.mean(axis=0), SPHERE_ATTRIBUTE)
    with pytest.raises(FilterScriptError, match="its 'sphere_position' map is not certified"):
        ms.get_spherical_harmonic_coefficients()
    empty = MeshSet()
    with pytest.raises(Exception, match="no mesh"):
        empty.get_spherical_harmonic_coefficients()


def test_degrees_the_mesh_cannot_carry_are_refused(tmp_path):
    ms = _mapped()
    with pytest.raises(FilterScriptError, match="degree=-1: must be >= 0"):
        ms.get_spherical_harmonic_coefficients(degree=-1)
    with pytest.raises(HarmonicDegreeError, match="generate_surface_reconstruction_spherical_harmonics: "
                                                  "layer 'fish.obj': degree 30 needs 961 coefficients "
                                                  "per coordinate; the mesh has 945 vertices .at most degree 29"):
        ms.generate_surface_reconstruction_spherical_harmonics(degree=30)
    path = tmp_path / "never.npz"
    with pytest.raises(HarmonicDegreeError):
        ms.get_spherical_harmonic_coefficients(degree=31, npz_path=str(path))
    assert not path.exists() and ms.mesh_number() == 2
    with pytest.raises(ArapSphereError, match="no_such_folder/fish.npz: cannot write"):
        ms.get_spherical_harmonic_coefficients(degree=4, npz_path=str(tmp_path / "no_such_folder" / "fish.npz"))
    with pytest.raises(FilterScriptError, match="one of 'model', 'principal'"):
        ms.apply_spherical_canonical_rotation(frame="moments")


SCRIPT = """<!DOCTYPE FilterScript>
<FilterScript>
 <pyfilter name="generate_spherical_parametrization_arap">
  <Param name="frame" value="start"/>
  <Param name="polish" value="false"/>
  <Param name="max_iterations" value="60"/>
 </pyfilter>
 <pyfilter name="apply_spherical_canonical_rotation">
  <Param name="frame" type="RichString" value="principal"/>
 </pyfilter>
 <pyfilter name="get_spherical_harmonic_coefficients">
  <Param name="degree" type="RichInt" value="{degree}"/>
  <Param name="npz_path" type="RichString" value="{npz}"/>
 </pyfilter>
 <pyfilter name="generate_surface_reconstruction_spherical_harmonics">
  <Param name="degree" type="RichInt" value="6"/>
  <Param name="level" type="RichInt" value="2"/>
 </pyfilter>
</FilterScript>
"""


def test_the_filters_run_from_a_script_and_replay(fish_start, tmp_path):
    V, F, U = fish_start
    script = tmp_path / "collection.mlx"
    script.write_text(SCRIPT.format(degree=8, npz=tmp_path / "fish.npz"))
    ms = MeshSet()
    ms.load_new_mesh(str(FISH))
    ms, results = run_filter_script(str(script), ms)
    rotated, coefficients, reconstructed = results[1:]
    _, axes, _ = principal_frame(V, F)
    R, _ = model_alignment(V, F, U)
    assert np.allclose(rotated["rotation"], axes @ R, atol=1e-9)
    U2 = U @ (axes @ R).T
    expected = harmonic_reconstruction_errors(V, U2, 8, sphere_vertex_weights(U2, F))
    assert np.allclose(coefficients["coefficients"], expected.coefficients, atol=1e-9)
    assert np.allclose(np.load(tmp_path / "fish.npz")["coefficients"], expected.coefficients, atol=1e-9)
    assert reconstructed["vertices"] == 162 and ms.mesh_number() == 3
    ms.save_filter_script(str(tmp_path / "replay.mlx"))
    again = MeshSet()
    again.load_new_mesh(str(FISH))
    again, replayed = run_filter_script(str(tmp_path / "replay.mlx"), again)
    assert np.array_equal(replayed[2]["coefficients"], coefficients["coefficients"])
    assert np.array_equal(_arrays(again.current_mesh())[0], _arrays(ms.current_mesh())[0])


def test_a_script_step_refused_names_its_line(tmp_path):
    script = tmp_path / "too_high.mlx"
    script.write_text(SCRIPT.format(degree=40, npz=tmp_path / "never.npz"))
    ms = MeshSet()
    ms.load_new_mesh(str(FISH))
    with pytest.raises(HarmonicDegreeError, match="line 11: get_spherical_harmonic_coefficients: .*"
                                                  "layer 'fish.obj': degree 40 needs 1681"):
        run_filter_script(str(script), ms)
    assert not (tmp_path / "never.npz").exists()
    script.write_text(SCRIPT.format(degree=-2, npz=""))
    with pytest.raises(FilterScriptError, match="too_high.mlx: line 12: get_spherical_harmonic_coefficients: parameter degree=-2: must be >= 0"):
        run_filter_script(str(script))


# ---------------------------------------------------------------- alignment to a template

ALIGN = "apply_spherical_alignment_to_template"
SPOT = REPO / "tests" / "data" / "spot.ply"


def _with_template(level=3):
    """A MeshSet holding the fish, mapped, and its remesh at ``level`` (the template), then spot,
    mapped and current; returns (ms, fish source id, template id)."""
    ms = MeshSet()
    ms.load_new_mesh(str(FISH))
    ms.generate_spherical_parametrization_arap(polish=False, max_iterations=60)
    fish = ms.sphere_layers()[0]
    ms.set_current_mesh(fish)
    ms.generate_resampled_icosphere_through_sphere(level=level, snap=False)   # the exact pull-back
    template = ms.current_mesh_id()
    ms.load_new_mesh(str(SPOT))
    ms.generate_spherical_parametrization_arap(polish=False, max_iterations=60)
    return ms, fish, template


def test_a_mesh_aligned_to_its_own_remesh_lands_on_it():
    ms, fish, template = _with_template()
    ms.set_current_mesh(fish)
    r = ms.apply_spherical_alignment_to_template(template_layer=template, level=3, register=False)
    assert r["template"] == "icosphere layer" and r["residual"] < 1e-9
    assert r["scale"] == pytest.approx(1.0) and np.allclose(r["model_rotation"], np.eye(3), atol=1e-9)
    T = _arrays(ms.mesh(template))[0]
    aligned, F_aligned = _arrays(ms.mesh(r["aligned_layer"]))
    assert np.allclose(aligned, T, atol=1e-9) and np.array_equal(F_aligned, _arrays(ms.mesh(template))[1])
    assert ms.mesh(r["aligned_layer"]).label() == "fish.obj_aligned"
    # the turned sphere's points are the template's icosphere directions: its principal frame
    ms.set_current_mesh(r["source_layer"])
    assert ms.apply_spherical_canonical_rotation(frame="principal")["angle_degrees"] < 1e-6


def test_the_registered_remesh_of_a_mesh_against_its_own_remesh_is_that_remesh():
    ms, fish, template = _with_template()
    ms.set_current_mesh(fish)
    r = ms.apply_spherical_alignment_to_template(template_layer=template, level=3)
    assert r["registration"]["max_angle"] < 1e-3 and not r["registration"]["folded"]
    T = _arrays(ms.mesh(template))[0]
    diagonal = np.linalg.norm(np.ptp(T, axis=0))
    assert np.abs(_arrays(ms.mesh(r["aligned_layer"]))[0] - T).max() < 1e-5 * diagonal


def test_another_shape_is_turned_to_the_template_and_remeshed_in_correspondence():
    ms, fish, template = _with_template()
    source, sphere = ms.sphere_layers()
    U = _arrays(ms.mesh(sphere))[0]
    r = ms.apply_spherical_alignment_to_template(template_layer=template, level=3, scale=True)
    assert r["residual"] < 0.1 and r["angle_degrees"] > 0 and r["scale"] > 0
    assert (r["source_layer"], r["sphere_layer"]) == ms.sphere_layers()
    U2, F2 = _arrays(ms.mesh(r["sphere_layer"]))
    assert np.allclose(U2, U @ r["rotation"].T, atol=1e-12) and certify(U2, F2).certified
    assert ms.current_mesh_id() == r["aligned_layer"] and len(_arrays(ms.current_mesh())[0]) == 642
    # the registration brings the remesh closer to the template than the rotation alone
    registration = r["registration"]
    assert not registration["folded"] and 0 < registration["max_angle"] < 30
    assert registration["residual_after"] < registration["residual_before"]
    # a mapped template (not a remesh) gives the same alignment, within the ICP's tolerance
    ms2, fish2, _ = _with_template()
    r2 = ms2.apply_spherical_alignment_to_template(template_layer=fish2, level=3, remesh=False)
    assert r2["template"] == "mapped layer" and "aligned_layer" not in r2
    assert abs(r2["residual"] - r["residual"]) < 0.01 * r["residual"] + 1e-3
    assert ms2.mesh_number() == 5


def test_alignment_refusals_say_what_is_missing():
    ms, fish, template = _with_template()
    with pytest.raises(FilterScriptError, match="give template_layer, the id of the template layer"):
        ms.apply_spherical_alignment_to_template()
    with pytest.raises(FilterScriptError, match="template_layer=99: no such layer"):
        ms.apply_spherical_alignment_to_template(template_layer=99)
    with pytest.raises(FilterScriptError, match="level=0: must be >= 1"):
        ms.apply_spherical_alignment_to_template(template_layer=template, level=0)
    with pytest.raises(FilterScriptError, match=f"template layer {template} .* is neither an icosphere "
                                                "remesh of level 4 or finer"):
        ms.apply_spherical_alignment_to_template(template_layer=template, level=4)   # a level-3 remesh
    ms.load_new_mesh(str(FISH))
    with pytest.raises(FilterScriptError, match="has no certified sphere map"):
        ms.apply_spherical_alignment_to_template(template_layer=template, level=3)


def test_alignment_runs_from_a_script(tmp_path):
    ms, _, template = _with_template()
    reference, _, _ = _with_template()
    expected = reference.apply_spherical_alignment_to_template(template_layer=template, level=3)
    script = tmp_path / "align.mlx"
    script.write_text(f"""<!DOCTYPE FilterScript>
<FilterScript>
 <pyfilter name="{ALIGN}">
  <Param name="template_layer" type="RichInt" value="{template}"/>
  <Param name="level" type="RichInt" value="3"/>
  <Param name="scale" type="RichBool" value="true"/>
 </pyfilter>
</FilterScript>
""")
    ms, results = run_filter_script(str(script), ms)
    assert np.array_equal(results[0]["rotation"], expected["rotation"])
    assert np.array_equal(_arrays(ms.current_mesh())[0], _arrays(reference.current_mesh())[0])
    ms.save_filter_script(str(tmp_path / "replay.mlx"))
    assert f'name="{ALIGN}"' in (tmp_path / "replay.mlx").read_text()


def test_the_script_command_runs_them_and_reports_the_coefficients(tmp_path):
    import json

    from conftest import run_cli

    script = tmp_path / "collection.mlx"
    script.write_text(SCRIPT.format(degree=6, npz="fish.npz"))
    proc = run_cli("script", script, FISH, "-o", "smooth.ply", "--report", "report.json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads((tmp_path / "report.json").read_text())
    steps = {step["name"]: step["result"] for step in report["steps"]}
    coefficients = np.array(steps[COEFFICIENTS]["coefficients"])
    assert coefficients.shape == (49, 3)
    assert np.array_equal(np.load(tmp_path / "fish.npz")["coefficients"], coefficients)
    assert report["vertices"] == 162 == steps[RECONSTRUCT]["vertices"]   # the current layer is written
