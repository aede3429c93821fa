"""Layers of a MeshSet as arrays, and the per-vertex sphere attributes our filters keep.

The sphere position of every source vertex is the custom per-vertex point
attribute ``sphere_position`` (:data:`SPHERE_ATTRIBUTE`); the initial map of
the step-by-step filters is ``spherical_initial_map``
(:data:`INITIAL_MAP_ATTRIBUTE`).  pymeshlab cannot overwrite or remove a
custom attribute, so :func:`set_point_attribute` rebuilds the layer.
"""
from __future__ import annotations

import os
import sys

import numpy as np
import pymeshlab

from ..core.geometry.metrics import certify
from ..errors import FilterScriptError, InvalidMeshError

#: Custom per-vertex point attribute holding the sphere position of every vertex.
SPHERE_ATTRIBUTE = "sphere_position"
#: Custom per-vertex point attribute holding the (unit-sphere) initial map.
INITIAL_MAP_ATTRIBUTE = "spherical_initial_map"


def current_arrays(ms):
    if ms.mesh_number() == 0:
        raise InvalidMeshError("the MeshSet has no mesh: load one first (load_new_mesh / add_mesh)")
    mesh = ms.current_mesh()
    if not mesh.is_compact():
        mesh.compact()
    V = np.array(mesh.vertex_matrix(), dtype=np.float64, order="C")
    F = np.array(mesh.face_matrix(), dtype=np.int64, order="C")
    if len(F) == 0:
        raise InvalidMeshError(f"layer {mesh.label()!r} has {len(V)} vertices and no faces")
    return V, F


def replace_current(ms, V, F, **mesh_kwargs):
    """Replace the current layer by (V, F) (same label; vertex colours kept when the count matches).

    Returns the new current ``pymeshlab.Mesh``.
    """
    old = ms.current_mesh()
    label = old.label()
    if old.vertex_number() == len(V) and old.has_vertex_color() and "v_color_matrix" not in mesh_kwargs:
        mesh_kwargs["v_color_matrix"] = np.asarray(old.vertex_color_matrix(), dtype=np.float64)
    mesh = pymeshlab.Mesh(vertex_matrix=V, face_matrix=F, **mesh_kwargs)
    pymeshlab.MeshSet.delete_current_mesh(ms)
    pymeshlab.MeshSet.add_mesh(ms, mesh, label)
    return ms.current_mesh()


def vertex_point_attribute(mesh, name):
    try:
        return np.array(mesh.vertex_custom_point_attribute_matrix(name), dtype=np.float64)
    except Exception:  # noqa: BLE001 - pymeshlab raises a generic exception for a missing attribute
        return None


def set_point_attribute(ms, name, values):
    """Set a custom per-vertex point attribute of the current layer, replacing an old one.

    pymeshlab cannot overwrite or remove a custom attribute, so an existing one
    is replaced by rebuilding the layer (geometry, vertex colours, face
    quality and this package's point attributes are kept).
    """
    values = np.ascontiguousarray(values, dtype=np.float64)
    mesh = ms.current_mesh()
    if vertex_point_attribute(mesh, name) is None:
        mesh.add_vertex_custom_point_attribute(values, name)
        return mesh
    kept = {other: vertex_point_attribute(mesh, other)
            for other in (SPHERE_ATTRIBUTE, INITIAL_MAP_ATTRIBUTE) if other != name}
    V, F = current_arrays(ms)
    extra = {}
    if mesh.has_face_scalar():
        extra["f_scalar_array"] = np.array(mesh.face_scalar_array(), dtype=np.float64)
    mesh = replace_current(ms, V, F, **extra)
    for other, array in kept.items():
        if array is not None:
            mesh.add_vertex_custom_point_attribute(np.ascontiguousarray(array), other)
    mesh.add_vertex_custom_point_attribute(values, name)
    return mesh


def stored_map(ms, attribute, filter_name, producer):
    """(V, F, U) of the current layer and its per-vertex map ``attribute``.

    Raises FilterScriptError naming ``producer`` (the filter that stores it)
    when the layer has no such attribute for every vertex.
    """
    V, F = current_arrays(ms)
    mesh = ms.current_mesh()
    U = vertex_point_attribute(mesh, attribute)
    if U is None or len(U) != len(V):
        raise FilterScriptError(f"{filter_name}: layer {mesh.label()!r} has no {attribute!r} "
                                f"attribute; run {producer} first")
    return V, F, U


def sphere_of_current(ms):
    """(V, F, U, where, surface label) of the current layer's certified sphere map, or None.

    ``where`` is 'attribute' (the layer carries ``sphere_position``) or
    'sphere layer' (the layer is the sphere made by the last
    generate_spherical_parametrization_arap; the surface is its source layer).
    """
    V, F = current_arrays(ms)
    mesh = ms.current_mesh()
    candidates = []
    U = vertex_point_attribute(mesh, SPHERE_ATTRIBUTE)
    if U is not None and len(U) == len(V):
        candidates.append((V, F, U, "attribute", mesh.label()))
    last = ms._last_sphere
    if last is not None and last["sphere_id"] == ms.current_mesh_id():
        try:
            source = ms.mesh(last["source_id"])
        except Exception:  # noqa: BLE001 - the source layer was deleted
            source = None
        if source is not None and source.vertex_number() == len(V):
            if not source.is_compact():
                source.compact()
            V_src = np.array(source.vertex_matrix(), dtype=np.float64)
            F_src = np.array(source.face_matrix(), dtype=np.int64)
            if np.array_equal(F_src, F):
                candidates.append((V_src, F, V, "sphere layer", source.label()))
    for V_s, F_s, U_s, where, label in candidates:
        if certify(U_s, F_s, radius_tol=1e-6).certified:
            return V_s, F_s, U_s, where, label
    return None


class quiet_stderr:
    """Silence file descriptor 2 (pymeshlab's qDebug chatter when it reads a script)."""

    def __enter__(self):
        sys.stderr.flush()
        try:
            self.saved = os.dup(2)
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 2)
            os.close(devnull)
        except OSError:
            self.saved = None
        return self

    def __exit__(self, *exc):
        if self.saved is not None:
            os.dup2(self.saved, 2)
            os.close(self.saved)
        return False
