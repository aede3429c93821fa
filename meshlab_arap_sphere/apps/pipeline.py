"""Mapping one mesh file (``arap-sphere run``): load -> clean -> parametrize -> certify -> save.

A thin layer over the arrays-first core: pymeshlab reads and cleans, the core
maps, and every output (sphere mesh, cleaned mesh, texture files, plots, JSON
report) is written all or nothing (:class:`~meshlab_arap_sphere.mesh.io.OutputSet`),
so an interrupted or failed run leaves no half-written file, never an
uncertified map, and never touches a file that was there before.
"""
import os
import sys
import time
import warnings

import numpy as np

from .. import __version__
from ..core.solve.parametrize import parametrize
from ..errors import CertificationError
from ..mesh.cleaning import clean_mesh
from ..mesh.io import OutputSet, jsonable, read_mesh, save_mesh, write_json
from ..options import CleaningOptions, MappingOptions

__all__ = ["map_file"]


def _noop(_message):
    pass


def map_file(input_path, output_path, options=None, *, report_path=None, cleaned_path=None,
             uv_path=None, texture=None, plots_prefix=None, log=None, cleaning=None,
             **option_values):
    """Map the mesh in ``input_path`` onto a sphere and write ``output_path``.

    Parameters
    ----------
    input_path : str
        Any mesh format pymeshlab reads.
    output_path : str
        Sphere mesh: vertices on the sphere (centre origin, radius the optimal
        r in the input's units, or 1 with ``unit_sphere``), faces exactly those
        of the cleaned input, same vertex order.
    options : MappingOptions, optional
        As in :func:`meshlab_arap_sphere.parametrize`; keywords
        (``option_values``) replace single fields.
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
    cleaning : CleaningOptions, optional
        How far cleaning may go (default: :class:`~meshlab_arap_sphere.options.CleaningOptions`).

    Returns
    -------
    dict
        The report.

    Raises
    ------
    ArapSphereError
        Unreadable or invalid input (nothing is written), or
        CertificationError (only the report is written; the exception's
        ``report`` attribute holds it too, as written).
    """
    options = MappingOptions.merged(options, **option_values)
    log = log or _noop
    t_total = time.perf_counter()
    timings = {}
    report = {"version": __version__, "input": {"path": os.path.abspath(input_path)},
              "output": os.path.abspath(output_path),
              "cleaned_output": os.path.abspath(cleaned_path) if cleaned_path else None,
              "options": options.as_dict(),
              "cleaning_options": (cleaning or CleaningOptions()).as_dict(),
              "platform": {"python": sys.version.split()[0]}}

    t = time.perf_counter()
    V_in, F_in, triangulated = _load(input_path, report)
    timings["load"] = time.perf_counter() - t
    log(f"loaded {input_path}: {len(V_in)} vertices, {len(F_in)} faces ({timings['load']:.2f} s)")

    t = time.perf_counter()
    V, F, cleaned = clean_mesh(V_in, F_in, cleaning)
    timings["clean"] = time.perf_counter() - t
    report["cleaning"] = cleaned.as_dict()
    for step in cleaned.steps:
        log(f"cleaning: {step['step']}: {step['detail']}")

    try:
        sphere = parametrize(V, F, options, log=log, assume_valid=True)
    except CertificationError as exc:
        report["certificate"] = {"certified": False, "reasons": [str(exc)]}
        timings["total"] = time.perf_counter() - t_total
        report["timings"] = timings
        exc.report = report
        if report_path:
            write_json(report_path, report)
        raise
    timings.update(sphere.timings)
    changed = cleaned.changed or sphere.reoriented or not np.array_equal(sphere.F, F_in)
    report.update(_sphere_report(sphere, cleaned, changed))
    if triangulated:
        report["warnings"] = [triangulated] + report["warnings"]
    moved = _vertices_changed(V_in, V)
    if moved and not cleaned_path:
        message = (f"cleaning changed the vertices ({moved}): OUTPUT's vertices follow the cleaned "
                   "mesh, not the input's; pass --cleaned CLEANED.ply to write that mesh")
        warnings.warn(message, stacklevel=2)
        report["warnings"] = report["warnings"] + [message]

    t = time.perf_counter()
    with OutputSet() as out:
        _stage_meshes(out, sphere, V, output_path, cleaned_path, uv_path, texture, plots_prefix)
        timings["save"] = time.perf_counter() - t
        timings["total"] = time.perf_counter() - t_total
        report["timings"] = timings
        if report_path:
            write_json(out.stage(report_path), report)
    log(f"wrote {output_path} ({timings['total']:.2f} s in all)")
    return jsonable(report)


def _load(input_path, report):
    """(V, F, the triangulation warning or '') of the input; its counts go into ``report``."""
    loaded = read_mesh(input_path)
    report["input"].update(vertices=int(len(loaded.V)), faces=int(len(loaded.F)),
                           triangulated_polygons=loaded.polygons)
    triangulated = loaded.triangulation_note(os.path.basename(input_path))
    if triangulated:
        warnings.warn(triangulated, stacklevel=3)
    return loaded.V, loaded.F, triangulated


def _stage_meshes(out, sphere, V, output_path, cleaned_path, uv_path, texture, plots_prefix):
    """Write the sphere and the optional cleaned mesh, texture files and plots into ``out``."""
    save_mesh(out.stage(output_path), sphere.U, sphere.F)
    if cleaned_path:
        save_mesh(out.stage(cleaned_path), V, sphere.F)
    if uv_path:
        from ..mesh.uvfile import write_uv_obj
        write_uv_obj(out.stage(uv_path), V, sphere.F, sphere.U, texture=texture)
    if plots_prefix:
        from . import render
        render.write_plots(out.stage(plots_prefix), V, sphere.F, sphere.U, sphere.history["energy"])


def _sphere_report(sphere, cleaned, changed):
    """The report's entries about the map."""
    return dict(
        vertices=int(len(sphere.U)), faces=int(len(sphere.F)),
        mesh_changed_by_cleaning=bool(changed),
        reoriented=sphere.reoriented or any(step["step"] == "reorient" for step in cleaned.steps),
        init=sphere.init, radius=sphere.radius,
        optimal_radius=sphere.optimal_radius, iterations=sphere.iterations,
        energy_history=sphere.history["energy"],
        total_energy_history=sphere.history["total_energy"],
        radius_history=sphere.history["radius"], repair=sphere.repair,
        polish=sphere.polish, polish_history=sphere.history["polish"], frame=sphere.frame,
        warnings=sphere.warnings, mesh_facts=cleaned.facts,
        certificate=sphere.certificate,
        metrics={k: v for k, v in sphere.metrics.items() if k not in sphere.certificate},
    )


def _vertices_changed(V_in, V):
    """'2903 -> 2904 vertices', '12 of 945 vertices moved', or '' when V is V_in."""
    if len(V_in) != len(V):
        return f"{len(V_in)} -> {len(V)} vertices"
    moved = int(np.sum(np.any(V_in != V, axis=1)))
    return f"{moved} of {len(V)} vertices moved or reordered" if moved else ""
