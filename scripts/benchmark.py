#!/usr/bin/env python3
"""Benchmark whole command-line runs; print Markdown tables (medians of repeated runs).

usage: python scripts/benchmark.py [MESH ...] [--set clean|hard|all] [--repeat N]
       [--compare REV] [--meshes DIR] [--json OUT] [--out DIR] [--scaling N1,N2,...]
       [--plot PNG] [-- RUN OPTIONS ...]

Every measurement is one ``arap-sphere run MESH -o ... --cleaned ... --report ...``
in a fresh process, as a user runs it: wall seconds (median of ``--repeat``
runs, after one untimed run that loads the compiled kernels), the child's peak
memory, the stages' seconds from the report of the median run, the start used
and its levels, the loop's iterations on the input mesh, the polish's
iterations, the measures (area matched) and the certificate.  When
``sphere_eval.py`` (the independent checker) is found beside the meshes
(``DIR/../tools``) it is run on the written files and its D_rigidity is shown.

``--compare REV`` also runs the same meshes with the package of git revision
REV (checked out in a temporary worktree) and prints before / after; the
timed runs of the two alternate, mesh by mesh, so that the machine's drift
(this 2-core machine's speed moves by up to 30 % within minutes) hits both.
The time of a fixed pure-Python loop before each mesh's runs is printed under
the tables, its range over the session: a rough sign of the machine's state
(whole stretches run 1.5-3x slower; it missed one that slowed only the
numeric runs).
Both trees are byte-compiled first (``compileall``), as ``pip install .`` does:
run from a source tree under PYTHONDONTWRITEBYTECODE=1 (CI's setting), every
process would otherwise compile the package's modules again (0.07-0.1 s).
``--out DIR`` keeps each mesh's ``<stem>.sphere.ply``, ``<stem>.cleaned.ply``
and report there (``scripts/benchmark_remesh.py DIR`` reads them).
``--scaling N1,N2,...`` maps igea resized to those vertex counts (decimated
below 134k, midpoint-subdivided then decimated above) and, with ``--plot``,
writes seconds against vertices on log-log axes with the fitted exponent.

Meshes are names in DIR/clean, DIR/hard or DIR/dirty (DIR: --meshes, else
$ARAP_SPHERE_MESHES, else ../shared/meshes beside the checkout) or paths.
This measures; it is not a test.
"""
import argparse
import compileall
import json
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
CLEAN = ["fish_low_resolution.obj", "spot.obj", "fandisk.off", "hand_closed.obj", "bimba.obj",
         "max-planck.obj", "moai.obj", "blob.off", "bumpy-cube.obj", "bunny_hr.obj", "igea.ply"]
HARD = ["human_woman.obj", "cat-low-resolution.obj", "plane.obj", "spheretext.ply"]


def mesh_dir(args):
    return pathlib.Path(args.meshes or os.environ.get("ARAP_SPHERE_MESHES")
                        or REPO.parent / "shared" / "meshes")


def resolve(name, folder):
    if os.path.exists(name):
        return os.path.abspath(name)
    for kind in ("clean", "hard", "dirty"):
        if (folder / kind / name).exists():
            return str(folder / kind / name)
    raise SystemExit(f"benchmark: no mesh {name!r} in {folder}/{{clean,hard,dirty}}")


def run_once(package_root, mesh, out_dir, extra):
    """One CLI run in a fresh process: (wall seconds, peak MB, report or None, stderr tail, paths)."""
    stem = pathlib.Path(mesh).stem
    sphere, cleaned = out_dir / f"{stem}.sphere.ply", out_dir / f"{stem}.cleaned.ply"
    report = out_dir / f"{stem}.report.json"
    for p in (sphere, cleaned, report):
        p.unlink(missing_ok=True)
    env = dict(os.environ, PYTHONPATH=str(package_root))
    cmd = [sys.executable, "-m", "meshlab_arap_sphere", "run", mesh, "-o", str(sphere),
           "--cleaned", str(cleaned), "--report", str(report), *extra]
    with tempfile.TemporaryFile() as err:
        t = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=out_dir, env=env, stdout=subprocess.DEVNULL, stderr=err)
        _, status, usage = os.wait4(proc.pid, 0)      # this child's own peak memory
        seconds = time.perf_counter() - t
        proc.returncode = os.waitstatus_to_exitcode(status)
        err.seek(0)
        tail = (err.read().decode("utf-8", "replace").strip().splitlines() or [""])[-1]
    data = json.loads(report.read_text()) if report.exists() and proc.returncode == 0 else None
    return seconds, usage.ru_maxrss / 1024.0, data, tail, (sphere, cleaned)


def machine_speed():
    """Seconds of a fixed pure-Python loop (median of 3): how fast the machine is right now.

    On a shared machine whole stretches run slower; printed beside the tables,
    it is a rough sign of the state they were measured in (not a correction:
    a stretch can slow the numeric runs and not this loop).
    """
    def once():
        t, total = time.perf_counter(), 0
        for i in range(3_000_000):
            total += i
        return time.perf_counter() - t
    return statistics.median(once() for _ in range(3))


def byte_compile(package_root):
    """Write the package's bytecode under ``package_root`` as an installation has it."""
    compileall.compile_dir(str(pathlib.Path(package_root) / "meshlab_arap_sphere"), quiet=1)


def measure(package_roots, mesh, out_dirs, extra, repeat, checker):
    """One result row per package root: medians of ``repeat`` timed runs after one untimed run each.

    With several roots (``--compare``) the timed runs alternate between them, so a
    machine that speeds up or slows down during the measurement affects both alike.
    """
    for root, out_dir in zip(package_roots, out_dirs):
        run_once(root, mesh, out_dir, extra)                    # loads (or compiles) the kernels
    runs = [[] for _ in package_roots]
    for _ in range(repeat):
        for k, (root, out_dir) in enumerate(zip(package_roots, out_dirs)):
            runs[k].append(run_once(root, mesh, out_dir, extra))
    return [_row(mesh, r, checker if k == 0 else None) for k, r in enumerate(runs)]


def _row(mesh, runs, checker):
    """The result row of one mesh's timed runs (the median run's report)."""
    seconds = [r[0] for r in runs]
    median = sorted(runs, key=lambda r: r[0])[len(runs) // 2]
    _, peak, report, tail, (sphere, cleaned) = median
    row = {"mesh": os.path.basename(mesh), "seconds": statistics.median(seconds),
           "spread": (min(seconds), max(seconds)), "peak_mb": peak}
    if report is None:
        row["error"] = tail
        return row
    init = report.get("init") or {}
    row.update(vertices=report["vertices"], timings=report["timings"], metrics=report["metrics"],
               certificate=report["certificate"], start=init.get("used"),
               levels=len((init.get("progressive") or init.get("hierarchy") or {}).get("levels", []))
               or None,
               iterations=report["iterations"],
               polish_iterations=(report.get("polish") or {}).get("iterations"))
    if checker:
        out = subprocess.run([sys.executable, checker, str(cleaned), str(sphere), "--json"],
                             capture_output=True, text=True)
        try:
            row["checker"] = json.loads(out.stdout)["area_matched"]["D_rigidity"]
        except (json.JSONDecodeError, KeyError):
            row["checker"] = None
    return row


def fmt(x, spec=".4f"):
    return "–" if x is None else format(x, spec)


def table(rows):
    head = ("| mesh | V | s (min–max) | peak MB | load | clean | start | init s | loop | polish | "
            "save | loop it | polish it | D_rigidity | checker | D_angle | D_area | collapse | "
            "certified |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['mesh']} | error: {r['error']} |")
            continue
        t, m, c = r["timings"], r["metrics"], r["certificate"]
        start = (r["start"] or "?") + (f" ({r['levels']} levels)" if r.get("levels") else "")
        init_s = t.get("init", 0.0) + t.get("hierarchy", 0.0) + t.get("progressive", 0.0)
        lines.append(
            f"| {r['mesh']} | {r['vertices']} | {r['seconds']:.2f} ({r['spread'][0]:.2f}–"
            f"{r['spread'][1]:.2f}) | {r['peak_mb']:.0f} | {t.get('load', 0):.2f} | "
            f"{t.get('clean', 0):.2f} | {start} | {init_s:.2f} | {t.get('arap', 0):.2f} | "
            f"{fmt(t.get('polish'), '.2f')} | {t.get('save', 0):.2f} | {r['iterations']} | "
            f"{fmt(r.get('polish_iterations'), 'd')} | {m['D_rigidity']:.4f} | "
            f"{fmt(r.get('checker'))} | {m['D_angle']:.4f} | {m['D_area']:.4f} | "
            f"{m['collapse_share']:.4f} | {'yes' if c['certified'] else 'NO'} |")
    return "\n".join(lines)


def compare_table(before, after, rev):
    lines = [f"| mesh | s at {rev} | s now | ratio | loop it | polish it | D_rigidity |",
             "|---|---|---|---|---|---|---|"]
    for b, a in zip(before, after):
        def cell(key, spec):
            return (f"{fmt(b.get(key), spec)} → {fmt(a.get(key), spec)}")
        ratio = (a["seconds"] / b["seconds"]) if "error" not in a and "error" not in b else None
        rig = (f"{fmt(b.get('metrics', {}).get('D_rigidity'))} → "
               f"{fmt(a.get('metrics', {}).get('D_rigidity'))}")
        lines.append(f"| {a['mesh']} | {fmt(b.get('seconds'), '.2f')} | {fmt(a.get('seconds'), '.2f')} "
                     f"| {fmt(ratio, '.2f')} | {cell('iterations', 'd')} | "
                     f"{cell('polish_iterations', 'd')} | {rig} |")
    return "\n".join(lines)


def worktree(rev):
    """A temporary checkout of ``rev``; returns its path (removed at exit by the caller)."""
    path = tempfile.mkdtemp(prefix="arap-bench-rev-")
    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", path, rev],
                   check=True, capture_output=True)
    return path


def igea_at(n_target, folder, out_dir):
    """igea resized to about ``n_target`` vertices, written as binary PLY; returns the path."""
    sys.path.insert(0, str(REPO))
    import numpy as np
    import fast_simplification
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(folder / "clean" / "igea.ply"))
    while ms.current_mesh().vertex_number() < n_target:
        ms.meshing_surface_subdivision_midpoint(iterations=1, threshold=pymeshlab.PureValue(0.0))
    m = ms.current_mesh()
    V, F = m.vertex_matrix(), m.face_matrix()
    if len(V) > 1.02 * n_target:
        V, F = fast_simplification.simplify(V, F.astype(np.int32), target_reduction=1.0 - n_target / len(V))
    path = os.path.join(out_dir, f"igea_{len(V)}.ply")
    out = pymeshlab.MeshSet()
    out.add_mesh(pymeshlab.Mesh(np.asarray(V, float), np.asarray(F, np.int32)))
    out.save_current_mesh(path, binary=True, save_vertex_color=False, save_vertex_normal=False)
    return path


def resized_igeas(sizes, folder, out_dir):
    """:func:`igea_at` for each size, in a spawned process: this one stays small, since a run's
    peak memory (``wait4``) counts the pages its process was forked with (a 30k run showed
    2014 MB after the 2.15M mesh was made here)."""
    import multiprocessing

    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return pool.starmap(igea_at, [(n, folder, out_dir) for n in sizes])


def plot_scaling(rows, path):
    import numpy as np
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if "error" not in r]
    n = np.array([r["vertices"] for r in ok], float)
    t = np.array([r["seconds"] for r in ok], float)
    slope = np.polyfit(np.log(n), np.log(t), 1)[0] if len(ok) > 1 else float("nan")
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.loglog(n, t, "o-", label=f"whole run (fitted slope {slope:.2f})")
    ax.loglog(n, t[0] * n / n[0], ":", color="gray", label="n^1")
    ax.set_xlabel("vertices")
    ax.set_ylabel("seconds")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return slope


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("meshes_", nargs="*", metavar="MESH")
    ap.add_argument("--set", choices=("clean", "hard", "all"), default=None)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--compare", metavar="REV")
    ap.add_argument("--meshes", help="folder with clean/, hard/, dirty/")
    ap.add_argument("--json")
    ap.add_argument("--out", help="keep the written spheres, cleaned meshes and reports here")
    ap.add_argument("--scaling")
    ap.add_argument("--plot")
    args = ap.parse_args(argv)
    folder = mesh_dir(args)
    names = args.meshes_ or {"clean": CLEAN, "hard": HARD, "all": CLEAN + HARD, None: CLEAN}[args.set]
    if args.out:
        out_dir = pathlib.Path(args.out)
        out_dir.mkdir(parents=True, exist_ok=True)
    else:
        out_dir = pathlib.Path(tempfile.mkdtemp(prefix="arap-bench-"))
    paths = (resized_igeas([int(n) for n in args.scaling.split(",")], folder, str(out_dir))
             if args.scaling else [resolve(n, folder) for n in names])
    checker = folder.parent / "tools" / "sphere_eval.py"
    checker = str(checker) if checker.exists() else None
    byte_compile(REPO)
    speeds = []
    roots, dirs, tree = [REPO], [out_dir], None
    if args.compare:
        tree = worktree(args.compare)
        byte_compile(tree)
        roots.append(pathlib.Path(tree))
        dirs.append(out_dir / "before")
        dirs[-1].mkdir(exist_ok=True)
    rows, before = [], []
    try:
        for path in paths:
            speeds.append(machine_speed())
            measured = measure(roots, path, dirs, extra, args.repeat, checker)
            rows.append(measured[0])
            before.extend(measured[1:])
            shown = " ".join(f"{r['seconds']:.2f} s" for r in measured)
            print(f"done: {rows[-1]['mesh']} {shown}", file=sys.stderr, flush=True)
    finally:
        if tree is not None:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", tree],
                           capture_output=True)
    print(table(rows))
    print(f"\nmachine: a 3M-addition Python loop took {min(speeds):.3f}-{max(speeds):.3f} s "
          f"(before each mesh; {statistics.median(speeds):.3f} s median)")
    result = {"rows": rows, "machine_loop_seconds": speeds}
    if args.compare:
        print()
        print(compare_table(before, rows, args.compare))
        result["before"] = before
    if args.scaling and args.plot:
        print(f"\ngrowth exponent (log-log slope of seconds): {plot_scaling(rows, args.plot):.2f}")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
