#!/usr/bin/env python3
"""Benchmark the whole chain on the shared clean meshes; print a Markdown table.

usage: python scripts/benchmark.py [MESH ...] [--shared DIR] [--jobs N] [--out DIR]
       [--init conformal] [--max-iterations N] [--hierarchy auto|off|LEVELS]
       [--polish on|off] [--json results.json]
       [--scaling 5000,20000,134345,500000] [--plot time.png]

For every mesh: vertices, seconds per stage (load, clean, hierarchy with the
coarse level sizes, init, ARAP, repair, polish, save, total), peak memory of
the process, loop and polish iterations, the three measures (area-matched, as
../shared/tools/sphere_eval.py prints them), collapse share, flips, and the
limits from the core issue next to the paper's Table 2/3 values where it has
the model.  When ../shared/tools/sphere_eval.py exists it is run on the written
files as an independent check and its D_rigidity is printed too.

With ``--scaling N1,N2,...`` it instead maps igea at those vertex counts
(decimated with fast-simplification below 134k, midpoint-subdivided and
decimated back above: igea subdivided once has ~537k vertices) and, with
``--plot``, writes a log-log PNG of seconds against vertices with the fitted
growth exponent.

This is a measuring tool, not a test: run it by hand, paste the table into the
README.
"""
import argparse
import concurrent.futures
import json
import os
import pathlib
import subprocess
import sys
import tempfile

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

MESHES = ["fish_low_resolution.obj", "spot.obj", "fandisk.off", "hand_closed.obj", "bimba.obj",
          "max-planck.obj", "moai.obj", "blob.off", "bumpy-cube.obj", "bunny_hr.obj", "igea.ply"]

# D_rigidity limit, D_angle limit (None: no paper value), paper Table 3 "Ours", paper Table 1 s
LIMITS = {
    "fish_low_resolution.obj": (0.678, None, None, None),
    "spot.obj": (0.692, None, None, None),
    "fandisk.off": (0.1426, 2.1915, 0.1426, 10.79),
    "hand_closed.obj": (0.993, None, None, 1246.84),
    "bimba.obj": (0.5111, 2.1011, 0.5111, 654.87),
    "max-planck.obj": (0.0947, 2.0805, 0.0947, 655.93),
    "moai.obj": (0.2148, 2.1446, 0.2148, 49.92),
    "blob.off": (0.0216, 2.5806, 0.1845, 62.61),
    "bumpy-cube.obj": (0.0709, None, 0.0160, 156.62),
    "bunny_hr.obj": (0.472, None, None, 708.89),
    "igea.ply": (0.0396, None, None, None),
    "igea_faces.ply": (0.0396, None, None, None),
}


def run_one(path, out_dir, init, max_iterations, checker, similarity=0.0, hierarchy="auto",
            polish=True):
    from meshlab_arap_sphere.errors import ArapSphereError
    from meshlab_arap_sphere.apps.pipeline import map_file

    name = os.path.basename(path)
    stem = os.path.splitext(name)[0]
    sphere = os.path.join(out_dir, stem + ".sphere.ply")
    cleaned = os.path.join(out_dir, stem + ".cleaned.ply")
    row = {"mesh": name}
    try:
        report = map_file(path, sphere, init=init, cleaned_path=cleaned,
                          max_iterations=max_iterations, similarity=similarity,
                          hierarchy=hierarchy, polish=polish)
    except ArapSphereError as exc:
        row["error"] = str(exc)
        return row
    import resource

    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0   # kB on Linux
    row.update(vertices=report["vertices"], iterations=report["iterations"], peak_mb=peak_mb,
               timings=report["timings"], metrics=report["metrics"],
               certificate=report["certificate"], init=report["init"]["used"],
               levels=[level["vertices"] for level in
                       report["init"].get("hierarchy", {}).get("levels", [])],
               radius=report["radius"],
               polish_iterations=(report.get("polish") or {}).get("iterations"))
    if checker:
        out = subprocess.run([sys.executable, checker, cleaned, sphere, "--json"],
                             capture_output=True, text=True)
        try:
            row["checker"] = json.loads(out.stdout)
        except json.JSONDecodeError:
            row["checker_error"] = out.stderr.strip()[-300:]
    return row


def igea_at(n_target, shared, out_dir):
    """Write igea resized to about ``n_target`` vertices; return the path."""
    import numpy as np
    import pymeshlab
    import fast_simplification

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(pathlib.Path(shared) / "meshes" / "clean" / "igea.ply"))
    while ms.current_mesh().vertex_number() < n_target:
        ms.meshing_surface_subdivision_midpoint(iterations=1, threshold=pymeshlab.PureValue(0.0))
    m = ms.current_mesh()
    V, F = m.vertex_matrix(), m.face_matrix()
    if len(V) > 1.02 * n_target:
        V, F = fast_simplification.simplify(V, F.astype(np.int32),
                                            target_reduction=1.0 - n_target / len(V))
    path = os.path.join(out_dir, f"igea_{len(V)}.ply")
    out = pymeshlab.MeshSet()
    out.add_mesh(pymeshlab.Mesh(np.asarray(V, float), np.asarray(F, np.int32)))
    out.save_current_mesh(path, binary=True, save_vertex_color=False, save_vertex_normal=False)
    return path


def plot_scaling(rows, path):
    """Log-log seconds (total) against vertices, with the least-squares exponent."""
    import numpy as np
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if "error" not in r]
    n = np.array([r["vertices"] for r in ok], float)
    t = np.array([r["timings"]["total"] for r in ok], float)
    slope = np.polyfit(np.log(n), np.log(t), 1)[0] if len(ok) > 1 else float("nan")
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.loglog(n, t, "o-", label=f"whole CLI run (slope {slope:.2f})")
    ax.loglog(n, t[0] * n / n[0], ":", color="gray", label="n^1")
    ax.set_xlabel("vertices")
    ax.set_ylabel("seconds")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return slope


def fmt(x, spec=".4f"):
    return "–" if x is None else format(x, spec)


def _hierarchy_cell(row, timings):
    """Seconds of the coarse levels and their sizes, or '–' when not used."""
    if not row.get("levels"):
        return "–"
    return f"{timings.get('hierarchy', 0):.2f} ({'→'.join(map(str, row['levels'][:-1]))})"


def table(rows):
    head = ("| mesh | V | load | clean | hierarchy | init | ARAP | repair | polish | save | total s | "
            "peak MB | it | polish it | "
            "D_area | D_angle (≤) | D_rigidity (≤) | checker D_rig | collapse | flips | degree | paper s |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['mesh']} | error: {r['error']} |")
            continue
        t, m, c = r["timings"], r["metrics"], r["certificate"]
        lim = LIMITS.get(r["mesh"], (None, None, None, None))
        chk = r.get("checker", {}).get("area_matched", {}).get("D_rigidity")
        lines.append(
            f"| {r['mesh']} | {r['vertices']} | {t.get('load', 0):.2f} | {t.get('clean', 0):.2f} | "
            f"{_hierarchy_cell(r, t)} | {t.get('init', 0):.2f} | {t.get('arap', 0):.2f} | {t.get('repair', 0):.2f} | "
            f"{fmt(t.get('polish'), '.2f')} | "
            f"{t.get('save', 0):.2f} | {t.get('total', 0):.1f} | {r.get('peak_mb', 0):.0f} | "
            f"{r['iterations']} | {fmt(r.get('polish_iterations'), 'd')} | "
            f"{m['D_area']:.4f} | {m['D_angle']:.4f} ({fmt(lim[1])}) | "
            f"{m['D_rigidity']:.4f} ({fmt(lim[0])}) | {fmt(chk)} | {m['collapse_share']:.4f} | "
            f"{c['flipped']} | {c['degree']:.6f} | {fmt(lim[3], '.0f')} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("meshes", nargs="*", help="mesh names in the shared clean folder, or paths")
    ap.add_argument("--shared", default=str(REPO.parent / "shared"))
    ap.add_argument("--jobs", type=int, default=1, help="meshes mapped in parallel (default 1, "
                    "so per-stage times are not disturbed)")
    ap.add_argument("--out", help="folder for the written maps (default: a temp folder)")
    ap.add_argument("--init", default="auto")
    ap.add_argument("--max-iterations", type=int, default=300)
    ap.add_argument("--similarity", type=float, default=0.0,
                    help="ASAP blend weight (0: the paper's energy)")
    ap.add_argument("--hierarchy", default="auto", help="auto (default), off or LEVELS")
    ap.add_argument("--polish", choices=("on", "off"), default="on",
                    help="on (default): the chain's polish stage; off: the loop's own map")
    ap.add_argument("--json", help="also write the raw results here")
    ap.add_argument("--scaling", help="comma-separated vertex counts of resized igea meshes")
    ap.add_argument("--plot", help="with --scaling: log-log PNG of time against vertices")
    args = ap.parse_args(argv)
    clean = pathlib.Path(args.shared) / "meshes" / "clean"
    names = args.meshes or MESHES
    paths = [n if os.path.exists(n) else str(clean / n) for n in names]
    if args.scaling:
        scratch = args.out or tempfile.mkdtemp(prefix="arap-bench-")
        os.makedirs(scratch, exist_ok=True)
        paths = [igea_at(int(n), args.shared, scratch) for n in args.scaling.split(",")]
    checker = pathlib.Path(args.shared) / "tools" / "sphere_eval.py"
    checker = str(checker) if checker.exists() else None
    out_dir = args.out or tempfile.mkdtemp(prefix="arap-bench-")
    os.makedirs(out_dir, exist_ok=True)
    # one process per mesh, so the peak memory column is that mesh's alone
    # (spawned, not forked: a forked child would count its parent's memory)
    import multiprocessing

    with concurrent.futures.ProcessPoolExecutor(
            max_workers=args.jobs, max_tasks_per_child=1,
            mp_context=multiprocessing.get_context("spawn")) as pool:
        hierarchy = args.hierarchy if args.hierarchy in ("auto", "off") else int(args.hierarchy)
        futures = [pool.submit(run_one, p, out_dir, args.init, args.max_iterations, checker,
                               args.similarity, hierarchy, args.polish == "on") for p in paths]
        rows = []
        for fut in futures:
            rows.append(fut.result())
            print(f"done: {rows[-1]['mesh']}", file=sys.stderr, flush=True)
    print(table(rows))
    if args.scaling and args.plot:
        slope = plot_scaling(rows, args.plot)
        print(f"\ngrowth exponent (log-log slope of total seconds): {slope:.2f}; plot: {args.plot}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
