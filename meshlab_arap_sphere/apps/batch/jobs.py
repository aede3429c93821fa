"""Running one job from the batch process: on this thread's warm worker.

:func:`run_job` is what the local thread pool and the Dask task call; it
never raises for a per-mesh problem (crashes, timeouts and garbage become
``status == "failed"``).
"""
from __future__ import annotations

import time

from ...errors import WorkerLostError
from .files import remove, remove_job_temps
from .warm import MAX_MESHES, kill_live_workers, last_line, release, retire, worker_for
from .worker import looks_like_memory

__all__ = ["run_job", "kill_live_workers"]

#: a worker whose address space passed this share of --max-memory is replaced
_MEMORY_SHARE = 0.5
#: lines of a task's log passed on under -v
_LOG_LINES = 200


def _key(spec):
    return (int(spec.get("threads") or 1), spec.get("max_memory_mb"))


def _run_on_worker(spec):
    """(result dict, worker pid or None, task log) of one spec; the worker may be retired.

    The result's ``seconds`` run from handing the input over to its result.
    """
    t0 = time.perf_counter()
    try:
        worker = worker_for(_key(spec))
    except WorkerLostError as exc:
        return ({"status": "failed", "reason": str(exc), "report": None,
                 "seconds": time.perf_counter() - t0}, None, "")
    t0 = time.perf_counter()
    try:
        result = worker.run(spec, spec.get("timeout"))
    except (WorkerLostError, OSError, ValueError) as exc:      # ValueError: not a JSON line
        worker.kill()
        result = {"status": "failed", "reason": _gone_reason(exc, worker.task_log(), spec),
                  "report": None}
    result["seconds"] = time.perf_counter() - t0
    log = worker.task_log()
    limit = spec.get("max_memory_mb")
    vm = result.pop("vm_bytes", None)
    release(worker)
    if (result["status"] != "ok" or worker.meshes >= MAX_MESHES
            or (limit and vm and vm > _MEMORY_SHARE * limit * 2 ** 20)):
        retire()
    return result, worker.pid, log


def _gone_reason(exc, log, spec):
    """The failure reason of an input whose worker died or was killed."""
    if not isinstance(exc, WorkerLostError):
        return f"internal error: the worker's answer was unreadable: {type(exc).__name__}: {exc}"
    reason = str(exc)
    if reason.startswith("timeout"):
        if spec.get("timeout_rule"):
            reason += f" (the default limit for this file, {spec['timeout_rule']}; --timeout sets another)"
        return reason
    tail = last_line(log)
    if tail and not reason.startswith("crashed"):
        reason += f": {tail}"
    return "out of memory: " + reason if looks_like_memory(log) else reason


def run_job(spec):
    """Map one mesh on this thread's warm worker and return its result dict.

    Used by the local thread pool and as the dask task (it then runs on the
    dask worker, with that worker's Python).  Never raises for a per-mesh
    problem: crashes, timeouts and garbage become ``status == "failed"``,
    and only that input's outputs are removed.

    Returns
    -------
    dict
        ``status``, ``reason``, ``seconds`` (wall time from handing the input
        to the worker to its result, the worker's start-up excluded),
        ``report`` (path of the report kept, or None), ``worker_pid``, and
        ``log`` (the worker's output for the input, under ``verbose`` or
        when it failed).
    """
    result, pid, log = _run_on_worker(spec)
    if result["status"] != "ok":
        remove_job_temps(spec)
        for p in (spec["sphere"], spec["cleaned"], spec.get("thumbnail")):  # no half-set of outputs
            if p:
                remove(p)
        if result.get("report") is None:
            remove(spec["report"])
    keep_log = spec.get("verbose") or result["status"] == "failed"
    result.update(worker_pid=pid,
                  log="\n".join(log.splitlines()[-_LOG_LINES:]) if keep_log else "")
    return result
