"""Cleaning repairs that keep the vertices: zero-area caps flipped, small leftover holes closed."""
import numpy as np
import pytest

from conftest import icosphere
from meshlab_arap_sphere.core.validation import check_mesh, face_areas
from meshlab_arap_sphere.mesh.cleaning import clean_mesh
from meshlab_arap_sphere.mesh.repairs import fill_small_holes


def _mesh_with_a_cap():
    """An icosphere with one vertex moved onto the opposite edge of one of its faces."""
    V, F = icosphere(2)
    f = 10
    a, b, c = F[f]
    V = V.copy()
    V[c] = 0.5 * (V[a] + V[b])          # face f has zero area: c lies on segment ab
    return V, F, f


def test_a_zero_area_cap_is_flipped_not_removed():
    V, F, f = _mesh_with_a_cap()
    assert face_areas(V, F)[f] < 1e-12
    with pytest.raises(Exception, match="zero area"):
        check_mesh(V, F)
    V2, F2, report = clean_mesh(V, F)
    assert len(V2) == len(V) and np.array_equal(V2, V)       # every vertex kept, in order
    assert len(F2) == len(F)
    check_mesh(V2, F2)                                        # closed, manifold, no zero area
    assert [s["step"] for s in report.steps][0] == "flip_zero_area_faces"


def test_two_caps_on_one_line_are_undone_in_rounds():
    V, F = icosphere(2)
    f = 10
    a, b, c = F[f]
    g = next(i for i, face in enumerate(F) if {a, b} <= set(face) and i != f)
    d = next(v for v in F[g] if v not in (a, b))
    V = V.copy()
    V[c] = V[a] + (V[b] - V[a]) / 3
    V[d] = V[a] + 2 * (V[b] - V[a]) / 3                      # both faces on edge ab are caps
    V2, F2, report = clean_mesh(V, F)
    check_mesh(V2, F2)
    assert len(V2) == len(V)


def test_small_holes_left_open_are_closed_like_their_neighbours():
    V, F = icosphere(3)
    open_F = F[~np.isin(F, [0, 3]).any(axis=1)]              # two far vertex stars removed
    closed, holes = fill_small_holes(V, open_F)
    assert holes == 2 and len(closed) > len(open_F)
    V2 = V[np.unique(closed)]
    remap = np.full(len(V), -1)
    remap[np.unique(closed)] = np.arange(len(V2))
    check_mesh(V2, remap[closed])                              # closed and consistently oriented


def test_shark_cleans_without_losing_a_vertex():
    from conftest import shared_mesh
    from meshlab_arap_sphere.mesh.io import load_mesh

    V, F = load_mesh(str(shared_mesh("shark.ply", "dirty")))
    V2, F2, report = clean_mesh(V, F)
    assert len(V2) == len(V) == 2560
    assert [s["step"] for s in report.steps] == ["flip_zero_area_faces", "reorient"]
