"""Per-mesh filters for collections (issue 26), registered in :data:`.filters.FILTERS`.

``apply_spherical_canonical_rotation``
    Turn the current layer's certified sphere map to the model's frame (in
    place: the ``sphere_position`` attribute and the sphere layer alike) and
    report the rotation, its residual and the frame's sign ties.
``get_spherical_harmonic_coefficients``
    Least-squares spherical-harmonic coefficients of x, y, z on the map, to a
    chosen degree, with the reconstruction error of every degree (RMS and max,
    fractions of the bounding-box diagonal); optionally written to an .npz file.
``generate_surface_reconstruction_spherical_harmonics``
    The surface of the degree-L fit as a NEW layer, on an icosphere (laid as
    the remesh lays it) or on the sphere map's own faces.
``apply_spherical_alignment_to_template``
    Turn the current layer's map so that its remesh best matches a template
    layer's (:func:`~meshlab_arap_sphere.core.products.alignment.align_sphere`:
    spherical ICP, rigid or with scale); reports the rotation and the residual,
    and adds the aligned remesh as a NEW layer, sampled where a non-rigid
    registration on the sphere (:mod:`~meshlab_arap_sphere.core.products.registration`)
    puts the template's samples (``register``, as ``arap-sphere collection``).

Each works on the map :func:`.layers.sphere_of_current` finds: the current
layer's ``sphere_position`` attribute, or the current layer being the sphere
layer of the last ``generate_spherical_parametrization_arap``.  Without one
they raise FilterScriptError; a degree the mesh cannot carry raises
HarmonicDegreeError.  Every function takes the MeshSet first and the resolved
parameters as keywords.
"""
from __future__ import annotations

import io

import numpy as np
import pymeshlab

from ..core.geometry.frame import model_alignment, principal_frame
from ..core.products.alignment import ALIGN_LEVEL, align_sphere, canonical_rotation, pull_back
from ..core.products.registration import REGISTER_LEVEL, register_sphere, warped_samples
from ..core.geometry.metrics import certify
from ..core.products.harmonics import (DEFAULT_DEGREE, harmonic_reconstruction_errors,
                                       reconstruct, sphere_vertex_weights)
from ..core.products.resample import icosphere
from ..core.products.uv import sphere_wedge_uv
from ..errors import FilterScriptError, HarmonicDegreeError, InvalidMeshError
from ..mesh.hausdorff import hausdorff_report
from ..mesh.io import atomic_write_bytes
from ..options import ICOSPHERE_MAX_LEVEL
from .filters import Param, register
from .layers import (INITIAL_MAP_ATTRIBUTE, SPHERE_ATTRIBUTE, current_arrays, replace_current,
                     sphere_of_current, vertex_point_attribute)

#: the frames apply_spherical_canonical_rotation turns a sphere to
CANONICAL_FRAMES = ("model", "principal")
_PRODUCER = "generate_spherical_parametrization_arap"


def _sphere_map(ms, filter_name):
    """(V, F, U, where, label) of the current layer's certified map, else FilterScriptError
    with what the layer has (:func:`.layers.sphere_of_current`)."""
    found = sphere_of_current(ms)
    if found is not None:
        return found
    V, F = current_arrays(ms)
    mesh = ms.current_mesh()
    U = vertex_point_attribute(mesh, SPHERE_ATTRIBUTE)
    if U is not None and len(U) == len(V):
        why = "its " + repr(SPHERE_ATTRIBUTE) + " map is not certified (" + \
              "; ".join(certify(U, F, radius_tol=1e-6).reasons) + ")"
    else:
        why = (f"it has no {SPHERE_ATTRIBUTE!r} attribute and is not the sphere layer of the "
               f"last {_PRODUCER}")
    raise FilterScriptError(f"{filter_name}: layer {mesh.label()!r} ({len(V)} vertices, "
                            f"{len(F)} faces) has no certified sphere map: {why}; run {_PRODUCER} "
                            "first")


def _map_layers(ms, where):
    """(source layer id or None, sphere layer id or None) holding the map found at ``where``."""
    current, last = ms.current_mesh_id(), ms._last_sphere
    if where == "sphere layer":
        return last["source_id"], current
    if last is not None and last["source_id"] == current:
        try:
            ms.mesh(last["sphere_id"])
            return current, last["sphere_id"]
        except Exception:  # noqa: BLE001 - the sphere layer was deleted
            pass
    return current, None


def _rebuild_turned(ms, layer_id, T, what):
    """Rebuild layer ``layer_id`` with its vertex positions (``what`` 'positions') or its
    sphere attribute ('attribute') turned by ``T`` (x -> T x), keeping face quality,
    colours and the initial map, its wedge texture coordinates recomputed from the turned
    sphere; return the new layer id."""
    pymeshlab.MeshSet.set_current_mesh(ms, layer_id)
    mesh = ms.current_mesh()
    V, F = current_arrays(ms)
    sphere = vertex_point_attribute(mesh, SPHERE_ATTRIBUTE)
    if sphere is not None and len(sphere) != len(V):
        sphere = None
    if what == "positions":
        V = V @ T.T
    elif sphere is not None:
        sphere = sphere @ T.T
    extra = {}
    if mesh.has_face_scalar():
        extra["f_scalar_array"] = np.array(mesh.face_scalar_array(), dtype=np.float64)
    if mesh.has_wedge_tex_coord():
        on_sphere = V if what == "positions" else sphere
        if on_sphere is not None:
            extra["w_tex_coords_matrix"] = sphere_wedge_uv(on_sphere, F).reshape(-1, 2)
    initial = vertex_point_attribute(mesh, INITIAL_MAP_ATTRIBUTE)
    new = replace_current(ms, V, F, **extra)
    for name, values in ((SPHERE_ATTRIBUTE, sphere), (INITIAL_MAP_ATTRIBUTE, initial)):
        if values is not None and len(values) == len(V):
            new.add_vertex_custom_point_attribute(np.ascontiguousarray(values), name)
    return ms.current_mesh_id()


def _turn_map(ms, where, T):
    """Turn the map found at ``where`` by ``T`` in every layer holding it (the sphere layer's
    positions, the source's attribute; both rebuilt), keep the current layer; return the
    ``source_layer`` and ``sphere_layer`` ids after (-1: no such layer)."""
    was_current = ms.current_mesh_id()
    source_id, sphere_id = _map_layers(ms, where)
    new_source = new_sphere = -1
    if sphere_id is not None:
        new_sphere = _rebuild_turned(ms, sphere_id, T, "positions")
    if source_id is not None:
        new_source = _rebuild_turned(ms, source_id, T, "attribute")
    if sphere_id is not None and source_id is not None:
        ms._last_sphere = {"sphere_id": new_sphere, "source_id": new_source}
    pymeshlab.MeshSet.set_current_mesh(ms, new_sphere if was_current == sphere_id else new_source)
    return {"source_layer": int(new_source), "sphere_layer": int(new_sphere)}


def _rotation_angle(T):
    """Degrees a rotation turns by (from its sine and cosine: exact near 0 and 180)."""
    sine = 0.5 * np.linalg.norm([T[2, 1] - T[1, 2], T[0, 2] - T[2, 0], T[1, 0] - T[0, 1]])
    return float(np.degrees(np.arctan2(sine, 0.5 * (np.trace(T) - 1.0))))


@register("apply_spherical_canonical_rotation",
          f"turn the current layer's certified sphere map to the model's frame in place (its "
          f"{SPHERE_ATTRIBUTE!r} attribute and the sphere layer alike); reports the rotation",
          [Param("frame", "enum", "model",
                 "model: the rotation that best aligns the sphere's points with the model's "
                 "directions from its area centroid (the frame every written sphere gets); "
                 "principal: that, then the model's principal axes as the sphere's x, y, z "
                 "(the frame a remesh lays its icosphere in)", choices=CANONICAL_FRAMES)])
def _canonical_rotation(ms, frame):
    V, F, U, where, _label = _sphere_map(ms, "apply_spherical_canonical_rotation")
    R, residual = model_alignment(V, F, U)
    _, axes, ties = principal_frame(V, F)
    T = axes @ R if frame == "principal" else R
    return {"frame": frame, "rotation": T, "angle_degrees": _rotation_angle(T),
            "residual_degrees": float(residual), "principal_axes": axes,
            "frame_sign_ties": list(ties), "sphere": where} | _turn_map(ms, where, T)


def _fit(filter_name, label, V, F, U, degree):
    """harmonic_reconstruction_errors on the map; a HarmonicDegreeError names filter and layer."""
    try:
        return harmonic_reconstruction_errors(V, U, degree, sphere_vertex_weights(U, F))
    except HarmonicDegreeError as exc:
        raise HarmonicDegreeError(f"{filter_name}: layer {label!r}: {exc}") from None


def _npz_bytes(report, where, label, frame):
    buffer = io.BytesIO()
    np.savez(buffer, coefficients=report.coefficients, rms_error=report.rms_error,
             max_error=report.max_error, diagonal=report.diagonal,
             degree=len(report.rms_error) - 1, layer=label, sphere=where, frame=frame,
             basis="real orthonormal spherical harmonics; row l*l + l + m holds Y_lm "
                   "(m = -l..l), scipy.special.sph_harm_y; columns x, y, z")
    return buffer.getvalue()


@register("get_spherical_harmonic_coefficients",
          "least-squares spherical-harmonic coefficients of x, y, z on the current layer's "
          "certified sphere map, with the reconstruction error of every degree",
          [Param("degree", "int", DEFAULT_DEGREE,
                 "largest degree L: (L + 1)^2 coefficients per coordinate, fewer than the "
                 "vertices", minimum=0),
           Param("frame", "enum", "layer",
                 "layer: x, y, z of the layer on its sphere as it is turned; principal: the "
                 "surface about its area centroid in its principal axes, on the sphere turned "
                 "alike (apply_spherical_canonical_rotation's principal frame): coefficients "
                 "that do not change when the model is moved or turned", choices=("layer", "principal")),
           Param("npz_path", "str", "",
                 "if given: also write coefficients, rms_error, max_error, diagonal and degree "
                 "to this .npz file (atomically)")])
def _harmonic_coefficients(ms, degree, frame, npz_path):
    V, F, U, where, label = _sphere_map(ms, "get_spherical_harmonic_coefficients")
    ties = []
    if frame == "principal":
        centre, axes, ties = principal_frame(V, F)
        R, _ = model_alignment(V, F, U)
        V, U = (V - centre) @ axes.T, U @ (axes @ R).T
    report = _fit("get_spherical_harmonic_coefficients", label, V, F, U, degree)
    if npz_path:
        atomic_write_bytes(npz_path, _npz_bytes(report, where, label, frame))
    return {"degree": int(degree), "coefficients": report.coefficients,
            "rms_error": report.rms_error, "max_error": report.max_error,
            "diagonal": report.diagonal, "vertices": int(len(V)), "sphere": where,
            "frame": frame, "frame_sign_ties": list(ties), "npz_path": npz_path}


@register("generate_surface_reconstruction_spherical_harmonics",
          "the surface of the current layer's degree-L spherical-harmonic fit as a NEW layer, "
          "on an icosphere or on the sphere map's own faces",
          [Param("degree", "int", 8, "degree L of the fit: (L + 1)^2 coefficients per "
                 "coordinate, fewer than the vertices", minimum=0),
           Param("connectivity", "enum", "icosphere",
                 "icosphere: the icosphere of 'level', laid as the remesh lays it (vertex i "
                 "at the remesh's vertex i); sphere: the map's own vertices and faces",
                 choices=("icosphere", "sphere")),
           Param("level", "int", 4, "icosphere level: 10*4^level+2 vertices", minimum=0,
                 maximum=ICOSPHERE_MAX_LEVEL),
           Param("layer_name", "str", "",
                 "label of the new layer (default: '<label>_harmonics_<degree>')")])
def _harmonic_reconstruction(ms, degree, connectivity, level, layer_name):
    name = "generate_surface_reconstruction_spherical_harmonics"
    V, F, U, where, label = _sphere_map(ms, name)
    report = _fit(name, label, V, F, U, degree)
    if connectivity == "sphere":
        P, F_new = U / np.linalg.norm(U, axis=1)[:, None], F
    else:
        S, F_new = icosphere(level)
        _, axes, _ties = principal_frame(V, F)
        R, _ = model_alignment(V, F, U)
        P = S @ axes @ R
    V_new = reconstruct(report.coefficients, P)
    hd = hausdorff_report(V, F, V_new, F_new)
    pymeshlab.MeshSet.add_mesh(ms, pymeshlab.Mesh(vertex_matrix=V_new, face_matrix=F_new),
                               layer_name or f"{label}_harmonics_{degree}")
    return {"degree": int(degree), "vertices": int(len(V_new)), "faces": int(len(F_new)),
            "connectivity": connectivity, "rms_error": float(report.rms_error[-1]),
            "max_error": float(report.max_error[-1]), "hausdorff_rms": float(hd["rms_rel"]),
            "hausdorff_max": float(hd["max_rel"]), "sphere": where,
            "reconstructed_layer": int(ms.current_mesh_id())}


def _template_remesh(ms, template_layer, level, filter_name):
    """(T, how): the template layer's remesh at icosphere ``level`` ('icosphere layer': the
    layer is one, of that level or finer; 'mapped layer': pulled back through its certified
    map, laid as the remesh lays it); FilterScriptError naming what the layer is otherwise."""
    ids = [mesh.id() for mesh in ms]
    if template_layer < 0:
        raise FilterScriptError(f"{filter_name}: give template_layer, the id of the template layer "
                                f"(the layers are {', '.join(map(str, ids))})")
    if template_layer not in ids:
        raise FilterScriptError(f"{filter_name}: template_layer={template_layer}: no such layer; the "
                                f"layers are {', '.join(map(str, ids))}")
    S, _ = icosphere(level)
    mesh = ms.mesh(template_layer)
    mesh.compact()
    V_t, F_t = np.array(mesh.vertex_matrix(), np.float64), np.array(mesh.face_matrix(), np.int64)
    finer = next((l for l in range(level, ICOSPHERE_MAX_LEVEL + 1) if len(V_t) == 10 * 4 ** l + 2), None)
    if finer is not None and np.array_equal(F_t, icosphere(finer)[1]):
        return V_t[:len(S)], "icosphere layer"
    current = ms.current_mesh_id()
    pymeshlab.MeshSet.set_current_mesh(ms, template_layer)
    try:
        found = sphere_of_current(ms)
    except InvalidMeshError:
        found = None
    finally:
        pymeshlab.MeshSet.set_current_mesh(ms, current)
    if found is None:
        raise FilterScriptError(
            f"{filter_name}: template layer {template_layer} ({mesh.label()!r}, {len(V_t)} vertices) "
            f"is neither an icosphere remesh of level {level} or finer nor a layer with a certified "
            f"sphere map; run {_PRODUCER} or generate_resampled_icosphere_through_sphere on it first")
    V, F, U, _where, _label = found
    return pull_back(V, F, U, canonical_rotation(V, F, U), S), "mapped layer"


@register("apply_spherical_alignment_to_template",
          "turn the current layer's certified sphere map so that its remesh best matches a "
          "template layer's (spherical ICP); adds the aligned remesh as a NEW layer",
          [Param("template_layer", "int", -1,
                 "id of the template layer: an icosphere remesh (generate_resampled_icosphere_"
                 "through_sphere, level >= 'level') or a layer with a certified sphere map",
                 minimum=0),
           Param("scale", "bool", True, "align the models with scale (similarity); false: rigidly"),
           Param("level", "int", ALIGN_LEVEL, "icosphere level of the alignment and of the "
                 "aligned remesh: 10*4^level+2 vertices", minimum=1, maximum=ICOSPHERE_MAX_LEVEL),
           Param("remesh", "bool", True, "add the aligned remesh (vertex i at the template "
                 "remesh's vertex i) as a new layer"),
           Param("register", "bool", True, "sample the aligned remesh where a non-rigid "
                 "registration on the sphere puts the template's samples (the map itself is only "
                 "turned); false: at the turned icosphere"),
           Param("layer_name", "str", "", "label of the new layer (default: '<label>_aligned')")])
def _align_to_template(ms, template_layer, scale, level, remesh, register, layer_name):
    name = "apply_spherical_alignment_to_template"
    V, F, U, where, label = _sphere_map(ms, name)
    T, how = _template_remesh(ms, template_layer, level, name)
    result = align_sphere(V, F, U, T, scale=scale, level=level)
    Q = result["rotation"]
    turn = Q.T                              # the sphere turned so that s samples it where Q s did
    out = _turn_map(ms, where, turn)
    out |= {"rotation": turn, "angle_degrees": _rotation_angle(turn),
           "residual": float(result["residual"]), "scale": float(result["transform"]["scale"]),
           "model_rotation": result["transform"]["rotation"],
           "model_translation": result["transform"]["translation"],
           "iterations": int(result["iterations"]),
           "refinement_steps": int(result["refinement_steps"]), "template": how}
    if remesh:
        S, F_ico = icosphere(level)
        if register:
            S, out["registration"] = _registered_samples(V, F, U, Q, T, scale, level)
        pymeshlab.MeshSet.add_mesh(ms, pymeshlab.Mesh(vertex_matrix=pull_back(V, F, U, Q, S),
                                                      face_matrix=F_ico),
                                   layer_name or f"{label}_aligned")
        out["aligned_layer"] = int(ms.current_mesh_id())
    return out


def _registered_samples(V, F, U, Q, T, scale, level):
    """The icosphere of ``level`` warped by :func:`register_sphere` (at most at its own level,
    then interpolated), and the registration's figures."""
    at = min(level, REGISTER_LEVEL)
    found = register_sphere(V, F, U, Q, T, scale=scale, level=at)
    figures = {key: found[key] for key in ("residual_before", "residual_after", "max_angle",
                                           "folded")}
    return warped_samples(found["samples"], at, level), figures
