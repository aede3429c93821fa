"""Our seven filters (``verb_target_method`` like pymeshlab's), registered in :data:`.filters.FILTERS`.

``meshing_clean_for_spherical_parametrization``
    The cleaning stage on the current layer (replaced by the cleaned mesh).
``compute_spherical_initial_map``
    Tutte / conformal / harmonic initial map, stored on the current layer.
``compute_spherical_parametrization_arap``
    ARAP on the current layer's stored initial map.
``apply_spherical_flip_repair``
    Local repair of flipped faces of the current layer's sphere map.
``apply_spherical_measure_polish``
    Lower the paper's distortion measures of the current layer's certified
    sphere map, through certified maps only (:mod:`meshlab_arap_sphere.core.solve.polish`).
``generate_spherical_parametrization_arap``
    The whole chain; adds a new layer holding the certified sphere.
``generate_resampled_icosphere_through_sphere``
    Icosphere pulled back onto the current mesh through its certified sphere
    (the ``sphere_position`` attribute, or the current layer being the sphere
    layer; else a map is computed first); adds a new layer, returns sizes and
    the two-sided Hausdorff RMS/max as fractions of the bbox diagonal.

Every function takes the MeshSet first and the resolved parameters as keywords.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pymeshlab

from ..core.solve.arap import ArapSphereSolver
from ..core.geometry.metrics import certify, distortion_metrics, per_face_rigidity
from ..core.solve.parametrize import parametrize
from ..core.solve.polish import polish_map
from ..core.solve.sampling import polish_objective
from ..core.solve.repair import repair_flips
from ..core.products.resample import icosphere_level_for, resample_through_sphere
from ..core.start_map.start import AUTO_START, start_stage
from ..core.products.uv import sphere_wedge_uv
from ..core.geometry.validation import validate_mesh
from ..errors import CertificationError, FilterScriptError
from ..mesh.cleaning import clean_mesh
from ..mesh.hausdorff import hausdorff_report
from ..options import (ICOSPHERE_DEFAULT_LEVEL, ICOSPHERE_MAX_LEVEL, INIT_METHODS,
                       REMESH_OBJECTIVE, REMESH_SNAP, CleaningOptions, MappingOptions)
from .filters import Param, option_params, register
from .layers import (INITIAL_MAP_ATTRIBUTE, SPHERE_ATTRIBUTE, current_arrays, replace_current,
                     set_point_attribute, sphere_of_current, stored_map)

_LOOP = ("mode", "max_iterations", "tolerance", "similarity")
_POLISH_WEIGHTS = ("objective", "polish_angle_weight", "polish_area_weight")
#: the remesh filter maps the mesh itself for sampling unless told otherwise
_REMESH_OBJECTIVE = dataclasses.replace(option_params(MappingOptions, ["objective"])[0],
                                        default=REMESH_OBJECTIVE)
_RADIUS = Param("radius", "length", pymeshlab.PureValue(0.0),
                "sphere radius; 0 = the ARAP-optimal radius; PercentageValue: 100% = bbox diagonal")


@register("meshing_clean_for_spherical_parametrization",
          "repair the current mesh into one closed, manifold, genus-0 surface (replaces the layer)",
          option_params(CleaningOptions))
def _clean(ms, **cleaning):
    V, F = current_arrays(ms)
    V2, F2, report = clean_mesh(V, F, CleaningOptions(**cleaning))
    if report.changed:
        replace_current(ms, V2, F2)
    return {"changed": bool(report.changed), "steps": len(report.steps),
            "vertices_before": int(report.vertices_before), "vertices_after": int(len(V2)),
            "faces_before": int(report.faces_before), "faces_after": int(len(F2))}


@register("compute_spherical_initial_map",
          f"flip-free initial sphere map, stored as vertex attribute {INITIAL_MAP_ATTRIBUTE!r}",
          [Param("method", "enum", AUTO_START,
                 "start map: progressive (coarse to fine, every level certified), or the "
                 "conformal, tutte or harmonic map of the whole mesh; a start that fails falls "
                 "back to the others", choices=tuple(m for m in INIT_METHODS if m != "auto"))])
def _initial(ms, method):
    V, F = current_arrays(ms)
    V, F2, _facts, reoriented = validate_mesh(V, F)
    U0, info = start_stage(V, F2, MappingOptions(init=method))
    if reoriented:
        replace_current(ms, V, F2)
    set_point_attribute(ms, INITIAL_MAP_ATTRIBUTE, U0)
    return {"method": info["used"], "reoriented": bool(reoriented),
            "fallback": info.get("fallback_reason") or ""}


@register("compute_spherical_parametrization_arap",
          f"ARAP sphere map from the stored initial map, stored as vertex attribute {SPHERE_ATTRIBUTE!r}",
          option_params(MappingOptions, _LOOP))
def _arap(ms, mode, max_iterations, tolerance, similarity):
    V, F, U0 = stored_map(ms, INITIAL_MAP_ATTRIBUTE, "compute_spherical_parametrization_arap",
                          "compute_spherical_initial_map")
    result = ArapSphereSolver(V, F).run(U0, mode=mode, max_iterations=max_iterations,
                                        tolerance=tolerance, similarity=similarity)
    set_point_attribute(ms, SPHERE_ATTRIBUTE, result.U)
    cert = certify(result.U, F)
    return {"iterations": int(result.iterations), "radius": float(result.radius),
            "energy": float(result.energy[-1]), "flipped": int(cert.flipped),
            "certified": bool(cert.certified)}


@register("apply_spherical_flip_repair",
          f"re-solve the neighbourhoods of flipped faces of the {SPHERE_ATTRIBUTE!r} map in place")
def _repair(ms):
    V, F, U = stored_map(ms, SPHERE_ATTRIBUTE, "apply_spherical_flip_repair",
                         "compute_spherical_parametrization_arap")
    U, info = repair_flips(F, U)
    set_point_attribute(ms, SPHERE_ATTRIBUTE, U)
    return {"flipped_before": int(info["flipped_before"]), "flipped_after": int(info["flipped_after"]),
            "certified": bool(certify(U, F).certified)}


@register("apply_spherical_measure_polish",
          f"lower D_rigidity + w D_angle + w' D_area (objective rigidity) or that and the inverse "
          f"stretch (objective sampling) of the certified {SPHERE_ATTRIBUTE!r} map in place, "
          "through certified maps only",
          option_params(MappingOptions, _POLISH_WEIGHTS))
def _polish(ms, objective, polish_angle_weight, polish_area_weight):
    V, F, U = stored_map(ms, SPHERE_ATTRIBUTE, "apply_spherical_measure_polish",
                         "compute_spherical_parametrization_arap")
    before = certify(U, F)
    if not before.certified:
        raise FilterScriptError("apply_spherical_measure_polish: the stored map is not certified ("
                                + "; ".join(before.reasons) + "); run apply_spherical_flip_repair first")
    radius = float(np.linalg.norm(U, axis=1).mean())
    solver = ArapSphereSolver(V, F, radius=radius)
    options = MappingOptions(objective=objective, polish_angle_weight=polish_angle_weight,
                             polish_area_weight=polish_area_weight)
    result = polish_map(V, F, U, solve=solver.preconditioner_solve(),
                        objective=polish_objective(V, F, options))
    if result.iterations and certify(result.U, F).certified:
        U = result.U
    set_point_attribute(ms, SPHERE_ATTRIBUTE, U)
    after = distortion_metrics(V, F, U)
    return {"iterations": int(result.iterations), "stop_reason": result.stop_reason,
            "D_rigidity": float(after["D_rigidity"]), "D_angle": float(after["D_angle"]),
            "certified": bool(certify(U, F).certified)}


def _generate_params():
    params = []
    for param in option_params(MappingOptions):
        params.append(param)
        if param.name == "similarity":
            params += [_RADIUS,
                       Param("texcoords", "bool", True,
                             "add per-wedge longitude/latitude texture coordinates to both layers"),
                       Param("layer_name", "str", "",
                             "label of the new layer (default: '<source label>_sphere')")]
    return params


@register("generate_spherical_parametrization_arap",
          "certified ARAP sphere map of the current mesh as a NEW layer (same faces); "
          "the source layer gains the sphere positions, face quality = rigidity distortion",
          _generate_params())
def _generate(ms, radius, texcoords, layer_name, **mapping):
    V, F = current_arrays(ms)
    label = ms.current_mesh().label()
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    sphere = parametrize(V, F, **mapping)
    U, F_map = sphere.U, sphere.F
    target = _scale_for(diag, radius)
    if target is not None:
        if not target > 0:
            raise FilterScriptError(f"generate_spherical_parametrization_arap: radius {target!r} is not > 0")
        U = U * (target / sphere.radius)
    out_radius = float(np.linalg.norm(U, axis=1).mean())
    certificate = certify(U, F_map)
    if not certificate.certified:   # scaling cannot break it; checked so a layer is never uncertified
        raise CertificationError("the scaled map could not be certified: " + "; ".join(certificate.reasons))
    quality = np.nan_to_num(per_face_rigidity(V, F_map, U), nan=0.0)
    extra = {"f_scalar_array": quality}
    if texcoords:
        extra["w_tex_coords_matrix"] = sphere_wedge_uv(U, F_map).reshape(-1, 2)
    source = replace_current(ms, V, F_map, **extra)
    source.add_vertex_custom_point_attribute(np.ascontiguousarray(U), SPHERE_ATTRIBUTE)
    sphere_mesh = pymeshlab.Mesh(vertex_matrix=U, face_matrix=F_map, **extra)
    pymeshlab.MeshSet.add_mesh(ms, sphere_mesh, layer_name or f"{label}_sphere")
    ms._last_sphere = {"sphere_id": ms.current_mesh_id(), "source_id": source.id()}
    return _summary(sphere, out_radius) | {"source_layer": int(source.id()),
                                           "sphere_layer": int(ms.current_mesh_id())}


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
        "polish_iterations": int((sphere.polish or {}).get("iterations") or 0),
        "init": sphere.init.get("used"),
        "reoriented": bool(sphere.reoriented),
        **{f"metric_{k}": v for k, v in metrics.items()
           if k not in ("flipped", "degenerate", "degree", "radius_rel_spread")},
    }


@register("generate_resampled_icosphere_through_sphere",
          "remesh the current mesh onto icosphere connectivity through its certified sphere map "
          "(its own, or computed first) as a NEW layer: closed, manifold, genus 0",
          [Param("level", "int", ICOSPHERE_DEFAULT_LEVEL,
                 "icosphere level: 10*4^level+2 vertices (6: 40962)", minimum=0,
                 maximum=ICOSPHERE_MAX_LEVEL),
           Param("vertices", "int", 0,
                 "if > 0: the smallest level with at least this many vertices (overrides level)",
                 minimum=0),
           _REMESH_OBJECTIVE,
           Param("snap", "bool", REMESH_SNAP,
                 "move the samples nearest to the surface points the remesh would miss most "
                 "(tips, corners, bumps) onto them; false: the icosphere exactly as pulled back"),
           Param("layer_name", "str", "", "label of the new layer (default: '<label>_remeshed')")])
def _remesh(ms, level, vertices, objective, snap, layer_name):
    found = sphere_of_current(ms)
    if found is None:
        V, F = current_arrays(ms)
        sphere = parametrize(V, F, objective=objective)
        V, F, U, where, label = V, sphere.F, sphere.U, "computed", ms.current_mesh().label()
    else:
        V, F, U, where, label = found
    if vertices > 0:
        level = icosphere_level_for(vertices)
    V_new, F_new, info = resample_through_sphere(V, F, U, level, return_info=True, snap=snap)
    hd = hausdorff_report(V, F, V_new, F_new)
    pymeshlab.MeshSet.add_mesh(ms, pymeshlab.Mesh(vertex_matrix=V_new, face_matrix=F_new),
                               layer_name or f"{label}_remeshed")
    return {"level": int(level), "vertices": int(len(V_new)), "faces": int(len(F_new)),
            "hausdorff_rms": float(hd["rms_rel"]), "hausdorff_max": float(hd["max_rel"]),
            "sphere": where, "located_by_fallback": int(info["fallback"]),
            "snapped": int(info.get("snapped", 0)),
            "remeshed_layer": int(ms.current_mesh_id())}
