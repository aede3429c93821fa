"""A folder of meshes in correspondence (``arap-sphere collection INDIR -o OUTDIR``).

1. every mesh of INDIR is mapped by the batch (:mod:`.batch.runner`, warm
   workers or Dask, resumable) into ``OUTDIR/maps`` with the sampling
   objective;
2. the spheres are aligned (:func:`~meshlab_arap_sphere.core.products.procrustes.generalized_procrustes`):
   to the remesh of a given template, or to the collection's mean;
3. the outputs are written all or nothing (:class:`~meshlab_arap_sphere.mesh.io.OutputSet`):
   one remesh per mesh (one icosphere connectivity), the mean shape, the
   correspondence array, the principal modes, the harmonic coefficients and
   ``collection.json``; the outputs of an earlier run are replaced, never
   half-written (see docs/collection.md).

The alignment stage is recomputed on every run from the maps, so a run
killed anywhere resumes (``resume``) with the maps already made.
"""
from __future__ import annotations

import dataclasses
import json
import os
import time

import numpy as np

from .. import __version__
from ..errors import ArapSphereError, BatchError, MissingDependencyError, PathError
from ..options import ICOSPHERE_MAX_LEVEL, REMESH_OBJECTIVE, CleaningOptions
from .batch.files import inside, mark_outdir
from .batch.lock import OutdirLock
from .batch.runner import BatchSettings, check_settings, run_batch
from .batch.scan import plan_jobs, scan_inputs

from .collection_settings import (ALIGNMENTS, MAPS, REGISTRATIONS, REMESHES, SUMMARY, TEMPLATE,
                                  THUMBS, CollectionSettings)

__all__ = ["CollectionSettings", "check_collection", "run_collection"]

def _batch_settings(settings):
    return BatchSettings(
        indir=settings.indir, outdir=os.path.join(settings.outdir, MAPS), jobs=settings.jobs,
        patterns=settings.patterns, resume=settings.resume, timeout=settings.timeout,
        max_memory_mb=settings.max_memory_mb, dask=settings.dask, dask_local=settings.dask_local,
        verbose=settings.verbose, progress=settings.progress,
        options=dict({"objective": REMESH_OBJECTIVE}, **settings.options),
        cleaning=dict(settings.cleaning))


def check_collection(settings):
    """Refuse, before any work, a collection that cannot run; raise an ArapSphereError."""
    if settings.alignment not in ALIGNMENTS:
        raise BatchError(f"alignment must be one of {', '.join(ALIGNMENTS)}, "
                         f"got {settings.alignment!r}")
    if settings.registration not in REGISTRATIONS:
        raise BatchError(f"registration must be one of {', '.join(REGISTRATIONS)}, "
                         f"got {settings.registration!r}")
    if not 0 <= settings.level <= ICOSPHERE_MAX_LEVEL:
        raise BatchError(f"--level must be in 0..{ICOSPHERE_MAX_LEVEL}, got {settings.level}")
    samples = 10 * 4 ** settings.level + 2
    if settings.degree < 0 or (settings.degree + 1) ** 2 >= samples:
        raise BatchError(f"--degree {settings.degree} needs {(settings.degree + 1) ** 2} "
                         f"coefficients per coordinate; level {settings.level} has {samples} "
                         f"samples (at most degree {int(np.sqrt(samples - 1)) - 1})")
    indir, outdir = os.path.realpath(settings.indir), os.path.realpath(settings.outdir)
    if os.path.isdir(indir) and inside(outdir, indir):
        raise BatchError(f"OUTDIR {settings.outdir} is inside INDIR {settings.indir}: a later "
                         "scan of INDIR would take the outputs for inputs; choose one outside it")
    check_settings(_batch_settings(settings))
    if os.path.exists(settings.outdir) and inside(os.path.realpath(settings.indir),
                                                  os.path.realpath(settings.outdir)):
        raise BatchError(f"INDIR {settings.indir} is inside OUTDIR {settings.outdir}")
    if settings.template is not None:
        if not os.path.isfile(settings.template):
            raise PathError(f"template {settings.template}: " + (
                "not a file" if os.path.exists(settings.template) else "no such file"))
    if settings.thumbnails:
        from .render import require_matplotlib
        try:
            require_matplotlib()
        except MissingDependencyError as exc:
            raise BatchError(f"--thumbnails: {exc}") from None
    scanned, _ = scan_inputs(settings.indir, os.path.join(settings.outdir, MAPS), settings.patterns)
    if not scanned:
        raise BatchError(f"no mesh files below {settings.indir}")


def _stat_record(path):
    st = os.stat(path)
    return {"path": os.path.abspath(path), "size": st.st_size, "mtime_ns": st.st_mtime_ns}


def _template_map(settings, options, cleaning, log):
    """(V, F, U) of the template, mapped once into OUTDIR/template (reused while it and the
    options are unchanged); raises the mapping's own errors for a bad template."""
    from ..mesh.io import write_json
    from .pipeline import map_file
    from .render import load_mesh_and_sphere

    folder = os.path.join(settings.outdir, TEMPLATE)
    os.makedirs(folder, exist_ok=True)
    sphere = os.path.join(folder, "template.sphere.ply")
    cleaned = os.path.join(folder, "template.cleaned.ply")
    record_path = os.path.join(folder, "template.json")
    record = {"input": _stat_record(settings.template), "options": options, "cleaning": cleaning}
    try:
        with open(record_path, encoding="utf-8") as fh:
            fresh = json.load(fh) == record and os.path.isfile(sphere)
    except (OSError, ValueError):
        fresh = False
    if not fresh:
        t = time.perf_counter()
        for path in (record_path, cleaned):
            if os.path.exists(path):
                os.remove(path)
        try:
            map_file(settings.template, sphere, cleaned_path=cleaned, log=log,
                     cleaning=CleaningOptions(**cleaning), **options)
        except ArapSphereError as exc:
            message = str(exc)
            named = os.path.basename(settings.template) in message
            raise type(exc)(f"template{'' if named else ' ' + settings.template}: {message}") from None
        log(f"mapped the template {settings.template} ({time.perf_counter() - t:.1f} s)")
        write_json(record_path, record)
    source = cleaned if os.path.isfile(cleaned) else settings.template
    return load_mesh_and_sphere(source, sphere)


def _load_maps(settings, log):
    """(names, [(V, F, U)], excluded rows) of the inputs the batch mapped."""
    from .render import load_mesh_and_sphere

    maps_dir = os.path.abspath(os.path.join(settings.outdir, MAPS))
    with open(os.path.join(maps_dir, "summary.json"), encoding="utf-8") as fh:
        rows = {row["path"]: row for row in json.load(fh)["inputs"]}
    inputs, _ = scan_inputs(settings.indir, maps_dir, settings.patterns)
    names, maps, excluded = [], [], []
    for job in plan_jobs(inputs, maps_dir):
        row = rows.get(job.rel)
        if row is None or row["status"] != "ok":
            excluded.append({"path": job.rel, "status": row["status"] if row else "missing",
                             "reason": row["reason"] if row else "not mapped"})
            continue
        with open(job.report, encoding="utf-8") as fh:
            cleaned = json.load(fh).get("cleaned_output")
        maps.append(load_mesh_and_sphere(cleaned or job.input, job.sphere))
        names.append(job.rel)
    log(f"{len(maps)} maps loaded, {len(excluded)} inputs left out")
    return names, maps, excluded


def _harmonics(correspondence, degree, level):
    """Coefficients ((k, (L+1)^2, 3)) and RMS residual per degree ((k, L+1)) of the aligned
    remeshes as functions of the icosphere direction: one basis and one weighted least-squares
    fit per degree for all of them (as :func:`~..core.products.harmonics.fit_harmonics`)."""
    from ..core.products.alignment import icosphere_weights
    from ..core.products.harmonics import real_harmonics

    S, _, w = icosphere_weights(level)
    k, n, _ = correspondence.shape
    values = correspondence.transpose(1, 0, 2).reshape(n, 3 * k)     # (n, 3k): x y z per mesh
    basis = real_harmonics(S, degree)
    weighted = basis * w[:, None]
    normal, rhs = weighted.T @ basis, weighted.T @ values
    residuals = np.empty((k, degree + 1))
    solution = None
    for l in range(degree + 1):
        count = (l + 1) ** 2
        solution = np.linalg.solve(normal[:count, :count], rhs[:count])
        error = (values - basis[:, :count] @ solution).reshape(n, k, 3)
        residuals[:, l] = np.sqrt(w @ np.einsum("nkd,nkd->nk", error, error))
    return solution.reshape(-1, k, 3).transpose(1, 0, 2), residuals


def _remesh_paths(settings, names):
    """{input: its remesh's path}: INDIR's tree below OUTDIR/remeshes, named as the batch names
    the spheres (the stem, or the whole name when two inputs of one folder share a stem)."""
    jobs = plan_jobs([(name, name, 0) for name in names], os.path.join(settings.outdir, REMESHES))
    return {job.rel: job.sphere[:-len(".sphere.ply")] + ".remesh.ply" for job in jobs}


def _mesh_entries(names, result, residual_h, sizes, settings):
    entries, paths = [], _remesh_paths(settings, names)
    for j, name in enumerate(names):
        t = result["transforms"][j]
        entries.append({
            "path": name, "remesh": os.path.relpath(paths[name], settings.outdir),
            "residual": float(result["residuals"][j]), "scale": float(t["scale"]),
            "centroid_size": sizes[j], "sphere_rotation": result["rotations"][j],
            "rotation": t["rotation"], "translation": t["translation"],
            "harmonic_residuals": residual_h[j],
            "registration": (result["registrations"][j] if result["registrations"] is not None
                             else None)})
    return entries


def _write_outputs(settings, names, result, coefficients, residuals, summary, log):
    """Every output file of the alignment stage, all or nothing."""
    from ..mesh.io import OutputSet, save_mesh, write_json

    F, paths = result["faces"], _remesh_paths(settings, names)
    with OutputSet() as out:
        for name, X in zip(names, result["remeshes"]):
            path = paths[name]
            os.makedirs(os.path.dirname(path), exist_ok=True)
            save_mesh(out.stage(path), X, F)
        save_mesh(out.stage(os.path.join(settings.outdir, "mean.ply")), result["mean"], F)
        if result["template"] is not None:
            save_mesh(out.stage(os.path.join(settings.outdir, "template.remesh.ply")),
                      result["template"], F)
        np.save(out.stage(os.path.join(settings.outdir, "correspondence.npy")),
                result["correspondence"])
        modes = result["modes"]
        np.savez(out.stage(os.path.join(settings.outdir, "modes.npz")), names=np.array(names),
                 faces=F, **modes)
        np.savez(out.stage(os.path.join(settings.outdir, "harmonics.npz")), names=np.array(names),
                 degree=settings.degree, coefficients=coefficients, residuals=residuals)
        if settings.thumbnails:
            _stage_thumbnails(out, settings, names, result)
        write_json(out.stage(os.path.join(settings.outdir, SUMMARY)), summary)
    log(f"wrote {len(names)} remeshes and the collection's files into {settings.outdir}")


def _stage_thumbnails(out, settings, names, result):
    """One picture per mesh: its aligned remesh beside the mean, coloured by the distance."""
    from .render import render_panels

    F = result["faces"]
    mean = result["mean"]
    diagonal = float(np.linalg.norm(np.ptp(mean, axis=0)))
    os.makedirs(os.path.join(settings.outdir, THUMBS), exist_ok=True)
    for name, X in zip(names, result["correspondence"]):
        distance = np.linalg.norm(X - mean, axis=1)[F].mean(axis=1) / diagonal
        path = os.path.join(settings.outdir, THUMBS, name.replace("/", "__") + ".png")
        render_panels(out.stage(path), [
            {"V": X, "F": F, "values": distance, "label": os.path.basename(name)},
            {"V": mean, "F": F, "values": np.zeros(len(F)), "label": "mean"}],
            size=(400, 200), colorbar={"vmin": 0.0, "vmax": max(float(distance.max()), 1e-12),
                                       "label": "distance / diagonal", "cmap": "viridis"})


def _remove_stale(settings, previous, names):
    """Remeshes of an earlier run whose inputs are gone (only files that run listed)."""
    keep = {os.path.relpath(p, settings.outdir) for p in _remesh_paths(settings, names).values()}
    for entry in previous.get("meshes", []):
        rel = entry.get("remesh")
        if rel and rel not in keep and not os.path.isabs(rel) and ".." not in rel.split(os.sep):
            path = os.path.join(settings.outdir, rel)
            if os.path.isfile(path):
                os.remove(path)


def _previous_summary(settings):
    try:
        with open(os.path.join(settings.outdir, SUMMARY), encoding="utf-8") as fh:
            return json.load(fh)
    except (OSError, ValueError):
        return {}


def _mean_facts(mean, F):
    from ..core.geometry.validation import check_mesh

    try:
        facts = check_mesh(mean, F)
        return {"closed": True, "genus": int(getattr(facts, "genus", 0)), "problem": None}
    except ArapSphereError as exc:
        return {"closed": False, "genus": None, "problem": " ".join(str(exc).split())}


def _align(settings, names, maps, template, log):
    from ..core.products.procrustes import generalized_procrustes

    t = time.perf_counter()
    result = generalized_procrustes(maps, template=template, scale=settings.alignment == "similarity",
                                    level=settings.level, modes=settings.modes,
                                    register=settings.registration == "nonrigid", log=log)
    seconds = time.perf_counter() - t
    log(f"aligned {len(maps)} spheres in {result['rounds']} rounds ({seconds:.1f} s); residual "
        f"median {np.median(result['residuals']):.4f} of the diagonal")
    return result, seconds


def run_collection(settings, log=None):
    """Map, align and summarise the meshes of ``settings.indir`` into ``settings.outdir``.

    Returns
    -------
    dict
        The summary written as ``collection.json``.

    Raises
    ------
    ArapSphereError
        Nothing to align (no input mapped), a bad template (its mapping's
        error), an unusable INDIR or OUTDIR (BatchError).
    """
    log = log or (lambda _m: None)
    check_collection(settings)
    os.makedirs(settings.outdir, exist_ok=True)
    timings, t0 = {}, time.perf_counter()
    batch = _batch_settings(settings)
    with OutdirLock(os.path.abspath(settings.outdir), log):
        mark_outdir(settings.outdir)
        _remove_leftover_temps(settings.outdir)
        template = None
        if settings.template is not None:
            template = _template_map(settings, batch.options, batch.cleaning, log)
        timings["template"] = time.perf_counter() - t0
        outcome = run_batch(batch, log)
        timings["maps"] = outcome.seconds
        names, maps, excluded = _load_maps(settings, log)
        if not maps:
            raise BatchError(f"none of the {outcome.total} inputs could be mapped "
                             f"({outcome.counts['rejected']} rejected, {outcome.counts['failed']} "
                             f"failed; see {os.path.join(settings.outdir, MAPS, 'summary.csv')})")
        result, timings["alignment"] = _align(settings, names, maps, template, log)
        t = time.perf_counter()
        coefficients, residuals = _harmonics(result["correspondence"], settings.degree,
                                             settings.level)
        timings["harmonics"] = time.perf_counter() - t
        timings["before_outputs"] = time.perf_counter() - t0
        summary = _summary(settings, names, result, residuals, excluded, outcome, timings)
        previous = _previous_summary(settings)
        _write_outputs(settings, names, result, coefficients, residuals, summary, log)
        _remove_stale(settings, previous, names)
    summary["timings"]["total"] = time.perf_counter() - t0
    return summary


def _remove_leftover_temps(outdir):
    """Staging folders and hidden temporary files a killed run left in OUTDIR (not in maps/,
    which the batch cleans itself)."""
    import shutil

    from ..mesh.io import STAGING_PREFIX

    for dirpath, dirnames, filenames in os.walk(outdir):
        if os.path.abspath(dirpath) == os.path.abspath(outdir) and MAPS in dirnames:
            dirnames.remove(MAPS)
        for name in [d for d in dirnames if d.startswith(STAGING_PREFIX)]:
            shutil.rmtree(os.path.join(dirpath, name), ignore_errors=True)
            dirnames.remove(name)
        for name in filenames:
            if name.startswith(".") and name.endswith(".tmp"):
                os.remove(os.path.join(dirpath, name))


def _summary(settings, names, result, residuals, excluded, outcome, timings):
    from ..core.products.alignment import icosphere_weights

    _, _, w = icosphere_weights(settings.level)
    sizes = [float(np.sqrt(w @ ((X - w @ X) ** 2).sum(1))) for X in result["remeshes"]]
    diagonal = float(np.linalg.norm(np.ptp(result["mean"], axis=0)))
    relative = residuals / diagonal
    modes = result["modes"]
    return {
        "version": __version__, "indir": os.path.abspath(settings.indir),
        "outdir": os.path.abspath(settings.outdir),
        "template": os.path.abspath(settings.template) if settings.template else None,
        "alignment": settings.alignment, "registration": settings.registration,
        "level": settings.level,
        "vertices": int(len(result["mean"])), "faces": int(len(result["faces"])),
        "degree": settings.degree, "objective": _batch_settings(settings).options["objective"],
        "inputs": outcome.total, "aligned": len(names), "excluded": excluded,
        "rounds": result["rounds"], "converged": bool(result["converged"]),
        "mean_changes": result["mean_changes"], "mean": _mean_facts(result["mean"], result["faces"]),
        "residual_median": float(np.median(result["residuals"])),
        "modes": {"variances": modes["variances"], "explained": modes["explained"]},
        "harmonic_residual_units": "fraction of the mean's bbox diagonal",
        "meshes": _mesh_entries(names, result, relative, sizes, settings),
        "timings": dict(timings),
    }
