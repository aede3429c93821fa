"""Shared fixtures: the real meshes in ../shared (beside the checkout).

Tests that need them skip cleanly when ../shared is absent.
"""
import os
import pathlib

import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
SHARED = pathlib.Path(os.environ.get("ARAP_SPHERE_SHARED", REPO.parent / "shared"))
CLEAN = SHARED / "meshes" / "clean"
DIRTY = SHARED / "meshes" / "dirty"
TOOLS = SHARED / "tools"

SMALL_CLEAN = ["fish_low_resolution.obj", "spot.obj"]
MEDIUM_CLEAN = ["fandisk.off", "hand_closed.obj", "bimba.obj", "max-planck.obj"]
LARGE_CLEAN = ["moai.obj", "blob.off", "bumpy-cube.obj", "bunny_hr.obj", "igea.ply"]


def shared_mesh(name, kind="clean"):
    path = (CLEAN if kind == "clean" else DIRTY) / name
    if not path.exists():
        pytest.skip(f"shared mesh {path} not available")
    return path


@pytest.fixture
def load_shared():
    """Return a loader ``(name, kind='clean') -> (V, F)`` reading ../shared meshes."""
    from meshlab_arap_sphere.mesh.io import load_mesh

    def _load(name, kind="clean"):
        return load_mesh(str(shared_mesh(name, kind)))

    return _load


def icosphere(level=2):
    """Unit icosphere (V, F) built with numpy only, outward oriented."""
    t = (1 + 5 ** 0.5) / 2
    V = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0],
                  [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    F = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
                  [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
                  [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
                  [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    V /= np.linalg.norm(V, axis=1)[:, None]
    for _ in range(level):
        edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(edges, axis=0, return_inverse=True)
        mid = V[uniq].mean(axis=1)
        mid /= np.linalg.norm(mid, axis=1)[:, None]
        m = inv.reshape(3, -1).T + len(V)
        V = np.vstack([V, mid])
        a, b, c = F.T
        ab, bc, ca = m.T
        F = np.vstack([np.c_[a, ab, ca], np.c_[b, bc, ab], np.c_[c, ca, bc], np.c_[ab, bc, ca]])
    return V, F


@pytest.fixture
def ico():
    return icosphere(3)
