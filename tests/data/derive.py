#!/usr/bin/env python3
"""Write the meshes of tests/data from the originals in ../shared/meshes.

usage: python tests/data/derive.py [SHARED_MESHES_DIR]   (default: ../shared/meshes)

Every file is a little-endian binary PLY with only x, y, z and the face list
(no normals, colours or quality), written by ``write_ply`` below.  The
originals and licences are listed in tests/data/README.md.  The script checks
each result (closed, manifold, genus 0 where the original is) and prints the
facts the README states.
"""
import hashlib
import os
import sys

import numpy as np
import pymeshlab

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
SRC = sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.path.dirname(REPO), "shared", "meshes")


def load(path):
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(path)
    m = ms.current_mesh()
    return np.array(m.vertex_matrix(), np.float64), np.array(m.face_matrix(), np.int64)


def decimate(path, faces):
    """Quadric edge collapse keeping the topology and the original vertex positions."""
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(path)
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=faces, preservetopology=True,
                                                optimalplacement=False)
    ms.meshing_remove_unreferenced_vertices()
    m = ms.current_mesh()
    return np.array(m.vertex_matrix(), np.float64), np.array(m.face_matrix(), np.int64)


def write_ply(path, V, F, dtype):
    """Binary little-endian PLY: vertices as ``dtype`` ('<f4' float or '<f8' double)."""
    kind = {"<f4": "float", "<f8": "double"}[dtype]
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {len(V)}\nproperty {kind} x\nproperty {kind} y\nproperty {kind} z\n"
              f"element face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n")
    faces = np.zeros(len(F), dtype=[("n", "u1"), ("v", "<i4", 3)])
    faces["n"] = 3
    faces["v"] = F
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(np.ascontiguousarray(V, dtype=dtype).tobytes())
        fh.write(faces.tobytes())


def min_angle_degrees(V, F):
    P = V[F]
    worst = np.inf
    for i in range(3):
        u, w = P[:, (i + 1) % 3] - P[:, i], P[:, (i + 2) % 3] - P[:, i]
        c = np.einsum("ij,ij->i", u, w) / (np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1))
        worst = min(worst, np.degrees(np.arccos(np.clip(c, -1, 1))).min())
    return worst


def main():
    from meshlab_arap_sphere.core.validation import check_mesh, mesh_facts

    jobs = [  # name, source, how, vertex dtype, genus 0 and closed as written?
        ("spot.ply", "clean/spot.obj", None, "<f8", True),
        ("shark.ply", "dirty/shark.ply", None, "<f8", False),
        ("target.ply", "dirty/target.ply", None, "<f8", False),
        ("human_woman_2k.ply", "hard/human_woman.obj", 4000, "<f4", True),
        ("cat_1500.ply", "hard/cat-low-resolution.obj", 3000, "<f4", True),
    ]
    total = 0
    for name, rel, faces, dtype, valid in jobs:
        src = os.path.join(SRC, rel)
        V, F = load(src) if faces is None else decimate(src, faces)
        out = os.path.join(HERE, name)
        write_ply(out, V, F, dtype)
        V2, F2 = load(out)
        assert np.array_equal(F2, F), name
        assert np.array_equal(V2, V.astype(dtype).astype(np.float64)), name
        if valid:
            check_mesh(V2, F2)          # raises unless closed, manifold, oriented, genus 0
        facts = mesh_facts(V2, F2)
        size = os.path.getsize(out)
        total += size
        digest = hashlib.sha256(open(out, "rb").read()).hexdigest()[:16]
        print(f"{name}: {len(V2)} v, {len(F2)} f, genus {facts.genus:g}, {facts.boundary_edges} boundary "
              f"edges, signed volume {facts.signed_volume:.4g}, smallest angle "
              f"{min_angle_degrees(V2, F2):.2f} deg, {size} bytes, sha256 {digest}...")
    print(f"total {total} bytes")


if __name__ == "__main__":
    main()
