#!/usr/bin/env python3
"""Trade-off between rigidity and angle distortion that the polish reaches.

usage: polish_frontier.py [MESH] [--weights W ...] [--area-weight W]

Maps MESH (default: the shared bimba.obj) with the polish off, then polishes
that same certified map with each D_angle weight and prints, as a Markdown
table, the area-matched D_rigidity, D_angle, D_area and collapse_share
(:mod:`meshlab_arap_sphere.metrics`, the checker's conventions), iterations
and seconds.  This is how the default weights were chosen, and the evidence
for the bimba D_angle bar (README "Polish").
"""
import argparse
import os
import pathlib
import sys
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from meshlab_arap_sphere import parametrize  # noqa: E402
from meshlab_arap_sphere.arap import ArapSphereSolver  # noqa: E402
from meshlab_arap_sphere.meshio import load_mesh  # noqa: E402
from meshlab_arap_sphere.metrics import certify, distortion_metrics  # noqa: E402
from meshlab_arap_sphere.polish import DEFAULT_AREA_WEIGHT, polish_map  # noqa: E402

SHARED = pathlib.Path(os.environ.get("ARAP_SPHERE_SHARED", REPO.parent / "shared"))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("mesh", nargs="?", default=str(SHARED / "meshes" / "clean" / "bimba.obj"))
    parser.add_argument("--weights", type=float, nargs="+",
                        default=[0.0, 0.1, 0.2, 0.3, 0.6, 1.5])
    parser.add_argument("--area-weight", type=float, default=DEFAULT_AREA_WEIGHT)
    args = parser.parse_args(argv)
    V, F = load_mesh(args.mesh)
    loop = parametrize(V, F, polish=False)
    F = loop.F
    rows = [("loop (polish off)", loop.U, 0, 0.0)]
    for weight in args.weights:
        solver = ArapSphereSolver(V, F, radius=float(loop.optimal_radius))
        t = time.perf_counter()
        result = polish_map(V, F, loop.U, solve=solver.preconditioner_solve(),
                            angle_weight=weight, area_weight=args.area_weight)
        assert certify(result.U, F).certified
        rows.append((f"w_angle {weight:g}", result.U, result.iterations, time.perf_counter() - t))
    print(f"{os.path.basename(args.mesh)}: {len(V)} vertices, w_area {args.area_weight:g}\n")
    print("| map | D_rigidity | D_angle | D_area | collapse_share | iterations | s |")
    print("|---|---|---|---|---|---|---|")
    for label, U, iterations, seconds in rows:
        m = distortion_metrics(V, F, U)
        print(f"| {label} | {m['D_rigidity']:.4f} | {m['D_angle']:.4f} | {m['D_area']:.4f} | "
              f"{m['collapse_share']:.4f} | {iterations} | {seconds:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
