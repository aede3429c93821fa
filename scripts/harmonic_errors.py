"""Spherical-harmonic reconstruction error per degree on every clean mesh of ../shared/meshes.

Each mesh is mapped (``parametrize``, default options), then fitted at degree
L (``harmonic_reconstruction_errors``: every degree refitted) and, for
comparison, reconstructed by truncating the degree-L fit.  Prints a markdown
table: RMS and max distance at the vertices, in % of the bounding-box
diagonal, at a few degrees, the seconds of the map and of the fit, and the
largest gap between the truncated and the refitted RMS.

    python scripts/harmonic_errors.py [--shared ../shared] [--degree 16] [--show 0,1,2,4,8,12,16]
"""
import argparse
import pathlib
import time

import numpy as np

from meshlab_arap_sphere import parametrize
from meshlab_arap_sphere.core.products.harmonics import (harmonic_reconstruction_errors,
                                                         reconstruct, sphere_vertex_weights)
from meshlab_arap_sphere.mesh.io import load_mesh


def measure(path, degree):
    V, F = load_mesh(str(path))
    t = time.perf_counter()
    sphere = parametrize(V, F)
    t_map = time.perf_counter() - t
    weights = sphere_vertex_weights(sphere.U, sphere.F)
    t = time.perf_counter()
    report = harmonic_reconstruction_errors(V, sphere.U, degree, weights)
    t_fit = time.perf_counter() - t
    P = sphere.U / np.linalg.norm(sphere.U, axis=1)[:, None]
    gap = 0.0
    for l in range(degree + 1):
        error = V - reconstruct(report.coefficients, P, l)
        rms = np.sqrt(weights @ (error ** 2).sum(axis=1)) / report.diagonal
        gap = max(gap, rms / report.rms_error[l] - 1.0)
    return len(V), report, t_map, t_fit, gap


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    here = pathlib.Path(__file__).resolve().parent.parent
    parser.add_argument("--shared", default=str(here.parent / "shared"))
    parser.add_argument("--degree", type=int, default=16)
    parser.add_argument("--show", default="0,1,2,4,8,12,16")
    args = parser.parse_args()
    show = [int(x) for x in args.show.split(",") if int(x) <= args.degree]
    paths = sorted(p for p in (pathlib.Path(args.shared) / "meshes" / "clean").iterdir()
                   if p.name != "igea_faces.ply")          # igea.ply again, faces as a list
    print("| mesh | V | " + " | ".join(f"L={l} RMS / max" for l in show)
          + " | map s | fit s | truncation / refit RMS |")
    print("|---|---|" + "---|" * len(show) + "---|---|---|")
    for path in paths:
        n, report, t_map, t_fit, gap = measure(path, args.degree)
        cells = " | ".join(f"{100 * report.rms_error[l]:.2f} / {100 * report.max_error[l]:.1f}"
                           for l in show)
        print(f"| {path.name} | {n} | {cells} | {t_map:.1f} | {t_fit:.1f} | +{100 * gap:.2f} % |",
              flush=True)


if __name__ == "__main__":
    main()
