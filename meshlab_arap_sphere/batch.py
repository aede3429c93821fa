"""``arap-sphere batch``: map every mesh in a folder tree, one worker process per mesh.

Usage::

    arap-sphere batch INDIR -o OUTDIR [-j N] [--pattern GLOB] [--resume]
                      [--timeout SECONDS] [--max-memory MB] [--script PRESET.mlx]
                      [--dask ADDRESS | --dask-local N] [--strict]
                      [--init ...] [--unit-sphere] [--max-iterations N] [--tolerance T]
                      [--similarity BETA] [--mode certified|paper] [--hierarchy auto|off|LEVELS]
                      [--polish on|off] [--polish-angle-weight W] [--polish-area-weight W]
                      [--thumbnails] [-v]

Behaviour (see the README "Batch" section for the user-facing description)
-------------------------------------------------------------
* INDIR is walked recursively; files whose extension is in
  :data:`MESH_EXTENSIONS` (or that match ``--pattern``) are inputs.  OUTDIR
  mirrors the tree: ``<stem>.sphere.ply``, ``<stem>.report.json`` and
  ``<stem>.cleaned.ply`` (only when cleaning changed the mesh).  Two inputs
  in one folder with the same stem (``a.obj``, ``a.ply``) use the full file
  name instead (``a.obj.sphere.ply``, ``a.ply.sphere.ply``).  With
  ``--thumbnails`` also ``<stem>.thumb.png`` (:data:`THUMB_SIZE`, rendered by
  the worker after a successful map, before the report; matplotlib is
  checked up front).
* Every mesh runs in its own child process (``sys.executable -c ...`` calling
  :func:`_worker_main`), in its own session, so a segfault, a ``--timeout``
  (the whole process group is killed) or ``--max-memory`` (``RLIMIT_AS`` in
  the child) fails that one input and the batch goes on.  The child dies with
  its parent (``PR_SET_PDEATHSIG`` on Linux).
* Status per input: ``ok`` (certified map written), ``rejected`` (the input is
  not a closed genus-0 mesh or cannot be read: any ArapSphereError except
  CertificationError; an expected outcome), ``failed`` (not certified,
  crash, timeout, out of memory, internal error).  Exit status: 0 when no
  input failed (rejected inputs do not count unless ``--strict``),
  :data:`EXIT_INPUTS_FAILED` otherwise, with ``error: K of N inputs failed``
  as the last stderr line; 1 when the batch itself cannot run (BatchError).
* Commit protocol per input: ``map_file`` writes the sphere atomically, the
  cleaned mesh and the report to hidden temporary names; the worker then
  renames the cleaned mesh into place (if cleaning changed the mesh) and
  writes the final report atomically *last*, with a ``batch`` section that
  records the input's size/mtime and the size and SHA-256 of every output.
  ``--resume`` skips an input only if that report parses, is certified, was
  made with the same options (and script) from the same input, and every
  recorded output still has its recorded size and hash.  Anything else is
  recomputed (with ``--thumbnails`` a missing or changed thumbnail too;
  without, thumbnails are not looked at), so ``kill -9`` at any moment followed by ``--resume`` ends
  complete.  Leftover temporary files are removed at start (under the lock).
* OUTDIR is locked for the whole batch (``.arap-sphere-batch.lock``, created
  with ``O_EXCL``, holding the pid and host, and ``flock``-ed).  A second
  batch on the same OUTDIR refuses with BatchError; a lock left by a dead
  process is taken over.
* Safety: outputs are written only below OUTDIR (every output folder is
  resolved and checked before use); symlinks whose target is outside INDIR,
  directory loops, files reachable twice, and OUTDIR itself (when it lies in
  INDIR) are skipped and listed in ``summary.json``; inputs are only read.

Test hook
---------
``ARAP_SPHERE_TEST_CRASH=<substring>`` in the environment makes the worker
``SIGKILL`` itself before mapping any input whose path relative to INDIR
contains the substring.  It exists for the crash-isolation tests only.
"""
from __future__ import annotations

import csv
import dataclasses
import errno
import fnmatch
import glob
import hashlib
import io
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

from meshlab_arap_sphere import __version__
from meshlab_arap_sphere.errors import ArapSphereError, BatchError, CertificationError

#: Surface-mesh formats pymeshlab reads that are looked for by default (case-insensitive).
#: Point-cloud formats (.xyz, .pts, .ptx, .e57, .asc) are left out: they have no faces.
MESH_EXTENSIONS = (".obj", ".ply", ".off", ".stl", ".3ds", ".3mf", ".dae", ".wrl", ".x3d",
                   ".x3dv", ".ctm", ".gltf", ".glb", ".gts", ".tri", ".vmi")

#: Exit status when at least one input failed (or, with --strict, was rejected).
EXIT_INPUTS_FAILED = 5

LOCK_NAME = ".arap-sphere-batch.lock"
SUMMARY_CSV = "summary.csv"
SUMMARY_JSON = "summary.json"
SUMMARY_FIELDS = ("path", "status", "reason", "vertices", "seconds", "radius",
                  "D_area", "D_angle", "D_rigidity", "flips")
TMP_TAG = ".batch-tmp"
THUMB_SUFFIX = ".thumb.png"
#: pixel size of a ``--thumbnails`` render (width, height).
THUMB_SIZE = (400, 200)
#: faces drawn per thumbnail panel before decimation.
THUMB_MAX_FACES = 8000
RESULT_MARKER = "@@ARAP_SPHERE_BATCH_RESULT@@"
CRASH_HOOK_ENV = "ARAP_SPHERE_TEST_CRASH"
#: Mapping options of ``run`` forwarded to map_file when given.
MAP_OPTIONS = ("init", "unit_sphere", "max_iterations", "tolerance", "similarity", "mode",
               "hierarchy", "polish", "polish_angle_weight", "polish_area_weight")


# --------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------

def _one_line(text):
    return " ".join(str(text).split())


def _inside(path, root):
    """True if the resolved ``path`` is ``root`` or below it (both already resolved)."""
    return path == root or path.startswith(root.rstrip(os.sep) + os.sep)


def _sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _file_record(path):
    return {"size": os.path.getsize(path), "sha256": _sha256(path)}


def _remove(path):
    try:
        os.remove(path)
    except FileNotFoundError:
        pass


def _pid_alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


# --------------------------------------------------------------------------
# the OUTDIR lock
# --------------------------------------------------------------------------

class OutdirLock:
    """Exclusive lock on an output folder for the duration of one batch.

    The lock file is created with ``O_EXCL`` and holds ``"<pid> <host>"``; the
    holder also keeps an ``flock`` on it, so a lock whose holder died is
    recognised as stale even if its pid was reused, and two processes taking
    over the same stale lock cannot both win.

    Parameters
    ----------
    outdir : str
        Existing output folder.
    log : callable(str), optional

    Raises
    ------
    BatchError
        From :meth:`acquire` when a live process holds the lock.
    """

    def __init__(self, outdir, log=None):
        self.path = os.path.join(outdir, LOCK_NAME)
        self.log = log or (lambda _m: None)
        self.fd = None

    def _holder(self, fd):
        try:
            text = os.pread(fd, 200, 0).decode("utf-8", "replace").split()
            return int(text[0]), (text[1] if len(text) > 1 else "")
        except (OSError, ValueError, IndexError):
            return None, ""

    def acquire(self):
        import fcntl

        host = socket.gethostname()
        for _ in range(20):
            created = True
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                created = False
                try:
                    fd = os.open(self.path, os.O_RDWR)
                except FileNotFoundError:
                    continue                       # released meanwhile: try again
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                flocked = True
            except BlockingIOError:
                flocked = False
            except OSError as exc:                 # no flock on this filesystem
                if exc.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS):
                    os.close(fd)
                    raise
                flocked = None
            try:
                same_file = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:
                same_file = False
            if not same_file:                      # lost a race with a release: retry
                os.close(fd)
                continue
            pid, holder_host = self._holder(fd)
            if not created:
                held = flocked is False or (flocked is None and pid is not None and holder_host == host
                                            and _pid_alive(pid))
                if held:
                    os.close(fd)
                    who = f"pid {pid} on {holder_host}" if pid is not None else "another process"
                    raise BatchError(
                        f"output folder {os.path.dirname(self.path)} is in use by another batch "
                        f"({who}; lock file {self.path}); wait for it to finish, or delete the "
                        "lock file if no batch is running")
                self.log(f"taking over the stale lock {self.path} (was {pid} on {holder_host or '?'})")
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()} {host}\n".encode(), 0)
            os.fsync(fd)
            self.fd = fd
            return self
        raise BatchError(f"could not take the lock {self.path} (it keeps changing)")

    def release(self):
        if self.fd is not None:
            _remove(self.path)                     # unlink while still holding the flock
            os.close(self.fd)
            self.fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


# --------------------------------------------------------------------------
# scanning INDIR
# --------------------------------------------------------------------------

@dataclasses.dataclass
class Job:
    """One input mesh and where its outputs go (absolute paths)."""
    rel: str                 # path relative to INDIR, '/'-separated (the summary's 'path')
    input: str
    size: int
    out_dir: str
    sphere: str
    report: str
    cleaned: str
    thumbnail: str = ""      # <name>.thumb.png (written only with --thumbnails)


def _matches(name, rel, patterns):
    if not patterns:
        return os.path.splitext(name)[1].lower() in MESH_EXTENSIONS
    return any(fnmatch.fnmatch(name.lower(), p.lower()) or fnmatch.fnmatch(rel.lower(), p.lower())
               for p in patterns)


def scan_inputs(indir, outdir, patterns=None):
    """Find the input meshes below ``indir``.

    Parameters
    ----------
    indir, outdir : str
    patterns : list of str, optional
        ``fnmatch`` globs matched (case-insensitively) against the file name or
        the '/'-separated path relative to INDIR; default: the extensions in
        :data:`MESH_EXTENSIONS`.

    Returns
    -------
    inputs : list of (rel, path, size)
        Sorted by ``rel``.  ``path`` is as walked (symlinks inside INDIR kept).
    skipped : list of dict
        ``{"path": rel, "reason": ...}`` for symlinks pointing outside INDIR,
        broken symlinks, directory loops, files reachable twice, unreadable
        folders and OUTDIR itself.
    """
    root = os.path.realpath(indir)
    out_real = os.path.realpath(outdir)
    visited_dirs = set()
    seen_files = {}
    inputs, skipped = [], []

    def walk(path, rel):
        try:
            st = os.stat(path)
        except OSError as exc:
            skipped.append({"path": rel or ".", "reason": f"cannot read folder ({exc.strerror})"})
            return
        key = (st.st_dev, st.st_ino)
        if key in visited_dirs:
            skipped.append({"path": rel, "reason": "folder already visited (symlink loop or "
                                                   "second link to the same folder)"})
            return
        visited_dirs.add(key)
        try:
            with os.scandir(path) as it:
                entries = sorted(it, key=lambda e: e.name)
        except OSError as exc:
            skipped.append({"path": rel or ".", "reason": f"cannot list folder ({exc.strerror})"})
            return
        for entry in entries:
            sub = f"{rel}/{entry.name}" if rel else entry.name
            real = os.path.realpath(entry.path)
            try:
                is_link = entry.is_symlink()
                if is_link and not _inside(real, root):
                    skipped.append({"path": sub, "reason": f"symlink to {real}, outside INDIR"})
                    continue
                if _inside(real, out_real):
                    if entry.is_dir():
                        skipped.append({"path": sub, "reason": "inside OUTDIR (not scanned)"})
                    continue
                if entry.is_dir():
                    walk(entry.path, sub)
                elif entry.is_file():
                    if not _matches(entry.name, sub, patterns):
                        continue
                    if real in seen_files:
                        skipped.append({"path": sub, "reason": f"same file as {seen_files[real]}"})
                        continue
                    seen_files[real] = sub
                    inputs.append((sub, entry.path, entry.stat().st_size))
                elif is_link and not os.path.exists(entry.path):
                    if _matches(entry.name, sub, patterns):
                        skipped.append({"path": sub, "reason": "broken symlink"})
            except OSError as exc:
                skipped.append({"path": sub, "reason": f"cannot stat ({exc.strerror})"})

    walk(indir, "")
    inputs.sort()
    return inputs, skipped


def plan_jobs(inputs, outdir):
    """Assign output paths (mirroring the tree) to the scanned inputs.

    Raises
    ------
    BatchError
        Never for a single input; a folder whose resolved output location would
        leave OUTDIR is reported per job by :func:`check_job_paths`.
    """
    stems = {}
    for rel, _path, _size in inputs:
        d, name = os.path.split(rel)
        key = (d, os.path.splitext(name)[0].lower())
        stems[key] = stems.get(key, 0) + 1
    jobs = []
    for rel, path, size in inputs:
        d, name = os.path.split(rel)
        stem = os.path.splitext(name)[0]
        base = name if stems[(d, stem.lower())] > 1 else stem
        out_dir = os.path.join(os.path.abspath(outdir), *d.split("/")) if d else os.path.abspath(outdir)
        jobs.append(Job(rel=rel, input=os.path.abspath(path), size=size, out_dir=out_dir,
                        sphere=os.path.join(out_dir, base + ".sphere.ply"),
                        report=os.path.join(out_dir, base + ".report.json"),
                        cleaned=os.path.join(out_dir, base + ".cleaned.ply"),
                        thumbnail=os.path.join(out_dir, base + THUMB_SUFFIX)))
    return jobs


def check_job_paths(job, outdir):
    """Create the job's output folder after checking it resolves below OUTDIR.

    Raises
    ------
    BatchError
        The output folder (through a pre-existing symlink) would be outside OUTDIR,
        or an output would be the input file.
    """
    out_real = os.path.realpath(outdir)
    if not _inside(os.path.realpath(job.out_dir), out_real):
        raise BatchError(f"output folder {job.out_dir} resolves to "
                         f"{os.path.realpath(job.out_dir)}, outside OUTDIR")
    os.makedirs(job.out_dir, exist_ok=True)
    if not _inside(os.path.realpath(job.out_dir), out_real):   # raced with a symlink swap
        raise BatchError(f"output folder {job.out_dir} resolves outside OUTDIR")
    in_real = os.path.realpath(job.input)
    for p in (job.sphere, job.report, job.cleaned, job.thumbnail):
        if p and os.path.realpath(p) == in_real:
            raise BatchError(f"output {p} would overwrite the input")


def _temp_names(job):
    """Hidden temporary names the worker uses (removed on every outcome)."""
    d = job["out_dir"] if isinstance(job, dict) else job.out_dir
    cleaned = job["cleaned"] if isinstance(job, dict) else job.cleaned
    report = job["report"] if isinstance(job, dict) else job.report
    return (os.path.join(d, "." + os.path.basename(cleaned) + TMP_TAG + ".ply"),
            os.path.join(d, "." + os.path.basename(report) + TMP_TAG + ".json"))


def remove_leftover_temps(outdir):
    """Delete temporary files an interrupted batch left below OUTDIR; return their count.

    Only hidden files of the shapes this module and :mod:`meshio` create
    (``.<output name>.<random>...``) are removed.  Call it only while holding
    the OUTDIR lock.
    """
    ours = (".sphere.ply.", ".cleaned.ply.", ".report.json.", THUMB_SUFFIX + ".", TMP_TAG,
            "." + SUMMARY_CSV + ".", "." + SUMMARY_JSON + ".")
    count = 0
    for dirpath, dirnames, filenames in os.walk(outdir):
        for name in filenames:
            if name.startswith(".") and name != LOCK_NAME and any(s in name for s in ours):
                _remove(os.path.join(dirpath, name))
                count += 1
    return count


def _remove_job_temps(job):
    for p in _temp_names(job):
        _remove(p)
    finals = [job["sphere"], job["cleaned"], job["report"], *_temp_names(job)]
    if job.get("thumbnail"):
        finals.append(job["thumbnail"])
    for final in finals:
        pattern = os.path.join(os.path.dirname(final), glob.escape("." + os.path.basename(final)) + ".*")
        for p in glob.glob(pattern):
            _remove(p)


# --------------------------------------------------------------------------
# the worker (runs in a child process, one per mesh)
# --------------------------------------------------------------------------

_WORKER_CODE = ("import sys\n"
                "from meshlab_arap_sphere.batch import _worker_main\n"
                "sys.exit(_worker_main(sys.argv[1]))\n")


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


def _looks_like_memory(text):
    t = text.lower()
    return "bad_alloc" in t or "memoryerror" in t or "out of memory" in t or "cannot allocate" in t


def _worker_main(spec_json):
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

    tmp_cleaned, tmp_report = _temp_names(spec)
    result = {"status": "failed", "reason": "", "report": None}
    try:
        try:
            report = _run_mapping(spec, tmp_report, tmp_cleaned, log)
            _commit(spec, report, tmp_cleaned)
            result.update(status="ok", report=spec["report"])
        except ThumbnailError as exc:
            result.update(status="failed", reason=_one_line(exc))
        except CertificationError as exc:
            result.update(status="failed", reason="not certified: " + _one_line(exc))
            if os.path.exists(tmp_report):     # map_file writes the report of an uncertified map
                os.replace(tmp_report, spec["report"])
                result["report"] = spec["report"]
        except ArapSphereError as exc:
            if _looks_like_memory(str(exc)):
                result.update(status="failed", reason="out of memory: " + _one_line(exc))
            else:
                result.update(status="rejected", reason=_one_line(exc))
        except MemoryError:
            result.update(status="failed", reason="out of memory (MemoryError"
                          + (f", --max-memory {spec['max_memory_mb']} MB)" if spec.get("max_memory_mb")
                             else ")"))
        except Exception as exc:  # a bug or an unexpected library error: report it, with its type
            if verbose:
                import traceback
                traceback.print_exc(file=sys.stderr)
            result.update(status="failed",
                          reason=f"internal error: {type(exc).__name__}: {_one_line(exc)}")
    finally:
        for p in (tmp_cleaned, tmp_report):
            _remove(p)
    _emit(result)
    return {"ok": 0, "rejected": 1}.get(result["status"], 3)


def _run_mapping(spec, tmp_report, tmp_cleaned, log):
    options = spec.get("options") or {}
    if spec.get("script"):
        from meshlab_arap_sphere import filterscript
        return filterscript.run_script_file(spec["script"], spec["input"], spec["sphere"],
                                            report_path=tmp_report, cleaned_path=tmp_cleaned,
                                            log=log, **options)
    from meshlab_arap_sphere.pipeline import map_file
    return map_file(spec["input"], spec["sphere"], report_path=tmp_report,
                    cleaned_path=tmp_cleaned, log=log, **options)


class ThumbnailError(Exception):
    """The map succeeded but its ``--thumbnails`` render could not be written."""


def _write_thumbnail(spec, cleaned, report):
    """Render ``<name>.thumb.png`` (model | sphere) atomically; raise ThumbnailError.

    Same picture as ``arap-sphere render`` (faces coloured by rigidity
    distortion on one scale, the sphere turned like the model), with short
    labels so it reads at :data:`THUMB_SIZE`; meshes are decimated to
    :data:`THUMB_MAX_FACES` faces for drawing.
    """
    try:
        from meshlab_arap_sphere.metrics import per_face_rigidity
        from meshlab_arap_sphere.render import (_colour_scale, decimate_for_display, display_rotation,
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
                      size=THUMB_SIZE, title=title, colorbar=dict(_colour_scale(rigidity), label=""),
                      max_faces=max(len(F2), len(F3)))
    except MemoryError:
        raise
    except Exception as exc:  # noqa: BLE001 - any library error becomes this input's failure
        raise ThumbnailError(f"thumbnail: {type(exc).__name__}: {_one_line(exc)}") from None


def _commit(spec, report, tmp_cleaned):
    """Put the cleaned mesh in place (if needed), render the thumbnail, write the report last."""
    from meshlab_arap_sphere.meshio import atomic_write_text

    if not (report.get("certificate") or {}).get("certified"):
        raise CertificationError(f"the mapping returned an uncertified map: {report.get('certificate')}")
    if report.get("mesh_changed_by_cleaning") and os.path.exists(tmp_cleaned):
        os.replace(tmp_cleaned, spec["cleaned"])
        cleaned = spec["cleaned"]
    else:
        _remove(tmp_cleaned)
        _remove(spec["cleaned"])               # a stale one from an earlier run
        cleaned = None
    if spec.get("thumbnails"):
        _write_thumbnail(spec, cleaned, report)
        thumbnail = _file_record(spec["thumbnail"])
    else:
        if spec.get("thumbnail"):
            _remove(spec["thumbnail"])         # a stale one would show an older map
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
        "sphere": _file_record(spec["sphere"]),
        "cleaned": _file_record(cleaned) if cleaned else None,
        "thumbnail": thumbnail,
    }
    atomic_write_text(spec["report"], json.dumps(report, indent=1))


# --------------------------------------------------------------------------
# running one job from the parent (a thread, or a dask task on some worker)
# --------------------------------------------------------------------------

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
    return _one_line(lines[-1])[:300] if lines else ""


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
            if _looks_like_memory(err):
                reason = "out of memory: " + reason
        result = {"status": "failed", "reason": reason, "report": None}
    if result["status"] != "ok":
        _remove_job_temps(spec)
        for p in (spec["sphere"], spec["cleaned"], spec.get("thumbnail")):  # no half-set of outputs
            if p:
                _remove(p)
        if result.get("report") is None:
            _remove(spec["report"])
    result.update(seconds=seconds, returncode=rc,
                  stderr_tail=_last_line(err) if result["status"] != "ok" else "")
    return result


# --------------------------------------------------------------------------
# resume: is a previous result complete and valid?
# --------------------------------------------------------------------------

def load_valid_report(job, resolved_options, script_record, thumbnails=False):
    """The report of ``job`` if its outputs are complete and valid for these options, else None.

    With ``thumbnails`` the recorded ``<name>.thumb.png`` must exist unchanged too;
    without, the thumbnail is not looked at.
    """
    try:
        with open(job.report, encoding="utf-8") as fh:
            report = json.load(fh)
        batch = report["batch"]
        if not report["certificate"]["certified"]:
            return None
        st = os.stat(job.input)
        if batch["input"]["size"] != st.st_size or batch["input"]["mtime_ns"] != st.st_mtime_ns:
            return None
        if batch.get("options") != resolved_options or batch.get("script") != script_record:
            return None
        if _file_record(job.sphere) != batch["sphere"]:
            return None
        if batch.get("cleaned"):
            if _file_record(job.cleaned) != batch["cleaned"]:
                return None
        elif os.path.exists(job.cleaned):
            return None
        if thumbnails and (not batch.get("thumbnail")
                           or _file_record(job.thumbnail) != batch["thumbnail"]):
            return None
        return report
    except (OSError, ValueError, KeyError, TypeError):
        return None


# --------------------------------------------------------------------------
# summary
# --------------------------------------------------------------------------

def _row_from_report(rel, status, reason, seconds, report):
    report = report or {}
    metrics = report.get("metrics") or {}
    cert = report.get("certificate") or {}
    vertices = report.get("vertices", (report.get("input") or {}).get("vertices"))
    return {"path": rel, "status": status, "reason": reason, "vertices": vertices,
            "seconds": None if seconds is None else round(float(seconds), 3),
            "radius": report.get("radius"), "D_area": metrics.get("D_area"),
            "D_angle": metrics.get("D_angle"), "D_rigidity": metrics.get("D_rigidity"),
            "flips": cert.get("flipped")}


def _read_report(path):
    if not path:
        return None
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except (OSError, ValueError):
        return None


def write_summary(outdir, rows, meta):
    """Write ``summary.csv`` and ``summary.json`` atomically (rows sorted by path)."""
    from meshlab_arap_sphere.meshio import atomic_write_text

    rows = sorted(rows, key=lambda r: r["path"])
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=SUMMARY_FIELDS, extrasaction="ignore",
                            lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if row.get(k) is None else
                             repr(row[k]) if isinstance(row[k], float) else row[k])
                         for k in SUMMARY_FIELDS})
    atomic_write_text(os.path.join(outdir, SUMMARY_CSV), buf.getvalue())
    atomic_write_text(os.path.join(outdir, SUMMARY_JSON),
                      json.dumps(dict(meta, inputs=rows), indent=1))


# --------------------------------------------------------------------------
# progress
# --------------------------------------------------------------------------

class Progress:
    """Files done, failures, time left; tqdm if installed, else one stderr line.

    Silent when stderr is not a terminal (or ``enabled`` is False).
    """

    def __init__(self, total, total_bytes, enabled):
        self.total, self.total_bytes = total, max(total_bytes, 1)
        self.done = self.failed = self.rejected = 0
        self.done_bytes = 0
        self.start = time.perf_counter()
        self.enabled = enabled and total > 0
        self.bar = None
        if self.enabled:
            try:
                from tqdm import tqdm
                self.bar = tqdm(total=total, unit="mesh", file=sys.stderr, dynamic_ncols=True)
            except ImportError:
                self.bar = None
        self._last = 0.0

    def _left(self):
        elapsed = time.perf_counter() - self.start
        if self.done_bytes == 0:
            return "?"
        left = elapsed * (self.total_bytes - self.done_bytes) / self.done_bytes
        m, s = divmod(int(left + 0.5), 60)
        return f"{m // 60}:{m % 60:02d}:{s:02d}" if m >= 60 else f"{m}:{s:02d}"

    def update(self, status, size):
        self.done += 1
        self.done_bytes += size
        self.failed += status == "failed"
        self.rejected += status == "rejected"
        self.refresh(force=True)

    def refresh(self, force=False):
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self._last < 1.0:
            return
        self._last = now
        if self.bar is not None:
            self.bar.n = self.done
            self.bar.set_postfix_str(f"{self.failed} failed, {self.rejected} rejected, "
                                     f"~{self._left()} left", refresh=True)
            return
        sys.stderr.write(f"\r[{self.done}/{self.total}] {self.failed} failed, {self.rejected} "
                         f"rejected, ~{self._left()} left   ")
        sys.stderr.flush()

    def close(self):
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.close()
        else:
            sys.stderr.write("\n")
            sys.stderr.flush()


# --------------------------------------------------------------------------
# executors
# --------------------------------------------------------------------------

def _run_local(specs, jobs_n, on_done, tick):
    import concurrent.futures as cf

    pool = cf.ThreadPoolExecutor(max_workers=jobs_n, thread_name_prefix="arap-batch")
    try:
        pending = {pool.submit(run_job, s): s for s in specs}
        while pending:
            done, _ = cf.wait(pending, timeout=1.0, return_when=cf.FIRST_COMPLETED)
            for fut in done:
                on_done(pending.pop(fut), fut.result())
            tick()
    except BaseException:
        kill_live_workers()
        pool.shutdown(wait=False, cancel_futures=True)
        kill_live_workers()
        raise
    pool.shutdown(wait=True)


def _run_dask(specs, address, local_n, on_done, tick, log):
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise BatchError("--dask/--dask-local need dask.distributed: pip install '.[dask]' "
                         "(or pip install 'dask[distributed]')") from None
    cluster = None
    if local_n:
        # Threads are enough inside the cluster: each task only waits on its own child process.
        cluster = LocalCluster(n_workers=local_n, threads_per_worker=1, processes=False,
                               dashboard_address=None)
        client = Client(cluster)
    else:
        try:
            client = Client(address, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise BatchError(f"cannot reach the dask scheduler at {address}: {exc}") from None
    log(f"dask: {client}")
    try:
        futures = {}
        for s in specs:
            fut = client.submit(run_job, s, key=f"arap-sphere-{s['rel']}-{time.time_ns()}",
                                pure=False, retries=0)
            futures[fut.key] = (fut, s)
        for fut in as_completed([f for f, _ in futures.values()]):
            spec = futures[fut.key][1]
            try:
                result = fut.result()
            except Exception as exc:  # the task itself died (worker lost...): fail only that input
                result = {"status": "failed", "report": None, "seconds": None,
                          "reason": f"dask task failed: {type(exc).__name__}: {_one_line(exc)}"}
            on_done(spec, result)
            tick()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# --------------------------------------------------------------------------
# the subcommand
# --------------------------------------------------------------------------

def add_batch_parser(subparsers):
    """Register ``batch`` on the CLI's subparsers (same mapping options as ``run``)."""
    from meshlab_arap_sphere import cli

    p = subparsers.add_parser(
        "batch",
        help="map every mesh in a folder tree (parallel, resumable, failure-isolated)",
        description="Walk INDIR recursively and map every mesh file, each in its own process, "
                    "into OUTDIR (same tree): <name>.sphere.ply, <name>.report.json, "
                    "<name>.cleaned.ply when cleaning changed the mesh, and summary.csv/.json. "
                    f"Exit 0 if no input failed (rejected inputs are expected outcomes), "
                    f"{EXIT_INPUTS_FAILED} if some failed, 1 if the batch cannot run.")
    p.add_argument("indir", metavar="INDIR", help="folder of input meshes (searched recursively)")
    p.add_argument("-o", "--output", metavar="OUTDIR", required=True, dest="outdir",
                   help="output folder (created if missing; mirrors INDIR's tree)")
    p.add_argument("-j", "--jobs", type=cli._positive_int, default=1, metavar="N",
                   help="meshes mapped at the same time (default 1)")
    p.add_argument("--pattern", action="append", metavar="GLOB",
                   help="only files matching GLOB (file name or path relative to INDIR; "
                        "repeatable). Default: " + " ".join(MESH_EXTENSIONS))
    p.add_argument("--resume", action="store_true",
                   help="skip inputs whose outputs are complete and valid (same options)")
    p.add_argument("--timeout", type=cli._positive_float, metavar="SECONDS",
                   help="per-mesh time limit; the worker is killed and the input marked failed")
    p.add_argument("--max-memory", type=cli._positive_int, metavar="MB",
                   help="per-mesh address-space limit (RLIMIT_AS) of the worker process")
    p.add_argument("--strict", action="store_true",
                   help=f"rejected inputs also make the exit status {EXIT_INPUTS_FAILED}")
    p.add_argument("--thumbnails", action="store_true",
                   help=f"also write a {THUMB_SIZE[0]}x{THUMB_SIZE[1]} render (model | sphere, coloured "
                        f"by rigidity distortion) per mesh: <name>{THUMB_SUFFIX} (needs matplotlib)")
    p.add_argument("--script", metavar="PRESET.mlx",
                   help="map each mesh with this MeshLab filter-script preset "
                        "(meshlab_arap_sphere.filterscript.run_script_file)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--dask", metavar="ADDRESS",
                       help="send each mesh as a task to this dask.distributed scheduler "
                            "(workers must see INDIR and OUTDIR at the same paths)")
    where.add_argument("--dask-local", type=cli._positive_int, metavar="N",
                       help="start a local dask cluster with N workers")
    cli.add_mapping_options(p)
    p.add_argument("-v", "--verbose", action="store_true",
                   help="one line per finished input on stderr; worker logs and tracebacks")
    p.set_defaults(func=cmd_batch)


def _mapping_options(args):
    """(options given on the command line, the same with map_file's defaults filled in)."""
    import inspect

    given = {"init": args.init}
    if args.unit_sphere:
        given["unit_sphere"] = True
    for name in ("max_iterations", "tolerance", "similarity", "mode", "hierarchy"):
        value = getattr(args, name)
        if value is not None:
            given[name] = value
    from meshlab_arap_sphere.cli import polish_options
    given.update(polish_options(args))
    from meshlab_arap_sphere.pipeline import map_file
    params = inspect.signature(map_file).parameters
    resolved = {name: given.get(name, params[name].default) for name in MAP_OPTIONS}
    resolved["unit_sphere"] = bool(resolved["unit_sphere"])
    resolved["max_iterations"] = int(resolved["max_iterations"])
    resolved["tolerance"] = float(resolved["tolerance"])
    resolved["similarity"] = float(resolved["similarity"])
    resolved["polish"] = bool(resolved["polish"])
    resolved["polish_angle_weight"] = float(resolved["polish_angle_weight"])
    resolved["polish_area_weight"] = float(resolved["polish_area_weight"])
    return given, resolved


def _script_setup(args, given):
    """Check --script; return (script path, record for resume, options to pass)."""
    import importlib
    import inspect

    script = os.path.abspath(args.script)
    if not os.path.isfile(script):
        raise BatchError(f"--script {args.script}: no such file")
    try:
        filterscript = importlib.import_module("meshlab_arap_sphere.filterscript")
    except ModuleNotFoundError as exc:
        if exc.name != "meshlab_arap_sphere.filterscript":
            raise
        raise BatchError("--script needs meshlab_arap_sphere.filterscript, which is not "
                         "installed in this version") from None
    func = getattr(filterscript, "run_script_file", None)
    if func is None:
        raise BatchError("--script needs meshlab_arap_sphere.filterscript.run_script_file, "
                         "which this version does not have")
    params = inspect.signature(func).parameters
    takes_any = any(p.kind is p.VAR_KEYWORD for p in params.values())
    explicit = {k: v for k, v in given.items() if not (k == "init" and v == "auto")}
    passed = {k: v for k, v in explicit.items() if takes_any or k in params}
    refused = sorted(set(explicit) - set(passed))
    if refused:
        raise BatchError(f"--script: the preset sets the mapping options; "
                         f"{', '.join('--' + k.replace('_', '-') for k in refused)} cannot be "
                         "combined with it")
    return script, {"path": script, "sha256": _sha256(script), "options": passed}, passed


def cmd_batch(args, log):
    """Run ``arap-sphere batch``; return the exit status (see the module docstring).

    Raises
    ------
    BatchError
        INDIR missing, OUTDIR unusable or locked, no inputs found, --script or
        --dask unavailable.
    """
    indir, outdir = args.indir, args.outdir
    if not os.path.isdir(indir):
        raise BatchError(f"INDIR {indir}: " + ("not a folder" if os.path.exists(indir)
                                                 else "no such folder"))
    if os.path.exists(outdir) and not os.path.isdir(outdir):
        raise BatchError(f"OUTDIR {outdir} exists and is not a folder")
    if os.path.realpath(indir) == os.path.realpath(outdir):
        raise BatchError("OUTDIR must differ from INDIR (inputs are never written to)")
    if _inside(os.path.realpath(indir), os.path.realpath(outdir)):
        raise BatchError(f"INDIR {indir} is inside OUTDIR {outdir}; choose an OUTDIR outside it")
    if args.dask or args.dask_local:
        import importlib.util
        if importlib.util.find_spec("distributed") is None:
            raise BatchError("--dask/--dask-local need dask.distributed: pip install '.[dask]'")

    if args.thumbnails:
        from meshlab_arap_sphere.errors import MissingDependencyError
        from meshlab_arap_sphere.render import _matplotlib
        try:
            _matplotlib()
        except MissingDependencyError as exc:
            raise BatchError(f"--thumbnails: {exc}") from None

    given, resolved = _mapping_options(args)
    script = script_record = None
    options = given
    if args.script:
        script, script_record, options = _script_setup(args, given)
        resolved = None                              # the preset decides

    try:
        os.makedirs(outdir, exist_ok=True)
    except OSError as exc:
        raise BatchError(f"cannot create OUTDIR {outdir}: {exc.strerror}") from None
    outdir = os.path.abspath(outdir)
    t_start = time.perf_counter()
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")

    with OutdirLock(outdir, log):
        n_tmp = remove_leftover_temps(outdir)
        if n_tmp:
            log(f"removed {n_tmp} temporary files left by an interrupted batch")
        inputs, skipped = scan_inputs(indir, outdir, args.pattern)
        for s in skipped:
            log(f"skipped {s['path']}: {s['reason']}")
        if not inputs:
            raise BatchError(f"no mesh files below {indir}"
                             + (f" match {' '.join(args.pattern)}" if args.pattern else
                                f" (looked for {' '.join(MESH_EXTENSIONS)})"))
        jobs = plan_jobs(inputs, outdir)

        rows = {}
        todo = []
        for job in jobs:
            try:
                check_job_paths(job, outdir)
            except BatchError as exc:
                rows[job.rel] = _row_from_report(job.rel, "failed", _one_line(exc), None, None)
                continue
            if args.resume:
                report = load_valid_report(job, resolved, script_record, args.thumbnails)
                if report is not None:
                    row = _row_from_report(job.rel, "ok", "", (report.get("timings") or {}).get("total"),
                                           report)
                    row["resumed"] = True
                    rows[job.rel] = row
                    continue
            todo.append(job)
        n_resumed = sum(1 for r in rows.values() if r.get("resumed"))
        if n_resumed:
            log(f"resume: {n_resumed} of {len(jobs)} inputs already complete")

        workers = args.dask_local or (None if args.dask else args.jobs)
        threads = max(1, (os.cpu_count() or 1) // workers) if workers else 1
        specs = []
        for job in sorted(todo, key=lambda j: (-j.size, j.rel)):  # longest first: shorter makespan
            spec = dataclasses.asdict(job)
            spec.update(options=options, resolved_options=resolved, script=script,
                        script_record=script_record, timeout=args.timeout,
                        max_memory_mb=args.max_memory, verbose=args.verbose, threads=threads,
                        thumbnails=args.thumbnails)
            specs.append(spec)

        meta = {"version": __version__, "indir": os.path.abspath(indir), "outdir": outdir,
                "options": resolved, "script": script_record, "started": started,
                "jobs": args.jobs, "dask": args.dask or (f"local:{args.dask_local}"
                                                         if args.dask_local else None),
                "skipped": skipped}
        progress = Progress(len(specs), sum(s["size"] for s in specs),
                            enabled=sys.stderr.isatty() and not args.verbose)
        last_write = [time.perf_counter()]

        def counts():
            c = {"ok": 0, "rejected": 0, "failed": 0}
            for r in rows.values():
                c[r["status"]] += 1
            return c

        def flush_summary(complete):
            m = dict(meta, complete=complete, counts=counts(), total=len(jobs),
                     resumed=n_resumed, elapsed=round(time.perf_counter() - t_start, 3))
            write_summary(outdir, list(rows.values()), m)

        def on_done(spec, result):
            report = _read_report(result.get("report"))
            row = _row_from_report(spec["rel"], result["status"], result.get("reason", ""),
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
            if time.perf_counter() - last_write[0] > 5.0:   # partial summary for long batches
                flush_summary(False)
                last_write[0] = time.perf_counter()

        try:
            if specs:
                if args.dask or args.dask_local:
                    _run_dask(specs, args.dask, args.dask_local, on_done, progress.refresh, log)
                else:
                    _run_local(specs, args.jobs, on_done, progress.refresh)
        finally:
            progress.close()
            if len(rows) == len(jobs):
                flush_summary(True)
            else:                                     # interrupted: keep what is known
                flush_summary(False)

    c = counts()
    bad = c["failed"] + (c["rejected"] if args.strict else 0)
    print(f"{len(jobs)} inputs: {c['ok']} ok ({n_resumed} already done), {c['rejected']} rejected, "
          f"{c['failed']} failed, {len(skipped)} skipped paths; "
          f"{time.perf_counter() - t_start:.1f} s; summary: {os.path.join(outdir, SUMMARY_CSV)}",
          flush=True)
    if bad:
        what = "failed" if not args.strict else "failed or were rejected"
        print(f"error: {bad} of {len(jobs)} inputs {what}", file=sys.stderr, flush=True)
        return EXIT_INPUTS_FAILED
    return 0
