"""File pipeline: load -> clean -> parametrize -> certify -> save.

A thin layer over the arrays-first core: pymeshlab reads and cleans, the core
maps, and every output (sphere mesh, cleaned mesh, JSON report) is written to
a temporary name and renamed, so an interrupted or failed run leaves no
half-written file and never an uncertified map.
"""
import json
import os
import platform
import time

import numpy as np

from . import __version__
from .api import DEFAULT_MAX_ITERATIONS, DEFAULT_TOLERANCE, parametrize
from .cleaning import clean_mesh
from .errors import ArapSphereError, CertificationError
from .meshio import atomic_write_text, load_mesh, save_mesh
from .polish import DEFAULT_ANGLE_WEIGHT, DEFAULT_AREA_WEIGHT


def _noop(_message):
    pass


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def map_file(input_path, output_path, *, init="auto", report_path=None, cleaned_path=None,
             unit_sphere=False, max_iterations=DEFAULT_MAX_ITERATIONS,
             tolerance=DEFAULT_TOLERANCE, mode="certified", similarity=0.0, uv_path=None,
             texture=None, plots_prefix=None, log=None, hierarchy="auto", polish=True,
             polish_angle_weight=DEFAULT_ANGLE_WEIGHT, polish_area_weight=DEFAULT_AREA_WEIGHT):
    """Map the mesh in ``input_path`` onto a sphere and write ``output_path``.

    Parameters
    ----------
    input_path : str
        Any mesh format pymeshlab reads.
    output_path : str
        Sphere mesh: vertices on the sphere (centre origin, radius the optimal
        r in the input's units, or 1 with ``unit_sphere``), faces exactly those
        of the cleaned input, same vertex order.
    init, unit_sphere, max_iterations, tolerance, mode, similarity, hierarchy, polish,
    polish_angle_weight, polish_area_weight
        As in :func:`meshlab_arap_sphere.parametrize`.
    report_path : str, optional
        JSON report (input facts, cleaning steps, init, radius, iterations,
        energy history, timings, metrics, certificate).  Written also when the
        map cannot be certified (then OUTPUT is not written).
    cleaned_path : str, optional
        The cleaned mesh that OUTPUT corresponds to.
    uv_path : str, optional
        An .obj of the cleaned mesh with longitude/latitude wedge texture
        coordinates of the map; ``texture='checker'`` adds a checkerboard PNG
        and its material.
    plots_prefix : str, optional
        Write ``<prefix>.energy.png`` and ``<prefix>.distortion.png``.
    log : callable(str), optional

    Returns
    -------
    dict
        The report.

    Raises
    ------
    ArapSphereError
        Unreadable or invalid input (nothing is written), or
        CertificationError (only the report is written).
    """
    log = log or _noop
    t_total = time.perf_counter()
    timings = {}
    report = {"version": __version__, "input": {"path": os.path.abspath(input_path)},
              "output": os.path.abspath(output_path),
              "cleaned_output": os.path.abspath(cleaned_path) if cleaned_path else None,
              "options": {"init": init, "mode": mode, "unit_sphere": bool(unit_sphere),
                          "max_iterations": int(max_iterations), "tolerance": float(tolerance),
                          "similarity": float(similarity), "hierarchy": hierarchy,
                          "polish": bool(polish),
                          "polish_angle_weight": float(polish_angle_weight),
                          "polish_area_weight": float(polish_area_weight)},
              "platform": {"python": platform.python_version()}}

    t = time.perf_counter()
    V_in, F_in = load_mesh(input_path)
    timings["load"] = time.perf_counter() - t
    report["input"].update(vertices=int(len(V_in)), faces=int(len(F_in)))
    log(f"loaded {input_path}: {len(V_in)} vertices, {len(F_in)} faces ({timings['load']:.2f} s)")

    t = time.perf_counter()
    V, F, cleaning = clean_mesh(V_in, F_in)
    timings["clean"] = time.perf_counter() - t
    report["cleaning"] = cleaning.as_dict()
    for step in cleaning.steps:
        log(f"cleaning: {step['step']}: {step['detail']}")

    try:
        sphere = parametrize(V, F, init=init, mode=mode, max_iterations=max_iterations,
                             tolerance=tolerance, unit_sphere=unit_sphere,
                             similarity=similarity, log=log, assume_valid=True,
                             hierarchy=hierarchy, polish=polish,
                             polish_angle_weight=polish_angle_weight,
                             polish_area_weight=polish_area_weight)
    except CertificationError as exc:
        report["certificate"] = {"certified": False, "reasons": [str(exc)]}
        timings["total"] = time.perf_counter() - t_total
        report["timings"] = timings
        if report_path:
            atomic_write_text(report_path, json.dumps(_jsonable(report), indent=1))
        raise
    timings.update(sphere.timings)
    changed = cleaning.changed or sphere.reoriented or not np.array_equal(sphere.F, F_in)
    report.update(
        vertices=int(len(sphere.U)), faces=int(len(sphere.F)),
        mesh_changed_by_cleaning=bool(changed),
        reoriented=sphere.reoriented or any(step["step"] == "reorient" for step in cleaning.steps),
        init=sphere.init, radius=sphere.radius,
        optimal_radius=sphere.optimal_radius, iterations=sphere.iterations,
        energy_history=sphere.history["energy"],
        total_energy_history=sphere.history["total_energy"],
        radius_history=sphere.history["radius"], repair=sphere.repair,
        polish=sphere.polish, polish_history=sphere.history["polish"],
        warnings=sphere.warnings, mesh_facts=cleaning.facts,
        certificate=sphere.certificate,
        metrics={k: v for k, v in sphere.metrics.items() if k not in sphere.certificate},
    )
    if changed and not cleaned_path:
        log("warning: cleaning changed the mesh; OUTPUT's vertices follow the cleaned mesh "
            "(pass --cleaned to write it)")

    t = time.perf_counter()
    written = []
    try:
        save_mesh(output_path, sphere.U, sphere.F)
        written.append(output_path)
        if cleaned_path:
            save_mesh(cleaned_path, V, sphere.F)
            written.append(cleaned_path)
        if uv_path:
            from .texture import write_uv_obj
            written.extend(write_uv_obj(uv_path, V, sphere.F, sphere.U, texture=texture,
                                        return_info=True)["files"])
        if plots_prefix:
            from .render import write_plots
            written.extend(write_plots(plots_prefix, V, sphere.F, sphere.U,
                                       sphere.history["energy"]))
        timings["save"] = time.perf_counter() - t
        timings["total"] = time.perf_counter() - t_total
        report["timings"] = timings
        if report_path:
            atomic_write_text(report_path, json.dumps(_jsonable(report), indent=1))
    except BaseException:
        for path in written:                   # all or nothing
            try:
                os.remove(path)
            except OSError:
                pass
        raise
    log(f"wrote {output_path} ({timings['total']:.2f} s in all)")
    return _jsonable(report)


__all__ = ["map_file", "ArapSphereError"]
