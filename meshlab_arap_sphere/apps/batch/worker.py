"""The batch worker: a long-lived child process that maps meshes in turn.

:func:`serve` runs in ``python -c`` (see :mod:`.warm`), in its own session, so
that a crash, a time-out or an out-of-memory kills only this process and fails
only the input it was mapping.  It pays its imports once, then reads one task
(a job spec, JSON) per line on stdin and answers each with one JSON line on
the result pipe.  Its stdout and stderr (Python's and the C libraries') go
to a log file the batch reads, emptied when each task begins, so nothing else
can reach the result pipe.  Each commit writes the report last, with the hashes ``--resume`` checks.

Test hooks, for the isolation tests only: ``ARAP_SPHERE_TEST_CRASH=<substring>``
in the environment makes the worker ``SIGKILL`` itself, and
``ARAP_SPHERE_TEST_HANG=<substring>`` makes it hang, before mapping any input
whose path relative to INDIR contains the substring.
"""
from __future__ import annotations

import json
import os
import signal
import sys
import time

from ... import __version__
from ...errors import ArapSphereError, CertificationError, ThumbnailError
from ...mesh.io import write_json
from ..heap import release_heap, steady_heap
from .files import THUMB_SIZE, file_record, one_line, remove, temp_names

CRASH_HOOK_ENV = "ARAP_SPHERE_TEST_CRASH"
HANG_HOOK_ENV = "ARAP_SPHERE_TEST_HANG"
#: faces drawn per thumbnail panel before decimation.
THUMB_MAX_FACES = 8000


def _die_with_parent(parent_pid):
    """Ask Linux to SIGKILL this process when its parent thread dies (no-op elsewhere)."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)          # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if parent_pid and os.getppid() != parent_pid:           # parent already gone
        os._exit(1)


def looks_like_memory(text):
    t = text.lower()
    return "bad_alloc" in t or "memoryerror" in t or "out of memory" in t or "cannot allocate" in t


def address_space_bytes():
    """This process's address-space size (VmSize, what RLIMIT_AS limits), or None off Linux."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmSize:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def serve(config_json):
    """Child-process entry: map the tasks read from stdin one after another.

    ``config_json`` holds ``parent_pid`` and ``max_memory_mb`` (the
    address-space limit of the whole process, set before the imports).  The
    first line on the result pipe is ``{"ready": pid}``; each task's answer
    is its result dict plus ``vm_bytes``.  Returns 0 when stdin closes.
    """
    config = json.loads(config_json)
    _die_with_parent(config.get("parent_pid"))
    steady_heap()
    if config.get("max_memory_mb"):
        import resource
        limit = int(config["max_memory_mb"]) * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    results = os.fdopen(os.dup(1), "w", encoding="utf-8")
    os.dup2(2, 1)                          # fd 2 is the log file (see .warm)
    from ..pipeline import map_file  # noqa: F401  (the imports every mesh needs, paid once here)
    _send(results, {"ready": os.getpid()})
    for line in sys.stdin:
        task = json.loads(line)
        _restart_log()
        result = map_one(task)
        release_heap()                     # what this mesh freed, before the next one
        sys.stdout.flush()
        sys.stderr.flush()
        result["vm_bytes"] = address_space_bytes()
        _send(results, result)
    return 0


def _send(stream, message):
    stream.write(json.dumps(message) + "\n")
    stream.flush()


def _restart_log():
    """Empty the log file that fds 1 and 2 share, so that it holds only the next task's output."""
    sys.stdout.flush()
    sys.stderr.flush()
    os.ftruncate(2, 0)
    os.lseek(2, 0, os.SEEK_SET)          # fds 1 and 2 share the offset: one open file


def _test_hooks(rel):
    crash, hang = os.environ.get(CRASH_HOOK_ENV), os.environ.get(HANG_HOOK_ENV)
    if crash and crash in rel:
        os.kill(os.getpid(), signal.SIGKILL)
    while hang and hang in rel:
        time.sleep(60)


def map_one(spec):
    """Map one input and commit its outputs; return ``{status, reason, report}``.

    Never raises for a problem of the input: rejections, certification
    failures, out-of-memory and unexpected library errors become the status
    and its one-line reason.
    """
    _test_hooks(spec["rel"])
    verbose = spec.get("verbose", False)

    def log(message):
        if verbose:
            print(f"[{spec['rel']}] {message}", file=sys.stderr, flush=True)

    tmp_cleaned, tmp_report = temp_names(spec)
    result = {"status": "failed", "reason": "", "report": None}
    try:
        try:
            report = _run_mapping(spec, tmp_report, tmp_cleaned, log)
            _commit(spec, report, tmp_cleaned)
            result.update(status="ok", report=spec["report"])
        except ThumbnailError as exc:
            result.update(status="failed", reason=one_line(exc))
        except CertificationError as exc:
            result.update(status="failed", reason="not certified: " + one_line(exc))
            if os.path.exists(tmp_report):     # map_file writes the report of an uncertified map
                os.replace(tmp_report, spec["report"])
                result["report"] = spec["report"]
        except ArapSphereError as exc:
            if looks_like_memory(str(exc)):
                result.update(status="failed", reason="out of memory: " + one_line(exc))
            else:
                result.update(status="rejected", reason=one_line(exc))
        except MemoryError:
            result.update(status="failed", reason="out of memory (MemoryError"
                          + (f", --max-memory {spec['max_memory_mb']} MB)" if spec.get("max_memory_mb")
                             else ")"))
        except Exception as exc:  # a bug or an unexpected library error: report it, with its type
            if verbose:
                import traceback
                traceback.print_exc(file=sys.stderr)
            result.update(status="failed",
                          reason=f"internal error: {type(exc).__name__}: {one_line(exc)}")
    finally:
        for p in (tmp_cleaned, tmp_report):
            remove(p)
    return result


def _run_mapping(spec, tmp_report, tmp_cleaned, log):
    options = spec.get("options") or {}
    if spec.get("script"):
        from ..script_runner import run_script_file
        return run_script_file(spec["script"], spec["input"], spec["sphere"],
                               report_path=tmp_report, cleaned_path=tmp_cleaned, log=log, **options)
    from ...options import CleaningOptions
    from ..pipeline import map_file
    options = dict(options)
    cleaning = CleaningOptions(**options.pop("cleaning", {}))
    try:
        # no report_path: a certified map's report is written once, by _commit, with the
        # batch's entries (not also here, with an fsync, to be written again: 9 ms a mesh)
        return map_file(spec["input"], spec["sphere"], cleaned_path=tmp_cleaned, log=log,
                        cleaning=cleaning, **options)
    except CertificationError as exc:
        if getattr(exc, "report", None) is not None:    # as map_file writes it with report_path
            write_json(tmp_report, exc.report)
        raise


def _write_thumbnail(spec, cleaned, report):
    """Render ``<name>.thumb.png`` (model | sphere) atomically; raise ThumbnailError.

    Same picture as ``arap-sphere render`` (faces coloured by rigidity
    distortion on one scale, the sphere turned like the model), with short
    labels so it reads at :data:`THUMB_SIZE`; meshes are decimated to
    :data:`THUMB_MAX_FACES` faces for drawing.
    """
    try:
        from ...core.geometry.metrics import per_face_rigidity
        from ..render import (colour_scale, decimate_for_display, display_rotation,
                              load_mesh_and_sphere, render_panels)

        V, F, U = load_mesh_and_sphere(cleaned or spec["input"], spec["sphere"])
        rigidity = per_face_rigidity(V, F, U)
        U = U @ display_rotation(V, U).T
        # decimated here, not in render_panels, so the small panels carry no "decimated" note
        V2, F2, values = decimate_for_display(V, F, rigidity, THUMB_MAX_FACES)
        U2, F3, sphere_values = decimate_for_display(U, F, rigidity, THUMB_MAX_FACES)
        d_rig = ((report.get("metrics") or {}).get("D_rigidity"))
        title = os.path.basename(spec["rel"]) + (f"   D_rigidity {d_rig:.4f}" if d_rig is not None else "")
        render_panels(spec["thumbnail"],
                      [{"V": V2, "F": F2, "values": values, "label": "model"},
                       {"V": U2, "F": F3, "values": sphere_values, "label": "sphere"}],
                      size=THUMB_SIZE, title=title, colorbar=dict(colour_scale(rigidity), label=""),
                      max_faces=max(len(F2), len(F3)))
    except MemoryError:
        raise
    except Exception as exc:  # noqa: BLE001 - any library error becomes this input's failure
        raise ThumbnailError(f"thumbnail: {type(exc).__name__}: {one_line(exc)}") from None


def _commit(spec, report, tmp_cleaned):
    """Put the cleaned mesh in place (if needed), render the thumbnail, write the report last."""
    if not (report.get("certificate") or {}).get("certified"):
        raise CertificationError(f"the mapping returned an uncertified map: {report.get('certificate')}")
    if report.get("mesh_changed_by_cleaning") and os.path.exists(tmp_cleaned):
        os.replace(tmp_cleaned, spec["cleaned"])
        cleaned = spec["cleaned"]
    else:
        remove(tmp_cleaned)
        remove(spec["cleaned"])               # a stale one from an earlier run
        cleaned = None
    if spec.get("thumbnails"):
        _write_thumbnail(spec, cleaned, report)
        thumbnail = file_record(spec["thumbnail"])
    else:
        if spec.get("thumbnail"):
            remove(spec["thumbnail"])         # a stale one would show an older map
        thumbnail = None
    st = os.stat(spec["input"])
    report = dict(report)
    report["cleaned_output"] = cleaned
    report["batch"] = {
        "version": __version__,
        "rel": spec["rel"],
        "input": {"path": spec["input"], "size": st.st_size, "mtime_ns": st.st_mtime_ns},
        "options": spec.get("resolved_options"),
        "script": spec.get("script_record"),
        "sphere": file_record(spec["sphere"]),
        "cleaned": file_record(cleaned) if cleaned else None,
        "thumbnail": thumbnail,
    }
    write_json(spec["report"], report)
