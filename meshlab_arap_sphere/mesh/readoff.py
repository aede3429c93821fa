"""OFF (and COFF, NOFF, CNOFF, STOFF) read with numpy, strictly.

The header keyword, then the vertex, face (and ignored edge) counts, then one
vertex per line (x y z, then normals, colours or texture coordinates: every
token must be a number, the first three finite) and one face per line (the
corner count k >= 3, k 0-based indices, then an optional colour). ``#``
comments, blank lines, CRLF and tabs are handled; binary OFF is refused.
"""
from __future__ import annotations

import re

import numpy as np

from ..errors import MeshInputError
from .filetext import Text, floats, integers, parsed_at_once, row_lengths, show
from .polygons import MeshFile, from_polygons

__all__ = ["read_off", "OFF_KEYWORD"]

OFF_KEYWORD = re.compile(rb"(?:ST)?C?N?(?:4|n)?OFF")


def read_off(raw: bytes, name: str) -> MeshFile:
    """Positions and triangles of an OFF file's bytes (see the module docstring).

    Raises
    ------
    MeshInputError
        With the file, the line and the token: no OFF header, counts that are
        not integers or do not match the lines that follow, a token that is
        not a number, a NaN or infinite coordinate, a face with fewer than 3
        corners or an index outside the vertices.
    """
    text = Text(raw, name)
    table = _Table(text)
    used = table.used
    if not len(used):
        raise MeshInputError(f"{name}: the file holds nothing but comments or blanks")
    head = table.row(0)
    keyword = head[0]
    if not OFF_KEYWORD.fullmatch(keyword):
        table.fail(0, f"an OFF file starts with 'OFF' (or COFF, NOFF ...), not {show(keyword)}")
    if keyword.endswith((b"4OFF", b"nOFF")):
        raise MeshInputError(f"{name}: {keyword.decode()} files are not 3D: only 3D OFF is read")
    if len(head) > 1 and head[1] == b"BINARY":
        raise MeshInputError(f"{name}: binary OFF is not supported; write it as ASCII OFF or PLY")
    counts_at = 0 if len(head) > 1 else 1
    counts = list(head[1:] if counts_at == 0 else (table.row(1) if len(used) > 1 else []))
    sizes = integers(counts[:3], lambda i: f"{name}: line {table.line(counts_at)}: the counts")
    if len(sizes) < 2 or sizes.min() < 0:
        table.fail(counts_at, f"expected the vertex, face and edge counts, found {show(b' '.join(counts))}")
    n_v, n_f = int(sizes[0]), int(sizes[1])
    if len(used) - counts_at - 1 != n_v + n_f:
        raise MeshInputError(
            f"{name}: the header declares {n_v} vertices and {n_f} faces, but "
            f"{len(used) - counts_at - 1} lines follow it (a count that lies, or a record over "
            "several lines?)")
    fast = _triangles_at_once(table, counts_at + 1, n_v, n_f)
    if fast is not None:
        V, corners, k = fast
    else:
        V = _vertices(table, counts_at + 1, n_v)
        corners, k = _faces(table, counts_at + 1 + n_v, n_f)
    return from_polygons(name, V, corners, k, lambda i: f"line {table.line(counts_at + 1 + n_v + i)}")


class _Table:
    """The file's tokens and its non-blank rows (their first token and token count)."""

    def __init__(self, text):
        self.text = text
        newlines = np.flatnonzero(np.frombuffer(text.data, dtype=np.uint8) == 10)
        lengths = row_lengths(text.data, len(newlines) + 1)
        self.used = np.flatnonzero(lengths > 0)
        self.lengths = lengths[self.used]
        self.first = (np.cumsum(lengths) - lengths)[self.used]
        self.starts = np.r_[0, newlines + 1]          # byte offset of every row of ``data``
        self._tokens = None

    @property
    def tokens(self):
        """All the file's tokens, (k,) bytes: built when a check needs them one by one."""
        if self._tokens is None:
            self._tokens = np.array(self.text.data.split(), dtype=bytes)
        return self._tokens

    def offset(self, r):
        """Byte offset in ``data`` where non-blank row ``r`` begins (the end for r past the last)."""
        return int(self.starts[self.used[r]]) if r < len(self.used) else len(self.text.data)

    def row(self, r):
        """The tokens of non-blank row ``r``."""
        end = self.starts[self.used[r] + 1] if self.used[r] + 1 < len(self.starts) else None
        return self.text.data[self.offset(r):end].split()

    def line(self, r):
        return self.text.line_of_row(int(self.used[r]))

    def fail(self, r, what):
        raise MeshInputError(f"{self.text.name}: line {self.line(r)}: {what}")

    def block(self, r0, n, what):
        """(tokens, first token of each row, tokens per row, where(i)) of rows r0 .. r0+n-1."""
        first, lengths = self.first[r0:r0 + n], self.lengths[r0:r0 + n]
        start = int(first[0]) if n else 0
        stop = int(first[-1] + lengths[-1]) if n else 0

        def where(i):
            k = int(np.searchsorted(first - start, i, side="right") - 1)
            return f"{self.text.name}: line {self.line(r0 + k)}: {what} {k + 1}"

        return self.tokens[start:stop], first - start, lengths, where


def _triangles_at_once(table, r0, n_v, n_f):
    """(V, corners, corner counts) parsed in one C pass each when every vertex row holds 3
    numbers and every face row 3 and three indices, all finite and well formed; else None,
    and the token-by-token readers below check the rows and name what is wrong."""
    vertex_rows, face_rows = table.lengths[r0:r0 + n_v], table.lengths[r0 + n_v:r0 + n_v + n_f]
    if not (np.all(vertex_rows == 3) and np.all(face_rows == 4)):
        return None
    data, middle = table.text.data, table.offset(r0 + n_v)
    V = parsed_at_once(data[table.offset(r0):middle], 3 * n_v, np.float64)
    faces = parsed_at_once(data[middle:], 4 * n_f, np.int64)
    if V is None or faces is None or not np.isfinite(V).all():
        return None
    faces = faces.reshape(-1, 4)
    if not np.all(faces[:, 0] == 3):
        return None
    return V.reshape(-1, 3), faces[:, 1:].ravel(), faces[:, 0]


def _vertices(table, r0, n):
    tokens, first, lengths, where = table.block(r0, n, "vertex")
    short = np.flatnonzero(lengths < 3)
    if len(short):
        k = int(short[0])
        table.fail(r0 + k, f"vertex {k + 1} has {lengths[k]} coordinates, not 3: "
                           f"{show(b' '.join(table.row(r0 + k)))}")
    values = floats(tokens, where, table.text.data)
    V = values.reshape(-1, 3) if np.all(lengths == 3) else values[first[:, None] + np.arange(3)]
    bad = ~np.isfinite(V).all(axis=1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        table.fail(r0 + k, f"vertex {k + 1} has coordinates {V[k].tolist()}, not finite numbers "
                           f"({int(bad.sum())} such vertices in all)")
    return V


def _faces(table, r0, n):
    """(corners, corners per face) of the face rows (colour values checked as numbers)."""
    tokens, first, lengths, where = table.block(r0, n, "face")
    if np.all(lengths == 4):
        values = integers(tokens, where, table.text.data).reshape(-1, 4)
        k, corners = values[:, 0], values[:, 1:].ravel()
        if np.all(k == 3):
            return corners, k
    k = integers(tokens[first], lambda i: where(first[i]))
    wrong = np.flatnonzero((k < 3) | (lengths < k + 1))
    if len(wrong):
        f = int(wrong[0])
        table.fail(r0 + f, f"face {f + 1} has {k[f]} corners and {lengths[f] - 1} indices (a face "
                           f"needs at least 3): {show(b' '.join(table.row(r0 + f)))}")
    take = np.repeat(first + 1, k) + (np.arange(k.sum()) - np.repeat(np.cumsum(k) - k, k))
    corners = integers(tokens[take], lambda i: where(take[i]))
    if (lengths > k + 1).any():
        rest = np.ones(len(tokens), dtype=bool)
        rest[first], rest[take] = False, False
        floats(tokens[rest], lambda i: f"{table.text.name}: a face colour")
    return corners, k
