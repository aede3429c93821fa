#!/usr/bin/env python3
"""Measure the three initial sphere maps on the shared clean meshes.

usage: measure_initial_maps.py [--json OUT] [MESH ...]

For every mesh (default: the ten shared clean meshes below; moai.obj is
oriented inward and gets its faces flipped first) and every method of
``meshlab_arap_sphere.initial`` prints wall time, flipped and degenerate
faces, degree, area_ratio_min and collapse_share (area matched, from
``meshlab_arap_sphere.metrics``) as a Markdown table.
"""
import argparse
import json
import os
import pathlib
import sys
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from meshlab_arap_sphere import initial, metrics  # noqa: E402

SHARED = pathlib.Path(os.environ.get("ARAP_SPHERE_SHARED", REPO.parent / "shared"))
CLEAN = SHARED / "meshes" / "clean"
DEFAULT_MESHES = ["fish_low_resolution.obj", "spot.obj", "fandisk.off", "hand_closed.obj",
                  "bimba.obj", "max-planck.obj", "moai.obj", "blob.off", "bumpy-cube.obj",
                  "bunny_hr.obj"]
INWARD_ORIENTED = {"moai.obj"}
MAPS = {"tutte": initial.tutte_map, "conformal": initial.conformal_map,
        "harmonic": initial.harmonic_map}


def load(name):
    """(V (n, 3) float64, F (m, 3) int64) of a shared mesh, outward oriented."""
    try:
        from meshlab_arap_sphere.meshio import load_mesh
        V, F = load_mesh(str(CLEAN / name))
    except ImportError:
        import pymeshlab
        ms = pymeshlab.MeshSet()
        ms.load_new_mesh(str(CLEAN / name))
        mesh = ms.current_mesh()
        V = np.asarray(mesh.vertex_matrix(), np.float64)
        F = np.asarray(mesh.face_matrix(), np.int64)
    if name in INWARD_ORIENTED:
        F = F[:, [0, 2, 1]]
    return V, F


def measure(name):
    V, F = load(name)
    rows = []
    for method, build in MAPS.items():
        t0 = time.perf_counter()
        U = build(V, F)
        seconds = time.perf_counter() - t0
        cert = metrics.certify(U, F)
        dist = metrics.distortion_metrics(V, F, U)
        rows.append({"mesh": name, "vertices": len(V), "method": method, "seconds": seconds,
                     "flipped": cert.flipped, "degenerate": cert.degenerate,
                     "degree": cert.degree, "certified": cert.certified,
                     "area_ratio_min": dist["area_ratio_min"],
                     "collapse_share": dist["collapse_share"],
                     "D_rigidity": dist["D_rigidity"]})
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("meshes", nargs="*", default=DEFAULT_MESHES)
    parser.add_argument("--json", help="also write the rows to this JSON file")
    args = parser.parse_args(argv)
    print("| mesh | n | method | s | flipped | degenerate | degree | area_ratio_min "
          "| collapse_share | D_rigidity |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    all_rows = []
    for name in args.meshes:
        for r in measure(name):
            all_rows.append(r)
            print(f"| {r['mesh']} | {r['vertices']} | {r['method']} | {r['seconds']:.2f} "
                  f"| {r['flipped']} | {r['degenerate']} | {r['degree']:.6f} "
                  f"| {r['area_ratio_min']:.2e} | {r['collapse_share']:.3f} "
                  f"| {r['D_rigidity']:.3f} |", flush=True)
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(all_rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
