"""Mapping every mesh in a folder tree (``arap-sphere batch``): the orchestration.

* INDIR is walked recursively (:mod:`.scan`); OUTDIR mirrors the tree:
  ``<stem>.sphere.ply``, ``<stem>.report.json`` and ``<stem>.cleaned.ply``
  (only when cleaning changed the mesh), with ``--thumbnails`` also
  ``<stem>.thumb.png``.
* Meshes are mapped in warm worker processes (:mod:`.jobs`, :mod:`.warm`,
  :mod:`.worker`) that pay their imports once; a segfault, a timeout (by
  default :func:`.limits.default_timeout`) or an out-of-memory kills only the
  worker mapping that input, which fails, and the batch goes on with a fresh
  worker; the jobs run on a local pool or on Dask (:mod:`.executors`).
* Status per input: ``ok``, ``rejected`` (not a closed genus-0 mesh, or
  unreadable: an expected outcome), ``failed`` (not certified, crash,
  timeout, out of memory, internal error).
* OUTDIR is locked for the whole batch (:mod:`.lock`); ``--resume`` skips an
  input whose report, outputs and options are unchanged (:mod:`.summary`).
"""
from __future__ import annotations

import dataclasses
import os
import time

from ... import __version__
from ...errors import BatchError, MissingDependencyError
from ...options import CleaningOptions, MappingOptions
from ...presets import resolve_script
from .executors import run_dask, run_local
from .files import (OUTDIR_MARKER, SUMMARY_CSV, inside, mark_outdir, one_line, remove_leftover_temps,
                    sha256)
from .limits import default_rule, default_timeout
from .lock import OutdirLock
from .progress import Progress
from .scan import MESH_EXTENSIONS, check_job_paths, plan_jobs, scan_inputs
from .summary import load_valid_report, read_report, row_from_report, write_summary

__all__ = ["BatchSettings", "BatchOutcome", "run_batch"]


@dataclasses.dataclass
class BatchSettings:
    """Everything one batch needs (the command line's arguments, parsed).

    ``options`` and ``cleaning`` hold the mapping and cleaning options given
    explicitly (fields of :class:`~meshlab_arap_sphere.options.MappingOptions`
    and :class:`~meshlab_arap_sphere.options.CleaningOptions`); the others
    take their defaults.  ``script`` maps every mesh with a filter-script file
    instead, which sets the mapping options itself.
    """

    indir: str
    outdir: str
    jobs: int = 1
    patterns: list | None = None
    resume: bool = False
    timeout: float | None = None
    max_memory_mb: int | None = None
    strict: bool = False
    thumbnails: bool = False
    script: str | None = None
    dask: str | None = None
    dask_local: int | None = None
    verbose: bool = False
    progress: bool = False
    options: dict = dataclasses.field(default_factory=dict)
    cleaning: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class BatchOutcome:
    """Counts of a finished batch; ``bad`` is what makes the exit status non-zero."""

    total: int
    counts: dict
    resumed: int
    skipped: int
    seconds: float
    summary: str
    bad: int


def check_settings(settings):
    """Refuse, before any work, a batch that cannot run; raise BatchError."""
    indir, outdir = settings.indir, settings.outdir
    if not os.path.isdir(indir):
        raise BatchError(f"INDIR {indir}: " + ("not a folder" if os.path.exists(indir)
                                                 else "no such folder"))
    if os.path.exists(outdir) and not os.path.isdir(outdir):
        raise BatchError(f"OUTDIR {outdir} exists and is not a folder")
    if os.path.realpath(indir) == os.path.realpath(outdir):
        raise BatchError("OUTDIR must differ from INDIR (inputs are never written to)")
    if inside(os.path.realpath(indir), os.path.realpath(outdir)):
        raise BatchError(f"INDIR {indir} is inside OUTDIR {outdir}; choose an OUTDIR outside it")
    if inside(os.path.realpath(outdir), os.path.realpath(indir)):
        raise BatchError(f"OUTDIR {outdir} is inside INDIR {indir}: the next batch of INDIR would "
                         "take the outputs for inputs; choose an OUTDIR outside it")
    if os.path.exists(os.path.join(indir, OUTDIR_MARKER)):
        raise BatchError(f"INDIR {indir} is the OUTDIR of an earlier batch (it holds "
                         f"{OUTDIR_MARKER}): its files are outputs, not inputs")
    _check_creatable(outdir)
    if settings.script:
        _script_setup(settings)
    if settings.dask or settings.dask_local:
        import importlib.util
        if importlib.util.find_spec("distributed") is None:
            raise BatchError("--dask/--dask-local need dask.distributed: pip install '.[dask]'")
    if settings.thumbnails:
        from ..render import require_matplotlib
        try:
            require_matplotlib()
        except MissingDependencyError as exc:
            raise BatchError(f"--thumbnails: {exc}") from None


def _check_creatable(outdir):
    """OUTDIR exists and is writable, or its nearest existing parent is; else BatchError."""
    folder = os.path.abspath(outdir)
    while not os.path.exists(folder):
        folder = os.path.dirname(folder)
    if not os.path.isdir(folder) or not os.access(folder, os.W_OK | os.X_OK):
        raise BatchError(f"cannot create or write OUTDIR {outdir}: {folder} is not a writable folder")


def _script_setup(settings):
    """(script path, record for resume) of ``--script``; refuse mapping options beside it."""
    script = os.path.abspath(resolve_script(settings.script))
    if not os.path.isfile(script):
        raise BatchError(f"--script {settings.script}: no such file")
    given = sorted(settings.options) + sorted(settings.cleaning)
    if given:
        raise BatchError(f"--script: the script sets the mapping and cleaning options; "
                         f"{', '.join('--' + k.replace('_', '-') for k in given)} "
                         "cannot be combined with it")
    return script, {"path": script, "sha256": sha256(script), "options": {}}


def _plan(settings, outdir, resolved, script_record, log):
    """(jobs, rows of inputs already decided, inputs still to map, skipped paths)."""
    inputs, skipped = scan_inputs(settings.indir, outdir, settings.patterns)
    for s in skipped:
        log(f"skipped {s['path']}: {s['reason']}")
    if not inputs:
        raise BatchError(f"no mesh files below {settings.indir}"
                         + (f" match {' '.join(settings.patterns)}" if settings.patterns else
                            f" (looked for {' '.join(MESH_EXTENSIONS)})"))
    jobs = plan_jobs(inputs, outdir)
    rows, todo = {}, []
    for job in jobs:
        try:
            check_job_paths(job, outdir)
        except BatchError as exc:
            rows[job.rel] = row_from_report(job.rel, "failed", one_line(exc), None, None)
            continue
        if settings.resume:
            report = load_valid_report(job, resolved, script_record, settings.thumbnails)
            if report is not None:
                row = row_from_report(job.rel, "ok", "", (report.get("timings") or {}).get("total"),
                                      report)
                row["resumed"] = True
                rows[job.rel] = row
                continue
        todo.append(job)
    return jobs, rows, todo, skipped


def _specs(settings, todo, options, resolved, script, script_record):
    """One JSON-able spec per job, longest input first (a shorter makespan)."""
    workers = settings.dask_local or (None if settings.dask else settings.jobs)
    threads = max(1, (os.cpu_count() or 1) // workers) if workers else 1
    specs = []
    for job in sorted(todo, key=lambda j: (-j.size, j.rel)):
        spec = dataclasses.asdict(job)
        timeout, rule = settings.timeout, None
        if timeout is None:
            timeout = default_timeout(job.size)
            rule = f"{default_rule()}: {timeout:.0f} s for {job.size / 1e6:.2f} MB"
        spec.update(options=options, resolved_options=resolved, script=script,
                    script_record=script_record, timeout=timeout, timeout_rule=rule,
                    max_memory_mb=settings.max_memory_mb, verbose=settings.verbose,
                    threads=threads, thumbnails=settings.thumbnails)
        specs.append(spec)
    return specs


def run_batch(settings, log=None):
    """Map every input of ``settings.indir`` into ``settings.outdir``.

    Returns
    -------
    BatchOutcome

    Raises
    ------
    BatchError
        INDIR missing, OUTDIR unusable or locked, no inputs found, --script or
        --dask unavailable.
    ValueError
        A mapping option outside its limits.
    """
    log = log or (lambda _message: None)
    check_settings(settings)
    options = dict(settings.options)
    resolved = MappingOptions(**options).as_dict()
    cleaning = CleaningOptions(**settings.cleaning).as_dict()
    if cleaning != CleaningOptions().as_dict():        # recorded for --resume only when changed
        resolved["cleaning"] = cleaning
    script = script_record = None
    if settings.script:
        script, script_record = _script_setup(settings)
        resolved = None                              # the preset decides
    try:
        os.makedirs(settings.outdir, exist_ok=True)
    except OSError as exc:
        raise BatchError(f"cannot create OUTDIR {settings.outdir}: {exc.strerror}") from None
    outdir = os.path.abspath(settings.outdir)
    t_start = time.perf_counter()
    meta = {"version": __version__, "indir": os.path.abspath(settings.indir), "outdir": outdir,
            "options": resolved, "script": script_record,
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "jobs": settings.jobs,
            "dask": settings.dask or (f"local:{settings.dask_local}" if settings.dask_local else None)}
    with OutdirLock(outdir, log):
        mark_outdir(outdir)
        n_tmp = remove_leftover_temps(outdir)
        if n_tmp:
            log(f"removed {n_tmp} temporary files left by an interrupted batch")
        jobs, rows, todo, skipped = _plan(settings, outdir, resolved, script_record, log)
        meta["skipped"] = skipped
        n_resumed = sum(1 for r in rows.values() if r.get("resumed"))
        if n_resumed:
            log(f"resume: {n_resumed} of {len(jobs)} inputs already complete")
        mapping = {} if script else dict(options, cleaning=settings.cleaning)
        specs = _specs(settings, todo, mapping, resolved, script, script_record)
        _execute(settings, specs, rows, meta, outdir, len(jobs), n_resumed, t_start, log)
    counts = _counts(rows)
    return BatchOutcome(total=len(jobs), counts=counts, resumed=n_resumed, skipped=len(skipped),
                        seconds=time.perf_counter() - t_start,
                        summary=os.path.join(outdir, SUMMARY_CSV),
                        bad=counts["failed"] + (counts["rejected"] if settings.strict else 0))


def _counts(rows):
    counts = {"ok": 0, "rejected": 0, "failed": 0}
    for row in rows.values():
        counts[row["status"]] += 1
    return counts


def _execute(settings, specs, rows, meta, outdir, total, n_resumed, t_start, log):
    """Run the specs, filling ``rows``; the summary is rewritten at most every 5 s and at the end."""
    progress = Progress(len(specs), sum(s["size"] for s in specs), enabled=settings.progress)
    last_write = [time.perf_counter()]

    def flush_summary(complete):
        write_summary(outdir, list(rows.values()),
                      dict(meta, complete=complete, counts=_counts(rows), total=total,
                           resumed=n_resumed, elapsed=round(time.perf_counter() - t_start, 3)))

    def on_done(spec, result):
        report = read_report(result.get("report"))
        row = row_from_report(spec["rel"], result["status"], result.get("reason", ""),
                              result.get("seconds"), report)
        row["resumed"] = False
        if result["status"] == "ok":
            row["sphere"] = os.path.relpath(spec["sphere"], outdir)
            if report and report.get("cleaned_output"):
                row["cleaned"] = os.path.relpath(spec["cleaned"], outdir)
        rows[spec["rel"]] = row
        progress.update(result["status"], spec["size"])
        log(f"{spec['rel']}: {result['status']}"
            + (f" ({result['reason']})" if result.get("reason") else "")
            + (f", {result['seconds']:.1f} s" if result.get("seconds") is not None else ""))
        if settings.verbose and result.get("log"):
            log(result["log"])
        if time.perf_counter() - last_write[0] > 5.0:   # partial summary for long batches
            flush_summary(False)
            last_write[0] = time.perf_counter()

    try:
        if specs:
            if settings.dask or settings.dask_local:
                run_dask(specs, settings.dask, settings.dask_local, on_done, progress.refresh, log)
            else:
                run_local(specs, settings.jobs, on_done, progress.refresh)
    finally:
        progress.close()
        flush_summary(len(rows) == total)
