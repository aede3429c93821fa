"""Reading every per-vertex property of a binary .ply, including pymeshlab's custom attributes.

pymeshlab writes custom attributes (``__ca_vp__sphere_position``) to binary
.ply but cannot read them back; :func:`read_ply_vertex_attributes` does.
"""
from __future__ import annotations

import os

import numpy as np

from ..errors import ArapSphereError
from .readply import PLY_TYPES as _PLY_TYPES

__all__ = ["read_ply_vertex_attributes"]

def read_ply_vertex_attributes(path):
    """Every per-vertex property of a binary .ply, including pymeshlab custom attributes.

    Parameters
    ----------
    path : str or os.PathLike
        A binary (little or big endian) .ply whose first element is
        ``vertex``, as pymeshlab writes it.  List properties must have the
        same length on every vertex (pymeshlab's point attributes: 3).

    Returns
    -------
    dict of str -> ndarray
        ``(n,)`` arrays for scalar properties and ``(n, k)`` float64 arrays
        for list properties, e.g. ``out['sphere_position']`` is ``(n, 3)``.

    Raises
    ------
    ArapSphereError
        Not a binary .ply, vertex not the first element, ragged lists, or a
        truncated file.
    """
    path = os.fspath(path)
    with open(path, "rb") as fh:
        data = fh.read()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise ArapSphereError(f"{path}: not a .ply file")
    body_start = data.index(b"\n", end) + 1
    header = data[:end].decode("ascii", "replace").splitlines()
    fmt = next((line.split()[1] for line in header if line.startswith("format")), "")
    if fmt not in ("binary_little_endian", "binary_big_endian"):
        raise ArapSphereError(f"{path}: format {fmt!r}; only binary .ply is supported "
                              "(pymeshlab's ASCII .ply with custom attributes is not readable)")
    order = "<" if fmt == "binary_little_endian" else ">"
    elements = []
    for line in header:
        words = line.split()
        if words[:1] == ["element"]:
            elements.append((words[1], int(words[2]), []))
        elif words[:1] == ["property"] and elements:
            elements[-1][2].append(words[1:])
    if not elements or elements[0][0] != "vertex":
        raise ArapSphereError(f"{path}: the first element is not 'vertex'")
    _, n, props = elements[0]
    if n == 0:
        return {}
    # list lengths: read from the first vertex, then checked on all of them
    fields, offset, buf = [], body_start, data
    lengths = {}
    for prop in props:
        if prop[0] == "list":
            count_type, item_type, name = prop[1], prop[2], prop[3]
            k = int(np.frombuffer(buf, dtype=order + _PLY_TYPES[count_type], count=1, offset=offset)[0])
            lengths[name] = k
            fields.append((name + "#count", order + _PLY_TYPES[count_type]))
            fields.append((name, order + _PLY_TYPES[item_type], (k,)))
            offset += np.dtype(_PLY_TYPES[count_type]).itemsize + k * np.dtype(_PLY_TYPES[item_type]).itemsize
        else:
            fields.append((prop[1], order + _PLY_TYPES[prop[0]]))
            offset += np.dtype(_PLY_TYPES[prop[0]]).itemsize
    dtype = np.dtype(fields)
    if body_start + n * dtype.itemsize > len(data):
        raise ArapSphereError(f"{path}: truncated vertex data")
    table = np.frombuffer(data, dtype=dtype, count=n, offset=body_start)
    out = {}
    for name, k in lengths.items():
        if not np.all(table[name + "#count"] == k):
            raise ArapSphereError(f"{path}: list property {name!r} has varying lengths")
    for field in dtype.names:
        if field.endswith("#count"):
            continue
        column = np.array(table[field])
        out[field] = column.astype(np.float64) if field in lengths else column
    return out
