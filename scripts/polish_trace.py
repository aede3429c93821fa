#!/usr/bin/env python3
"""Trace every polish of one mapping: iterations, line-search work, time per iteration.

usage: python scripts/polish_trace.py MESH [--min-vertices N] [--json OUT] [-- KEY=VALUE ...]

Runs ``parametrize`` on MESH in this process (the options after ``--``
are ``MappingOptions`` fields, e.g. ``init=conformal``). Every call of
``polish.polish_map`` is counted: the progressive start's optimised levels,
the input mesh's polish, and the polish of a second start. Then one Markdown
row per call is printed, with:

* vertices, iterations, the stop reason, P before and after;
* line searches; the halvings the turning check skipped
  (``turning.safe_halvings``) per search; trials per search; trials with a
  turned or degenerate face ("infeasible"); searches whose first trial was
  taken;
* the median first trial as a fraction of the L-BFGS step (after the step
  cap and the skipped halvings: 1 means full steps);
* seconds and milliseconds per iteration.

The script replaces ``polish._armijo`` with a copy that counts (the same
trials in the same order, so the maps are the ones ``parametrize`` makes).
It measures; it is not a test (docs/results.md, "Thin shapes (issue 27)").
"""
import argparse
import collections
import json
import sys
import time

import numpy as np


def _install(calls, polish, modules):
    """Wrap ``polish.polish_map`` (in ``polish`` and the modules that imported it) and
    ``polish._armijo`` so that each polish call appends its counters to ``calls``."""
    original_polish, current = polish.polish_map, {}

    def polish_map(V, F, U0, **options):
        current.clear()
        current.update(collections.Counter(), first_steps=[])
        t = time.perf_counter()
        result = original_polish(V, F, U0, **options)
        seconds = time.perf_counter() - t
        steps = current.pop("first_steps")
        calls.append(dict(current, vertices=len(V), iterations=result.iterations,
                          reason=result.stop_reason, seconds=seconds,
                          P=(result.objective[0], result.objective[-1]) if result.objective else None,
                          median_first_step=float(np.median(steps)) if steps else None))
        return result

    def armijo(objective, U, direction, value, slope, t):
        current["searches"] = current.get("searches", 0) + 1
        skipped = objective.safe_halvings(U, direction, t, polish._BACKTRACKS)
        if skipped is None:
            current["no_safe_step"] = current.get("no_safe_step", 0) + 1
            return None
        current["skipped"] = current.get("skipped", 0) + skipped
        t *= 0.5 ** skipped
        current["first_steps"].append(t)   # of the direction as L-BFGS scaled it
        for k in range(polish._BACKTRACKS - skipped):
            trial, new_value, new_grad = objective.trial(U, direction, t)
            current["trials"] = current.get("trials", 0) + 1
            if not np.isfinite(new_value):
                current["infeasible"] = current.get("infeasible", 0) + 1
            if new_value <= value + 1e-4 * t * slope:
                if k == 0:
                    current["first_taken"] = current.get("first_taken", 0) + 1
                return trial, new_value, new_grad, skipped
            t *= 0.5
        return None

    polish._armijo = armijo
    for module in modules:
        module.polish_map = polish_map


def table(calls, min_vertices):
    """The Markdown table of the polish calls with at least ``min_vertices`` vertices."""
    lines = ["| vertices | iterations | stop | P before | P after | searches | halvings skipped "
             "/ search | trials / search | infeasible | first trial taken | median first step "
             "| s | ms / iteration |", "|" + "---|" * 13]
    for c in calls:
        if c["vertices"] < min_vertices and c["iterations"] < 100:
            continue
        n = max(c.get("searches", 0), 1)
        p0, p1 = c["P"] or (float("nan"), float("nan"))
        step = c["median_first_step"]
        lines.append(
            f"| {c['vertices']} | {c['iterations']} | {c['reason']} | {p0:.4f} | {p1:.4f} | "
            f"{c.get('searches', 0)} | {c.get('skipped', 0) / n:.2f} | {c.get('trials', 0) / n:.2f} "
            f"| {c.get('infeasible', 0)} | {c.get('first_taken', 0)} | "
            f"{'–' if step is None else format(step, '.3g')} | {c['seconds']:.2f} | "
            f"{1000 * c['seconds'] / max(c['iterations'], 1):.1f} |")
    return "\n".join(lines)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mesh")
    ap.add_argument("--min-vertices", type=int, default=1000,
                    help="rows for calls with at least this many vertices (or 100 iterations)")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    import meshlab_arap_sphere as mas
    from meshlab_arap_sphere.core.solve import parametrize, polish
    from meshlab_arap_sphere.core.start_map import progressive
    from meshlab_arap_sphere.mesh.io import load_mesh

    calls = []
    _install(calls, polish, (polish, parametrize, progressive))
    V, F = load_mesh(args.mesh)
    options = {}
    for item in extra:
        key, value = item.split("=", 1)
        try:
            options[key] = json.loads(value)
        except json.JSONDecodeError:
            options[key] = value
    t = time.perf_counter()
    sphere = mas.parametrize(V, F, log=lambda line: print(f"[{time.perf_counter() - t:7.2f} s] {line}",
                                                          file=sys.stderr), **options)
    print(table(calls, args.min_vertices))
    m = sphere.metrics
    print(f"\n{len(V)} vertices: {time.perf_counter() - t:.2f} s, D_rigidity {m['D_rigidity']:.4f}, "
          f"D_angle {m['D_angle']:.4f}, certified {sphere.certificate['certified']}; stages "
          + ", ".join(f"{k} {v:.2f} s" for k, v in sphere.timings.items()))
    if args.json:
        with open(args.json, "w") as out:
            json.dump({"calls": calls, "metrics": m, "timings": sphere.timings}, out, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
