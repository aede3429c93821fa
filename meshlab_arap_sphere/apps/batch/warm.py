"""Warm workers: long-lived child processes that map one mesh after another.

A worker pays Python's start-up and the package's imports once, then maps
the tasks it is sent (:func:`.worker.serve`).  Each thread that runs jobs (a
slot of the local pool, a thread of a dask worker) owns at most one worker,
so ``PR_SET_PDEATHSIG`` ties the child to a thread that lives as long as it.
A worker is killed with its whole process group on a time-out; it is
retired after an input that did not end ``ok`` (a failed pymeshlab filter can
leave global state behind), after :data:`MAX_MESHES` inputs, or when its
address space passed half of ``--max-memory``; the next job starts a fresh one.
"""
from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time

from ...errors import WorkerLostError

_WORKER_CODE = ("import sys\n"
                "from meshlab_arap_sphere.apps.batch.worker import serve\n"
                "sys.exit(serve(sys.argv[1]))\n")

#: seconds a new worker may take to import the package and say it is ready
STARTUP_LIMIT_S = 300.0
#: inputs one worker maps before it is replaced (a bound on slow leaks)
MAX_MESHES = 100


def last_line(text):
    """The last non-blank line of ``text``, on one line, at most 300 characters."""
    lines = [ln for ln in text.splitlines() if ln.strip()]
    return " ".join(lines[-1].split())[:300] if lines else ""


_LIVE = set()
_LIVE_LOCK = threading.Lock()
_LOCAL = threading.local()


class WarmWorker:
    """One child process running :func:`.worker.serve`, and the pipes to it.

    ``key`` is what the process was started with (threads, memory limit):
    a job that needs another key gets another worker.
    """

    def __init__(self, key):
        self.key = key
        threads, max_memory_mb = key
        # the worker's stderr and stdout, restarted for each task: a file already unlinked,
        # so that nothing is left behind however the batch ends
        self.log = tempfile.TemporaryFile()
        self.meshes = 0
        self.busy = True                  # taken by the thread that starts it; see release()
        env = os.environ.copy()
        # the BLAS and numba thread pools: cores / N each, or -j N workers oversubscribe the cores
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
            env.setdefault(var, str(threads))
        config = {"parent_pid": os.getpid(), "max_memory_mb": max_memory_mb}
        self.proc = subprocess.Popen([sys.executable, "-c", _WORKER_CODE, json.dumps(config)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.log,
                                     start_new_session=True, env=env)
        self._buffer = b""
        with _LIVE_LOCK:
            _LIVE.add(self)
        try:
            self.pid = self._read(time.monotonic() + STARTUP_LIMIT_S, "starting",
                                  f"worker did not start within {STARTUP_LIMIT_S:g} s")["ready"]
        except WorkerLostError as exc:
            tail = last_line(self.task_log())
            self.close()
            raise WorkerLostError(f"{exc}" + (f": {tail}" if tail else "")) from None

    def run(self, task, timeout):
        """Send one task and return its result dict; raise WorkerLostError (the worker is then dead).

        timeout : float or None
            Seconds from sending to the result; past them the worker is killed.
        """
        self.meshes += 1
        try:
            self.proc.stdin.write((json.dumps(task) + "\n").encode("utf-8"))
            self.proc.stdin.flush()
        except OSError:
            self._read(None, "taking the input", "")          # says why it is gone
        deadline = None if timeout is None else time.monotonic() + timeout
        return self._read(deadline, "mapping",
                          f"timeout: killed after {timeout:g} s" if timeout is not None else "")

    def task_log(self, limit=1 << 16):
        """The end (``limit`` bytes) of what the worker printed since its last task began, as text."""
        try:
            fd = self.log.fileno()
            size = os.fstat(fd).st_size
            return os.pread(fd, limit, max(0, size - limit)).decode("utf-8", "replace")
        except (OSError, ValueError):                  # ValueError: closed
            return ""

    def _read(self, deadline, doing, late):
        """The next JSON line from the worker; WorkerLostError on end of file, or ``late`` past the deadline."""
        fd = self.proc.stdout.fileno()
        while b"\n" not in self._buffer:
            wait = None if deadline is None else deadline - time.monotonic()
            if wait is not None and (wait <= 0 or not select.select([fd], [], [], wait)[0]):
                self.kill()
                raise WorkerLostError(late)
            data = os.read(fd, 1 << 16)
            if not data:
                raise WorkerLostError(self._death(doing))
            self._buffer += data
        line, self._buffer = self._buffer.split(b"\n", 1)
        return json.loads(line)

    def _death(self, doing):
        """How the worker ended (it closed its result pipe), for the failure reason."""
        try:
            rc = self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.kill()
            rc = self.proc.returncode
        self.kill()
        if rc is not None and rc < 0:
            try:
                name = signal.Signals(-rc).name
            except ValueError:
                name = f"signal {-rc}"
            hint = " (out of memory?)" if -rc == signal.SIGKILL else ""
            return f"crashed: worker killed by {name}{hint}"
        return f"worker exited with status {rc} while {doing}, without a result"

    def alive(self):
        return self.proc.poll() is None

    def kill(self):
        """SIGKILL the worker's process group (grandchildren too) and reap it."""
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        self.proc.wait()
        for stream in (self.proc.stdin, self.proc.stdout):
            try:
                stream.close()
            except OSError:
                pass
        with _LIVE_LOCK:
            _LIVE.discard(self)

    def close(self):
        """Stop the worker and close its log."""
        self.kill()
        self.log.close()


def worker_for(key):
    """This thread's warm worker for ``key``, started if there is none (may raise WorkerLostError).

    The worker is busy (not stopped by :func:`stop_idle_workers`) until :func:`release`.
    """
    worker = getattr(_LOCAL, "worker", None)
    with _LIVE_LOCK:
        usable = worker in _LIVE and worker.key == key and worker.alive()
        if usable:
            worker.busy = True
    if not usable:
        retire()
        worker = _LOCAL.worker = WarmWorker(key)
    return worker


def release(worker):
    """Mark ``worker`` idle: the job that used it is over."""
    with _LIVE_LOCK:
        worker.busy = False


def retire():
    """Stop this thread's worker, if any; the next job starts a fresh one."""
    worker = getattr(_LOCAL, "worker", None)
    _LOCAL.worker = None
    if worker is not None:
        worker.close()


def kill_live_workers():
    """SIGKILL every live worker of this process (on Ctrl-C, at the end of a local batch)."""
    with _LIVE_LOCK:
        workers = list(_LIVE)
    for worker in workers:
        worker.close()


def stop_idle_workers():
    """Stop the workers of this process that are not mapping (a shared dask worker, after a batch)."""
    with _LIVE_LOCK:
        idle = [w for w in _LIVE if not w.busy]
        _LIVE.difference_update(idle)
    for worker in idle:
        worker.close()
