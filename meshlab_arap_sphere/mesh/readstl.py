"""STL read with numpy, strictly: binary (50-byte records after an 84-byte
header) and ASCII (``solid``/``facet normal``/``outer loop``/``vertex``).

STL stores every triangle's corners apart: corners at exactly the same
position become one vertex, numbered in the order they first appear.
"""
from __future__ import annotations

import re

import numpy as np

from ..errors import MeshInputError
from .filetext import Text, floats, show
from .polygons import MeshFile, from_polygons

__all__ = ["read_stl", "is_binary_stl", "is_ascii_stl"]

_RECORD = np.dtype([("normal", "<f4", 3), ("corners", "<f4", (3, 3)), ("attribute", "<u2")])
_VERTEX = re.compile(rb"^[ \t]*vertex(?=[ \t])([^\n]*)", re.M)
_WORDS = re.compile(rb"^[ \t]*(\S+)", re.M)
_STATEMENTS = {b"solid", b"facet", b"outer", b"vertex", b"endloop", b"endfacet", b"endsolid"}


def is_binary_stl(raw: bytes) -> bool:
    """Whether ``raw`` has exactly the size its binary STL header's triangle count says."""
    return len(raw) >= 84 and len(raw) == 84 + 50 * int(np.frombuffer(raw, "<u4", 1, 80)[0])


def is_ascii_stl(raw: bytes) -> bool:
    """Whether ``raw`` starts like an ASCII STL ('solid', then text with 'facet' or 'endsolid')."""
    head = raw[:1000]
    return (raw.lstrip()[:5] == b"solid" and b"\0" not in head
            and (b"facet" in head or b"endsolid" in head))


def read_stl(raw: bytes, name: str) -> MeshFile:
    """Positions (merged corners) and triangles of an STL file's bytes.

    Raises
    ------
    MeshInputError
        A binary file whose size does not match its triangle count, an ASCII
        file with a statement that is not STL's, a facet without 3 vertices,
        a token that is not a number, a NaN or infinite coordinate.
    """
    if is_binary_stl(raw):
        corners = np.frombuffer(raw, _RECORD, offset=84)["corners"].reshape(-1, 3).astype(np.float64)
        where = None
    elif is_ascii_stl(raw):
        corners, where = _ascii_corners(raw, name)
    elif len(raw) >= 84:
        n = int(np.frombuffer(raw, "<u4", 1, 80)[0])
        raise MeshInputError(f"{name}: binary STL truncated or padded: its header declares {n} "
                             f"triangles ({84 + 50 * n} bytes) but the file has {len(raw)} bytes")
    else:
        raise MeshInputError(f"{name}: not an STL file ({len(raw)} bytes, no 'solid' line)")
    bad = ~np.isfinite(corners).all(axis=1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        at = f" ({where(k)})" if where else ""
        raise MeshInputError(f"{name}: facet {k // 3 + 1}{at} has a corner at {corners[k].tolist()}, "
                             f"not finite numbers ({int(bad.sum())} such corners in all)")
    unique, first, inverse = np.unique(corners, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)                            # vertices in order of first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return from_polygons(name, unique[order], rank[inverse.ravel()],
                         np.full(len(corners) // 3, 3, dtype=np.int64))


def _ascii_corners(raw, name):
    """(3k, 3) float64 corners of an ASCII STL and where(corner) for messages."""
    text = Text(raw, name, comment=None)
    for match in _WORDS.finditer(text.data):
        if match.group(1).lower() not in _STATEMENTS:
            text.fail(match.start(1), f"not an STL statement: {show(match.group(1))}")
    starts = [m.start() for m in _VERTEX.finditer(text.data)]
    bodies = _VERTEX.findall(text.data)
    n_facets = len(re.findall(rb"^[ \t]*facet(?=[ \t\n])", text.data, re.M))
    if len(bodies) != 3 * n_facets:
        raise MeshInputError(f"{name}: {n_facets} facets but {len(bodies)} vertex lines: every "
                             "facet of an STL file is a triangle of 3 vertex lines")
    tokens = [body.split() for body in bodies]
    wrong = next((k for k, t in enumerate(tokens) if len(t) != 3), None)
    if wrong is not None:
        text.fail(starts[wrong], f"a vertex line has {len(tokens[wrong])} coordinates, not 3")

    def where(k):
        return f"line {text.line(starts[k])}"

    flat = [t for row in tokens for t in row]
    values = floats(flat, lambda i: f"{name}: {where(i // 3)}: vertex")
    return values.reshape(-1, 3), where
