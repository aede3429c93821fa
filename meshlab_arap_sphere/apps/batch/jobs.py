"""Running one job from the batch process: a fresh worker child per mesh.

:func:`run_job` is what the local thread pool and the Dask task call; it
never raises for a per-mesh problem (crashes, timeouts and garbage become
``status == "failed"``).
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

from .files import one_line, remove, remove_job_temps
from .worker import RESULT_MARKER, looks_like_memory

_WORKER_CODE = ("import sys\n"
                "from meshlab_arap_sphere.apps.batch.worker import worker_main\n"
                "sys.exit(worker_main(sys.argv[1]))\n")

_LIVE = set()
_LIVE_LOCK = threading.Lock()


def _kill_group(proc):
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def kill_live_workers():
    """SIGKILL the process groups of every worker child still running (on Ctrl-C)."""
    with _LIVE_LOCK:
        procs = list(_LIVE)
    for proc in procs:
        _kill_group(proc)


def _last_line(text):
    lines = [ln for ln in text.splitlines() if ln.strip()]
    return one_line(lines[-1])[:300] if lines else ""


def run_job(spec):
    """Run one mesh in a fresh child process and return its result dict.

    Used by the local thread pool and as the dask task (it then runs on the
    dask worker, with that worker's Python).  Never raises for a per-mesh
    problem: crashes, timeouts and garbage become ``status == "failed"``.

    Returns
    -------
    dict
        ``status``, ``reason``, ``seconds`` (child wall time), ``report`` (path
        of the report kept, or None), ``returncode``.
    """
    spec = dict(spec, parent_pid=os.getpid())
    env = os.environ.copy()
    threads = str(spec.get("threads") or 1)
    # the compiled kernels (numba) use a thread per core: with N workers on
    # the machine each gets cores / N, or -j 2 only oversubscribes 2 cores
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        env.setdefault(var, threads)
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-c", _WORKER_CODE, json.dumps(spec)],
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, start_new_session=True, env=env)
    with _LIVE_LOCK:
        _LIVE.add(proc)
    timed_out = False
    try:
        try:
            out, err = proc.communicate(timeout=spec.get("timeout"))
        except subprocess.TimeoutExpired:
            timed_out = True
            _kill_group(proc)
            out, err = proc.communicate()
    finally:
        _kill_group(proc)                     # grandchildren, if any
        with _LIVE_LOCK:
            _LIVE.discard(proc)
    seconds = time.perf_counter() - t0
    out = out.decode("utf-8", "replace")
    err = err.decode("utf-8", "replace")
    result = None
    for line in reversed(out.splitlines()):
        if line.startswith(RESULT_MARKER):
            try:
                result = json.loads(line[len(RESULT_MARKER):])
            except ValueError:
                result = None
            break
    rc = proc.returncode
    if timed_out:
        result = {"status": "failed", "reason": f"timeout: killed after {spec['timeout']:g} s",
                  "report": None}
    elif result is None:
        if rc is not None and rc < 0:
            try:
                name = signal.Signals(-rc).name
            except ValueError:
                name = f"signal {-rc}"
            hint = " (out of memory?)" if -rc == signal.SIGKILL else ""
            reason = f"crashed: worker killed by {name}{hint}"
        else:
            tail = _last_line(err)
            reason = f"worker exited with status {rc} without a result" + (f": {tail}" if tail else "")
            if looks_like_memory(err):
                reason = "out of memory: " + reason
        result = {"status": "failed", "reason": reason, "report": None}
    if result["status"] != "ok":
        remove_job_temps(spec)
        for p in (spec["sphere"], spec["cleaned"], spec.get("thumbnail")):  # no half-set of outputs
            if p:
                remove(p)
        if result.get("report") is None:
            remove(spec["report"])
    result.update(seconds=seconds, returncode=rc,
                  stderr_tail=_last_line(err) if result["status"] != "ok" else "")
    return result
