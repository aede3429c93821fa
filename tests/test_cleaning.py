"""Tests of meshio (load/save) and cleaning on real and generated bad meshes."""
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import bad_inputs
from conftest import (CAT, HUMAN, LARGE_CLEAN, MEDIUM_CLEAN, REPO, SMALL_CLEAN, data_mesh, icosphere,
                      pymeshlab_sample, run_shared_bad_inputs, shared_mesh)
from meshlab_arap_sphere import errors
from meshlab_arap_sphere.mesh.cleaning import clean_mesh
from meshlab_arap_sphere.mesh.io import atomic_write_text, load_mesh, save_mesh
from meshlab_arap_sphere.core.validation import check_mesh, mesh_facts
from meshlab_arap_sphere.options import CleaningOptions

PYTHON = sys.executable
BAD_NAMES = sorted(bad_inputs.NAMES)
# The shared make_bad_inputs.py writes these with '%r' % np.float64, which numpy >= 2 prints as
# 'np.float64(0.39...)': pymeshlab would read every coordinate as 0, so load_mesh parses them itself.
# tests/bad_inputs.py writes them so ('as_is') and with numpy 1's repr ('legacy_repr').
HAND_WRITTEN = set(bad_inputs.HAND_WRITTEN)
VARIANTS = {"as_is": "numpy2", "legacy_repr": "legacy"}


@pytest.fixture(scope="module")
def bad_inputs_dirs(bad_input_dirs):
    """{'as_is': dir, 'legacy_repr': dir}: tests/bad_inputs.py's files, numpy-2 and numpy-1 float repr."""
    return {variant: bad_input_dirs[style] for variant, style in VARIANTS.items()}


def load_and_clean(path):
    V, F = load_mesh(path)
    return clean_mesh(V, F)


def assert_valid_outward(V, F):
    facts = check_mesh(V, F)
    assert facts.genus == 0 and facts.signed_volume > 0
    return facts


# ---------------------------------------------------------------- generated bad inputs


@pytest.mark.parametrize("variant", ["as_is", "legacy_repr"])
@pytest.mark.parametrize("name", BAD_NAMES)
def test_bad_inputs(bad_inputs_dirs, variant, name):
    path = bad_inputs_dirs[variant] / name
    assert path.exists()
    if variant == "as_is" and name in HAND_WRITTEN:
        assert "v np.float64(" in path.read_text()[:200]     # the case meshio must parse itself
    if name.startswith("reject_"):
        with pytest.raises(errors.ArapSphereError) as info:
            load_and_clean(path)
        assert isinstance(info.value, (errors.MeshInputError, errors.InvalidMeshError))
        assert "\n" not in str(info.value) and len(str(info.value)) < 400
    elif name.startswith("clean_"):
        V, F, report = load_and_clean(path)
        assert_valid_outward(V, F)
        assert report.changed and report.steps
    else:  # any_*: either outcome, but typed
        try:
            V, F, _ = load_and_clean(path)
        except errors.ArapSphereError:
            pass
        else:
            assert_valid_outward(V, F)


def test_bad_input_messages(bad_inputs_dirs):
    d = bad_inputs_dirs["legacy_repr"]
    expectations = {
        "reject_empty.obj": (errors.MeshInputError, "empty"),
        "reject_garbage.ply": (errors.MeshInputError, "cannot be read as PLY"),
        "reject_genus1_torus.obj": (errors.GenusError, "genus 1"),
        "reject_nan_vertex.obj": (errors.MeshInputError, r"line 6: vertex 6 has coordinates \[nan"),
        "reject_nonmanifold_vertex.obj": (errors.CleaningError, "sizes 1280, 1280"),
        "reject_open_cap.obj": (errors.OpenBoundaryError, "hole of 44 edges"),
        "reject_two_components.obj": (errors.CleaningError, "sizes 1280, 1280"),
        "any_bad_index.obj": (errors.MeshInputError, "refers to vertex 692, which does not exist"),
    }
    for name, (error_type, text) in expectations.items():
        with pytest.raises(error_type, match=text):
            load_and_clean(d / name)


def test_numpy2_repr_files_read_like_legacy_ones(bad_inputs_dirs):
    """np.float64(...) OBJ files (as the shared generator writes) read like numpy-1 repr ones."""
    V, F = load_mesh(bad_inputs_dirs["as_is"] / "clean_triangle_soup.obj")
    V_legacy, F_legacy = load_mesh(bad_inputs_dirs["legacy_repr"] / "clean_triangle_soup.obj")
    assert (len(V), len(F)) == (3840, 1280)
    np.testing.assert_array_equal(V, V_legacy)
    np.testing.assert_array_equal(F, F_legacy)
    assert np.ptp(V, axis=0).min() > 1.9                  # really read, not zeros
    V2, F2, report = clean_mesh(V, F)
    assert_valid_outward(V2, F2)
    assert len(V2) == 642 and [s["step"] for s in report.steps] == ["merge_duplicate_vertices"]

    with pytest.raises(errors.MeshInputError,
                       match=r"line 6: vertex 6 has coordinates \[nan, nan, nan\], not finite"):
        load_mesh(bad_inputs_dirs["as_is"] / "reject_nan_vertex.obj")
    with pytest.raises(errors.MeshInputError,
                       match=r"face 1281 \(line 1923: 'f 1 2 692'\) refers to vertex 692, which does not "
                             r"exist: the file has 642 vertices"):
        load_mesh(bad_inputs_dirs["as_is"] / "any_bad_index.obj")


def test_clean_bad_inputs_steps(bad_inputs_dirs):
    d = bad_inputs_dirs["legacy_repr"]
    steps = {name: [s["step"] for s in load_and_clean(d / name)[2].steps]
             for name in BAD_NAMES if name.startswith("clean_")}
    assert steps["clean_inverted_sphere.obj"] == ["reorient"]
    assert steps["clean_triangle_soup.obj"] == ["merge_duplicate_vertices"]
    assert steps["clean_with_debris.obj"] == ["remove_debris"]
    assert steps["clean_unreferenced_vertex.obj"] == ["remove_unreferenced_vertices"]
    assert "close_holes" in steps["clean_small_hole.obj"]


def test_generator_agrees_with_the_shared_tool(bad_inputs_dirs, tmp_path):
    """Extra, with ../shared: make_bad_inputs.py's files get the same verdicts as tests/bad_inputs.py's."""
    theirs = {"as_is": run_shared_bad_inputs(tmp_path / "as_is"),
              "legacy_repr": run_shared_bad_inputs(tmp_path / "legacy", legacy=True)}

    def verdict(path):
        try:
            V, F, report = load_and_clean(path)
        except errors.ArapSphereError as exc:
            return type(exc).__name__
        return len(V), len(F), [s["step"] for s in report.steps]

    assert sorted(os.listdir(theirs["as_is"])) == BAD_NAMES
    for variant, folder in theirs.items():
        for name in BAD_NAMES:
            assert verdict(folder / name) == verdict(bad_inputs_dirs[variant] / name), (variant, name)


# ---------------------------------------------------------------- generated awkward meshes


@pytest.mark.parametrize("genus", [2, 4])
def test_generated_higher_genus_rejected(genus):
    V, F = bad_inputs.genus_surface(genus)
    facts = mesh_facts(V, F)
    assert facts.genus == genus and facts.boundary_edges == 0 and facts.nonmanifold_vertices == 0
    with pytest.raises(errors.GenusError, match=rf"genus {genus} \(Euler characteristic {2 - 2 * genus}\)"):
        clean_mesh(V, F)


def test_generated_pinched_vertex_split():
    """One vertex where two fans meet (Euler characteristic 1): split, it is a closed genus-0 mesh."""
    V0, F0 = bad_inputs.pinched_sphere()
    facts = mesh_facts(V0, F0)
    assert facts.nonmanifold_vertices == 1 and facts.euler_characteristic == 1
    V, F, report = clean_mesh(V0, F0)
    assert len(V) == len(V0) + 1 and len(F) == len(F0)
    assert_valid_outward(V, F)
    assert [s["step"] for s in report.steps] == ["split_non_manifold_vertices"]


def test_generated_coincident_vertices_left_intact():
    """Valid as it is, with two vertices at one position: merging them would pinch it."""
    V0, F0, (i, j) = bad_inputs.coincident_trap()
    assert np.array_equal(V0[i], V0[j])
    check_mesh(V0, F0)
    V, F, report = clean_mesh(V0, F0)
    assert not report.changed and report.steps == []
    np.testing.assert_array_equal(V, V0)
    np.testing.assert_array_equal(F, F0)


def test_generated_merge_that_breaks_manifoldness_is_reverted():
    """The trap forced through the chain (an unreferenced vertex added): the two stay apart."""
    V0, F0, _ = bad_inputs.coincident_trap()
    V, F, report = clean_mesh(np.vstack([V0, [[100.0, 100, 100]]]), F0)
    assert_valid_outward(V, F)
    np.testing.assert_array_equal(V, V0)
    assert [s["step"] for s in report.steps] == ["remove_unreferenced_vertices"]


# ---------------------------------------------------------------- real dirty meshes


@pytest.mark.parametrize("name, unreferenced", [("bone.ply", 359), ("airplane.obj", 1617)])
def test_pymeshlab_samples_with_unreferenced_vertices(name, unreferenced):
    V0, F0 = load_mesh(pymeshlab_sample(name))
    used = np.unique(F0)
    assert len(V0) - len(used) == unreferenced
    V, F, report = clean_mesh(V0, F0)
    assert_valid_outward(V, F)
    np.testing.assert_array_equal(V, V0[used])             # the used vertices, in file order
    np.testing.assert_array_equal(V[F], V0[F0])            # the same triangles
    assert [(s["step"], s["count"]) for s in report.steps] == [("remove_unreferenced_vertices", unreferenced)]


def _zero_area_faces(V, F):
    normals = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    return np.flatnonzero(np.linalg.norm(normals, axis=1) == 0)


def test_dirty_shark_as_shipped(load_shared):
    V, F = load_shared("shark.ply", "dirty")
    facts = mesh_facts(V, F)
    assert (len(V), len(F)) == (2560, 5116) and facts.genus == 0 and facts.boundary_edges == 0
    assert facts.signed_volume < 0 and len(_zero_area_faces(V, F)) == 4


def test_dirty_shark_cleaned(load_shared):
    """Inward, with 4 zero-area faces: re-oriented, no zero-area face left, every vertex kept."""
    V0, F0 = load_shared("shark.ply", "dirty")
    V, F, report = clean_mesh(V0, F0)
    assert_valid_outward(V, F)
    assert len(_zero_area_faces(V, F)) == 0
    np.testing.assert_array_equal(V, V0)
    assert len(F) == len(F0)
    assert "reorient" in [s["step"] for s in report.steps]


def test_dirty_target_refused_with_default_hole_limit(load_shared):
    V, F = load_shared("target.ply", "dirty")
    facts = mesh_facts(V, F)
    assert facts.boundary_edges == 120 and facts.n_components == 1
    with pytest.raises(errors.OpenBoundaryError, match=r"hole of 34 edges .*1\.72 x sqrt") as info:
        clean_mesh(V, F)
    assert "\n" not in str(info.value)


def test_dirty_target_closed_with_raised_hole_limit(load_shared):
    """Its 6 holes (120 boundary edges) closed once the size limit allows the largest."""
    V0, F0 = load_shared("target.ply", "dirty")
    V, F, report = clean_mesh(V0, F0, CleaningOptions(max_hole_size=2.0))
    assert_valid_outward(V, F)
    np.testing.assert_array_equal(V[:len(V0)], V0)          # the input's vertices kept, in order
    assert len(F) > len(F0) and "close_holes" in [s["step"] for s in report.steps]


def test_dirty_Y(load_shared):
    V, F, report = clean_mesh(*load_shared("Y.off", "dirty"))
    assert len(V) == 16166 and len(F) == 32328
    assert_valid_outward(V, F)
    assert [s["step"] for s in report.steps] == ["merge_duplicate_vertices"]
    assert report.steps[0]["count"] == 1648


def test_dirty_stanford_bunny(load_shared):
    V0, F0 = load_shared("stanford-bunny.obj", "dirty")
    V, F, report = clean_mesh(V0, F0)
    assert_valid_outward(V, F)
    assert len(V) == 34834
    by_step = {}
    for s in report.steps:
        by_step.setdefault(s["step"], []).append(s["count"])
    assert by_step["remove_unreferenced_vertices"] == [1113]
    assert sum(by_step["close_holes"]) == len(F) - len(F0)
    assert report.vertices_before == 35947 and report.faces_after == len(F)


def test_dirty_cow_obj_pinched_vertex_split(load_shared):
    V, F, report = clean_mesh(*load_shared("cow.obj", "dirty"))
    assert len(V) == 2904 and len(F) == 5804
    assert_valid_outward(V, F)
    assert [s["step"] for s in report.steps] == ["split_non_manifold_vertices"]


def test_dirty_cow_off_left_intact(load_shared):
    V0, F0 = load_shared("cow.off", "dirty")
    assert np.array_equal(V0[621], V0[2761])          # the trap: coincident but valid
    V, F, report = clean_mesh(V0, F0)
    assert not report.changed and report.steps == []
    np.testing.assert_array_equal(V, V0)
    np.testing.assert_array_equal(F, F0)


def test_dirty_fertility_genus(load_shared):
    with pytest.raises(errors.GenusError, match=r"genus 4 \(Euler characteristic -6\)"):
        clean_mesh(*load_shared("fertility.off", "dirty"))


def test_merge_that_breaks_manifoldness_is_reverted(load_shared):
    """Force cow.off through the chain (add an unreferenced vertex): the 621/2761 merge must be kept apart."""
    V0, F0 = load_shared("cow.off", "dirty")
    V, F, report = clean_mesh(np.vstack([V0, [[100.0, 100, 100]]]), F0)
    assert_valid_outward(V, F)
    assert len(V) == len(V0)
    assert all(s["step"] != "merge_duplicate_vertices" for s in report.steps)


# ---------------------------------------------------------------- clean meshes


def _load_clean_mesh(name):
    return load_mesh(data_mesh(name) if name in (HUMAN, CAT) else shared_mesh(name))


@pytest.mark.parametrize("name", SMALL_CLEAN + [HUMAN, CAT] + MEDIUM_CLEAN + [
    pytest.param(name, marks=pytest.mark.slow) for name in LARGE_CLEAN + ["igea_faces.ply"]])
def test_clean_meshes_unchanged(name):
    V0, F0 = _load_clean_mesh(name)
    V, F, report = clean_mesh(V0, F0)
    np.testing.assert_array_equal(V, V0)
    if name == "moai.obj":
        assert [s["step"] for s in report.steps] == ["reorient"]
        np.testing.assert_array_equal(F, F0[:, [0, 2, 1]])
    else:
        assert report.steps == [] and not report.changed
        np.testing.assert_array_equal(F, F0)


def test_known_sizes_and_positions_only(load_shared):
    V, F = load_shared("spot.obj")                     # the OBJ's 3225 vt lines do not split vertices
    assert (len(V), len(F)) == (2930, 5856)
    assert V.dtype == np.float64 and F.dtype == np.int64


@pytest.mark.slow
def test_known_sizes_igea_tristrips(load_shared):
    V, F = load_shared("igea.ply")
    assert (len(V), len(F)) == (134345, 268686)
    V2, F2 = load_shared("igea_faces.ply")
    np.testing.assert_array_equal(V, V2)
    np.testing.assert_array_equal(F, F2)
    assert V.dtype == np.float64 and F.dtype == np.int64


def _data_readme_rows():
    """{file: (bytes, V, F)} from the table of tests/data/README.md."""
    rows = {}
    for line in (REPO / "tests" / "data" / "README.md").read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) > 4 and cells[0].startswith("`") and cells[1].isdigit():
            rows[cells[0].strip("`")] = tuple(int(c) for c in cells[1:4])
    return rows


def test_shipped_meshes_as_documented():
    """tests/data/README.md's table gives each shipped file's size and counts; the budget holds."""
    rows = _data_readme_rows()
    shipped = sorted(p.name for p in (REPO / "tests" / "data").glob("*.ply"))
    assert sorted(rows) == shipped and len(shipped) >= 5
    for name, (size, n_vertices, n_faces) in rows.items():
        path = data_mesh(name)
        V, F = load_mesh(path)
        assert (path.stat().st_size, len(V), len(F)) == (size, n_vertices, n_faces), name
    assert sum(size for size, _, _ in rows.values()) <= 500_000


def test_shipped_copies_match_shared():
    """Extra, with ../shared: each shipped copy has the original's vertices and faces."""
    from conftest import KINDS, SHIPPED

    pairs = [(KINDS[kind] / name, copy) for (kind, name), copy in SHIPPED.items()]
    pairs = [(original, copy) for original, copy in pairs if original.exists()]
    if not pairs:
        pytest.skip("../shared meshes not available")
    for original, copy in pairs:
        V0, F0 = load_mesh(original)
        V, F = load_mesh(copy)
        np.testing.assert_array_equal(V, V0, err_msg=str(copy))
        np.testing.assert_array_equal(F, F0, err_msg=str(copy))


def test_load_keeps_file_vertex_order(tmp_path):
    V, F = icosphere(1)
    perm = np.random.default_rng(3).permutation(len(V))
    path = tmp_path / "perm.obj"
    path.write_text("".join("v %.17g %.17g %.17g\n" % tuple(v) for v in V[perm])
                    + "".join("f %d %d %d\n" % tuple(f) for f in np.argsort(perm)[F] + 1))
    V2, F2 = load_mesh(path)
    np.testing.assert_array_equal(V2, V[perm])
    np.testing.assert_array_equal(F2, np.argsort(perm)[F])


def test_load_obj_with_wrapped_numbers(tmp_path):
    """v lines with name(number) tokens (numpy >= 2 repr) are parsed by meshio, not read as zeros."""
    path = tmp_path / "wrapped.obj"
    path.write_text(
        "# numpy 2 repr\n"
        "mtllib x.mtl\n"
        "o thing\n"
        "v np.float64(0.5) np.float64(-1.25e-3) np.float64(2)\n"
        "v float(1e-3) 3.5 numpy.float32(-0.0)\n"
        "vt 0.1 0.2\n"
        "vn 0 0 1\n"
        "v  \t np.float64(-7) np.float64( 8.25 ) 9 1.0\n"        # extra w / spaces inside the parentheses
        "v 1 1 1\r\n"
        "usemtl m\n"
        "s off\n"
        "f 1 2 3\n"
        "f 1/1/1 3/1/1 4/1/1\n"
        "f -4//1 -1//1 -3//1\n"                                   # relative: vertices 1, 4, 2
        "f 2/1 4/1 3/1\r\n")
    V, F = load_mesh(path)
    np.testing.assert_array_equal(V, [[0.5, -1.25e-3, 2.0], [1e-3, 3.5, -0.0], [-7.0, 8.25, 9.0], [1, 1, 1]])
    np.testing.assert_array_equal(F, [[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]])
    assert V.dtype == np.float64 and F.dtype == np.int64 and V.flags.c_contiguous and F.flags.c_contiguous

    # relative indices count back from the v lines defined before the face, not from the file's end;
    # positive ones may refer forward
    path.write_text("v np.float64(0) 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nf 1 2 4\nv 0 0 1\nf 1 2 -1\n")
    np.testing.assert_array_equal(load_mesh(path)[1], [[0, 1, 2], [0, 1, 3], [0, 1, 3]])


@pytest.mark.parametrize("body, message", [
    ("v np.float64(nan) 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
     r"line 1: vertex 1 has coordinates \[nan, 0.0, 0.0\], not finite numbers \('v np.float64\(nan\) 0 0'; 1 such"),
    ("v np.float64(0) 0 0\nv 1 np.float64(inf) 0\nv 0 1 0\nf 1 2 3\n", r"line 2: vertex 2 .*not finite"),
    ("v np.float64(0) 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", "face 1 has 2 corners"),
    ("v np.float64(0) 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 9\n",
     r"face 2 \(line 5: 'f 1 2 9'\) refers to vertex 9, which does not exist: the file has 3 vertices"),
    ("v np.float64(0) 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", "refers to vertex 0"),
    ("v np.float64(0) 0 0\nv 1 0 0\nv 0 1 0\nf -4 -1 -2\n", "refers to vertex -4"),
    ("v np.float64(0) 0 0\nf 1 -2 3\nv 1 0 0\nv 0 1 0\n", r"refers to vertex -2, .*\(1 before this face\)"),
    ("v np.float64(0) 0 0\nv 1 0 0\nv 0 1 0\nf 1 x 3\n", "line 4: face 1 has a corner .* integer indices: 'x'"),
    ("v np.float64(zero) 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "not a number"),
    ("v np.float64(0) 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "line 1: vertex 1 has 2 coordinates, not 3"),
    ("v np.float64(0) 0 0\nv 1 0 0\nv 0 1 0\n", "no faces"),
    ("v np.float64(1) 1 1\nv 1 1 1\nv 1 1 1\nf 1 2 3\n", "same position"),
])
def test_load_obj_with_wrapped_numbers_errors(tmp_path, body, message):
    path = tmp_path / "bad.obj"
    path.write_text(body)
    with pytest.raises(errors.MeshInputError, match=message) as info:
        load_mesh(path)
    assert "\n" not in str(info.value) and str(info.value).startswith("bad.obj: ")


def test_wrapped_number_detection_only_on_v_lines(tmp_path):
    """name(...) outside v lines (comments, material names) keeps the pymeshlab path."""
    from meshlab_arap_sphere.mesh.filetext import has_wrapped_numbers

    path = tmp_path / "plain.obj"
    path.write_text("# made by np.float64(1)\nmtllib a(1).mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert not has_wrapped_numbers(str(path))
    path.write_text("v 0 0 0\nv 1 0 0\n  v 0 np.float64(1) 0\nf 1 2 3\n")
    assert has_wrapped_numbers(str(path))
    assert not has_wrapped_numbers(str(shared_mesh("fish_low_resolution.obj")))   # plain v lines, f a//n
    assert not has_wrapped_numbers(str(data_mesh("spot.ply")))                    # binary


def test_failed_load_keeps_working_directory(tmp_path, monkeypatch):
    """pymeshlab changes into the file's folder when a load fails; load_mesh must undo that."""
    sub = tmp_path / "sub"
    sub.mkdir()
    (sub / "bad.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99999999\n" + b"\x00" * 99)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(errors.MeshInputError):
        load_mesh("sub/bad.ply")
    assert os.getcwd() == str(tmp_path)


# ---------------------------------------------------------------- load errors


def test_load_errors(tmp_path):
    with pytest.raises(errors.MeshInputError, match="no such file"):
        load_mesh(tmp_path / "missing.obj")
    (tmp_path / "x.unknownext").write_text("hello")
    with pytest.raises(errors.MeshInputError, match="Unknown format"):
        load_mesh(tmp_path / "x.unknownext")
    (tmp_path / "pc.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(errors.MeshInputError, match="no faces"):
        load_mesh(tmp_path / "pc.obj")
    (tmp_path / "quad.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n")
    with pytest.warns(UserWarning, match="1 faces with more than 3 corners were triangulated"):
        assert load_mesh(tmp_path / "quad.obj")[1].tolist() == [[0, 1, 2], [0, 2, 3]]
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99999999\n" + os.urandom(2000))
    with pytest.raises(errors.MeshInputError) as info:
        load_mesh(garbage)
    assert "\n" not in str(info.value)


def test_load_good_after_bad_in_fresh_process(tmp_path):
    """pymeshlab's failed-call global state must not crash later loads (run in a child process)."""
    good = shared_mesh("spot.obj")
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99999999\n" + b"\x00" * 99)
    code = textwrap.dedent(f"""
        import numpy as np
        from meshlab_arap_sphere.mesh.io import load_mesh
        from meshlab_arap_sphere.mesh.cleaning import _pymeshlab_filter
        from meshlab_arap_sphere.errors import ArapSphereError
        for _ in range(3):
            try: load_mesh({str(tmp_path / 'bad.ply')!r})
            except ArapSphereError: pass
            V, F = load_mesh({str(good)!r})
            try: _pymeshlab_filter(V, F, 'compute_texcoord_parametrization_harmonic')  # fails on closed meshes
            except ArapSphereError as e: assert 'failed' in str(e)
            V, F = load_mesh({str(good)!r})
        print(len(V), len(F))
    """)
    result = subprocess.run([PYTHON, "-c", code], capture_output=True, text=True, timeout=120,
                            cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.split()[-2:] == ["2930", "5856"]


# ---------------------------------------------------------------- save


@pytest.mark.parametrize("ext, tolerance", [(".ply", 0.0), (".obj", 1e-12), (".off", 1e-12)])
def test_save_load_round_trip(tmp_path, ext, tolerance):
    V, F = icosphere(2)
    V = V * np.pi * 100 + 1e-3 * np.random.default_rng(0).random(V.shape)
    path = tmp_path / ("out" + ext)
    save_mesh(path, V, F, vertex_quality=np.arange(len(V), dtype=float), face_quality=np.ones(len(F)))
    V2, F2 = load_mesh(path)
    np.testing.assert_array_equal(F2, F)
    assert np.abs(V2 - V).max() <= tolerance * np.abs(V).max()
    assert sorted(os.listdir(tmp_path)) == ["out" + ext]          # no temp, no .mtl
    if ext == ".ply":
        header = path.read_bytes()[:400]
        assert b"property double x" in header and b"red" not in header and b"nx" not in header


def test_failed_save_leaves_no_file(tmp_path, monkeypatch):
    V, F = icosphere(1)
    with pytest.raises(errors.MeshInputError, match="cannot save as"):
        save_mesh(tmp_path / "out.xyz", V, F)
    with pytest.raises(errors.MeshInputError, match="does not exist"):
        save_mesh(tmp_path / "nodir" / "out.ply", V, F)
    with pytest.raises(errors.MeshInputError, match="face indices"):
        save_mesh(tmp_path / "out.ply", V, F + 1000)
    assert os.listdir(tmp_path) == []

    # a writer that fails half way: the partial temp file is removed and the old output kept,
    # for the numpy writer of plain formats and for pymeshlab's
    import errno

    import meshlab_arap_sphere.mesh.io as meshio

    def broken_pymeshlab_writer(ms, tmp, flags):
        with open(tmp, "wb") as fh:
            fh.write(b"solid partial")
        raise RuntimeError("disk full")

    def broken_plain_writer(tmp, V, F):
        with open(tmp, "wb") as fh:
            fh.write(b"ply\npartial")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(meshio, "_save_with_pymeshlab", broken_pymeshlab_writer)
    monkeypatch.setattr(meshio, "write_plain", broken_plain_writer)
    for name, message in (("out.stl", "disk full"), ("out.ply", "No space left")):
        target = tmp_path / name
        target.write_bytes(b"the user's old file")
        with pytest.raises(errors.MeshInputError, match=message):
            save_mesh(target, V * 2, F)
        assert target.read_bytes() == b"the user's old file"
    assert sorted(os.listdir(tmp_path)) == ["out.ply", "out.stl"]


def test_atomic_write_text(tmp_path):
    target = tmp_path / "report.json"
    atomic_write_text(target, '{"a": 1}')
    assert target.read_text() == '{"a": 1}'
    with pytest.raises(errors.ArapSphereError):
        atomic_write_text(tmp_path / "missing" / "r.json", "x")
    assert os.listdir(tmp_path) == ["report.json"]


def test_cleaning_report_is_json_ready(ico):
    import json
    V, F = ico
    _, _, report = clean_mesh(V, F[:, ::-1])
    data = json.loads(json.dumps(report.as_dict()))
    assert data["steps"][0]["step"] == "reorient" and data["changed"] is True
    assert mesh_facts(V, F).genus == 0
