"""The spherical parametrization as pymeshlab filters: :class:`MeshSet`.

pymeshlab cannot register Python filters (its filter list comes from compiled
MeshLab plugins), so :class:`MeshSet` subclasses ``pymeshlab.MeshSet``:

* ``apply_filter(name, **params)`` runs our filters in Python and passes every
  other name to pymeshlab unchanged.  The native methods that pymeshlab binds
  at import time (``ms.meshing_remove_duplicate_vertices()``) call
  ``self.apply_filter`` and therefore go through the same override; our
  filters are bound as methods the same way, so ``ms.apply_filter(name, **kw)``
  and ``ms.<name>(**kw)`` are one code path.
* Our filters keep their own history; :meth:`MeshSet.save_filter_script`
  merges it with pymeshlab's native history into one .mlx file in which our
  steps are ``<pyfilter>`` elements (MeshLab skips them; see
  :mod:`meshlab_arap_sphere.filterscript`).

Filters (``verb_target_method`` like pymeshlab's)
-------------------------------------------------
``meshing_clean_for_spherical_parametrization``
    The core cleaning stage on the current layer (replaced by the cleaned mesh).
``compute_spherical_initial_map``
    Tutte / conformal / harmonic initial map, stored on the current layer.
``compute_spherical_parametrization_arap``
    ARAP on the current layer's stored initial map.
``apply_spherical_flip_repair``
    Local repair of flipped faces of the current layer's sphere map.
``apply_spherical_measure_polish``
    Lower the paper's distortion measures of the current layer's certified
    sphere map, through certified maps only (:mod:`meshlab_arap_sphere.polish`).
``generate_spherical_parametrization_arap``
    The whole chain; adds a new layer holding the certified sphere.
``generate_resampled_icosphere_through_sphere``
    Icosphere pulled back onto the current mesh through its certified sphere
    (the ``sphere_position`` attribute, or the current layer being the sphere
    layer; else a map is computed first); adds a new layer, returns sizes and
    the two-sided Hausdorff RMS/max as fractions of the bbox diagonal.

Per-vertex data and .ply
------------------------
The sphere position of every source vertex is the custom per-vertex point
attribute ``sphere_position`` (``SPHERE_ATTRIBUTE``).  pymeshlab writes custom
attributes to *binary* .ply (``save_current_mesh(path,
**{'__ca_vp__sphere_position': True})``) but does not read them back;
:func:`read_ply_vertex_attributes` is the reader.  The per-face rigidity
distortion is the face quality of both layers, and ``texcoords=True`` adds
per-wedge longitude/latitude texture coordinates
(:func:`meshlab_arap_sphere.texture.sphere_wedge_uv`: seam and poles handled
per face).
"""
from __future__ import annotations

import dataclasses
import os
import re
import sys
import tempfile

import numpy as np
import pymeshlab

from .errors import ArapSphereError, FilterScriptError, InvalidMeshError
from .polish import DEFAULT_ANGLE_WEIGHT, DEFAULT_AREA_WEIGHT
from .texture import sphere_wedge_uv

__all__ = ["MeshSet", "filter_list", "print_filter_parameter_list", "read_ply_vertex_attributes",
           "SPHERE_ATTRIBUTE", "INITIAL_MAP_ATTRIBUTE", "FILTERS"]

#: Custom per-vertex point attribute holding the sphere position of every vertex.
SPHERE_ATTRIBUTE = "sphere_position"
#: Custom per-vertex point attribute holding the (unit-sphere) initial map.
INITIAL_MAP_ATTRIBUTE = "spherical_initial_map"


# --------------------------------------------------------------------------
# filter registry
# --------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Param:
    """One filter parameter.

    ``kind`` is 'bool', 'int', 'float', 'str', 'enum' (``choices``) or
    'length' (``pymeshlab.PercentageValue`` / ``pymeshlab.PureValue``;
    100 % = the current mesh's bounding-box diagonal).
    """

    name: str
    kind: str
    default: object
    help: str
    choices: tuple = ()
    minimum: float | None = None
    maximum: float | None = None     # exclusive upper bound when ``open_max``
    open_max: bool = False

    def type_string(self):
        return {"bool": "bool", "int": "int", "float": "float", "str": "str",
                "enum": "str", "length": "PercentageValue"}[self.kind]

    def default_string(self):
        if self.kind == "length":
            if isinstance(self.default, pymeshlab.PercentageValue):
                return f"{self.default.value():g}%"
            return f"PureValue({self.default.value():g})"
        if self.kind in ("str", "enum"):
            return repr(self.default)
        return str(self.default)

    def coerce(self, value, filter_name):
        """Check ``value`` and return it in canonical form; raise FilterScriptError."""
        def bad(why):
            return FilterScriptError(f"{filter_name}: parameter {self.name}={value!r}: {why}")

        if self.kind == "bool":
            if not isinstance(value, (bool, np.bool_)):
                raise bad("expected a bool")
            return bool(value)
        if self.kind == "int":
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
                raise bad("expected an int")
            value = int(value)
        elif self.kind == "float":
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
                raise bad("expected a float")
            value = float(value)
            if not np.isfinite(value):
                raise bad("expected a finite number")
        elif self.kind in ("str", "enum"):
            if isinstance(value, (int, np.integer)) and not isinstance(value, bool) and self.kind == "enum":
                if not 0 <= value < len(self.choices):          # enum index, as pymeshlab allows
                    raise bad(f"enum index out of range 0..{len(self.choices) - 1}")
                return self.choices[int(value)]
            if not isinstance(value, str):
                raise bad("expected a str")
            if self.kind == "enum" and value not in self.choices:
                raise bad(f"expected one of {', '.join(map(repr, self.choices))}")
            return value
        elif self.kind == "length":
            if not isinstance(value, (pymeshlab.PercentageValue, pymeshlab.PureValue)):
                raise bad("expected pymeshlab.PercentageValue(...) or pymeshlab.PureValue(...) "
                          "(a bare number is ambiguous)")
            number = value.value()
            if not np.isfinite(number) or number < 0:
                raise bad("expected a finite length >= 0")
            return value
        if self.minimum is not None and value < self.minimum:
            raise bad(f"must be >= {self.minimum:g}")
        if self.maximum is not None and (value >= self.maximum if self.open_max else value > self.maximum):
            raise bad(f"must be {'<' if self.open_max else '<='} {self.maximum:g}")
        return value


@dataclasses.dataclass(frozen=True)
class FilterSpec:
    name: str
    help: str
    params: tuple
    function: object

    def param(self, name):
        for p in self.params:
            if p.name == name:
                return p
        return None

    def resolve(self, kwargs):
        """Defaults filled in and every value checked; raise FilterScriptError."""
        known = {p.name for p in self.params}
        unknown = sorted(set(kwargs) - known)
        if unknown:
            raise FilterScriptError(
                f"{self.name}: unknown parameter {unknown[0]!r}; parameters are "
                f"{', '.join(p.name for p in self.params) or '(none)'}")
        return {p.name: p.coerce(kwargs[p.name], self.name) if p.name in kwargs else p.default
                for p in self.params}


#: name -> FilterSpec, in registration order.
FILTERS: dict = {}


def _register(name, help, params=()):
    def decorate(function):
        FILTERS[name] = FilterSpec(name, help, tuple(params), function)
        return function
    return decorate


def filter_list():
    """Names of this package's filters (pymeshlab's own: ``pymeshlab.filter_list()``).

    Returns
    -------
    list of str
    """
    return list(FILTERS)


def print_filter_parameter_list(filter_name, file=None):
    """Print a filter's parameters with type, default and one-line help, like pymeshlab's.

    Native filter names are passed to ``pymeshlab.print_filter_parameter_list``.
    """
    spec = FILTERS.get(filter_name)
    if spec is None:
        if filter_name in pymeshlab.filter_list():
            pymeshlab.print_filter_parameter_list(filter_name)
            return
        raise FilterScriptError(f"unknown filter {filter_name!r}")
    out = file or sys.stdout
    print(f"{spec.name} filter - {spec.help}", file=out)
    if not spec.params:
        print("\t(no parameters)", file=out)
    for p in spec.params:
        extra = f" (one of {', '.join(map(repr, p.choices))})" if p.choices else ""
        print(f"\t{p.name} : {p.type_string()} = {p.default_string()}{extra}: {p.help}", file=out)


# --------------------------------------------------------------------------
# helpers on layers
# --------------------------------------------------------------------------

def _current_arrays(ms):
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


def _replace_current(ms, V, F, **mesh_kwargs):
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


def _vertex_point_attribute(mesh, name):
    try:
        return np.array(mesh.vertex_custom_point_attribute_matrix(name), dtype=np.float64)
    except Exception:  # noqa: BLE001 - pymeshlab raises a generic exception for a missing attribute
        return None


def _set_point_attribute(ms, name, values):
    """Set a custom per-vertex point attribute of the current layer, replacing an old one.

    pymeshlab cannot overwrite or remove a custom attribute, so an existing one
    is replaced by rebuilding the layer (geometry, vertex colours, face
    quality and this package's point attributes are kept).
    """
    values = np.ascontiguousarray(values, dtype=np.float64)
    mesh = ms.current_mesh()
    if _vertex_point_attribute(mesh, name) is None:
        mesh.add_vertex_custom_point_attribute(values, name)
        return mesh
    kept = {other: _vertex_point_attribute(mesh, other)
            for other in (SPHERE_ATTRIBUTE, INITIAL_MAP_ATTRIBUTE) if other != name}
    V, F = _current_arrays(ms)
    extra = {}
    if mesh.has_face_scalar():
        extra["f_scalar_array"] = np.array(mesh.face_scalar_array(), dtype=np.float64)
    mesh = _replace_current(ms, V, F, **extra)
    for other, array in kept.items():
        if array is not None:
            mesh.add_vertex_custom_point_attribute(np.ascontiguousarray(array), other)
    mesh.add_vertex_custom_point_attribute(values, name)
    return mesh


def _scale_for(ms_mesh_bbox_diag, radius_param):
    """Target radius from a length parameter (0 = keep the optimal radius)."""
    value = radius_param.value()
    if value == 0:
        return None
    if isinstance(radius_param, pymeshlab.PercentageValue):
        return value / 100.0 * ms_mesh_bbox_diag
    return value


def _summary(sphere, radius):
    metrics = {k: float(v) for k, v in sphere.metrics.items()
               if isinstance(v, (int, float, np.number)) and not isinstance(v, bool)}
    return {
        "certified": bool(sphere.certificate["certified"]),
        "flipped": int(sphere.certificate["flipped"]),
        "degree": float(sphere.certificate["degree"]),
        "radius": float(radius),
        "optimal_radius": float(sphere.optimal_radius),
        "iterations": int(sphere.iterations),
        "init": sphere.init.get("used"),
        "reoriented": bool(sphere.reoriented),
        **{f"metric_{k}": v for k, v in metrics.items()
           if k not in ("flipped", "degenerate", "degree", "radius_rel_spread")},
    }


# --------------------------------------------------------------------------
# the filters
# --------------------------------------------------------------------------

def _stored_map(ms, attribute, filter_name, producer):
    """(V, F, U) of the current layer and its per-vertex map ``attribute``.

    Raises FilterScriptError naming ``producer`` (the filter that stores it)
    when the layer has no such attribute for every vertex.
    """
    V, F = _current_arrays(ms)
    mesh = ms.current_mesh()
    U = _vertex_point_attribute(mesh, attribute)
    if U is None or len(U) != len(V):
        raise FilterScriptError(f"{filter_name}: layer {mesh.label()!r} has no {attribute!r} "
                                f"attribute; run {producer} first")
    return V, F, U


_INIT_CHOICES = ("tutte", "conformal", "harmonic")
_MODE = Param("mode", "enum", "certified",
              "certified: flip-free loop with barrier; paper: the paper's plain loop then repair",
              choices=("certified", "paper"))
_MAX_IT = Param("max_iterations", "int", 300, "maximum ARAP local/global iterations", minimum=1)
_TOL = Param("tolerance", "float", 1e-4, "relative energy change at which ARAP stops", minimum=0.0)
_SIM = Param("similarity", "float", 0.0,
             "weight of the as-similar-as-possible term, 0 <= w < 1 (0: the paper's energy)",
             minimum=0.0, maximum=1.0, open_max=True)
_POLISH_ANGLE = Param("polish_angle_weight", "float", DEFAULT_ANGLE_WEIGHT,
                      "weight of D_angle in the polish (D_rigidity + w D_angle + w' D_area)",
                      minimum=0.0)
_POLISH_AREA = Param("polish_area_weight", "float", DEFAULT_AREA_WEIGHT,
                     "weight of D_area in the polish, its barrier against squeezed faces (> 0)",
                     minimum=0.0)
_RADIUS = Param("radius", "length", pymeshlab.PureValue(0.0),
                "sphere radius; 0 = the ARAP-optimal radius; PercentageValue: 100% = bbox diagonal")


@_register("meshing_clean_for_spherical_parametrization",
           "repair the current mesh into one closed, manifold, genus-0 surface (replaces the layer)",
           [Param("max_hole_edges", "int", 100, "holes with more boundary edges are not filled (refused)",
                  minimum=0),
            Param("debris_fraction", "float", 0.01,
                  "components under this share of the faces and of the area are removed", minimum=0.0,
                  maximum=1.0),
            Param("max_hole_perimeter_ratio", "float", 1.0,
                  "holes longer than this x sqrt(surface area) are not filled (refused)", minimum=0.0)])
def _clean(ms, max_hole_edges, debris_fraction, max_hole_perimeter_ratio):
    from .cleaning import clean_mesh

    V, F = _current_arrays(ms)
    V2, F2, report = clean_mesh(V, F, max_hole_edges=max_hole_edges, debris_fraction=debris_fraction,
                                max_hole_perimeter_ratio=max_hole_perimeter_ratio)
    if report.changed:
        _replace_current(ms, V2, F2)
    return {"changed": bool(report.changed), "steps": len(report.steps),
            "vertices_before": int(report.vertices_before), "vertices_after": int(len(V2)),
            "faces_before": int(report.faces_before), "faces_after": int(len(F2))}


@_register("compute_spherical_initial_map",
           f"flip-free initial sphere map, stored as vertex attribute {INITIAL_MAP_ATTRIBUTE!r}",
           [Param("method", "enum", "conformal", "initial map (a map with flips falls back to tutte)",
                  choices=_INIT_CHOICES)])
def _initial(ms, method):
    from .initial import initial_map
    from .validation import validate_mesh

    V, F = _current_arrays(ms)
    V, F2, _facts, reoriented = validate_mesh(V, F)
    U0, info = initial_map(V, F2, method)
    if reoriented:
        _replace_current(ms, V, F2)
    _set_point_attribute(ms, INITIAL_MAP_ATTRIBUTE, U0)
    return {"method": info["used"], "reoriented": bool(reoriented),
            "fallback": info.get("fallback_reason") or ""}


@_register("compute_spherical_parametrization_arap",
           f"ARAP sphere map from the stored initial map, stored as vertex attribute {SPHERE_ATTRIBUTE!r}",
           [_MODE, _MAX_IT, _TOL, _SIM])
def _arap(ms, mode, max_iterations, tolerance, similarity):
    from .arap import ArapSphereSolver
    from .metrics import certify

    V, F, U0 = _stored_map(ms, INITIAL_MAP_ATTRIBUTE, "compute_spherical_parametrization_arap",
                           "compute_spherical_initial_map")
    result = ArapSphereSolver(V, F).run(U0, mode=mode, max_iterations=max_iterations,
                                        tolerance=tolerance, similarity=similarity)
    _set_point_attribute(ms, SPHERE_ATTRIBUTE, result.U)
    cert = certify(result.U, F)
    return {"iterations": int(result.iterations), "radius": float(result.radius),
            "energy": float(result.energy[-1]), "flipped": int(cert.flipped),
            "certified": bool(cert.certified)}


@_register("apply_spherical_flip_repair",
           f"re-solve the neighbourhoods of flipped faces of the {SPHERE_ATTRIBUTE!r} map in place")
def _repair(ms):
    from .metrics import certify
    from .repair import repair_flips

    V, F, U = _stored_map(ms, SPHERE_ATTRIBUTE, "apply_spherical_flip_repair",
                          "compute_spherical_parametrization_arap")
    U, info = repair_flips(F, U)
    _set_point_attribute(ms, SPHERE_ATTRIBUTE, U)
    return {"flipped_before": int(info["flipped_before"]), "flipped_after": int(info["flipped_after"]),
            "certified": bool(certify(U, F).certified)}


@_register("apply_spherical_measure_polish",
           f"lower D_rigidity + w D_angle + w' D_area of the certified {SPHERE_ATTRIBUTE!r} map "
           "in place, through certified maps only",
           [_POLISH_ANGLE, _POLISH_AREA])
def _polish(ms, polish_angle_weight, polish_area_weight):
    from .arap import ArapSphereSolver
    from .metrics import certify, distortion_metrics
    from .polish import polish_map

    V, F, U = _stored_map(ms, SPHERE_ATTRIBUTE, "apply_spherical_measure_polish",
                          "compute_spherical_parametrization_arap")
    before = certify(U, F)
    if not before.certified:
        raise FilterScriptError("apply_spherical_measure_polish: the stored map is not certified ("
                                + "; ".join(before.reasons) + "); run apply_spherical_flip_repair first")
    if not polish_area_weight > 0:
        raise FilterScriptError(f"apply_spherical_measure_polish: polish_area_weight must be > 0, "
                                f"got {polish_area_weight}")
    radius = float(np.linalg.norm(U, axis=1).mean())
    solver = ArapSphereSolver(V, F, radius=radius)
    result = polish_map(V, F, U, solve=solver.preconditioner_solve(),
                        angle_weight=polish_angle_weight, area_weight=polish_area_weight)
    if result.iterations and certify(result.U, F).certified:
        U = result.U
    _set_point_attribute(ms, SPHERE_ATTRIBUTE, U)
    after = distortion_metrics(V, F, U)
    return {"iterations": int(result.iterations), "stop_reason": result.stop_reason,
            "D_rigidity": float(after["D_rigidity"]), "D_angle": float(after["D_angle"]),
            "certified": bool(certify(U, F).certified)}


@_register("generate_spherical_parametrization_arap",
           "certified ARAP sphere map of the current mesh as a NEW layer (same faces); "
           "the source layer gains the sphere positions, face quality = rigidity distortion",
           [Param("init", "enum", "auto", "initial map", choices=("auto",) + _INIT_CHOICES),
            _MODE, _MAX_IT, _TOL, _SIM, _RADIUS,
            Param("texcoords", "bool", True,
                  "add per-wedge longitude/latitude texture coordinates to both layers"),
            Param("layer_name", "str", "", "label of the new layer (default: '<source label>_sphere')"),
            Param("hierarchy_levels", "int", 0,
                  "coarse-to-fine start: 0 = auto (on for 5k to 200k vertices when the initial map "
                  "crushes part of the surface), 1 = off, N >= 2 = levels", minimum=0),
            Param("polish", "bool", True,
                  "finish by lowering the paper's measures (D_rigidity + w D_angle + w' D_area) "
                  "through certified maps; false: the ARAP loop's own map"),
            _POLISH_ANGLE, _POLISH_AREA])
def _generate(ms, init, mode, max_iterations, tolerance, similarity, radius, texcoords, layer_name,
              hierarchy_levels=0, polish=True, polish_angle_weight=DEFAULT_ANGLE_WEIGHT,
              polish_area_weight=DEFAULT_AREA_WEIGHT):
    from .api import parametrize
    from .metrics import certify, per_face_rigidity

    if polish and not polish_area_weight > 0:
        raise FilterScriptError("generate_spherical_parametrization_arap: polish_area_weight must "
                                f"be > 0, got {polish_area_weight}")
    V, F = _current_arrays(ms)
    source = ms.current_mesh()
    label = source.label()
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    sphere = parametrize(V, F, init=init, mode=mode, max_iterations=max_iterations,
                         tolerance=tolerance, similarity=similarity,
                         hierarchy="auto" if hierarchy_levels == 0 else int(hierarchy_levels),
                         polish=bool(polish), polish_angle_weight=polish_angle_weight,
                         polish_area_weight=polish_area_weight)
    U, F_map = sphere.U, sphere.F
    target = _scale_for(diag, radius)
    if target is not None:
        if not target > 0:
            raise FilterScriptError(f"generate_spherical_parametrization_arap: radius {target!r} is not > 0")
        U = U * (target / sphere.radius)
    out_radius = float(np.linalg.norm(U, axis=1).mean())
    certificate = certify(U, F_map)
    if not certificate.certified:   # scaling cannot break it; checked so a layer is never uncertified
        from .errors import CertificationError
        raise CertificationError("the scaled map could not be certified: " + "; ".join(certificate.reasons))
    quality = np.nan_to_num(per_face_rigidity(V, F_map, U), nan=0.0)
    extra = {"f_scalar_array": quality}
    if texcoords:
        extra["w_tex_coords_matrix"] = sphere_wedge_uv(U, F_map).reshape(-1, 2)
    source = _replace_current(ms, V, F_map, **extra)
    source.add_vertex_custom_point_attribute(np.ascontiguousarray(U), SPHERE_ATTRIBUTE)
    sphere_mesh = pymeshlab.Mesh(vertex_matrix=U, face_matrix=F_map, **extra)
    pymeshlab.MeshSet.add_mesh(ms, sphere_mesh, layer_name or f"{label}_sphere")
    ms._last_sphere = {"sphere_id": ms.current_mesh_id(), "source_id": source.id()}
    return _summary(sphere, out_radius) | {"source_layer": int(source.id()),
                                           "sphere_layer": int(ms.current_mesh_id())}


def _sphere_of_current(ms):
    """(V, F, U, where, surface label) of the current layer's certified sphere map, or None.

    ``where`` is 'attribute' (the layer carries ``sphere_position``) or
    'sphere layer' (the layer is the sphere made by the last
    generate_spherical_parametrization_arap; the surface is its source layer).
    """
    from .metrics import certify

    V, F = _current_arrays(ms)
    mesh = ms.current_mesh()
    candidates = []
    U = _vertex_point_attribute(mesh, SPHERE_ATTRIBUTE)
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


@_register("generate_resampled_icosphere_through_sphere",
           "remesh the current mesh onto icosphere connectivity through its certified sphere map "
           "(its own, or computed first) as a NEW layer: closed, manifold, genus 0",
           [Param("level", "int", 6, "icosphere level: 10*4^level+2 vertices (6: 40962)",
                  minimum=0, maximum=9),
            Param("vertices", "int", 0,
                  "if > 0: the smallest level with at least this many vertices (overrides level)",
                  minimum=0),
            Param("layer_name", "str", "", "label of the new layer (default: '<label>_remeshed')")])
def _remesh(ms, level, vertices, layer_name):
    from .remesh import hausdorff_report, icosphere_level_for, resample_through_sphere

    found = _sphere_of_current(ms)
    if found is None:
        from .api import parametrize

        V, F = _current_arrays(ms)
        sphere = parametrize(V, F, polish=False)   # even sampling: see remesh.remesh_file
        V, F, U, where, label = V, sphere.F, sphere.U, "computed", ms.current_mesh().label()
    else:
        V, F, U, where, label = found
    if vertices > 0:
        level = icosphere_level_for(vertices)
    V_new, F_new, info = resample_through_sphere(V, F, U, level, return_info=True)
    hd = hausdorff_report(V, F, V_new, F_new)
    pymeshlab.MeshSet.add_mesh(ms, pymeshlab.Mesh(vertex_matrix=V_new, face_matrix=F_new),
                               layer_name or f"{label}_remeshed")
    return {"level": int(level), "vertices": int(len(V_new)), "faces": int(len(F_new)),
            "hausdorff_rms": float(hd["rms_rel"]), "hausdorff_max": float(hd["max_rel"]),
            "sphere": where, "located_by_fallback": int(info["fallback"]),
            "remeshed_layer": int(ms.current_mesh_id())}


# --------------------------------------------------------------------------
# the MeshSet subclass
# --------------------------------------------------------------------------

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


def _bind(name):
    def filter_function(self, **kwargs):
        result = self.apply_filter(name, **kwargs)
        if result:          # like pymeshlab.bind_function: a dict only when non-empty
            return result
    filter_function.__name__ = name
    filter_function.__doc__ = FILTERS[name].help
    return filter_function


class MeshSet(pymeshlab.MeshSet):
    """``pymeshlab.MeshSet`` plus this package's filters (see the module docstring).

    Every native filter works unchanged.  Our filters are methods and
    ``apply_filter`` names; they raise :class:`~.errors.ArapSphereError`
    subclasses (``FilterScriptError`` for bad parameters, ``InvalidMeshError``
    for a mesh that is not closed genus 0, ``CertificationError``).

    Examples
    --------
    >>> ms = MeshSet()
    >>> ms.load_new_mesh("fish.obj")
    >>> result = ms.generate_spherical_parametrization_arap()
    >>> ms.mesh_number(), result["certified"]
    (2, True)
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._py_history = []      # (number of native steps before it, name, resolved params)
        self._last_sphere = None

    # -- dispatch ----------------------------------------------------------
    def apply_filter(self, filter_name, **kwargs):
        """Apply a filter: ours in Python, any other name by pymeshlab (unchanged)."""
        spec = FILTERS.get(filter_name)
        if spec is None:
            return super().apply_filter(filter_name, **kwargs)
        params = spec.resolve(kwargs)
        native = self._native_script_elements()
        try:
            result = spec.function(self, **params)
        finally:
            # replacing a layer runs pymeshlab's 'Delete Current Mesh', which pymeshlab
            # records: put the native history back as it was before our step
            self._set_native_history(native)
        self._py_history.append((len(native), filter_name, params))
        return result

    def _set_native_history(self, elements):
        """Make pymeshlab's stored script exactly ``elements`` (load_filter_script replaces it)."""
        import xml.etree.ElementTree as ET

        doc = ET.Element("FilterScript")
        doc.extend(elements)
        fd, tmp = tempfile.mkstemp(suffix=".mlx")
        os.close(fd)
        try:
            ET.ElementTree(doc).write(tmp, encoding="unicode")
            with quiet_stderr():
                super().load_filter_script(tmp)
        finally:
            os.unlink(tmp)

    # -- history and scripts -------------------------------------------------
    def _native_script_elements(self):
        """The native filter history as a list of ``<filter>`` Elements."""
        import xml.etree.ElementTree as ET

        fd, tmp = tempfile.mkstemp(suffix=".mlx")
        os.close(fd)
        try:
            super().save_filter_script(tmp)
            with open(tmp, "rb") as fh:
                data = fh.read()
        finally:
            os.unlink(tmp)
        # written by pymeshlab itself: no DTD subset; strip the bare DOCTYPE line
        data = re.sub(rb"<!DOCTYPE[^>\[]*>", b"", data)
        if not data.strip():
            return []
        return [e for e in ET.fromstring(data) if e.tag == "filter"]

    def _native_step_count(self):
        return len(self._native_script_elements())

    def filter_history(self):
        """Applied steps in order: list of ``(kind, name, params)``; kind 'native' or 'python'.

        Native entries carry the MeshLab display name and a dict of the raw
        ``<Param>`` attributes.
        """
        native = self._native_script_elements()
        steps, i = [], 0
        for position, name, params in self._py_history:
            while i < min(position, len(native)):
                steps.append(("native", native[i].get("name"),
                              {p.get("name"): dict(p.attrib) for p in native[i].iter("Param")}))
                i += 1
            steps.append(("python", name, dict(params)))
        for element in native[i:]:
            steps.append(("native", element.get("name"),
                          {p.get("name"): dict(p.attrib) for p in element.iter("Param")}))
        return steps

    def clear_filter_script(self):
        """Forget the native and our recorded steps."""
        super().clear_filter_script()
        self._py_history = []

    def save_filter_script(self, filter_script_name):
        """Write every applied step, native and ours, in order, to a .mlx file.

        Native steps are MeshLab ``<filter>`` elements exactly as pymeshlab
        writes them; ours are ``<pyfilter>`` elements (skipped by MeshLab,
        run by :func:`meshlab_arap_sphere.filterscript.run_filter_script`).
        """
        from .filterscript import write_filter_script

        native = self._native_script_elements()
        elements, i = [], 0
        for position, name, params in self._py_history:
            elements.extend(native[i:position])
            i = max(i, position)
            elements.append((name, params))
        elements.extend(native[i:])
        write_filter_script(filter_script_name, elements)

    def load_filter_script(self, filter_script_name):
        """Parse and validate a .mlx file (native and our steps) for :meth:`apply_filter_script`.

        Unlike pymeshlab's, a missing, unsafe or invalid file raises
        FilterScriptError at once.
        """
        from .filterscript import parse_filter_script

        self._loaded_script = parse_filter_script(filter_script_name)

    def apply_filter_script(self):
        """Run the script given to :meth:`load_filter_script`; return the list of step results."""
        from .filterscript import run_parsed_script

        script = getattr(self, "_loaded_script", None)
        if script is None:
            raise FilterScriptError("no filter script loaded: call load_filter_script(path) first")
        return run_parsed_script(self, script)

    def sphere_layers(self):
        """(source layer id, sphere layer id) of the last generate_spherical_parametrization_arap, or None."""
        if self._last_sphere is None:
            return None
        return self._last_sphere["source_id"], self._last_sphere["sphere_id"]


for _name in FILTERS:
    setattr(MeshSet, _name, _bind(_name))


# --------------------------------------------------------------------------
# reading custom attributes back from binary .ply
# --------------------------------------------------------------------------

_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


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
