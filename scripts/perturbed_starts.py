#!/usr/bin/env python3
"""The input-level polish of one mesh from the starts of slightly perturbed copies of it.

usage: python scripts/perturbed_starts.py MESH [--seeds 0,1,2,3] [--scale 1e-13] [--json OUT]

On thin shapes the polish is chaotic: rounding changes the progressive start and the
number of iterations the polish needs (docs/results.md, "The sword is chaotic"), so one
run of a change says little.  For each seed this script multiplies the vertex
coordinates by 1 + scale * N(0, 1) (seed 0: the mesh as given), runs ``parametrize``
in this process up to the input level's polish (the start and the short loop, the
defaults), and then runs that polish to convergence or its cap without the crawl
stop, so that no second start intervenes.  One Markdown row per seed: the start's P,
the final P, iterations, stop reason and seconds; then the total of iterations.
It measures; it is not a test.
"""
import argparse
import json
import sys
import time

import numpy as np


class _Captured(Exception):
    """Raised by the stand-in polish stage once it holds the loop's outcome."""


def loop_outcome(V, F):
    """``parametrize``'s (V, F, loop outcome) for the input level, its polish not run."""
    import meshlab_arap_sphere as mas
    from meshlab_arap_sphere.core.solve import parametrize

    held = {}

    def hold(V, F, loop, options, *args, **kwargs):
        held.update(V=V, F=F, loop=loop)
        raise _Captured

    original, parametrize.polish_stage = parametrize.polish_stage, hold
    try:
        mas.parametrize(V, F)
    except _Captured:
        pass
    finally:
        parametrize.polish_stage = original
    if not held:
        raise SystemExit("the mapping ended before its polish (no polish stage ran)")
    return held["V"], held["F"], held["loop"]


def polish_to_convergence(V, F, loop):
    """The input level's polish from ``loop`` without the crawl stop: (PolishResult, seconds)."""
    from meshlab_arap_sphere.core.solve.polish import DEFAULT_POLISH_ITERATIONS, polish_map

    solver = loop.solver
    U = loop.U * (solver.radius / np.linalg.norm(loop.U, axis=1)[:, None])
    t = time.perf_counter()
    result = polish_map(V, F, U, solve=solver.preconditioner_solve(), objective=loop.objective,
                        max_iterations=DEFAULT_POLISH_ITERATIONS, stop_when_crawling=False)
    return result, time.perf_counter() - t


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mesh")
    ap.add_argument("--seeds", default="0,1,2,3")
    ap.add_argument("--scale", type=float, default=1e-13)
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    from meshlab_arap_sphere.mesh.io import load_mesh

    V0, F0 = load_mesh(args.mesh)
    rows = []
    print("| seed | P at start | P after | iterations | stop | s |\n|---|---|---|---|---|---|")
    for seed in (int(s) for s in args.seeds.split(",")):
        noise = np.random.default_rng(seed).standard_normal(V0.shape)
        V = V0 if seed == 0 else V0 * (1.0 + args.scale * noise)
        result, seconds = polish_to_convergence(*loop_outcome(V, F0))
        rows.append({"seed": seed, "P_start": result.objective[0], "P": result.objective[-1],
                     "iterations": result.iterations, "stop": result.stop_reason,
                     "seconds": seconds})
        print(f"| {seed} | {result.objective[0]:.4f} | {result.objective[-1]:.4f} | "
              f"{result.iterations} | {result.stop_reason} | {seconds:.1f} |", flush=True)
    print(f"\ntotal iterations: {sum(r['iterations'] for r in rows)}")
    if args.json:
        with open(args.json, "w") as out:
            json.dump(rows, out, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
