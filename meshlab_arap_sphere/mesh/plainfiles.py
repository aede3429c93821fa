"""Plain triangle-mesh files read and written with numpy, without importing pymeshlab.

Most inputs are plain: an OBJ of ``v`` and triangular ``f`` lines, an OFF, a
PLY with a vertex element and one face list.  Importing pymeshlab and going
through its MeshSet costs 0.3-0.5 s a run on a 30k-vertex mesh (its import
0.13-0.3 s, bunny_hr.obj's load 0.34 s against 0.06 s here), which is a
quarter of a small mesh's whole run.  Anything this module is not sure of
(polygons, relative or out-of-range indices, coordinates that are not
finite numbers, extra PLY elements, big-endian data ...) makes
:func:`read_plain` return None, and :mod:`.io` gives the file to pymeshlab
with its checks and messages.  The tests compare both readers on every
mesh they have.

Written files: ``.obj`` and ``.off`` with 17 significant digits (exact round
trip), ``.ply`` binary little endian with double coordinates (bit exact),
the formats pymeshlab writes for the same call.
"""
from __future__ import annotations

import os
import re

import numpy as np

#: what an OBJ may hold besides v and f lines for the plain reader to take it
_OBJ_IGNORED = (b"#", b"vn", b"vt", b"vp", b"o", b"g", b"s", b"usemtl", b"mtllib")
_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
              "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
              "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
              "float64": "f8"}
PLAIN_FORMATS = (".obj", ".off", ".ply")


def read_plain(path):
    """Positions and triangles of a plain OBJ, OFF or PLY file, or None when not plain.

    Returns
    -------
    (V, F) or None
        V : (n, 3) float64, F : (m, 3) int64, in the file's order; None when
        the file is of another format or has anything this reader does not
        handle exactly as pymeshlab would (then read it with pymeshlab).
    """
    ext = os.path.splitext(os.fspath(path))[1].lower()
    reader = {".obj": _read_obj, ".off": _read_off, ".ply": _read_ply}.get(ext)
    if reader is None:
        return None
    try:
        with open(path, "rb") as fh:
            data = fh.read()
        result = reader(data)
    except (OSError, ValueError, IndexError, KeyError, UnicodeDecodeError, OverflowError):
        return None
    if result is None:
        return None
    V, F = result
    if len(V) == 0 or len(F) == 0:
        return None                             # pymeshlab's path says what is missing
    if V.ndim != 2 or V.shape[1] != 3 or not np.all(np.isfinite(V)):
        return None
    if F.ndim != 2 or F.shape[1] != 3 or (len(F) and (F.min() < 0 or F.max() >= len(V))):
        return None
    return np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64)


def _rows(tokens, width):
    """Tokens of lines that must each have ``width`` tokens, as an (k, width) bytes array."""
    if len(tokens) % width:
        raise ValueError("ragged lines")
    return np.array(tokens, dtype=bytes).reshape(-1, width)


def _read_obj(data):
    vertex_lines, face_lines = [], []
    for line in data.splitlines():
        head = line[:2]                         # the common lines first, without splitting
        if head == b"v ":
            vertex_lines.append(line)
            continue
        if head == b"f ":
            face_lines.append(line)
            continue
        line = line.strip()
        if not line:
            continue
        key = line.split(None, 1)[0]
        if key == b"v":
            vertex_lines.append(line)
        elif key == b"f":
            face_lines.append(line)
        elif key not in _OBJ_IGNORED and not key.startswith(b"#"):
            return None                         # l, p, curves, cstype ...: pymeshlab decides
    if not vertex_lines or not face_lines:
        return None
    vertex_tokens = b" ".join(vertex_lines).split()
    if len(vertex_tokens) != 4 * len(vertex_lines):
        return None                             # colours or a missing coordinate
    V = _rows(vertex_tokens, 4)[:, 1:].astype(np.float64)
    face_blob = b" ".join(face_lines)
    face_tokens = face_blob.split()
    if len(face_tokens) != 4 * len(face_lines):
        return None                             # polygons or a short face
    corners = _rows(face_tokens, 4)[:, 1:]
    if b"/" in face_blob:
        corners = np.char.partition(corners, b"/")[..., 0]     # v/vt/vn: the vertex index
    F = corners.astype(np.int64) - 1
    if F.min() < 0:
        return None                             # relative (negative) or zero indices
    return V, F


def _comment_free_tokens(data):
    text = re.sub(rb"#[^\n]*", b"", data)
    return text.split()


def _read_off(data):
    tokens = _comment_free_tokens(data)
    if not tokens or tokens[0] != b"OFF":
        return None
    n_vertices, n_faces = int(tokens[1]), int(tokens[2])
    start = 4
    end_v = start + 3 * n_vertices
    if n_vertices <= 0 or n_faces <= 0 or len(tokens) != end_v + 4 * n_faces:
        return None                             # polygons, colours, or a count that lies
    V = np.array(tokens[start:end_v], dtype=bytes).astype(np.float64).reshape(-1, 3)
    faces = np.array(tokens[end_v:], dtype=bytes).astype(np.int64).reshape(-1, 4)
    if np.any(faces[:, 0] != 3):
        return None
    return V, faces[:, 1:]


def _ply_header(data):
    """(format, [(element, count, [(name, type) or (name, count type, item type)])], body start)."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        return None
    newline = data.find(b"\n", end)
    if newline < 0:
        return None
    lines = data[:end].decode("ascii").splitlines()
    fmt, elements = None, []
    for line in lines[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            fmt = words[1]
        elif words[0] == "element":
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements:
            if words[1] == "list":
                elements[-1][2].append((words[4], _PLY_TYPES[words[2]], _PLY_TYPES[words[3]]))
            else:
                elements[-1][2].append((words[2], _PLY_TYPES[words[1]]))
        else:
            return None
    return fmt, elements, newline + 1


def _read_ply(data):
    header = _ply_header(data)
    if header is None:
        return None
    fmt, elements, body = header
    if [e[0] for e in elements] != ["vertex", "face"]:
        return None                             # tristrips, edges, materials ...: pymeshlab
    (_, n_vertices, vertex_props), (_, n_faces, face_props) = elements
    names = [p[0] for p in vertex_props]
    if any(len(p) != 2 for p in vertex_props) or not {"x", "y", "z"} <= set(names):
        return None
    if len(face_props) != 1 or len(face_props[0]) != 3 \
            or face_props[0][0] not in ("vertex_indices", "vertex_index"):
        return None
    _, count_type, index_type = face_props[0]
    if fmt == "binary_little_endian":
        vertex_dtype = np.dtype([(name, "<" + kind) for name, kind in vertex_props])
        vertices = np.frombuffer(data, dtype=vertex_dtype, count=n_vertices, offset=body)
        face_dtype = np.dtype([("n", "<" + count_type), ("i", "<" + index_type, 3)])
        offset = body + n_vertices * vertex_dtype.itemsize
        if len(data) != offset + n_faces * face_dtype.itemsize:
            return None                         # not all triangles (or trailing bytes)
        faces = np.frombuffer(data, dtype=face_dtype, count=n_faces, offset=offset)
        if np.any(faces["n"] != 3):
            return None
        V = np.stack([vertices[c].astype(np.float64) for c in "xyz"], axis=1)
        return V, faces["i"].astype(np.int64)
    if fmt == "ascii":
        lines = data[body:].split(b"\n")
        vertex_rows = _rows(b" ".join(lines[:n_vertices]).split(), len(vertex_props))
        face_rows = _rows(b" ".join(lines[n_vertices:n_vertices + n_faces]).split(), 4)
        if any(line.strip() for line in lines[n_vertices + n_faces:]):
            return None
        if np.any(face_rows[:, 0] != b"3"):
            return None
        V = np.stack([vertex_rows[:, names.index(c)].astype(np.float64) for c in "xyz"], axis=1)
        return V, face_rows[:, 1:].astype(np.int64)
    return None


def write_plain(path, V, F):
    """Write ``(V, F)`` to ``path`` as .obj, .off or .ply (see the module docstring).

    Parameters
    ----------
    path : str
        Its extension (or ``ext``) picks the format; one of :data:`PLAIN_FORMATS`.
    V : (n, 3) float64
    F : (m, 3) int64, indices in [0, n)
    """
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext == ".ply":
        header = ("ply\nformat binary_little_endian 1.0\ncomment meshlab-arap-sphere\n"
                  f"element vertex {len(V)}\nproperty double x\nproperty double y\n"
                  f"property double z\nelement face {len(F)}\n"
                  "property list uchar int vertex_indices\nend_header\n").encode("ascii")
        faces = np.empty(len(F), dtype=[("n", "u1"), ("i", "<i4", 3)])
        faces["n"], faces["i"] = 3, F
        body = np.ascontiguousarray(V, dtype="<f8").tobytes() + faces.tobytes()
        payload = header + body
    elif ext == ".obj":
        payload = ("# meshlab-arap-sphere\n" + _lines("v %.17g %.17g %.17g\n", V)
                   + _lines("f %d %d %d\n", F + 1)).encode("ascii")
    elif ext == ".off":
        payload = (f"OFF\n{len(V)} {len(F)} 0\n" + _lines("%.17g %.17g %.17g\n", V)
                   + _lines("3 %d %d %d\n", F)).encode("ascii")
    else:
        raise ValueError(f"not a plain format: {ext}")
    with open(path, "wb") as fh:
        fh.write(payload)


def _lines(line_format, rows):
    """``line_format`` filled with every row of the (k, 3) array ``rows``, in one formatting call."""
    return (line_format * len(rows)) % tuple(rows.ravel().tolist())
