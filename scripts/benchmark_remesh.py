#!/usr/bin/env python3
"""Remesh and render every mapped mesh; print a Markdown table (issue 6 figures).

usage: python scripts/benchmark_remesh.py SPHERE_DIR [--level 6] [--size 1600x800]

SPHERE_DIR holds ``<stem>.sphere.ply`` and ``<stem>.cleaned.ply`` pairs, as
written by ``python scripts/benchmark.py --out SPHERE_DIR``.  For each pair:
``arap-sphere remesh CLEANED --sphere SPHERE --level L`` (vertices, closed
genus 0, two-sided Hausdorff RMS / max as a fraction of the bounding-box
diagonal, seconds without the sphere computation) and ``arap-sphere render``
(seconds, from a decimated copy for large meshes).  A measuring tool, not a test.
"""
import argparse
import glob
import json
import os
import pathlib
import sys
import tempfile
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("spheres", metavar="SPHERE_DIR")
    ap.add_argument("--level", type=int, default=6)
    ap.add_argument("--size", default="1600x800")
    args = ap.parse_args(argv)
    from meshlab_arap_sphere.cli import main as cli

    out = tempfile.mkdtemp(prefix="arap-remesh-")
    print("| mesh | V | remesh V | closed genus 0 | RMS / diag | max / diag | remesh s | render s |")
    print("|---|---|---|---|---|---|---|---|")
    for sphere in sorted(glob.glob(os.path.join(args.spheres, "*.sphere.ply"))):
        stem = os.path.basename(sphere)[: -len(".sphere.ply")]
        cleaned = os.path.join(args.spheres, stem + ".cleaned.ply")
        if not os.path.exists(cleaned):
            continue
        report_path = os.path.join(out, stem + ".remesh.json")
        t = time.perf_counter()
        code = cli(["remesh", cleaned, "-o", os.path.join(out, stem + ".remesh.ply"),
                    "--level", str(args.level), "--sphere", sphere, "--report", report_path])
        t_remesh = time.perf_counter() - t
        t = time.perf_counter()
        cli(["render", cleaned, sphere, "-o", os.path.join(out, stem + ".png"),
             "--size", args.size])
        t_render = time.perf_counter() - t
        if code != 0:
            print(f"| {stem} | remesh failed (exit {code}) |")
            continue
        r = json.loads(open(report_path).read())
        h = r["hausdorff"]
        print(f"| {stem} | {r.get('input_vertices', '')} | {r['vertices']} | "
              f"{'yes' if r.get('genus') == 0 else 'no'} | {100 * h['rms_rel']:.3f} % | "
              f"{100 * h['max_rel']:.3f} % | {t_remesh:.1f} | {t_render:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
