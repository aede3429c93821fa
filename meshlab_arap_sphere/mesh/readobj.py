"""Wavefront OBJ read with numpy, strictly.

Read: ``v`` lines (x y z, then an optional w or r g b [a]: every token must be a
number, the first three finite), ``f`` lines (corners ``a``, ``a/b``,
``a//c``, ``a/b/c``; 1-based indices, negative ones counting back from the
last ``v`` line before the face; any number of corners >= 3). Handled:
``#`` comments (also at the end of a line), CRLF and CR line ends, tabs, a
``\\`` continuing a line, numbers written as ``np.float64(0.5)`` (numpy >= 2's
``repr``), and any other statement (``vt``, ``vn``, ``o``, ``g``, ``s``,
``usemtl``, ``mtllib``, ``l``, ``p``, curves ...), which is skipped. A line
that starts with neither a statement word nor a comment is refused.
"""
from __future__ import annotations

import re

import numpy as np

from ..errors import MeshInputError
from .filetext import Text, floats, integers, parsed_at_once, row_lengths, show, unwrap_numbers
from .polygons import MeshFile, fan_triangles

__all__ = ["read_obj"]

_LEADING_BLANKS = re.compile(rb"^ +", re.M)
_CORNER = re.compile(rb"[+-]?\d+(?:/[+-]?\d*(?:/[+-]?\d+)?)?")
_CORNER_CHARS = b"0123456789 \n/+-"
_STRINGS = getattr(np, "strings", np.char)          # numpy >= 2's string ufuncs, or numpy 1's


class _Lines:
    """The file's rows (tabs as spaces, leading blanks removed) and its ``v`` and ``f`` rows."""

    def __init__(self, text):
        data = text.data.replace(b"\t", b" ") if b"\t" in text.data else text.data
        if b"\n " in data or data[:1] == b" ":
            data = _LEADING_BLANKS.sub(b"", data)
        self.text, self.data = text, data
        self.rows = data.split(b"\n")
        self.v = [row[1:] for row in self.rows if row[:2] == b"v " or row == b"v"]
        self.f = [row[1:] for row in self.rows if row[:2] == b"f " or row == b"f"]

    def rows_of(self, key):
        """Row numbers (0-based) of the ``key`` statements (b'v' or b'f'), in order."""
        return np.array([i for i, row in enumerate(self.rows)
                         if row[:2] == key + b" " or row == key], dtype=np.int64)

    def fail(self, key, k, what):
        """Raise '<file>: line <n>: <what>' for the ``k``-th ``key`` statement."""
        line = self.text.line_of_row(int(self.rows_of(key)[k]))
        raise MeshInputError(f"{self.text.name}: line {line}: {what}")


def read_obj(raw: bytes, name: str) -> MeshFile:
    """Positions and triangles of an OBJ file's bytes.

    Returns
    -------
    MeshFile
        V (n, 3) float64 from the ``v`` lines in order; F (m, 3) int64, 0-based,
        polygons fan-triangulated.

    Raises
    ------
    MeshInputError
        With the file, the line and the token: a token that is not a number, a
        coordinate that is NaN or infinite, a vertex with fewer than 3
        coordinates, a face with fewer than 3 corners or a malformed corner, a
        face index that is 0 or refers to a vertex that does not exist, a line
        that is not an OBJ statement; no vertices or no faces.
    """
    text = Text(raw, name)
    lines = _Lines(text)
    _refuse_junk(lines)
    if not lines.v:
        raise MeshInputError(f"{name}: the file contains no vertices (no 'v' lines)")
    if not lines.f:
        raise MeshInputError(f"{name}: the file contains {len(lines.v)} vertices but no faces "
                             "(a point cloud?)")
    V = _vertices(lines)
    corners, counts = _corners(lines)
    corners = _zero_based(lines, corners, counts, len(V))
    return MeshFile(V, fan_triangles(corners, counts), int(np.count_nonzero(counts > 3)))


def _vertices(lines):
    """(n, 3) float64 of the ``v`` lines."""
    bodies = lines.v
    blob = b"\n".join(bodies)
    if b"(" in blob:
        blob = unwrap_numbers(blob)
    lengths = row_lengths(blob, len(bodies))
    short = np.flatnonzero(lengths < 3)
    if len(short):
        k = int(short[0])
        lines.fail(b"v", k, f"vertex {k + 1} has {lengths[k]} coordinates, not 3: "
                            f"{show(b'v' + bodies[k])}")
    tokens = blob.split()
    first = np.cumsum(lengths) - lengths

    def where(i):
        k = int(np.searchsorted(first, i, side="right") - 1)
        rows = lines.rows_of(b"v")
        return f"{lines.text.name}: line {lines.text.line_of_row(int(rows[k]))}: vertex {k + 1}"

    values = floats(tokens, where, blob)
    V = values[first[:, None] + np.arange(3)]
    bad = ~np.isfinite(V).all(axis=1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        lines.fail(b"v", k, f"vertex {k + 1} has coordinates {V[k].tolist()}, not finite numbers "
                            f"({show(b'v' + bodies[k])}; {int(bad.sum())} such vertices in all)")
    return V


def _corners(lines):
    """(vertex indices as written, corners per face) of the ``f`` lines."""
    bodies = lines.f
    blob = b"\n".join(bodies)
    lengths = row_lengths(blob, len(bodies))
    short = np.flatnonzero(lengths < 3)
    if len(short):
        k = int(short[0])
        lines.fail(b"f", k, f"face {k + 1} has {lengths[k]} corners, a face needs at least 3: "
                            f"{show(b'f' + bodies[k])}")
    if blob.translate(None, _CORNER_CHARS):
        _refuse_corner(lines)
    values = _vertex_indices_at_once(blob, int(lengths.sum()))
    if values is not None:
        return values, lengths
    tokens = np.array(blob.split(), dtype=bytes)
    if b"/" in blob:
        # at most two '/' in a corner, which starts with its vertex index (characters checked above)
        if (b"///" in blob or _STRINGS.count(tokens, b"/").max() > 2
                or _STRINGS.startswith(tokens, b"/").any() or _STRINGS.endswith(tokens, b"/").any()):
            _refuse_corner(lines)
        tokens = _STRINGS.partition(tokens, b"/")[0]
    try:
        return integers(tokens, lambda i: "", blob), lengths
    except MeshInputError:
        _refuse_corner(lines)


def _vertex_indices_at_once(blob, count):
    """The vertex index of each of the ``count`` corners in the face rows' ``blob``, parsed in
    one C pass, or None (then each corner is checked on its own).

    Without '/', every token is an index.  With '/', every corner must be written alike, with
    the same number of '/' (v/vt, v/vt/vn or v//vn; none starting or ending with '/'): the
    '/' become blanks and every corner's first number is its vertex.
    """
    if b"/" not in blob:
        return parsed_at_once(blob, count, np.int64)
    if (blob[:1] == b"/" or blob[-1:] == b"/" or b" /" in blob or b"\n/" in blob
            or b"/ " in blob or b"/\n" in blob):
        return None
    chars = np.frombuffer(blob, dtype=np.uint8)
    blank = chars <= 32
    starts = np.flatnonzero(~blank[1:] & blank[:-1]) + 1
    if not blank[0]:
        starts = np.r_[0, starts]
    per_corner = np.bincount(np.searchsorted(starts, np.flatnonzero(chars == 47), side="right") - 1,
                             minlength=len(starts))
    slashes, doubled = int(per_corner[0]), blob.count(b"//")
    if len(starts) != count or slashes not in (1, 2) or np.any(per_corner != slashes):
        return None
    if slashes == 2 and doubled not in (0, count):     # v/vt/vn beside v//vn
        return None
    stride = 3 if slashes == 2 and doubled == 0 else 2
    values = parsed_at_once(blob.replace(b"/", b" "), stride * count, np.int64)
    return None if values is None else values[::stride].copy()


def _refuse_junk(lines):
    """Refuse the first row that starts with neither a statement word nor ends at once."""
    chars = np.frombuffer(lines.data, dtype=np.uint8)
    starts = np.r_[0, np.flatnonzero(chars[:-1] == 10) + 1] if len(chars) else np.zeros(0, int)
    first = chars[starts]
    letter = ((first | 32) >= 97) & ((first | 32) <= 122)
    bad = np.flatnonzero(~(letter | (first == 95) | (first == 10)))
    if len(bad):
        row = int(bad[0])
        raise MeshInputError(f"{lines.text.name}: line {lines.text.line_of_row(row)}: not an OBJ "
                             f"statement: {show(lines.rows[row])}")


def _refuse_corner(lines):
    """Raise the MeshInputError naming the first malformed face corner."""
    for k, body in enumerate(lines.f):
        for token in body.split():
            if not _CORNER.fullmatch(token):
                lines.fail(b"f", k, f"face {k + 1} has a corner that is not 'v', 'v/vt', 'v//vn' or "
                                    f"'v/vt/vn' with integer indices: {show(token)}")
    raise MeshInputError(f"{lines.text.name}: a face index is too large")


def _zero_based(lines, raw, counts, n_vertices):
    """0-based corners: ``raw`` 1-based, or negative counting back from the v lines before the face."""
    if raw.min() > 0 and raw.max() <= n_vertices:
        return raw - 1
    face_rows = lines.rows_of(b"f")
    face_of_corner = np.repeat(np.arange(len(counts)), counts)
    before = np.searchsorted(lines.rows_of(b"v"), face_rows)[face_of_corner]
    corners = np.where(raw < 0, raw + before, raw - 1)
    bad = np.flatnonzero((raw == 0) | (corners < 0) | (corners >= n_vertices))
    if not len(bad):
        return corners
    k = int(face_of_corner[bad[0]])
    index = int(raw[bad[0]])
    why = ("OBJ indices start at 1, and negative ones count back from the last vertex before "
           "the face" if index == 0 else
           f"the file has {n_vertices} vertices ({int(before[bad[0]])} before this face)")
    raise MeshInputError(
        f"{lines.text.name}: face {k + 1} (line {lines.text.line_of_row(int(face_rows[k]))}: "
        f"{show(b'f' + lines.f[k], 60)}) refers to vertex {index}, which does not exist: {why}; "
        f"{len(np.unique(face_of_corner[bad]))} such faces in all")
