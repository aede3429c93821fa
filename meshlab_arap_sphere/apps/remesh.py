"""Remeshing a mesh file through its sphere map (``arap-sphere remesh``).

Load and clean the input, map it (or reuse a sphere written earlier), pull an
icosphere back through the map (:mod:`meshlab_arap_sphere.core.products.resample`)
and write the result with its two-sided Hausdorff distance to the input.
"""
from __future__ import annotations

import os
import time


from ..core.geometry.metrics import certify, map_report
from ..core.solve.parametrize import parametrize
from ..core.products.resample import resample_through_sphere
from ..core.geometry.validation import check_mesh
from ..errors import CertificationError, SphereMismatchError
from ..mesh.cleaning import clean_mesh
from ..mesh.hausdorff import hausdorff_report
from ..mesh.io import load_mesh, load_sphere_for, save_mesh, write_json
from ..options import ICOSPHERE_DEFAULT_LEVEL, REMESH_OBJECTIVE, REMESH_SNAP

__all__ = ["remesh_file"]


#: the map's measures a remesh report carries
MAP_MEASURES = ("D_rigidity", "D_angle", "D_area", "stretch_L2", "stretch_Linf", "collapse_share",
                "area_ratio_min")


def _the_map(V, F, U, F_map, sphere_path, objective, log):
    """(U, F_map, measures): the given sphere, checked, or a map made with ``objective``."""
    if sphere_path is not None:
        if U is None:
            U, F_map = load_sphere_for(V, F, sphere_path)
        cert = certify(U, F_map, radius_tol=1e-6)
        if not cert.certified:
            raise CertificationError(
                f"{os.path.basename(sphere_path)} is not a certified sphere map: "
                + "; ".join(cert.reasons))
        return U, F_map, map_report(V, F_map, U, cert)
    sphere = parametrize(V, F, log=log, objective=objective)
    return sphere.U, sphere.F, sphere.metrics


def remesh_file(input_path, output_path, *, level=ICOSPHERE_DEFAULT_LEVEL, sphere_path=None,
                report_path=None, log=None, objective=REMESH_OBJECTIVE,
                snap=REMESH_SNAP):
    """Load, clean, map (or reuse ``sphere_path``), remesh and write ``output_path``.

    Parameters
    ----------
    input_path, output_path : str
    level : int
        Icosphere level (``10 * 4**level + 2`` output vertices).
    sphere_path : str, optional
        A sphere mesh written earlier (``arap-sphere run``) for this input:
        same vertex count and faces as the cleaned input, same vertex order.
        It must certify (bijective); otherwise :func:`parametrize` is run.
    report_path : str, optional
        JSON report (Hausdorff distances, sizes, the map's measures and the
        objective that made it, timings).
    log : callable(str), optional
    objective : str
        The polish objective of the map computed when ``sphere_path`` is not
        given (:class:`~meshlab_arap_sphere.options.MappingOptions`): 'sampling'
        by default, which samples every part of the surface.
    snap : bool
        Snap the samples nearest to the surface vertices the remesh would
        miss most onto them (tips, corners, bumps; see
        :func:`~meshlab_arap_sphere.core.products.resample.resample_through_sphere`).

    Returns
    -------
    dict
        The report.

    Raises
    ------
    MeshInputError, InvalidMeshError
        Unreadable or invalid input; ``SphereMismatchError`` for a sphere
        that does not belong to the input.
    CertificationError
        The given sphere is not a certified map.
    """

    log = log or (lambda _m: None)
    timings = {}
    t0 = time.perf_counter()
    V, F = load_mesh(input_path)
    U = F_map = None
    if sphere_path is not None:
        try:        # an input that already matches the sphere (e.g. run --cleaned) needs no cleaning
            U, F_map = load_sphere_for(V, F, sphere_path)
        except SphereMismatchError:
            U = None
    if U is None:
        V, F, _cleaning = clean_mesh(V, F)
    timings["load_clean"] = time.perf_counter() - t0
    log(f"loaded{' and cleaned' if U is None else ''} {input_path}: {len(V)} vertices "
        f"({timings['load_clean']:.2f} s)")

    t = time.perf_counter()
    U, F_map, measures = _the_map(V, F, U, F_map, sphere_path, objective, log)
    stage = "sphere_load" if sphere_path is not None else "parametrize"
    timings[stage] = time.perf_counter() - t
    log(f"{'reusing the sphere ' + sphere_path if sphere_path else 'computed the sphere map'} "
        f"({timings[stage]:.2f} s)")

    t = time.perf_counter()
    V_new, F_new, info = resample_through_sphere(V, F_map, U, level, return_info=True,
                                                 snap=snap)
    timings["resample"] = time.perf_counter() - t
    log(f"icosphere level {level}: {len(V_new)} vertices located ({info['fallback']} by the "
        f"exact fallback; {info.get('snapped', 0)} snapped onto the surface's features; "
        f"{timings['resample']:.2f} s)")

    t = time.perf_counter()
    facts = check_mesh(V_new, F_new)
    timings["validate"] = time.perf_counter() - t
    t = time.perf_counter()
    hd = hausdorff_report(V, F_map, V_new, F_new)
    timings["hausdorff"] = time.perf_counter() - t
    t = time.perf_counter()
    save_mesh(output_path, V_new, F_new)
    timings["save"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t0
    report = {
        "input": os.path.abspath(input_path), "output": os.path.abspath(output_path),
        "sphere": os.path.abspath(sphere_path) if sphere_path else None,
        "level": int(level), "input_vertices": int(len(V)), "input_faces": int(len(F)),
        "vertices": int(len(V_new)), "faces": int(len(F_new)),
        "genus": int(getattr(facts, "genus", 0)),
        "objective": None if sphere_path else objective,
        "map": {key: measures[key] for key in MAP_MEASURES},
        "location": info, "hausdorff": hd, "timings": timings,
    }
    if report_path:
        write_json(report_path, report)
    return report
