#!/usr/bin/env python3
"""Measure ``arap-sphere batch`` throughput against the same maps made in one warm process.

usage: python scripts/batch_throughput.py [--shared DIR] [--sets clean hard]
       [--max-vertices 30000] [--copies 3] [--jobs 1 2] [--meshes NAME ...]
       [--code LABEL=ROOT ...] [--rounds R] [--no-loop] [--json results.json]
       [-- extra batch options]

The shared meshes of the chosen sets up to ``--max-vertices`` vertices are
copied ``--copies`` times into a temporary INDIR (``c1/``, ``c2/``, ...;
symlinks would point outside INDIR and be skipped by the batch).  Each round
then times:

* the in-process loop: one Python process imports the package, sets up the
  steady heap as the command line and the workers do, maps one compiled-size
  mesh untimed (kernels loaded), then calls ``map_file`` on every input in
  turn; the sum of those calls is the reference;
* for every ``--code`` root (default: this repository) and every ``-j``
  value, the whole ``batch`` command, by wall clock from process start to
  exit, into a fresh OUTDIR.

Rounds alternate the code roots, so before/after runs share the machine's
load.  Each run also reports the load: the 1-minute load average and the
cores' busy time not spent by this run (``other``, in cores, from
/proc/stat), because on a shared machine other work skews the numbers.  A
measuring tool, not a test.
"""
import argparse
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import time

REPO = pathlib.Path(__file__).resolve().parents[1]

_LOOP_CODE = r"""
import json, os, sys, time
t0 = time.perf_counter()
from meshlab_arap_sphere.apps.pipeline import map_file
from meshlab_arap_sphere.errors import ArapSphereError
try:                          # the heap of the command line and the batch workers (apps/heap.py)
    from meshlab_arap_sphere.apps.heap import steady_heap
    steady_heap()
except ImportError:           # a revision from before it
    pass
imports = time.perf_counter() - t0
files, out, warm = json.loads(sys.argv[1])
t0 = time.perf_counter()
map_file(warm, os.path.join(out, "warm.ply"))
warmup = time.perf_counter() - t0
times = {}
for i, f in enumerate(files):
    t0 = time.perf_counter()
    try:
        map_file(f, os.path.join(out, f"{i}.sphere.ply"), report_path=os.path.join(out, f"{i}.json"),
                 cleaned_path=os.path.join(out, f"{i}.cleaned.ply"))
    except ArapSphereError:
        pass
    times[f] = time.perf_counter() - t0
print(json.dumps({"imports": imports, "warmup": warmup, "times": times}))
"""


def _busy_seconds():
    """Seconds of CPU time all cores have spent busy since boot (Linux), or None."""
    try:
        with open("/proc/stat", encoding="ascii") as fh:
            fields = [int(x) for x in fh.readline().split()[1:]]
    except OSError:
        return None
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def _timed(cmd, env, cwd):
    """(completed process, wall s, load dict) of one command run in ``cwd``.

    ``cwd`` must not hold a package of the same name: ``python -m`` and
    ``python -c`` put the current folder before PYTHONPATH.
    """
    busy0, kids0, load0 = _busy_seconds(), os.times(), os.getloadavg()[0]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=cwd)
    wall = time.perf_counter() - t0
    busy1, kids1 = _busy_seconds(), os.times()
    ours = (kids1.children_user - kids0.children_user) + (kids1.children_system - kids0.children_system)
    load = {"load_before": load0, "load_after": os.getloadavg()[0], "own_cpu_s": round(ours, 1)}
    if busy0 is not None:
        load["other_cores"] = round(max(0.0, (busy1 - busy0 - ours) / wall), 2)
    return proc, wall, load


def _env(root):
    return dict(os.environ, PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def pick_meshes(shared, sets, max_vertices, names):
    """Paths of the shared meshes to use: ``names``, or every mesh of ``sets`` up to ``max_vertices``."""
    sys.path.insert(0, str(REPO))
    from meshlab_arap_sphere.mesh.io import load_mesh

    found = []
    for s in sets:
        for path in sorted((pathlib.Path(shared) / "meshes" / s).iterdir()):
            if names and path.name not in names:
                continue
            if not names and len(load_mesh(str(path))[0]) > max_vertices:
                continue
            found.append(path)
    return found


def run_loop(files, tmp, root):
    """The in-process reference: {'imports', 'warmup', 'times': {file: s}, 'sum_s', load...}."""
    out = pathlib.Path(tmp) / "loop_out"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir()
    warm = next((f for f in files if "spot" in f), files[0])
    proc, wall, load = _timed([sys.executable, "-c", _LOOP_CODE, json.dumps([files, str(out), warm])],
                              _env(root), tmp)
    if proc.returncode != 0:
        raise SystemExit(f"in-process loop failed:\n{proc.stderr}")
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    res.update(load, wall_s=round(wall, 2), sum_s=round(sum(res["times"].values()), 2),
               meshes=len(files))
    return res


def run_batch(indir, tmp, label, root, jobs, extra):
    out = pathlib.Path(tmp) / f"out_{label}_j{jobs}"
    shutil.rmtree(out, ignore_errors=True)
    proc, wall, load = _timed([sys.executable, "-m", "meshlab_arap_sphere", "batch", str(indir),
                               "-o", str(out), "-j", str(jobs), *extra], _env(root), tmp)
    if not (out / "summary.json").exists():
        raise SystemExit(f"{label} -j {jobs}: no summary (exit {proc.returncode}):\n{proc.stderr}")
    rows = json.loads((out / "summary.json").read_text())["inputs"]
    res = {"code": label, "jobs": jobs, "meshes": len(rows),
           "ok": sum(r["status"] == "ok" for r in rows), "exit": proc.returncode,
           "wall_s": round(wall, 2), "meshes_per_min": round(len(rows) / wall * 60, 2),
           "sum_mesh_s": round(sum(r["seconds"] or 0 for r in rows), 2), **load}
    res["not_ok"] = {r["path"]: f"{r['status']}: {r['reason']}" for r in rows if r["status"] != "ok"}
    return res


def _describe_load(r):
    other = f", other work {r['other_cores']:.2f} cores" if "other_cores" in r else ""
    return f"load {r['load_before']:.2f} -> {r['load_after']:.2f}{other}"


def print_table(loops, batches):
    ref = {i: lp["sum_s"] for i, lp in enumerate(loops)}
    print("\n| round | run | meshes | wall s | meshes/min | × loop sum | overhead s/mesh | CPU s | load |")
    print("|---|---|---|---|---|---|---|---|---|")
    for i, lp in enumerate(loops):
        print(f"| {i + 1} | in-process loop (sum of map_file) | {lp['meshes']} | {lp['sum_s']:.1f} | "
              f"{lp['meshes'] / lp['sum_s'] * 60:.1f} | 1.00 | 0 | {lp['own_cpu_s']:.0f} | {_describe_load(lp)} |")
        for b in batches:
            if b["round"] != i:
                continue
            ratio = b["wall_s"] / ref[i]
            over = (b["wall_s"] * b["jobs"] - ref[i]) / b["meshes"]
            print(f"| {i + 1} | {b['code']} -j {b['jobs']} | {b['meshes']} | {b['wall_s']:.1f} | "
                  f"{b['meshes_per_min']:.1f} | {ratio:.2f} | {over:.2f} | {b['own_cpu_s']:.0f} | "
                  f"{_describe_load(b)} |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", default=str(REPO.parent / "shared"))
    ap.add_argument("--sets", nargs="+", default=["clean", "hard"])
    ap.add_argument("--max-vertices", type=int, default=30000)
    ap.add_argument("--copies", type=int, default=3)
    ap.add_argument("--jobs", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--meshes", nargs="+", help="these file names instead of --max-vertices")
    ap.add_argument("--code", nargs="+", default=[f"current={REPO}"], metavar="LABEL=ROOT",
                    help="package roots to time the batch of (e.g. before=/tmp/old after=.)")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--no-loop", action="store_true", help="skip the in-process reference")
    ap.add_argument("--json", help="write the measurements here")
    ap.add_argument("--table", help="print the table of an earlier --json file and stop")
    ap.add_argument("extra", nargs="*", help="extra batch options (after --)")
    args = ap.parse_args(argv)
    if args.table:
        data = json.loads(pathlib.Path(args.table).read_text())
        print_table(data["loops"], data["batches"])
        return 0

    codes = [tuple(c.split("=", 1)) for c in args.code]
    sources = pick_meshes(args.shared, args.sets, args.max_vertices, args.meshes)
    loops, batches = [], []
    with tempfile.TemporaryDirectory(prefix="arap-batch-throughput-") as tmp:
        indir = pathlib.Path(tmp) / "in"
        files = []
        for k in range(1, args.copies + 1):
            (indir / f"c{k}").mkdir(parents=True)
            for src in sources:
                shutil.copyfile(src, indir / f"c{k}" / src.name)
                files.append(str(indir / f"c{k}" / src.name))
        print(f"{len(files)} inputs ({len(sources)} meshes x {args.copies}); {os.cpu_count()} cpus",
              flush=True)
        for rnd in range(args.rounds):
            if not args.no_loop:
                lp = run_loop(files, tmp, codes[-1][1])
                loops.append(lp)
                print(f"round {rnd + 1} loop: sum {lp['sum_s']:.1f} s (imports {lp['imports']:.2f} s, "
                      f"warm-up {lp['warmup']:.2f} s; {_describe_load(lp)})", flush=True)
            order = codes if rnd % 2 == 0 else codes[::-1]
            for label, root in order:
                for j in args.jobs:
                    b = run_batch(indir, tmp, label, root, j, args.extra)
                    b["round"] = rnd
                    batches.append(b)
                    print(f"round {rnd + 1} {label} -j {j}: {b['meshes']} meshes ({b['ok']} ok) in "
                          f"{b['wall_s']:.1f} s = {b['meshes_per_min']:.1f}/min "
                          f"({_describe_load(b)}; exit {b['exit']})", flush=True)
                    for path, why in b["not_ok"].items():
                        print(f"    {path}: {why}", flush=True)
    if loops:
        print_table(loops, batches)
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(
            {"cpus": os.cpu_count(), "meshes": [s.name for s in sources], "copies": args.copies,
             "loops": loops, "batches": batches}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
