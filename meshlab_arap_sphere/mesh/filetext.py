"""What a mesh file says about itself, read as text: declared vertex and face counts
(OBJ lines, OFF and PLY headers), and OBJ files whose numbers are wrapped as
``name(number)`` (numpy >= 2's ``repr``), which pymeshlab misreads."""
from __future__ import annotations

import re

import numpy as np

from ..errors import MeshInputError


def declared_counts(path: str, ext: str):
    """Vertex and face counts the file itself declares, or None when unknown.

    Returns
    -------
    n_vertices, n_faces : int or None each
    """
    try:
        if ext == ".obj":
            with open(path, "rb") as fh:
                data = b"\n" + fh.read()
            n_v = data.count(b"\nv ") + data.count(b"\nv\t")
            n_f = data.count(b"\nf ") + data.count(b"\nf\t")
            return n_v, n_f
        if ext == ".off":
            with open(path, "rb") as fh:
                head = fh.read(4096).decode("ascii", "replace")
            tokens = []
            for line in head.splitlines():
                line = line.split("#", 1)[0].strip()
                if line:
                    tokens.extend(line.split())
                if len(tokens) >= 4:
                    break
            if tokens and tokens[0].endswith("OFF"):
                numbers = tokens[1:3]
                if len(numbers) == 2 and all(t.isdigit() for t in numbers):
                    return int(numbers[0]), int(numbers[1])
            return None, None
        if ext == ".ply":
            with open(path, "rb") as fh:
                head = fh.read(65536)
            end = head.find(b"end_header")
            if end < 0:
                return None, None
            header = head[:end].decode("ascii", "replace")
            n_v = re.search(r"^element\s+vertex\s+(\d+)", header, re.M)
            n_f = re.search(r"^element\s+face\s+(\d+)", header, re.M)
            return (int(n_v.group(1)) if n_v else None), (int(n_f.group(1)) if n_f else None)
    except OSError:
        pass
    return None, None


#: ``name(number)`` as numpy >= 2 prints a scalar: ``np.float64(0.5)``, ``float(1e-3)``.
_WRAPPED_NUMBER = r"[A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)*\([ \t]*([^()\s]*)[ \t]*\)"
#: A ``v`` line holding at least one wrapped number (checked on the raw bytes).
_WRAPPED_V_LINE = re.compile(
    rb"^[ \t]*v[ \t][^\n]*?" + _WRAPPED_NUMBER.encode(), re.M)
_OBJ_VF_LINE = re.compile(r"^[ \t]*([vf])[ \t]+([^\n]*?)[ \t\r]*$", re.M)


def has_wrapped_numbers(path: str) -> bool:
    """True if an OBJ file's ``v`` lines contain ``name(number)`` tokens."""
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError:
        return False
    return _WRAPPED_V_LINE.search(data) is not None


def read_wrapped_obj(path: str, name: str):
    """Positions and triangles of an OBJ whose coordinates may be written as ``name(number)``.

    Only ``v`` and ``f`` lines are read (``vt``, ``vn``, groups, materials are
    ignored); ``f`` corners may be ``a``, ``a/b``, ``a//c`` or ``a/b/c``;
    positive indices number all ``v`` lines of the file, negative ones count
    back from the last ``v`` line before the face.

    Returns
    -------
    V : (n, 3) float64, F : (m, 3) int64 (0-based)

    Raises
    ------
    MeshInputError
        A coordinate that is not a finite number, a ``v`` line with fewer than
        3 numbers, a face with other than 3 corners, or a face index that is 0,
        not an integer, or outside the vertices defined before it.
    """
    with open(path, "rb") as fh:
        text = fh.read().decode("utf-8", "replace")
    kinds, bodies, line_of = [], [], []
    for match in _OBJ_VF_LINE.finditer(text):
        kinds.append(match.group(1))
        bodies.append(match.group(2))
        line_of.append(match.start())
    is_v = np.array([k == "v" for k in kinds], dtype=bool)

    def line_number(i):
        return text.count("\n", 0, line_of[i]) + 1

    # ---- vertices: unwrap name(number) in one pass over all v lines, then parse
    v_items = np.flatnonzero(is_v)
    v_text = re.sub(_WRAPPED_NUMBER, r"\1", "\n".join(bodies[i] for i in v_items))
    v_rows = v_text.split("\n") if len(v_items) else []
    rows = [row.split() for row in v_rows]
    short = [k for k, row in enumerate(rows) if len(row) < 3]
    if short:
        k = short[0]
        raise MeshInputError(
            f"{name}: line {line_number(v_items[k])}: vertex {k + 1} has fewer than 3 coordinates "
            f"({bodies[v_items[k]][:60]!r})")
    try:
        V = np.array([row[:3] for row in rows], dtype=np.str_).astype(np.float64).reshape(-1, 3)
    except ValueError:
        for k, row in enumerate(rows):
            try:
                [float(t) for t in row[:3]]
            except ValueError:
                raise MeshInputError(
                    f"{name}: line {line_number(v_items[k])}: vertex {k + 1} has a coordinate that "
                    f"is not a number ({bodies[v_items[k]][:60]!r})") from None
        raise
    bad = ~np.isfinite(V).all(axis=1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise MeshInputError(
            f"{name}: vertex {k + 1} (line {line_number(v_items[k])}) has coordinates {V[k].tolist()}, "
            f"not finite numbers ({int(bad.sum())} such vertices in all)")

    # ---- faces
    f_items = np.flatnonzero(~is_v)
    n_before = np.cumsum(is_v)[f_items]            # v lines defined before each face
    corners = [[t.split("/", 1)[0] for t in bodies[i].split()] for i in f_items]
    n_corners = np.array([len(c) for c in corners], dtype=np.int64)
    if (n_corners > 3).any():
        raise MeshInputError(
            f"{name}: {int((n_corners > 3).sum())} faces have more than 3 corners (e.g. quads): "
            "only triangle meshes are accepted; triangulate the mesh first")
    if (n_corners < 3).any():
        k = int(np.flatnonzero(n_corners < 3)[0])
        raise MeshInputError(
            f"{name}: line {line_number(f_items[k])}: face {k + 1} has {n_corners[k]} corners, "
            "a triangle needs 3")
    try:
        raw = np.array(corners, dtype=np.str_).astype(np.int64).reshape(-1, 3)
    except ValueError:
        k = next(k for k, c in enumerate(corners) if not all(re.fullmatch(r"[-+]?\d+", t) for t in c))
        raise MeshInputError(
            f"{name}: line {line_number(f_items[k])}: face {k + 1} has a vertex index that is "
            f"not an integer ({bodies[f_items[k]][:60]!r})") from None
    F = np.where(raw < 0, raw + n_before[:, None], raw - 1)   # 1-based, or relative when negative
    out_of_range = ((raw == 0) | (F < 0) | (F >= len(V))).any(axis=1)
    if out_of_range.any():
        k = int(np.flatnonzero(out_of_range)[0])
        j = int(np.flatnonzero((raw[k] == 0) | (F[k] < 0) | (F[k] >= len(V)))[0])
        raise MeshInputError(
            f"{name}: face {k + 1} (line {line_number(f_items[k])}: 'f {bodies[f_items[k]][:60]}') "
            f"refers to vertex {raw[k, j]}, which does not exist: the file has {len(V)} vertices "
            f"({int(n_before[k])} before this face); {int(out_of_range.sum())} such faces in all")
    return np.ascontiguousarray(V), np.ascontiguousarray(F, dtype=np.int64)
