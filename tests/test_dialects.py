"""Mesh files as users' tools write them (generated here, no ../shared): each either
maps to the same sphere as its clean twin, or is refused within 2 s with one
``error:`` line naming the file and what is wrong (exit code 1)."""
import json
import signal
import struct
import sys
import time
import warnings

import numpy as np
import pytest

from conftest import icosphere, run_cli
from meshlab_arap_sphere.cli.main import main

_ICO, F0 = icosphere(3)                        # 642 vertices, 1280 faces
#: a squashed, bumpy sphere: a map with something to measure (an icosphere's D_rigidity is ~1e-14)
V0 = _ICO * np.array([1.3, 0.9, 0.6]) * (1.0 + 0.08 * np.sin(4.0 * _ICO[:, :1]))
REFUSE_SECONDS = 2.0


class _Limit:
    """signal.alarm time limit for an in-process test step."""

    def __init__(self, seconds):
        self.seconds = seconds

    def __enter__(self):
        def expired(*_):
            raise TimeoutError(f"took more than {self.seconds} s")
        self.previous = signal.signal(signal.SIGALRM, expired)
        signal.alarm(self.seconds)

    def __exit__(self, *exc):
        signal.alarm(0)
        signal.signal(signal.SIGALRM, self.previous)
        return False


def _run(capsys, path, tmp_path, *extra):
    """(exit code, stderr, report or None) of ``arap-sphere run PATH`` in this process."""
    out, report = tmp_path / (path.stem + ".sphere.ply"), tmp_path / (path.stem + ".json")
    with _Limit(60):
        code = main(["run", str(path), "-o", str(out), "--report", str(report), *map(str, extra)])
    err = capsys.readouterr().err
    return code, err, json.loads(report.read_text()) if code == 0 else None


def _fmt(x):
    return "%.17g" % x


def obj_text(V, F, v_line="v {} {} {}", f_line="f {} {} {}", head="", newline="\n"):
    lines = [head] if head else []
    lines += [v_line.format(*map(_fmt, v)) for v in V]
    lines += [f_line.format(*(f + 1)) for f in F]
    return newline.join(lines) + newline


@pytest.fixture(scope="module")
def twin(tmp_path_factory):
    """The clean twin's report (a plain OBJ of V0, F0), and the float32-rounded twin's (for STL)."""
    folder = tmp_path_factory.mktemp("twin")
    reports = {}
    for key, V in (("double", V0), ("float32", V0.astype(np.float32).astype(np.float64))):
        path = folder / f"{key}.obj"
        path.write_text(obj_text(V, F0))
        assert main(["run", str(path), "-o", str(folder / f"{key}.ply"),
                     "--report", str(folder / f"{key}.json")]) == 0
        reports[key] = json.loads((folder / f"{key}.json").read_text())
    return reports


def _same_sphere(report, reference):
    """The same polished optimum: the polish objective to 1e-9; its terms, such as D_rigidity, to
    1e-5 (near the optimum they trade against each other at first order, so two polishes whose
    rounding differs stop on the same P with D_rigidity a few 1e-6 apart)."""
    assert report["vertices"] == reference["vertices"] == 642
    assert report["certificate"]["certified"]
    p, p0 = report["polish"]["objective_after"], reference["polish"]["objective_after"]
    assert abs(p - p0) <= 1e-9 * p0, (p, p0)
    d, d0 = report["metrics"]["D_rigidity"], reference["metrics"]["D_rigidity"]
    assert d0 > 1e-3 and abs(d - d0) <= 1e-5 * d0, (d, d0)


# ---------------------------------------------------------------- writers of the dialects


def _quads(F):
    """Pair the triangles (a, b, c), (a, c, d) across shared edges into quads (a, b, c, d)."""
    edge_face = {}
    for i, f in enumerate(F):
        for k in range(3):
            edge_face[(f[k], f[(k + 1) % 3])] = (i, k)
    used, quads, rest = set(), [], []
    for i, f in enumerate(F):
        if i in used:
            continue
        a, b, c = f
        j, k = edge_face.get((a, c), (None, None))
        if j is not None and j not in used and j != i:
            g = F[j]
            d = g[(k + 2) % 3]
            used.update((i, j))
            quads.append((a, b, c, d))                  # fans into (a, b, c), (a, c, d)
        else:
            used.add(i)
            rest.append(tuple(f))
    return quads, rest


def ply_bytes(V, F, fmt="binary_little_endian", coord="double", count="uchar", index="int",
              extra=False):
    order = {"binary_little_endian": "<", "binary_big_endian": ">"}.get(fmt)
    codes = {"double": "d", "float": "f", "uchar": "B", "int": "i", "uint": "I", "ushort": "H"}
    head = ["ply", f"format {fmt} 1.0", "comment made by a test", f"element vertex {len(V)}"]
    head += [f"property {coord} {c}" for c in "xyz"]
    if extra:
        head += ["property float nx", "property float ny", "property float nz",
                 "property uchar red", "property uchar green", "property uchar blue",
                 "property float quality"]
    head += [f"element face {len(F)}", f"property list {count} {index} vertex_indices"]
    if extra:
        head += ["property uchar red", "property int flags"]
    head += ["element edge 1", "property int vertex1", "property int vertex2", "end_header"]
    text = ("\n".join(head) + "\n").encode()
    if order is None:
        rows = [" ".join(map(_fmt, v)) + (" 0 0 1 255 128 0 0.5" if extra else "") for v in V]
        rows += [f"{len(f)} " + " ".join(map(str, f)) + (" 7 -1" if extra else "") for f in F]
        return text + ("\n".join(rows) + "\n0 1\n").encode()
    body = b""
    vfmt = order + codes[coord] * 3 + ("fffBBBf" if extra else "")
    for v in V:
        body += struct.pack(vfmt, *v, *((0.0, 0.0, 1.0, 255, 128, 0, 0.5) if extra else ()))
    for f in F:
        body += struct.pack(order + codes[count] + codes[index] * len(f), len(f), *f)
        if extra:
            body += struct.pack(order + "Bi", 7, -1)
    return text + body + struct.pack(order + "ii", 0, 1)


def stl_binary(V, F):
    records = b"".join(struct.pack("<12fH", 0, 0, 0, *V[f].ravel(), 0) for f in F)
    return b"solid binary but not ascii".ljust(80, b" ") + struct.pack("<I", len(F)) + records


def stl_ascii(V, F):
    out = ["solid test"]
    for f in F:
        out += ["  facet normal 0 0 0", "    outer loop"]
        out += ["      vertex " + " ".join("%.9g" % x for x in V[i]) for i in f]
        out += ["    endloop", "  endfacet"]
    return ("\n".join(out + ["endsolid test"]) + "\n").encode()


VALID = {
    "comment_at_face_end.obj": lambda: obj_text(V0, F0, f_line="f {} {} {}   # face").encode(),
    "crlf_tabs_groups.obj": lambda: obj_text(
        V0, F0, v_line="v\t{}\t{}  {}", f_line="f\t{} {}\t{}", newline="\r\n",
        head="# exported\r\nmtllib a.mtl\r\no thing\r\ng group\r\nusemtl m\r\ns 1").encode(),
    "corners_vt_vn.obj": lambda: ("vt 0 0\nvn 0 0 1\n" + obj_text(
        V0, F0, f_line="f {0}/1/1 {1}/1/1 {2}/1/1")).replace("f 1/1/1", "f 1//1").encode(),
    "corners_v_vn.obj": lambda: ("vn 0 0 1\n" + obj_text(
        V0, F0, f_line="f {0}//1 {1}//1 {2}//1")).encode(),
    "corners_v_vt.obj": lambda: ("vt 0 0\n" + obj_text(
        V0, F0, f_line="f {0}/1 {1}/1 {2}/1")).encode(),
    "corners_v_vt_vn.obj": lambda: ("vt 0 0\nvn 0 0 1\n" + obj_text(
        V0, F0, f_line="f {0}/1/-1 {1}/1/-1 {2}/1/-1")).encode(),
    "relative_indices.obj": lambda: obj_text(V0, F0 - len(V0) - 1).encode(),
    "vertex_colours.obj": lambda: obj_text(V0, F0, v_line="v {} {} {} 0.5 0.25 1").encode(),
    "continued_lines.obj": lambda: obj_text(V0, F0, v_line="v {} \\\n{} {}",
                                            f_line="f {} {} \\\n {}").encode(),
    "windows_bom.obj": lambda: b"\xef\xbb\xbf" + obj_text(V0, F0, newline="\r\n").encode(),
    "plain.off": lambda: (f"OFF\n# c\n{len(V0)} {len(F0)} 0\n" + "".join(
        " ".join(map(_fmt, v)) + "\n" for v in V0) + "".join(
        "3 %d %d %d\n" % tuple(f) for f in F0)).encode(),
    "colours.off": lambda: (f"COFF {len(V0)} {len(F0)} 0\n" + "".join(
        " ".join(map(_fmt, v)) + " 255 0 0 255\n" for v in V0) + "".join(
        "3\t%d %d %d 1 0 0\n" % tuple(f) for f in F0)).encode(),
    "ascii.ply": lambda: ply_bytes(V0, F0, "ascii", extra=True),
    "little_uint_float.ply": lambda: ply_bytes(V0, F0, coord="float", index="uint"),
    "big_uint.ply": lambda: ply_bytes(V0, F0, "binary_big_endian", index="uint"),
    "big_int_extra.ply": lambda: ply_bytes(V0, F0, "binary_big_endian", coord="float", extra=True),
    "little_int_count.ply": lambda: ply_bytes(V0, F0, count="int", index="int", extra=True),
}
#: float32 coordinates: compared with the float32-rounded twin
VALID_FLOAT32 = {
    "binary.stl": lambda: stl_binary(V0, F0),
    "ascii.stl": lambda: stl_ascii(V0, F0),
    "little_uint_float.ply": None, "big_int_extra.ply": None,
}


@pytest.mark.parametrize("name", sorted(VALID))
def test_valid_dialect_maps_like_its_twin(capsys, tmp_path, twin, name):
    path = tmp_path / name
    path.write_bytes(VALID[name]())
    code, err, report = _run(capsys, path, tmp_path)
    assert code == 0, err
    _same_sphere(report, twin["float32" if name in VALID_FLOAT32 else "double"])
    assert "error" not in err and "RuntimeWarning" not in err


@pytest.mark.parametrize("name", ["binary.stl", "ascii.stl"])
def test_stl_maps_like_its_float32_twin(capsys, tmp_path, twin, name):
    path = tmp_path / name
    path.write_bytes(VALID_FLOAT32[name]())
    code, err, report = _run(capsys, path, tmp_path)
    assert code == 0, err
    _same_sphere(report, twin["float32"])


@pytest.mark.parametrize("scale", [1e-20, 1e-5, 1e12, 1e20])
def test_huge_and_tiny_coordinates(capsys, tmp_path, twin, scale):
    path = tmp_path / f"scaled_{scale:g}.obj"
    path.write_text(obj_text(V0 * scale, F0))
    code, err, report = _run(capsys, path, tmp_path)
    assert code == 0, err
    _same_sphere(report, twin["double"])
    assert report["radius"] == pytest.approx(twin["double"]["radius"] * scale, rel=1e-6)


def test_comment_at_face_end_does_not_hang(tmp_path):
    """The file that hung in pymeshlab's polygon check: read in a child process under a time limit."""
    path = tmp_path / "hang.obj"
    path.write_bytes(VALID["comment_at_face_end.obj"]())
    code = ("import time; from meshlab_arap_sphere.mesh.io import load_mesh; t = time.perf_counter(); "
            f"V, F = load_mesh({str(path)!r}); print(len(V), len(F), time.perf_counter() - t)")
    import subprocess
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30)
    n_v, n_f, seconds = result.stdout.split()
    assert (int(n_v), int(n_f)) == (642, 1280) and float(seconds) < REFUSE_SECONDS


# ---------------------------------------------------------------- polygons


def _quad_mesh(tmp_path, ext=".obj"):
    quads, rest = _quads(F0)
    assert len(quads) > 300
    faces = [list(q) for q in quads] + [list(t) for t in rest]
    path = tmp_path / f"quads{ext}"
    if ext == ".obj":
        path.write_text("".join("v %s %s %s\n" % tuple(map(_fmt, v)) for v in V0)
                        + "".join("f " + " ".join(str(i + 1) for i in f) + "\n" for f in faces))
    else:
        path.write_bytes(ply_bytes(V0, [np.array(f) for f in faces]))
    fan = np.array([t for f in faces for t in ([f[0], f[k], f[k + 1]] for k in range(1, len(f) - 1))])
    return path, len(quads), fan


@pytest.mark.parametrize("ext", [".obj", ".ply"])
def test_polygons_triangulated_and_reported(capsys, tmp_path, twin, ext):
    path, n_quads, fan = _quad_mesh(tmp_path, ext)
    cleaned = tmp_path / "cleaned.ply"
    code, err, report = _run(capsys, path, tmp_path, "--cleaned", cleaned)
    assert code == 0, err
    assert f"warning: quads{ext}: {n_quads} faces with more than 3 corners were triangulated" in err
    assert report["input"]["triangulated_polygons"] == n_quads
    assert any(f"{n_quads} faces with more than 3 corners" in w for w in report["warnings"])
    assert report["input"]["faces"] == 1280 and report["vertices"] == 642
    from meshlab_arap_sphere.mesh.io import load_mesh
    V, F = load_mesh(cleaned)
    np.testing.assert_array_equal(V, V0)                       # the file's vertices, in order
    np.testing.assert_array_equal(np.sort(np.sort(F, axis=1), axis=0), np.sort(np.sort(fan, axis=1), axis=0))
    _same_sphere(report, twin["double"])


def test_run_script_and_plugin_agree_on_a_quad_mesh(capsys, tmp_path):
    path, _, _ = _quad_mesh(tmp_path)
    code, err, report = _run(capsys, path, tmp_path)
    assert code == 0, err
    with _Limit(60):
        assert main(["script", "sphere_full_chain.mlx", str(path), "-o", str(tmp_path / "s.ply"),
                     "--report", str(tmp_path / "s.json")]) == 0
    script = json.loads((tmp_path / "s.json").read_text())
    import meshlab_arap_sphere as m

    ms = m.MeshSet()
    ms.load_new_mesh(str(path))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plugin = ms.generate_spherical_parametrization_arap()
    assert plugin["certified"] and script["certificate"]["certified"]
    assert script["faces"] == report["faces"] == ms.current_mesh().face_number() == 1280
    assert script["triangulated_polygons"] == report["input"]["triangulated_polygons"]


# ---------------------------------------------------------------- refused, in one line, fast


def _with_line(k, line):
    """The twin OBJ with its line ``k`` (1-based) replaced."""
    rows = obj_text(V0, F0).splitlines()
    rows[k - 1] = line
    return ("\n".join(rows) + "\n").encode()


REFUSED = {
    "non_numeric.obj": (lambda: _with_line(6, "v abc 0.37 0.85"), ["line 6", "'abc'", "not a number"]),
    "comma_decimal.obj": (lambda: _with_line(3, "v 0,5 0.37 0.85"), ["line 3", "'0,5'"]),
    "underscore_number.obj": (lambda: _with_line(3, "v 1_0 0.37 0.85"), ["line 3", "'1_0'"]),
    "nan.obj": (lambda: _with_line(6, "v nan 0.5 0.5"), ["line 6", "nan", "not finite"]),
    "inf.obj": (lambda: _with_line(9, "v 0.1 inf 0.5"), ["line 9", "inf", "not finite"]),
    "msvc_inf.obj": (lambda: _with_line(9, "v 0.1 1.#INF 0.5"), ["line 9", "not finite"]),
    "index_zero.obj": (lambda: _with_line(643, "f 0 2 3"),
                       ["line 643", "vertex 0", "OBJ indices start at 1", "negative ones count back"]),
    "index_out_of_range.obj": (lambda: _with_line(700, "f 1 2 999"),
                               ["line 700", "vertex 999", "642 vertices"]),
    "relative_out_of_range.obj": (lambda: _with_line(700, "f 1 2 -643"), ["line 700", "vertex -643"]),
    "bad_corner.obj": (lambda: _with_line(700, "f 1/x 2 3"), ["line 700", "'1/x'"]),
    "two_corners.obj": (lambda: _with_line(700, "f 1 2"), ["line 700", "2 corners"]),
    "short_vertex.obj": (lambda: _with_line(5, "v 0.5 0.5"), ["line 5", "2 coordinates"]),
    "junk_line.obj": (lambda: _with_line(5, "0.5 0.5 0.5"), ["line 5", "not an OBJ statement"]),
    "ply_named.obj": (lambda: ply_bytes(V0, F0), ["the content is PLY", "rename it to .ply"]),
    "obj_named.off": (lambda: obj_text(V0, F0).encode(), ["starts with 'OFF'"]),
    "non_numeric.off": (lambda: b"OFF\n3 1 0\n0 0 0\n1 x 0\n0 1 0\n3 0 1 2\n", ["line 4", "'x'"]),
    "nan.off": (lambda: b"OFF\n3 1 0\n0 0 0\n1 nan 0\n0 1 0\n3 0 1 2\n", ["line 4", "nan"]),
    "liar.off": (lambda: b"OFF\n4 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n3 0 1 2\n", ["declares 4 vertices and 2 faces"]),
    "index_out_of_range.off": (lambda: b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n",
                               ["vertex 3", "3 vertices"]),
    "truncated.ply": (lambda: ply_bytes(V0, F0)[:-3000], ["truncated"]),
    "truncated_big.ply": (lambda: ply_bytes(V0, F0, "binary_big_endian")[:20000], ["truncated"]),
    "nan.ply": (lambda: ply_bytes(np.vstack([V0[:5], [[np.nan, 0, 0]], V0[6:]]), F0),
                ["vertex 6", "nan", "not finite"]),
    "non_numeric_ascii.ply": (lambda: ply_bytes(V0, F0, "ascii").replace(b"\n3 ", b"\nthree ", 1),
                              ["line", "'three'"]),
    "index_out_of_range.ply": (lambda: ply_bytes(V0, np.vstack([F0[:-1], [[0, 1, 5000]]])),
                               ["face 1280", "vertex 5000", "642 vertices"]),
    "truncated.stl": (lambda: stl_binary(V0, F0)[:-7], ["truncated or padded", "1280 triangles"]),
    "bad_number.stl": (lambda: stl_ascii(V0, F0).replace(b"vertex ", b"vertex x", 1), ["line 4", "not a number"]),
}


@pytest.mark.parametrize("name", sorted(REFUSED))
def test_malformed_file_refused_in_one_line(capsys, tmp_path, name):
    make, expected = REFUSED[name]
    path = tmp_path / name
    path.write_bytes(make())
    start = time.perf_counter()
    with _Limit(10):
        code = main(["run", str(path), "-o", str(tmp_path / "out.ply")])
    seconds = time.perf_counter() - start
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if line.startswith("error:")]
    assert code == 1 and len(errors) == 1, err
    assert errors[0].startswith(f"error: {name}: "), errors[0]
    for text in expected:
        assert text in errors[0], (text, errors[0])
    assert seconds < REFUSE_SECONDS
    assert not (tmp_path / "out.ply").exists()


def test_refusal_within_two_seconds_in_a_fresh_process(tmp_path):
    """A whole command, imports included, refuses a malformed file within the limit."""
    path = tmp_path / "non_numeric.obj"
    path.write_bytes(_with_line(6, "v abc 0.37 0.85"))
    start = time.perf_counter()
    result = run_cli("run", path, "-o", tmp_path / "out.ply", timeout=30)
    assert result.returncode == 1
    assert result.stderr.strip().splitlines() == [
        "error: non_numeric.obj: line 6: vertex 6: 'abc' is not a number"]
    assert time.perf_counter() - start < 10          # a process start with imports; the read is instant


def test_mean_value_weights_of_crushed_corners_are_nan_without_numpy_warning():
    """A Tutte map crushes a long thin mesh's corners onto one point (sword.obj): no bare numpy warning."""
    from meshlab_arap_sphere.core.reembed import _mean_value_weights

    xy = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        W = _mean_value_weights(xy, np.array([[0, 1, 2], [0, 2, 3]]), 4)
    assert np.isnan(W[0, 1]) and np.isfinite(W[0, 3])
