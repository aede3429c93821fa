"""PLY read with numpy, strictly: ASCII and binary of either byte order.

Every element of the header is read in order (``vertex``, ``face``,
``tristrips``, and any other, such as ``edge`` or ``material``, which is
skipped); properties of any PLY type, list properties with any count and
item type (``uchar``/``int``/``uint`` ...), extra properties (normals,
colours, quality) are taken and ignored. Faces of any corner count >= 3 are
fan-triangulated; ``tristrips`` (-1 between strips) are unrolled with
alternating orientation, their degenerate joining triangles dropped.
"""
from __future__ import annotations

import struct

import numpy as np

from ..errors import MeshInputError
from .filetext import floats, integers, show
from .polygons import MeshFile, fan_triangles, from_polygons

__all__ = ["read_ply", "PLY_TYPES"]

PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
             "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
             "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
             "float64": "f8"}
_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
_INDEX_NAMES = ("vertex_indices", "vertex_index")
_STRUCT = {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I", "f4": "f", "f8": "d"}


def read_ply(raw: bytes, name: str) -> MeshFile:
    """Positions and triangles of a PLY file's bytes (see the module docstring).

    Raises
    ------
    MeshInputError
        A header that is not PLY's, a truncated body, a token that is not a
        number (ASCII: with its line), a NaN or infinite coordinate, a face
        with fewer than 3 corners or an index outside the vertices, no vertex
        or no face element.
    """
    order, elements, body = _header(raw, name)
    reader = _Ascii(raw, body, name) if order is None else _Binary(raw, body, order, name)
    values = {}
    for element, count, props in elements:
        values[element] = reader.element(element, count, props)
    reader.finish()
    if "vertex" not in values:
        raise MeshInputError(f"{name}: the header declares no 'vertex' element")
    vertex = values["vertex"]
    missing = [c for c in "xyz" if c not in vertex]
    if missing:
        raise MeshInputError(f"{name}: the vertex element has no {', '.join(missing)} property")
    V = np.stack([np.asarray(vertex[c], dtype=np.float64) for c in "xyz"], axis=1)
    bad = ~np.isfinite(V).all(axis=1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise MeshInputError(f"{name}: vertex {k + 1}{reader.where('vertex', k)} has coordinates "
                             f"{V[k].tolist()}, not finite numbers ({int(bad.sum())} such vertices in all)")
    face = values.get("face", {})
    lists = [face[key] for key in _INDEX_NAMES if key in face]
    if lists:
        corners, counts = lists[0]
        short = np.flatnonzero(counts < 3)
        if len(short):
            k = int(short[0])
            raise MeshInputError(f"{name}: face {k + 1}{reader.where('face', k)} has {counts[k]} "
                                 "corners, a face needs at least 3")
        where = (lambda k: reader.where("face", k).strip(" ()")) if isinstance(reader, _Ascii) else None
        # one pass from the file's strided index field to flat int64 corners
        return from_polygons(name, V, corners.astype(np.int64).reshape(-1), counts, where)
    strips = values.get("tristrips", {}).get("vertex_indices")
    if strips is not None:
        return _strip_triangles(name, V, strips[0].astype(np.int64).reshape(-1))
    return from_polygons(name, V, np.zeros(0, np.int64), np.zeros(0, np.int64))


def _header(raw, name):
    """(byte order or None for ASCII, [(element, count, [(name, type) or (name, count, item)])], body offset)."""
    if not raw.startswith(b"ply"):
        raise MeshInputError(f"{name}: not a PLY file (it does not start with 'ply')")
    end = raw.find(b"end_header")
    if end < 0:
        raise MeshInputError(f"{name}: cannot be read as PLY: the header has no 'end_header' line")
    body = end + len(b"end_header")
    body += 2 if raw[body:body + 2] == b"\r\n" else 1
    try:
        lines = raw[:end].decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise MeshInputError(f"{name}: cannot be read as PLY: the header is not ASCII text") from None
    order, elements = "missing", []
    for number, line in enumerate(lines[1:], start=2):
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        try:
            if words[0] == "format":
                order = _FORMATS[words[1]]
            elif words[0] == "element":
                elements.append((words[1], int(words[2]), []))
            elif words[0] == "property" and words[1] == "list":
                elements[-1][2].append((words[4], PLY_TYPES[words[2]], PLY_TYPES[words[3]]))
            elif words[0] == "property":
                elements[-1][2].append((words[2], PLY_TYPES[words[1]]))
            else:
                raise KeyError(words[0])
        except (KeyError, IndexError, ValueError):
            raise MeshInputError(f"{name}: cannot be read as PLY: header line {number} is not understood: "
                                 f"{show(line.encode())}") from None
    if order == "missing":
        raise MeshInputError(f"{name}: cannot be read as PLY: the header has no 'format' line")
    if any(count < 0 for _, count, _ in elements):
        raise MeshInputError(f"{name}: the PLY header declares a negative element count")
    return order, elements, body


def _strip_triangles(name, V, strips):
    """Triangles of tristrips (indices, -1 between strips): odd ones flipped, degenerate ones dropped."""
    i = np.arange(2, len(strips))
    restart = np.maximum.accumulate(np.where(strips < 0, np.arange(len(strips)), -1))
    a, b, c = strips[i - 2], strips[i - 1], strips[i]
    keep = (a >= 0) & (b >= 0) & (c >= 0) & (a != b) & (b != c) & (a != c)
    odd = (i - restart[i] - 1) % 2 == 1                 # position in its strip, from 0
    F = np.stack([np.where(odd, b, a), np.where(odd, a, b), c], axis=1)[keep]
    return from_polygons(name, V, F.ravel(), np.full(len(F), 3, dtype=np.int64))


class _Binary:
    """Elements of a binary PLY body, one after the other."""

    def __init__(self, raw, offset, order, name):
        self.raw, self.offset, self.order, self.name = raw, offset, order, name

    def where(self, element, k):
        return ""

    def _truncated(self, element, count):
        raise MeshInputError(f"{self.name}: the file is truncated: the header declares {count} "
                             f"'{element}' elements, but the data ends at byte {len(self.raw)}")

    def element(self, element, count, props):
        """{property: array, list property: (items, counts)} of one element."""
        dtype = self._fixed_layout(props)
        if dtype is not None and self.offset + count * dtype.itemsize <= len(self.raw):
            table = np.frombuffer(self.raw, dtype=dtype, count=count, offset=self.offset)
            if all(np.all(table[p[0] + "#n"] == table[p[0] + "#n"][0]) for p in props if len(p) == 3):
                self.offset += count * dtype.itemsize
                return {p[0]: (table[p[0]], table[p[0] + "#n"].astype(np.int64))
                        if len(p) == 3 else table[p[0]] for p in props}
        return self._walk(element, count, props)

    def _fixed_layout(self, props):
        """The dtype of one element when every list is as long as in the first one."""
        fields, offset = [], self.offset
        for prop in props:
            if len(prop) == 2:
                fields.append((prop[0], self.order + prop[1]))
                offset += np.dtype(prop[1]).itemsize
                continue
            size = np.dtype(prop[1]).itemsize
            if offset + size > len(self.raw):
                return None
            n = int(np.frombuffer(self.raw, self.order + prop[1], 1, offset)[0])
            if n < 0:
                return None
            fields += [(prop[0] + "#n", self.order + prop[1]), (prop[0], self.order + prop[2], (n,))]
            offset += size + n * np.dtype(prop[2]).itemsize
        return np.dtype(fields)

    def _walk(self, element, count, props):
        """One element after the other (lists of varying length)."""
        columns = {p[0]: [] for p in props}
        counts = {p[0]: [] for p in props if len(p) == 3}
        raw, offset, o = self.raw, self.offset, self.order
        try:
            for _ in range(count):
                for prop in props:
                    code = _STRUCT[prop[1]]
                    if len(prop) == 2:
                        columns[prop[0]].append(struct.unpack_from(o + code, raw, offset)[0])
                        offset += struct.calcsize(code)
                        continue
                    n = struct.unpack_from(o + code, raw, offset)[0]
                    offset += struct.calcsize(code)
                    item = _STRUCT[prop[2]]
                    columns[prop[0]].extend(struct.unpack_from(f"{o}{n}{item}", raw, offset))
                    counts[prop[0]].append(n)
                    offset += n * struct.calcsize(item)
        except struct.error:
            self._truncated(element, count)
        self.offset = offset
        return {p[0]: (np.array(columns[p[0]]), np.array(counts[p[0]], dtype=np.int64))
                if len(p) == 3 else np.array(columns[p[0]]) for p in props}

    def finish(self):
        rest = self.raw[self.offset:]
        if rest.strip():
            raise MeshInputError(f"{self.name}: {len(rest)} bytes follow the last element the header "
                                 "declares (a count that is too small?)")


class _Ascii:
    """Elements of an ASCII PLY body: a stream of number tokens, one element a line."""

    def __init__(self, raw, offset, name):
        self.name = name
        self.text = raw[offset:]
        self.header_lines = raw[:offset].count(b"\n")
        self.tokens = np.array(self.text.split(), dtype=bytes)
        self.position = 0
        self.starts = {}

    def where(self, element, k):
        index = self.starts.get(element, (None,))[0]
        if index is None:
            return ""
        return f" (line {self.line_of_token(int(index[k]))})"

    def line_of_token(self, i):
        """File line of token ``i`` (only for messages: walks the body)."""
        seen = 0
        for number, row in enumerate(self.text.split(b"\n")):
            seen += len(row.split())
            if seen > i:
                return self.header_lines + number + 1
        return self.header_lines + 1

    def _where(self, i):
        return f"{self.name}: line {self.line_of_token(i)}"

    def element(self, element, count, props):
        """{property: float64 array, list property: (items, counts)} of one element."""
        scalars_only = all(len(p) == 2 for p in props)
        if scalars_only or (len(props[0]) == 3 and all(len(p) == 2 for p in props[1:])):
            return self._regular(element, count, props)
        raise MeshInputError(f"{self.name}: ASCII element '{element}' has a list property that is "
                             "not its first one: not supported (write binary PLY)")

    def _regular(self, element, count, props):
        start, tokens = self.position, self.tokens
        if len(props[0]) == 2:
            width = len(props)
            stop = start + count * width
            if stop > len(tokens):
                raise MeshInputError(f"{self.name}: the file ends before its {count} '{element}' elements")
            table = floats(tokens[start:stop], lambda i: self._where(start + i)).reshape(count, width)
            self.position, self.starts[element] = stop, (start + width * np.arange(count),)
            return {p[0]: table[:, j] for j, p in enumerate(props)}
        extra = len(props) - 1
        firsts, n, i = self._uniform_lists(start, count, extra)
        if firsts is None:
            firsts, n, i = self._list_walk(element, start, count, extra)
        take = np.repeat(firsts + 1, n) + (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n))
        parse = floats if props[0][2].startswith("f") else integers
        items = parse(tokens[take], lambda j: self._where(int(take[j])))
        out = {props[0][0]: (items, n)}
        for j, p in enumerate(props[1:]):
            out[p[0]] = floats(tokens[firsts + 1 + n + j], lambda m: self._where(int(firsts[m])))
        self.position, self.starts[element] = i, (firsts,)
        return out

    def _uniform_lists(self, start, count, extra):
        """(first token of each element, list lengths, end) when every list is as long as the first."""
        tokens = self.tokens
        if start >= len(tokens) or not tokens[start].isdigit():
            return None, None, None
        k = int(tokens[start])
        stride = 1 + k + extra
        stop = start + count * stride
        firsts = start + stride * np.arange(count, dtype=np.int64)
        if stop > len(tokens) or not np.all(tokens[firsts] == tokens[start]):
            return None, None, None
        return firsts, np.full(count, k, dtype=np.int64), stop

    def _list_walk(self, element, start, count, extra):
        """As :meth:`_uniform_lists`, element by element."""
        tokens = self.tokens
        n, firsts, i = [], [], start
        for _ in range(count):
            if i >= len(tokens):
                raise MeshInputError(f"{self.name}: the file ends before its {count} '{element}' elements")
            k = integers(tokens[i:i + 1], lambda _j: self._where(i))[0]
            n.append(k)
            firsts.append(i)
            i += 1 + max(int(k), 0) + extra
        if i > len(tokens):
            raise MeshInputError(f"{self.name}: the file ends before its {count} '{element}' elements")
        return np.array(firsts, dtype=np.int64), np.array(n, dtype=np.int64), i

    def finish(self):
        if self.position != len(self.tokens):
            raise MeshInputError(
                f"{self.name}: line {self.line_of_token(self.position)}: "
                f"{len(self.tokens) - self.position} values follow the last element the header "
                "declares (a count that is too small?)")
