"""What one small run and one batch pay before and after mapping (issue 27, item 4): nothing
the path does not need is imported, the kernel cache is checked without numba, and a batch
writes each report once (scripts/benchmark_startup.py measures the times)."""
import hashlib
import json
import os
import pathlib
import subprocess
import sys

import pytest

from conftest import REPO

FISH = REPO / "samples" / "fish.obj"

_RUN_AND_LIST_MODULES = """
import json, sys
from meshlab_arap_sphere.cli.main import main
code = main(["run", {mesh!r}, "-o", {out!r}])
print(json.dumps(sorted(sys.modules)))
sys.exit(code)
"""

#: never imported by ``arap-sphere run`` on the fish (a plain OBJ, 1886 faces: numpy kernels)
NOT_ON_THE_SMALL_PATH = (
    "pymeshlab", "matplotlib", "dask", "distributed", "scipy", "numba", "llvmlite",
    "meshlab_arap_sphere.mesh.repairs",           # cleaning a mesh that is already valid
    "meshlab_arap_sphere.apps.batch.runner", "meshlab_arap_sphere.apps.remesh",
    "meshlab_arap_sphere.meshlab",
)


def _modules_of_a_fish_run(tmp_path):
    code = _RUN_AND_LIST_MODULES.format(mesh=str(FISH), out=str(tmp_path / "fish.sphere.ply"))
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("MESHLAB_ARAP_SPHERE_NO_NUMBA", None)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.strip().splitlines()
    assert "certified" in lines[0]
    return set(json.loads(lines[-1]))


def test_a_small_run_imports_only_what_its_path_needs(tmp_path):
    modules = _modules_of_a_fish_run(tmp_path)
    there = [name for name in NOT_ON_THE_SMALL_PATH
             if name in modules or any(m.startswith(name + ".") for m in modules)]
    assert not there, f"arap-sphere run on the fish imported {there}"
    assert "numpy" in modules and "meshlab_arap_sphere.apps.pipeline" in modules


_RUN_AND_REPORT = """
import json, sys
from meshlab_arap_sphere.cli.main import main
code = main(["run", {mesh!r}, "-o", {out!r}, "--report", {report!r}])
print(json.dumps(sorted(sys.modules)))
sys.exit(code)
"""


def test_a_relaxed_progressive_start_does_not_import_scipy_sparse(tmp_path):
    """The thin-limbed body's coarse-to-fine start has needles that the relaxation moves
    (core/start_map/relax.py): its weights are numpy's, and scipy.sparse is not imported."""
    mesh = REPO / "tests" / "data" / "human_woman_2k.ply"
    report = tmp_path / "report.json"
    code = _RUN_AND_REPORT.format(mesh=str(mesh), out=str(tmp_path / "s.ply"), report=str(report))
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    modules = json.loads(proc.stdout.strip().splitlines()[-1])
    info = json.loads(report.read_text())["init"]
    assert info["used"] == "progressive" and info["relaxed"] > 0
    assert not [m for m in modules if m.startswith("scipy.sparse")]


_RUN_THEN_SCIPY_LINALG = """
import json, sys
from meshlab_arap_sphere.cli.main import main
code = main(["run", {mesh!r}, "-o", {out!r}])
after_run = "scipy.linalg" in sys.modules
import scipy.linalg
import numpy as np
bound = scipy.linalg.cython_blas is sys.modules["scipy.linalg.cython_blas"]
from scipy.linalg import solve_triangular
solved = solve_triangular(2.0 * np.eye(3), np.ones(3)).tolist()
print(json.dumps([code, after_run, bound, solved]))
"""


def test_a_compiled_run_loads_scipys_blas_without_scipy_linalg(tmp_path):
    """numba's target imports scipy.linalg.cython_blas on its first kernel; loaded alone
    (core/compiled/scipy_blas.py) it spares importing all of scipy.linalg, and a later
    import of scipy.linalg still works and holds the module."""
    from meshlab_arap_sphere.core.compiled import kernels

    if not kernels.HAVE_NUMBA:
        pytest.skip("without numba there is no compiled run")
    mesh = REPO / "tests" / "data" / "cat_1500.ply"          # 3000 faces: the compiled path
    code = _RUN_THEN_SCIPY_LINALG.format(mesh=str(mesh), out=str(tmp_path / "s.ply"))
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=600, cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    exit_code, after_run, bound, solved = json.loads(proc.stdout.strip().splitlines()[-1])
    assert exit_code == 0 and not after_run and bound and solved == [0.5, 0.5, 0.5]


_MARKER_WITHOUT_NUMBA = """
import json, sys
from meshlab_arap_sphere.core.compiled import warmup
marker = warmup._marker()
ready = warmup.kernels_ready()
print(json.dumps([str(marker), ready, "numba" in sys.modules]))
"""


def test_the_kernel_cache_is_checked_without_importing_numba(tmp_path):
    """A batch checks the cache before its workers start: without numba's 0.4 s import when
    the kernels are compiled, and with the marker the kernels' own modules give."""
    from meshlab_arap_sphere.core.compiled import kernels, warmup

    if not kernels.HAVE_NUMBA:
        pytest.skip("without numba there is nothing to check")
    if not warmup.kernels_ready():
        warmup.warm_up()                 # what the first run after installing does
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-c", _MARKER_WITHOUT_NUMBA], capture_output=True,
                          text=True, timeout=300, cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    marker, ready, numba_imported = json.loads(proc.stdout)
    assert ready and not numba_imported
    # the same marker as one made from the imported modules and numba.__version__ (no
    # "compiling the numba kernels" after this change)
    stamp = b"".join(pathlib.Path(m.__file__).read_bytes() for m in warmup._compiled())
    stamp += kernels.numba.__version__.encode() + sys.version.encode()
    name = f"kernels.warm-{hashlib.sha256(stamp).hexdigest()[:16]}"
    assert marker == str(pathlib.Path(kernels.__file__).parent / "__pycache__" / name)


def _spec(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    return {"rel": "fish.obj", "input": str(FISH), "size": FISH.stat().st_size,
            "out_dir": str(out), "sphere": str(out / "fish.sphere.ply"),
            "report": str(out / "fish.report.json"), "cleaned": str(out / "fish.cleaned.ply"),
            "thumbnail": "", "options": {"max_iterations": 3, "polish": False}}


def test_a_batch_writes_each_report_once(tmp_path, monkeypatch):
    from meshlab_arap_sphere.apps.batch import worker
    from meshlab_arap_sphere.mesh import io

    written = []
    real = io.atomic_write_text
    monkeypatch.setattr(io, "atomic_write_text", lambda path, text, **kw: (written.append(path),
                                                                             real(path, text, **kw)))
    spec = _spec(tmp_path)
    result = worker.map_one(spec)
    assert result["status"] == "ok", result
    assert written == [spec["report"]]
    report = json.loads(pathlib.Path(spec["report"]).read_text())
    assert report["certificate"]["certified"] and report["batch"]["rel"] == "fish.obj"
    assert sorted(os.listdir(spec["out_dir"])) == ["fish.report.json", "fish.sphere.ply"]


def test_an_uncertified_batch_map_keeps_its_report(tmp_path, monkeypatch):
    from meshlab_arap_sphere.apps import pipeline
    from meshlab_arap_sphere.apps.batch import worker
    from meshlab_arap_sphere.errors import CertificationError

    def uncertified(*_args, **_kwargs):
        raise CertificationError("2 flipped faces (injected)")

    monkeypatch.setattr(pipeline, "parametrize", uncertified)
    spec = _spec(tmp_path)
    result = worker.map_one(spec)
    assert result["status"] == "failed" and "injected" in result["reason"]
    assert result["report"] == spec["report"]
    report = json.loads(pathlib.Path(spec["report"]).read_text())
    assert report["certificate"] == {"certified": False, "reasons": ["2 flipped faces (injected)"]}
    assert report["input"]["vertices"] == 945 and "total" in report["timings"]
    assert sorted(os.listdir(spec["out_dir"])) == ["fish.report.json"]


_CHURN = """
import json, resource, sys
import numpy as np
from meshlab_arap_sphere.apps.heap import steady_heap
steady = steady_heap() if sys.argv[1] == "steady" else None
keep = np.ones((3, 2000))
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(300):         # a small polish's iteration: temporaries of 48 kB and one of 144 kB
    parts = [keep * k for k in range(6)] + [np.empty((3, 3, 2000))]
    parts[-1][:] = 1.0
    del parts
print(json.dumps([steady, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before]))
"""


def _churn_in_both_modes(script):
    """``script``'s printed list, run with glibc's heap as it is and with the steady heap."""
    pytest.importorskip("resource")                 # the page-fault count (POSIX)
    faults = {}
    for mode in ("default", "steady"):
        proc = subprocess.run([sys.executable, "-c", script, mode], capture_output=True,
                              text=True, timeout=120, cwd=REPO)
        assert proc.returncode == 0, proc.stderr[-2000:]
        faults[mode] = json.loads(proc.stdout)
    if faults["steady"][0] is False:
        pytest.skip("no glibc mallopt here: the allocator is left as it is")
    return faults


def test_the_steady_heap_stops_refaulting_a_small_maps_temporaries():
    """glibc trims its heap's top after every iteration's frees of a few arrays of 48 kB to
    144 kB and faults the pages in again; the steady heap (apps/heap.py) keeps them."""
    faults = _churn_in_both_modes(_CHURN)
    assert faults["default"][1] > 1000 and faults["steady"][1] < 0.1 * faults["default"][1]


_LARGE_CHURN = """
import ctypes, json, resource, sys
from meshlab_arap_sphere.apps.heap import release_heap, steady_heap
steady = steady_heap() if sys.argv[1] == "steady" else None
libc = ctypes.CDLL(None)
libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
libc.free.argtypes = [ctypes.c_void_p]
size = 48 << 20              # a kernel's (m, 3, 3) output at about 700k faces, by malloc
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(12):
    block = libc.malloc(size)
    ctypes.memset(block, 1, size)
    libc.free(block)
faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
print(json.dumps([steady, faults, release_heap()]))
"""


def test_the_steady_heap_reuses_blocks_beyond_the_mapping_threshold():
    """glibc maps every block of more than 32 MB afresh and unmaps it at its free, so that each
    reuse faults all its pages in again; the steady heap (apps/heap.py) serves them from the
    heap, faults them in once, and :func:`release_heap` gives them back afterwards."""
    thp = pathlib.Path("/sys/kernel/mm/transparent_hugepage/enabled")
    if thp.exists() and "[always]" in thp.read_text():
        pytest.skip("huge pages for every mapping here: few page faults either way")
    faults = _churn_in_both_modes(_LARGE_CHURN)
    once = (48 << 20) // 4096
    assert faults["default"][1] > 6 * once           # every reuse faults again
    assert faults["steady"][1] < 2 * once            # faulted in once
    assert faults["steady"][2] is True               # the freed block was given back
