"""The package's readers of OBJ/OFF/PLY/STL files and its plain writers agree with pymeshlab
exactly wherever pymeshlab reads a file right (the dialects it misreads: tests/test_dialects.py)."""
import re
import subprocess
import sys

import numpy as np
import pytest

from conftest import CLEAN, DATA, DIRTY, HARD, REPO, icosphere
from meshlab_arap_sphere import errors
from meshlab_arap_sphere.mesh import plainfiles
from meshlab_arap_sphere.mesh.filetext import has_wrapped_numbers
from meshlab_arap_sphere.mesh.io import load_mesh, save_mesh


def _pymeshlab_read(path):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(path))
    mesh = ms.current_mesh()
    return np.asarray(mesh.vertex_matrix(), np.float64), np.asarray(mesh.face_matrix(), np.int64)


def _mesh_files(bad_dir):
    shipped = sorted(DATA.glob("*.ply")) + [REPO / "samples" / "fish.obj"]
    shared = [p for folder in (CLEAN, HARD, DIRTY) if folder.is_dir() for p in sorted(folder.iterdir())]
    return shipped + sorted(bad_dir.iterdir()) + shared


def test_readers_agree_with_pymeshlab_on_every_mesh(bad_input_dirs):
    """Bit-identical positions and faces on every mesh both read (triangle meshes); where
    pymeshlab fails, ours refuses too (the bad inputs: garbage, truncated ...)."""
    answered = 0
    for path in _mesh_files(bad_input_dirs["numpy2"]):
        if path.suffix.lower() not in plainfiles.READ_FORMATS or path.suffix.lower() == ".stl":
            continue
        if has_wrapped_numbers(path):
            continue                         # pymeshlab reads np.float64(0.5) as 0
        try:
            V, F = _pymeshlab_read(path)
        except Exception:  # noqa: BLE001 - pymeshlab cannot read it: nor may we
            with pytest.raises(errors.MeshInputError):
                plainfiles.read_plain(path)
            continue
        try:
            mesh = plainfiles.read_plain(path)
        except errors.MeshInputError as exc:
            # pymeshlab drops what it cannot parse (NaN vertices, missing indices) or misreads it
            assert path.name.startswith(("reject_", "any_")), exc
            continue
        answered += 1
        assert np.array_equal(mesh.V, V) and np.array_equal(mesh.F, F), path.name
    assert answered >= 6                     # the shipped meshes at least


@pytest.mark.parametrize("ext", [".obj", ".off", ".ply"])
def test_written_files_round_trip_exactly(tmp_path, ext):
    rng = np.random.default_rng(0)
    V, F = icosphere(2)
    V = V * rng.uniform(0.5, 2.0, size=(len(V), 1)) + np.array([1e-17, -3e5, 7.0])
    path = tmp_path / f"mesh{ext}"
    save_mesh(path, V, F)
    mesh = plainfiles.read_plain(path)
    for U, G in ((mesh.V, mesh.F), _pymeshlab_read(path), load_mesh(path)):
        assert np.array_equal(U, V) and np.array_equal(G, F)


@pytest.mark.parametrize("name, text, expected", [
    ("quads.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n", [[0, 1, 2], [0, 2, 3]]),
    ("relative.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\n", [[0, 1, 2]]),
    ("wrapped.obj", "v np.float64(0.5) 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", [[0, 1, 2]]),
    ("lines.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nl 1 2\nf 1 2 3\n", [[0, 1, 2]]),
    ("polygon.off", "OFF\n4 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n", [[0, 1, 2], [0, 2, 3]]),
    ("strips.ply", "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
                   "property float z\nelement tristrips 1\nproperty list int int vertex_indices\n"
                   "end_header\n0 0 0\n1 0 0\n0 1 0\n1 1 0\n4 0 1 2 3\n", [[0, 1, 2], [2, 1, 3]]),
])
def test_files_pymeshlab_was_needed_for_are_read_here(tmp_path, name, text, expected):
    """What the old plain reader handed to pymeshlab (polygons, relative indices, strips ...)."""
    path = tmp_path / name
    path.write_text(text)
    mesh = plainfiles.read_plain(path)
    assert mesh.F.tolist() == expected and mesh.polygons == (1 if "4 0 1 2 3" in text and "strips" not in name
                                                            or "f 1 2 3 4" in text else 0)


@pytest.mark.parametrize("name, text, message", [
    ("missing.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", "refers to vertex 4, which does not exist"),
    ("nan.obj", "v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "line 1: vertex 1 has coordinates [nan"),
    ("points.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no faces"),
    ("liar.off", "OFF\n4 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n3 0 1 2\n", "declares 4 vertices and 2 faces"),
])
def test_files_the_readers_refuse(tmp_path, name, text, message):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(errors.MeshInputError, match=re.escape(message)):
        plainfiles.read_plain(path)


def test_plain_obj_with_texture_corners_and_comments(tmp_path):
    path = tmp_path / "textured.obj"
    path.write_text("# comment\nmtllib m.mtl\no thing\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n"
                    "vt 0 0\nvn 0 0 1\ns off\nf 1/1/1 3/1/1 2/1/1\nf 1//1 2//1 4//1\n"
                    "f 2 3 4\nf 1 4 3\n")
    mesh = plainfiles.read_plain(path)
    V, F = mesh.V, mesh.F
    assert V.shape == (4, 3) and F.tolist() == [[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]]
    U, G = _pymeshlab_read(path)
    assert np.array_equal(U, V) and np.array_equal(G, F)


def test_mapping_a_plain_file_does_not_import_pymeshlab(tmp_path):
    """The whole run on a plain OBJ (read, clean, map, write) never loads pymeshlab (0.13-0.3 s)."""
    out = tmp_path / "fish.sphere.ply"
    code = ("import sys\nfrom meshlab_arap_sphere.cli.main import main\n"
            f"code = main(['run', {str(REPO / 'samples' / 'fish.obj')!r}, '-o', {str(out)!r}])\n"
            "print('pymeshlab' in sys.modules, code)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=600, cwd=tmp_path)
    assert done.stdout.split()[-2:] == ["False", "0"], done.stderr[-2000:]
    assert out.exists()
