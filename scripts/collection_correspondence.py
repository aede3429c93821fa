"""Correspondence errors of aligned spheres against known ground truth (docs/results.md,
"Collections (issue 26)").

    python scripts/collection_correspondence.py [SHARED_MESHES_DIR]

Pairs: a shipped mesh and a smoothly deformed copy with the same connectivity (vertex i is
vertex i; tests/deformations.py), the mesh and its midpoint subdivision (its first vertices
are the mesh's), and with ../shared the decimated human and cat of tests/data against the
full meshes they were decimated from (decimation kept the vertices' positions: the
nearest full-mesh vertex is the ground truth).  Each mesh is mapped independently
(objective sampling); the second sphere is aligned to the first one's remesh
(``align_sphere``).  Printed per pair: the angle between corresponding vertices on the
spheres turned into the icosphere's frame, median / 90th percentile in degrees, for the
alignment, for the canonical frames alone, and for the best rotation given the known
correspondence (what no rotation can beat much), and the alignment's seconds; then the
non-rigid registration after the rotation (``register_sphere``, the moving vertices carried
by ``warp_directions``), its residual before / after (RMS distance to the template's remesh
through the fitted smooth map, of the diagonal), the largest displacement and its seconds.
"""
import pathlib
import sys
import time

import numpy as np
from scipy.spatial import cKDTree

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

import deformations as d  # noqa: E402
from meshlab_arap_sphere import parametrize  # noqa: E402
from meshlab_arap_sphere.core.products.alignment import (  # noqa: E402
    ALIGN_LEVEL, align_sphere, canonical_rotation, icosphere_weights, pull_back, rotation_between)
from meshlab_arap_sphere.core.products.registration import (  # noqa: E402
    register_sphere, warp_directions)
from meshlab_arap_sphere.mesh.io import load_mesh  # noqa: E402


def _unit(U):
    return U / np.linalg.norm(U, axis=1)[:, None]


def measure(base, other, pairs):
    """(aligned, canonical, best, registered) (median, p90), seconds and the registration's
    result; ``pairs``: (base idx, other idx)."""
    (V, F, U), (W, G, X) = base, other
    S, _, _ = icosphere_weights(ALIGN_LEVEL)
    Q = canonical_rotation(V, F, U)
    t = time.perf_counter()
    template = pull_back(V, F, U, Q, S)
    found = align_sphere(W, G, X, template)
    seconds = [time.perf_counter() - t]
    t = time.perf_counter()
    reg = register_sphere(W, G, X, found["rotation"], template)
    a, b = _unit(U)[pairs[0]], _unit(X)[pairs[1]]
    warped = warp_directions(reg["samples"], reg["level"], b @ found["rotation"])
    seconds.append(time.perf_counter() - t)
    best = rotation_between(b, a, np.ones(len(a)))
    rows = [d.angles_degrees(a @ Q, b @ found["rotation"]),
            d.angles_degrees(a @ Q, b @ canonical_rotation(W, G, X)),
            d.angles_degrees(a, b @ best.T), d.angles_degrees(a @ Q, warped)]
    return [(np.median(e), np.percentile(e, 90)) for e in rows], seconds, reg


def mapped(V, F):
    return V, F, parametrize(V, F, objective="sampling").U


def cases(shared):
    fish = load_mesh(str(REPO / "samples" / "fish.obj"))
    spot = load_mesh(str(REPO / "tests" / "data" / "spot.ply"))
    human = load_mesh(str(REPO / "tests" / "data" / "human_woman_2k.ply"))
    cat = load_mesh(str(REPO / "tests" / "data" / "cat_1500.ply"))
    deformed = [
        ("fish", fish, "twist 0.5", lambda V: d.twist(V, 0.5)),
        ("fish", fish, "scale 1.2/0.9/1", lambda V: d.stretch(V)),
        ("fish", fish, "bend 0.4", lambda V: d.bend(V, 0.4)),
        ("fish", fish, "bend 0.8", lambda V: d.bend(V, 0.8)),
        ("fish", fish, "bend+twist+scale", lambda V: d.stretch(d.twist(d.bend(V, 0.4), 0.5))),
        ("spot", spot, "bend 0.4", lambda V: d.bend(V, 0.4)),
        ("spot", spot, "twist 0.5", lambda V: d.twist(V, 0.5)),
        ("spot", spot, "scale 1.2/0.9/1", lambda V: d.stretch(V)),
        ("human_woman_2k", human, "arms 0.4", lambda V: d.raise_arms(V, 0.4)),
        ("human_woman_2k", human, "arms -0.3", lambda V: d.raise_arms(V, -0.3)),
        ("human_woman_2k", human, "bend 0.4", lambda V: d.bend(V, 0.4, axis=1, up=2)),
        ("human_woman_2k", human, "twist 0.5", lambda V: d.twist(V, 0.5, axis=1)),
    ]
    for name, (V, F), label, deform in deformed:
        yield name, label, (V, F), (deform(V), F), np.arange(len(V))
    for name, (V, F) in (("fish", fish), ("spot", spot), ("cat_1500", cat)):
        W, G = d.midpoint_subdivision(V, F)
        yield name, "midpoint subdivision", (V, F), (W, G), np.arange(len(V))
    if shared is not None:
        for small, (V, F), full in (("human_woman_2k", human, "hard/human_woman.obj"),
                                    ("cat_1500", cat, "hard/cat-low-resolution.obj")):
            path = shared / full
            if path.exists():
                W, G = load_mesh(str(path))
                _, nearest = cKDTree(W).query(V)
                yield small, f"against {path.name} ({len(W)} v)", (V, F), (W, G), nearest


def main():
    shared = pathlib.Path(sys.argv[1]) if len(sys.argv) > 1 else None
    print("| mesh | copy | aligned | canonical frames | best rotation | align s | registered "
          "| residual before / after | largest displacement | register s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, label, (V, F), (W, G), nearest in cases(shared):
        (al, ca, be, rg), seconds, reg = measure(mapped(V, F), mapped(W, G),
                                                 (np.arange(len(V)), nearest))
        cell = lambda m: f"{m[0]:.2f} / {m[1]:.2f}"      # noqa: E731
        residuals = (f"{100 * reg['model_residual_before']:.2f} / "
                     f"{100 * reg['model_residual_after']:.2f} %")
        print(f"| {name} | {label} | {cell(al)} | {cell(ca)} | {cell(be)} | {seconds[0]:.1f} | "
              f"{cell(rg)} | {residuals} | {reg['max_angle']:.1f}° "
              f"{'(folded)' if reg['folded'] else ''}| {seconds[1]:.1f} |", flush=True)


if __name__ == "__main__":
    main()
