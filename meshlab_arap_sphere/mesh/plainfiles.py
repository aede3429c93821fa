"""The readers of the formats this package reads itself, and the plain writers.

Reading contract: a file named ``.obj``, ``.off``, ``.ply`` or ``.stl`` is
read by this package's numpy readers (:mod:`.readobj`, :mod:`.readoff`,
:mod:`.readply`, :mod:`.readstl`), never by pymeshlab: either every token of
its vertices and faces is taken as written, or :class:`MeshInputError` says,
in one line, the file, the line (text formats) and what is wrong. No reader
walks a mesh it built, so none can hang. Faces of more than 3 corners are
fan-triangulated (:mod:`.polygons`). A file whose content is another of
these formats than its name says is refused. Other formats go to pymeshlab
(:mod:`.io`).

Written files: ``.obj`` and ``.off`` with 17 significant digits (exact round
trip), ``.ply`` binary little endian with double coordinates (bit exact),
the formats pymeshlab writes for the same call.
"""
from __future__ import annotations

import os
import re

import numpy as np

from ..errors import MeshInputError
from .polygons import MeshFile
from .readobj import read_obj
from .readoff import OFF_KEYWORD, read_off
from .readply import read_ply
from .readstl import is_ascii_stl, is_binary_stl, read_stl

__all__ = ["read_plain", "write_plain", "PLAIN_FORMATS", "READ_FORMATS"]

PLAIN_FORMATS = (".obj", ".off", ".ply")
#: extensions read by this package's own readers
READ_FORMATS = {".obj": ("OBJ", read_obj), ".off": ("OFF", read_off), ".ply": ("PLY", read_ply),
                ".stl": ("STL", read_stl)}
_FIRST_TOKEN = re.compile(rb"(?:\s|#[^\n]*)*(\S+)")


def read_plain(path) -> MeshFile | None:
    """The mesh in ``path`` read by this package's reader for its extension, or None for other formats.

    Returns
    -------
    MeshFile or None
        V (n, 3) float64, F (m, 3) int64 (polygons fan-triangulated), in the
        file's order; None when the extension is not one of :data:`READ_FORMATS`.

    Raises
    ------
    MeshInputError
        The file cannot be read, its content is another format than its name
        says, or the reader refuses it (see each reader).
    """
    path = os.fspath(path)
    name = os.path.basename(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in READ_FORMATS:
        return None
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except OSError as exc:
        raise MeshInputError(f"{name}: cannot be read ({exc.strerror})") from None
    kind, reader = READ_FORMATS[ext]
    actual = _content_kind(raw)
    if actual is not None and actual != kind:
        raise MeshInputError(f"{name}: the content is {actual}, but the name ends in {ext} ({kind}): "
                             f"rename it to .{actual.lower()}")
    return reader(raw, name)


def _content_kind(raw):
    """'PLY', 'STL' or 'OFF' when the bytes are recognisably that format, else None."""
    if raw.startswith(b"ply"):
        return "PLY"
    if is_binary_stl(raw) or is_ascii_stl(raw):
        return "STL"
    first = _FIRST_TOKEN.match(raw)
    if first and OFF_KEYWORD.fullmatch(first.group(1)):
        return "OFF"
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
