"""The batch worker: a child process that maps one mesh and commits its outputs.

:func:`worker_main` runs in ``python -c`` (see :mod:`.jobs`), in its own
session: a crash, a timeout or an out-of-memory fails only its input.  The
commit writes the report last, with the hashes that ``--resume`` checks.

Test hook: ``ARAP_SPHERE_TEST_CRASH=<substring>`` in the environment makes the
worker ``SIGKILL`` itself before mapping any input whose path relative to INDIR
contains the substring (for the crash-isolation tests only).
"""
from __future__ import annotations

import json
import os
import signal
import sys

from ... import __version__
from ...errors import ArapSphereError, CertificationError, ThumbnailError
from ...mesh.io import write_json
from .files import THUMB_SIZE, file_record, one_line, remove, temp_names

RESULT_MARKER = "@@ARAP_SPHERE_BATCH_RESULT@@"
CRASH_HOOK_ENV = "ARAP_SPHERE_TEST_CRASH"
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


def _emit(result):
    sys.stdout.write("\n" + RESULT_MARKER + json.dumps(result) + "\n")
    sys.stdout.flush()


def looks_like_memory(text):
    t = text.lower()
    return "bad_alloc" in t or "memoryerror" in t or "out of memory" in t or "cannot allocate" in t


def worker_main(spec_json):
    """Child-process entry: map one mesh, commit its outputs, print one result line.

    Returns the process exit code (0 ok, 1 rejected, 3 failed); the result
    itself is a JSON line after :data:`RESULT_MARKER` on stdout.
    """
    spec = json.loads(spec_json)
    _die_with_parent(spec.get("parent_pid"))
    if spec.get("max_memory_mb"):
        import resource
        limit = int(spec["max_memory_mb"]) * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    hook = os.environ.get(CRASH_HOOK_ENV)
    if hook and hook in spec["rel"]:
        os.kill(os.getpid(), signal.SIGKILL)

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
    _emit(result)
    return {"ok": 0, "rejected": 1}.get(result["status"], 3)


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
    return map_file(spec["input"], spec["sphere"], report_path=tmp_report,
                    cleaned_path=tmp_cleaned, log=log, cleaning=cleaning, **options)


def _write_thumbnail(spec, cleaned, report):
    """Render ``<name>.thumb.png`` (model | sphere) atomically; raise ThumbnailError.

    Same picture as ``arap-sphere render`` (faces coloured by rigidity
    distortion on one scale, the sphere turned like the model), with short
    labels so it reads at :data:`THUMB_SIZE`; meshes are decimated to
    :data:`THUMB_MAX_FACES` faces for drawing.
    """
    try:
        from ...core.metrics import per_face_rigidity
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
