#!/usr/bin/env python3
"""Remeshing quality of both objectives on the shared meshes; a Markdown table (issue 24).

usage: python scripts/benchmark_remesh.py [MESH ...] [--levels 4 5 6]
       python scripts/benchmark_remesh.py --tradeoff fish_low_resolution.obj hand_closed.obj
           [--plot docs/images/sampling_tradeoff.png]

For every mesh (default: every mesh of ../shared/meshes/clean and hard; a
name is looked up there, a path is taken as it is), cleaned as ``remesh``
cleans it, and for each objective ('rigidity', what ``run`` writes;
'sampling', what ``remesh`` computes): the map's D_rigidity, stretch_L2 and
collapse_share, the seconds ``parametrize`` took (iterations of the polish
beside them), and for every icosphere level the two-sided Hausdorff RMS / max
of the remesh in % of the bounding-box diagonal, as ``arap-sphere remesh``
reports them (its samples snapped, as ``remesh`` does by default; ``--no-snap``:
the icosphere exactly as pulled back).  ``--tradeoff`` instead sweeps the sampling objective's
weights (area and stretch scaled together by 0 to 4) and prints, and with
``--plot`` draws, D_rigidity against the level-5 remesh RMS.
A measuring tool, not a test.
"""
import argparse
import os
import pathlib
import sys
import time
from unittest import mock

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
SHARED = pathlib.Path(os.environ.get("ARAP_SPHERE_SHARED", REPO.parent / "shared")) / "meshes"


def mesh_paths(names):
    if not names:
        return sorted(p for kind in ("clean", "hard") for p in (SHARED / kind).glob("*.*")
                      if p.suffix in (".obj", ".off", ".ply") and p.name != "igea_faces.ply")
    found = []
    for name in names:
        path = pathlib.Path(name)
        if not path.exists():
            path = next((SHARED / k / name for k in ("clean", "hard") if (SHARED / k / name).exists()),
                        path)
        found.append(path)
    return found


def cleaned(path):
    from meshlab_arap_sphere.mesh.cleaning import clean_mesh
    from meshlab_arap_sphere.mesh.io import load_mesh
    V, F = load_mesh(str(path))
    V, F, _ = clean_mesh(V, F)
    return V, F


def remesh_errors(V, sphere, level, snap=None):
    """(RMS, max) in % of the bbox diagonal of the remesh ``remesh`` makes (``snap``: its
    default, REMESH_SNAP, when None)."""
    from meshlab_arap_sphere.core.products.resample import resample_through_sphere
    from meshlab_arap_sphere.mesh.hausdorff import hausdorff_report
    from meshlab_arap_sphere.options import REMESH_SNAP
    snap = REMESH_SNAP if snap is None else snap
    V_new, F_new = resample_through_sphere(V, sphere.F, sphere.U, level, snap=snap)
    hd = hausdorff_report(V, sphere.F, V_new, F_new)
    return 100 * hd["rms_rel"], 100 * hd["max_rel"]


def table(paths, levels, snap):
    from meshlab_arap_sphere import parametrize
    cells = " | ".join(f"L{level} RMS / max" for level in levels)
    print(f"| mesh | objective | D_rigidity | stretch_L2 | collapse | map s (polish it) | {cells} |")
    print("|---|---|---|---|---|---|" + "---|" * len(levels))
    for path in paths:
        V, F = cleaned(path)
        for objective in ("rigidity", "sampling"):
            t = time.perf_counter()
            sphere = parametrize(V, F, objective=objective)
            seconds = time.perf_counter() - t
            m = sphere.metrics
            errors = " | ".join("%.4f / %.3f" % remesh_errors(V, sphere, level, snap)
                               for level in levels)
            print(f"| {path.stem} | {objective} | {m['D_rigidity']:.3f} | {m['stretch_L2']:.3f} | "
                  f"{m['collapse_share']:.4f} | {seconds:.2f} ({sphere.polish['iterations']}) | "
                  f"{errors} |", flush=True)


def tradeoff(paths, plot, snap):
    from meshlab_arap_sphere import options, parametrize
    from meshlab_arap_sphere.core import sampling
    scales = (0.0, 0.2, 0.5, 1.0, 2.0, 4.0)
    curves = {}
    print("| mesh | weight scale | D_rigidity | L5 RMS | L5 max |")
    print("|---|---|---|---|---|")
    for path in paths:
        V, F = cleaned(path)
        curves[path.stem] = []
        for scale in scales:
            with mock.patch.object(sampling, "SAMPLING_AREA_WEIGHT",
                                   scale * options.SAMPLING_AREA_WEIGHT), \
                 mock.patch.object(sampling, "SAMPLING_STRETCH_WEIGHT",
                                   scale * options.SAMPLING_STRETCH_WEIGHT):
                sphere = parametrize(V, F, objective="sampling")
            rms, worst = remesh_errors(V, sphere, 5, snap)
            curves[path.stem].append((sphere.metrics["D_rigidity"], rms))
            print(f"| {path.stem} | {scale:g} | {sphere.metrics['D_rigidity']:.3f} | {rms:.4f} | "
                  f"{worst:.3f} |", flush=True)
    if plot:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(figsize=(5.5, 3.6), dpi=120)
        for name, points in curves.items():
            ax.plot([p[0] for p in points], [p[1] for p in points], "o-", label=name)
            ax.annotate("rigidity", points[0], textcoords="offset points", xytext=(4, 4), fontsize=7)
            ax.annotate("default", points[scales.index(1.0)], textcoords="offset points",
                        xytext=(4, 4), fontsize=7)
        ax.set_xlabel("D_rigidity of the map")
        ax.set_ylabel("remesh RMS, level 5 (% of bbox diagonal)")
        ax.set_title("sampling objective: its two weights x 0 ... 4", fontsize=9)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(plot)
        print(f"wrote {plot}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("meshes", nargs="*", metavar="MESH")
    ap.add_argument("--levels", type=int, nargs="+", default=[4, 5, 6])
    ap.add_argument("--tradeoff", action="store_true")
    ap.add_argument("--plot", metavar="PNG")
    ap.add_argument("--snap", action=argparse.BooleanOptionalAction, default=True,
                    help="snap the remesh's samples as `remesh` does (default)")
    args = ap.parse_args(argv)
    paths = mesh_paths(args.meshes)
    if args.tradeoff:
        tradeoff(paths, args.plot, args.snap)
    else:
        table(paths, args.levels, args.snap)
    return 0


if __name__ == "__main__":
    sys.exit(main())
