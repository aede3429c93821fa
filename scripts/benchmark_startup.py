#!/usr/bin/env python3
"""What one small ``arap-sphere run`` pays, per phase and per import (issue 27, item 4).

usage: python scripts/benchmark_startup.py [MESH ...] [--repeat N] [--compare REV]
       [--against DIR] [--json OUT]

Every run is ``arap-sphere run MESH -o OUT.ply`` in a fresh process, as a user
runs it (the console script's ``main`` and its quick exit, driven by a short
``python -c`` that stamps the wall clock at its start, after importing the
command line and when ``main`` returns).  Per mesh and per package tree, the
medians of ``--repeat`` runs (after one untimed run that loads, or compiles,
the numba kernels) of:

* the interpreter's start (up to the first line of the driver: Python, site,
  the .pth files of the environment),
* importing the command line and parsing the arguments,
* ``run`` up to the map: the run path's imports (numpy, the package) and the
  kernel set-up,
* the stages of the map, from the report's ``timings`` (load, clean, the
  start, the ARAP loop and repair, the polish, certify, save, the rest of
  ``map_file``),
* the exit (from ``main``'s return to the parent seeing the process end),
* the whole command's wall seconds and CPU seconds (user + system).

Then three runs under ``python -X importtime`` per tree: the imports' own times
summed by package (numpy, scipy, numba with llvmlite, pymeshlab, matplotlib,
dask, cholespy, this package, the rest), before the map and during it, and
whether pymeshlab, matplotlib, dask, scipy and numba were imported at all
(medians of the three; ``-X importtime`` slows importing: read them as shares).

The default meshes are ``samples/fish.obj`` (945 vertices: the numpy path)
and ``tests/data/cat_1500.ply`` (1502 vertices, 3000 faces: the compiled
kernels, numba).  ``--compare REV`` also runs git revision REV (a temporary
worktree), ``--against DIR`` another checkout; the two alternate run by run.
Both trees are byte-compiled first, as ``pip install .`` does.  A fixed
pure-Python loop's time (``benchmark.py``'s calibration) is printed before
each mesh: on this shared 2-core machine whole stretches run 1.5-3x slower.
This measures; it is not a test.
"""
import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))
from benchmark import byte_compile, machine_speed, worktree  # noqa: E402

DEFAULT_MESHES = [str(REPO / "samples" / "fish.obj"), str(REPO / "tests" / "data" / "cat_1500.ply")]

# The console script, stamped: time.time() is one clock for the parent and the child.
DRIVER = r"""
import time
t_ready = time.time()
import atexit, json, os, sys
print("##mark ready", file=sys.stderr, flush=True)
from meshlab_arap_sphere.cli import main
t_cli = time.time()
print("##mark cli", file=sys.stderr, flush=True)
code = main(sys.argv[1:])
t_main = time.time()
heavy = {name: name in sys.modules
         for name in ("pymeshlab", "matplotlib", "dask", "scipy", "numba", "cholespy")}
with open(os.environ["ARAP_STARTUP_STAMPS"], "w") as fh:
    json.dump({"ready": t_ready, "cli": t_cli, "main": t_main, "code": code, "modules": heavy}, fh)
atexit._run_exitfuncs()
sys.stdout.flush()
sys.stderr.flush()
os._exit(code)
"""

#: the report's stages, in the order of the map, and what the table calls them
STAGES = [("load", ("load",)), ("clean", ("clean",)), ("validate", ("validate",)),
          ("start", ("init", "hierarchy", "progressive")), ("ARAP loop + repair", ("arap", "repair")),
          ("polish", ("polish",)), ("certify", ("certify",)), ("save (+ report)", ("save",))]

#: runs under ``-X importtime`` per tree (the medians are shown)
IMPORT_RUNS = 3

GROUPS = [("numpy", ("numpy",)), ("scipy", ("scipy",)), ("numba", ("numba", "llvmlite")),
          ("pymeshlab", ("pymeshlab",)), ("matplotlib", ("matplotlib", "PIL", "kiwisolver",
                                                         "pyparsing", "cycler", "fontTools")),
          ("dask", ("dask", "distributed", "toolz", "cloudpickle", "fsspec")),
          ("cholespy", ("cholespy",)), ("this package", ("meshlab_arap_sphere",))]


def run_once(root, mesh, out_dir, importtime=False):
    """One stamped run: dict of phase seconds (and the import lines' text with ``importtime``)."""
    stamps = out_dir / "stamps.json"
    report = out_dir / "report.json"
    output = out_dir / "out.ply"
    for p in (stamps, report, output):
        p.unlink(missing_ok=True)
    env = dict(os.environ, PYTHONPATH=str(root), ARAP_STARTUP_STAMPS=str(stamps))
    cmd = [sys.executable] + (["-X", "importtime"] if importtime else []) + [
        "-c", DRIVER, "run", mesh, "-o", str(output), "--report", str(report)]
    with tempfile.TemporaryFile() as err:
        t_spawn = time.time()
        proc = subprocess.Popen(cmd, cwd=out_dir, env=env, stdout=subprocess.DEVNULL, stderr=err)
        _, status, usage = os.wait4(proc.pid, 0)
        t_end = time.time()
        err.seek(0)
        text = err.read().decode("utf-8", "replace")
    if os.waitstatus_to_exitcode(status) != 0 or not stamps.exists():
        raise SystemExit(f"benchmark_startup: {mesh} failed in {root}: {text.strip()[-400:]}")
    s = json.loads(stamps.read_text())
    r = json.loads(report.read_text())
    t = r["timings"]
    phases = {"python start": s["ready"] - t_spawn, "command line import + parse": s["cli"] - s["ready"],
              "run: imports and set-up before the map": s["main"] - s["cli"] - t["total"]}
    staged = 0.0
    for name, keys in STAGES:
        phases[name] = sum(t.get(k, 0.0) for k in keys)
        staged += phases[name]
    phases["map_file's rest (report, checks)"] = t["total"] - staged
    phases["exit"] = t_end - s["main"]
    phases["whole command (wall)"] = t_end - t_spawn
    phases["whole command (CPU user + sys)"] = usage.ru_utime + usage.ru_stime
    facts = {"vertices": r["vertices"], "faces": r["faces"], "modules": s["modules"],
             "polish_iterations": (r.get("polish") or {}).get("iterations"),
             "D_rigidity": r["metrics"]["D_rigidity"]}
    return phases, facts, (text if importtime else None)


def import_table(text):
    """{segment: {group: ms}} of ``-X importtime`` output, by the driver's marks."""
    segment = "python start"
    out = {}
    for line in text.splitlines():
        if line.startswith("##mark"):
            segment = {"ready": "command line", "cli": "run path"}[line.split()[1]]
            continue
        if not line.startswith("import time:") or "self [us]" in line:
            continue
        self_us, _cum, name = line[len("import time:"):].split("|")
        name = name.strip()
        top = name.split(".")[0]
        group = next((g for g, tops in GROUPS if top in tops), "the rest")
        if segment == "run path" and name == "meshlab_arap_sphere.apps.pipeline":
            out.setdefault(segment, {}).setdefault(group, 0.0)
            out[segment][group] += int(self_us) / 1000.0
            segment = "during the map"
            continue
        out.setdefault(segment, {}).setdefault(group, 0.0)
        out[segment][group] += int(self_us) / 1000.0
    return out


def measure(roots, mesh, repeat, work):
    dirs = []
    for k, root in enumerate(roots):
        d = work / f"tree{k}"
        d.mkdir(exist_ok=True)
        dirs.append(d)
        run_once(root, mesh, d)                 # loads (or compiles) the kernels
    runs = [[] for _ in roots]
    for _ in range(repeat):
        for k, root in enumerate(roots):
            runs[k].append(run_once(root, mesh, dirs[k]))
    tables = [[] for _ in roots]
    for _ in range(IMPORT_RUNS):
        for k, root in enumerate(roots):
            tables[k].append(import_table(run_once(root, mesh, dirs[k], importtime=True)[2]))
    imports = [{seg: {group: statistics.median(t.get(seg, {}).get(group, 0.0) for t in runs)
                      for group in [g for g, _ in GROUPS] + ["the rest"]}
                for seg in ("python start", "command line", "run path", "during the map")}
               for runs in tables]
    results = []
    for k in range(len(roots)):
        phases = {name: statistics.median(r[0][name] for r in runs[k]) for name in runs[k][0][0]}
        spread = [r[0]["whole command (wall)"] for r in runs[k]]
        results.append({"phases": phases, "facts": runs[k][0][1], "imports": imports[k],
                         "wall_spread": (min(spread), max(spread))})
    return results


def print_mesh(mesh, results, labels):
    facts = results[0]["facts"]
    print(f"\n{os.path.basename(mesh)}: {facts['vertices']} vertices, {facts['faces']} faces, "
          f"polish {facts['polish_iterations']} iterations, D_rigidity {facts['D_rigidity']:.4f}\n")
    print("| phase | " + " | ".join(f"{lab} s" for lab in labels) + " |")
    print("|---|" + "---|" * len(labels))
    for name in results[0]["phases"]:
        print(f"| {name} | " + " | ".join(f"{r['phases'][name]:.3f}" for r in results) + " |")
    print("| wall min–max | " + " | ".join(f"{r['wall_spread'][0]:.2f}–{r['wall_spread'][1]:.2f}"
                                          for r in results) + " |")
    print("\nImports (ms of their own time under -X importtime):\n")
    segments = ["python start", "command line", "run path", "during the map"]
    print("| package | " + " | ".join(f"{seg}: {lab}" for seg in segments for lab in labels) + " |")
    print("|---|" + "---|" * (len(segments) * len(labels)))
    for group in [g for g, _ in GROUPS] + ["the rest"]:
        cells = [results[k]["imports"].get(seg, {}).get(group, 0.0)
                 for seg in segments for k in range(len(labels))]
        if any(c >= 0.05 for c in cells):
            print(f"| {group} | " + " | ".join(f"{c:.0f}" for c in cells) + " |")
    for lab, r in zip(labels, results):
        imported = [name for name, there in r["facts"]["modules"].items() if there]
        print(f"\n{lab}: imported {', '.join(imported) or 'none'} of "
              f"{', '.join(r['facts']['modules'])}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("meshes", nargs="*", metavar="MESH")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--compare", metavar="REV")
    ap.add_argument("--against", metavar="DIR")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    meshes = [os.path.abspath(m) for m in args.meshes] or DEFAULT_MESHES
    roots, labels, tree = [REPO], ["now"], None
    if args.compare:
        tree = worktree(args.compare)
        roots.append(pathlib.Path(tree))
        labels.append(args.compare)
    elif args.against:
        roots.append(pathlib.Path(args.against).resolve())
        labels.append(os.path.basename(str(roots[-1])))
    for root in roots:
        byte_compile(root)
    everything = {}
    work = pathlib.Path(tempfile.mkdtemp(prefix="arap-startup-"))
    try:
        for mesh in meshes:
            speed = machine_speed()
            results = measure(roots, mesh, args.repeat, work)
            print(f"\nmachine: a 3M-addition Python loop took {speed:.3f} s before {os.path.basename(mesh)}")
            print_mesh(mesh, results, labels)
            everything[mesh] = {"machine_loop_seconds": speed,
                                **{lab: r for lab, r in zip(labels, results)}}
    finally:
        if tree is not None:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", tree],
                           capture_output=True)
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(everything, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
