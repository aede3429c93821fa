"""Cleaning repairs that keep the vertices: zero-area caps flipped, small leftover holes closed."""
import itertools

import numpy as np
import pytest

from conftest import icosphere
from meshlab_arap_sphere.core.validation import check_mesh, face_areas
from meshlab_arap_sphere.mesh.cleaning import clean_mesh
from meshlab_arap_sphere.mesh.repairs import fill_small_holes
from meshlab_arap_sphere.errors import OpenBoundaryError
from meshlab_arap_sphere.options import CleaningOptions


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


def test_many_caps_far_apart_are_all_flipped():
    """Each round indexes only the faces around its caps: every cap of a mesh with many,
    in different places, is still flipped, and the mesh stays closed and manifold."""
    from meshlab_arap_sphere.mesh.repairs import flip_caps

    V, F = icosphere(4)
    V = V.copy()
    used, caps = set(), []
    for f, (a, b, c) in enumerate(F):
        ring = set(F[np.isin(F, [a, b, c]).any(axis=1)].ravel())
        if ring & used:
            continue                                          # caps two rings apart
        V[c] = 0.5 * (V[a] + V[b])
        used |= ring
        caps.append(f)
        if len(caps) == 40:
            break
    assert len(caps) == 40 and np.all(face_areas(V, F)[caps] < 1e-12)
    F2, flips, found = flip_caps(V, F)
    assert found == 40 and flips == 40
    check_mesh(V, F2)                                         # no zero area, closed, manifold


def test_small_holes_left_open_are_closed_like_their_neighbours():
    V, F = icosphere(3)
    open_F = F[~np.isin(F, [0, 3]).any(axis=1)]              # two far vertex stars removed
    closed, holes = fill_small_holes(V, open_F)
    assert holes == 2 and len(closed) > len(open_F)
    V2 = V[np.unique(closed)]
    remap = np.full(len(V), -1)
    remap[np.unique(closed)] = np.arange(len(V2))
    check_mesh(V2, remap[closed])                              # closed and consistently oriented


def _sphere_with_a_cap_removed(z_cut=0.95):
    """An icosphere (642 vertices) without the faces above z = z_cut: one 18-edge hole."""
    V, F = icosphere(3)
    return V, F[~(V[F][:, :, 2] > z_cut).any(axis=1)]


def _compacted(V, F):
    used = np.unique(F)
    remap = np.full(len(V), -1)
    remap[used] = np.arange(len(used))
    return V[used], remap[F]


def test_a_large_hole_is_filled_only_within_the_given_limit():
    V, open_F = _sphere_with_a_cap_removed()
    F_default, holes = fill_small_holes(V, open_F)
    assert holes == 0 and len(F_default) == len(open_F)       # 18 edges > the default 8
    closed, holes = fill_small_holes(V, open_F, max_edges=18)
    assert holes == 1 and len(closed) == len(open_F) + 16      # an 18-gon takes 16 triangles
    facts = check_mesh(*_compacted(V, closed))                   # closed, genus 0, no zero area
    assert facts.signed_volume > 0


def test_cleaning_closes_a_hole_that_pymeshlab_leaves_within_the_users_limit(monkeypatch):
    from meshlab_arap_sphere.mesh import cleaning

    real_filter = cleaning._pymeshlab_filter

    def refusing_to_close(V, F, name, **params):              # as pymeshlab does when its patch
        if name == "meshing_close_holes":                     # would cross the surface
            return V, F
        return real_filter(V, F, name, **params)

    monkeypatch.setattr(cleaning, "_pymeshlab_filter", refusing_to_close)
    V, open_F = _sphere_with_a_cap_removed()
    V2, F2, report = clean_mesh(*_compacted(V, open_F))
    check_mesh(V2, F2)
    assert "close_holes" in [s["step"] for s in report.steps]
    with pytest.raises(OpenBoundaryError, match="18 edges"):
        clean_mesh(*_compacted(V, open_F), CleaningOptions(max_hole_edges=17))


def test_two_holes_touching_at_a_vertex_close_without_zero_area_faces():
    # Splitting the vertex first (its faces form two fans) made the two holes one
    # through both copies, and pymeshlab's fill of it had zero-area faces between
    # them: 56 of these 60 pairs of faces meeting only at one of the 12 valence-5
    # vertices failed so (and moai.obj with 25 random faces removed).
    V, F = icosphere(2)
    cases = 0
    for v in range(12):
        star = np.where((F == v).any(axis=1))[0]
        for i, j in itertools.combinations(star, 2):
            if len(set(F[i]) & set(F[j])) != 1:
                continue
            V2, F2, report = clean_mesh(V, np.delete(F, [i, j], axis=0))
            check_mesh(V2, F2)
            assert len(V2) == len(V)                       # no copy of the vertex is left
            steps = [s["step"] for s in report.steps]     # and the report has no split
            assert "close_holes" in steps and "split_non_manifold_vertices" not in steps
            cases += 1
    assert cases == 60


@pytest.mark.parametrize("seed", [1, 9, 14])
def test_a_scan_missing_4_percent_of_its_faces_at_random_is_closed(seed):
    # Many of the holes touch at vertices (all three of these draws failed with
    # zero-area faces when the vertices were split before the holes were filled).
    V, F = icosphere(3)
    drop = np.random.default_rng(4000 + seed).choice(len(F), len(F) * 4 // 100, replace=False)
    V2, F2, _ = clean_mesh(V, np.delete(F, drop, axis=0))
    check_mesh(V2, F2)
    assert len(V2) == len(V)


def test_shark_cleans_without_losing_a_vertex():
    from conftest import shared_mesh
    from meshlab_arap_sphere.mesh.io import load_mesh

    V, F = load_mesh(str(shared_mesh("shark.ply", "dirty")))
    V2, F2, report = clean_mesh(V, F)
    assert len(V2) == len(V) == 2560
    assert [s["step"] for s in report.steps] == ["flip_zero_area_faces", "reorient"]
