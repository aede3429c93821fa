#!/usr/bin/env python3
"""Measure ``arap-sphere batch`` throughput (meshes per minute) for several ``-j`` values.

usage: python scripts/batch_throughput.py [--shared DIR] [--jobs 1 2] [--meshes NAME ...]
       [--all] [--json results.json] [-- extra batch options]

The shared clean meshes are copied into a temporary INDIR (symlinks would point
outside INDIR and be skipped by the batch), then the batch runs once per -j
value into a fresh OUTDIR, timed by wall clock from process start to exit.
Default meshes: the shared clean set up to bunny_hr.obj (igea.ply, ~40 s on
its own, and its igea_faces.ply twin left out); ``--all`` adds them.  The
1-minute load average before and after each run is printed too, because on a
shared machine other work skews the numbers.  A measuring tool, not a test.
"""
import argparse
import csv
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
UP_TO_BUNNY = ["fish_low_resolution.obj", "spot.obj", "fandisk.off", "hand_closed.obj",
               "bimba.obj", "max-planck.obj", "moai.obj", "blob.off", "bumpy-cube.obj",
               "bunny_hr.obj"]
LARGE = ["igea.ply"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", default=str(REPO.parent / "shared"))
    ap.add_argument("--jobs", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--meshes", nargs="+")
    ap.add_argument("--all", action="store_true", help="also igea.ply")
    ap.add_argument("--json", help="write the measurements here")
    ap.add_argument("extra", nargs="*", help="extra batch options (after --)")
    args = ap.parse_args(argv)

    clean = pathlib.Path(args.shared) / "meshes" / "clean"
    names = args.meshes or (UP_TO_BUNNY + (LARGE if args.all else []))
    results = []
    with tempfile.TemporaryDirectory(prefix="arap-batch-throughput-") as tmp:
        indir = pathlib.Path(tmp) / "in"
        indir.mkdir()
        for name in names:
            shutil.copyfile(clean / name, indir / name)
        env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        for j in args.jobs:
            out = pathlib.Path(tmp) / f"out_j{j}"
            load0 = os.getloadavg()[0]
            t0 = time.perf_counter()
            proc = subprocess.run([sys.executable, "-m", "meshlab_arap_sphere", "batch", str(indir),
                                   "-o", str(out), "-j", str(j), *args.extra],
                                  capture_output=True, text=True, env=env)
            wall = time.perf_counter() - t0
            load1 = os.getloadavg()[0]
            with open(out / "summary.csv", newline="") as fh:
                rows = list(csv.DictReader(fh))
            statuses = {r["path"]: r["status"] for r in rows}
            per_mesh = {r["path"]: float(r["seconds"]) for r in rows if r["seconds"]}
            res = {"jobs": j, "meshes": len(rows), "ok": sum(s == "ok" for s in statuses.values()),
                   "wall_s": round(wall, 2), "meshes_per_min": round(len(rows) / wall * 60, 2),
                   "sum_mesh_s": round(sum(per_mesh.values()), 2), "load_before": load0,
                   "load_after": load1, "exit": proc.returncode, "per_mesh_s": per_mesh}
            res["not_ok"] = {r["path"]: f"{r['status']}: {r['reason']}" for r in rows
                             if r["status"] != "ok"}
            results.append(res)
            print(f"-j {j}: {res['meshes']} meshes ({res['ok']} ok) in {wall:.1f} s = "
                  f"{res['meshes_per_min']:.2f} meshes/min (sum of per-mesh times "
                  f"{res['sum_mesh_s']:.1f} s; load {load0:.2f} -> {load1:.2f}; exit {proc.returncode})",
                  flush=True)
            for path, why in res["not_ok"].items():
                print(f"    {path}: {why}", flush=True)
    print("\n| -j | meshes | wall s | meshes/min |\n|---|---|---|---|")
    for r in results:
        print(f"| {r['jobs']} | {r['meshes']} | {r['wall_s']:.1f} | {r['meshes_per_min']:.2f} |")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps({"cpus": os.cpu_count(), "meshes": names,
                                                       "results": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
