"""Tests of meshlab_arap_sphere.validation on small synthetic meshes, each with the numpy checks
and with the compiled test of a closed surface that large meshes take first."""
import numpy as np
import pytest

from conftest import icosphere
from meshlab_arap_sphere import errors
from meshlab_arap_sphere.core.compiled import jit
from meshlab_arap_sphere.core.validation import (
    MeshFacts, check_mesh, mesh_facts, orient_outward, signed_volume, validate_mesh, vertex_fan_counts,
)


def torus(n_major=12, n_minor=8, R=2.0, r=0.5):
    """Closed genus-1 torus grid, (V (n,3) float64, F (m,3) int64)."""
    i, j = np.meshgrid(np.arange(n_major), np.arange(n_minor), indexing="ij")
    u, v = 2 * np.pi * i / n_major, 2 * np.pi * j / n_minor
    V = np.stack([(R + r * np.cos(v)) * np.cos(u), (R + r * np.cos(v)) * np.sin(u), r * np.sin(v)], -1).reshape(-1, 3)
    idx = lambda a, b: (a % n_major) * n_minor + (b % n_minor)  # noqa: E731
    a, b, c, d = idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)
    F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return V, F


def two_spheres(touching):
    V, F = icosphere(1)
    V2 = V + np.array([3.0, 0, 0])
    F2 = F + len(V)
    if touching:  # glue the right-most vertex of sphere 1 to the left-most of sphere 2
        i_max, i_min = int(np.argmax(V[:, 0])), int(np.argmin(V2[:, 0]))
        V2 = V2 - (V2[i_min] - V[i_max])
        F2[F2 == i_min + len(V)] = i_max
        keep = np.ones(len(V2), bool)
        keep[i_min] = False
        remap = np.concatenate([np.arange(len(V)), len(V) + np.cumsum(keep) - 1])
        return np.vstack([V, V2[keep]]), remap[np.vstack([F, F2])]
    return np.vstack([V, V2]), np.vstack([F, F2])


@pytest.fixture(autouse=True, params=["numpy", "compiled"])
def checks(request):
    """Every test twice: as small meshes are checked, and as large ones (compiled first)."""
    if request.param == "numpy":
        yield request.param
        return
    if not jit.numba_installed():
        pytest.skip("numba not installed")
    with jit.forced():
        yield request.param


@pytest.mark.parametrize("checks", ["compiled"], indirect=True)
def test_the_compiled_closed_surface_test_accepts_exactly_closed_oriented_surfaces(ico, checks):
    from meshlab_arap_sphere.core.compiled import kernels_graph
    V, F = ico
    assert kernels_graph.closed_surface(F, len(V))
    assert kernels_graph.closed_surface(torus()[1], 96)             # genus is not its business
    broken = {"hole": (F[1:], len(V)), "flip": (np.vstack([F[:1, [0, 2, 1]], F[1:]]), len(V)),
              "repeated face": (np.vstack([F, F[:1]]), len(V)),
              "fin": (np.vstack([F, [[F[0, 0], F[0, 1], len(V)]]]), len(V) + 1),
              "unreferenced": (F, len(V) + 1)}
    broken["apart"] = two_spheres(touching=False)[1], 84
    broken["pinched"] = two_spheres(touching=True)[1], 83
    for name, (faces, n) in broken.items():
        assert not kernels_graph.closed_surface(faces, n), name


# ---------------------------------------------------------------- facts


def test_facts_on_icosphere(ico):
    V, F = ico
    facts = check_mesh(V, F)
    assert isinstance(facts, MeshFacts)
    assert facts.euler_characteristic == 2 and facts.genus == 0
    assert facts.n_components == 1 and facts.boundary_edges == 0
    assert facts.nonmanifold_edges == 0 and facts.nonmanifold_vertices == 0
    assert facts.n_edges == 3 * len(F) // 2
    assert facts.signed_volume > 0
    assert abs(facts.signed_volume - 4 / 3 * np.pi) < 0.1
    assert mesh_facts(V, F) == facts
    assert set(facts.as_dict()) >= {"genus", "signed_volume", "min_face_area"}


def test_facts_measure_broken_meshes_without_raising(ico):
    V, F = ico
    F = F.copy()
    F[0, 0] = len(V) + 7
    facts = mesh_facts(V, F[:-1])
    assert facts.n_faces == len(F) - 1 and facts.boundary_edges > 0
    Vt, Ft = torus()
    assert mesh_facts(Vt, Ft).genus == 1
    Vg, Fg = two_spheres(touching=True)
    assert mesh_facts(Vg, Fg).nonmanifold_vertices == 1


# ---------------------------------------------------------------- one negative test per error


def test_not_triangulated(ico):
    V, F = ico
    quads = np.c_[F, F[:, 0]]
    with pytest.raises(errors.NotTriangulatedError, match="faces have 4 corners"):
        check_mesh(V, quads)


def test_vertex_shape_is_checked(ico):
    V, F = ico
    with pytest.raises(errors.InvalidMeshError, match="vertex array has shape"):
        check_mesh(V[:, :2], F)


def test_empty():
    with pytest.raises(errors.EmptyMeshError, match="0 faces"):
        check_mesh(np.zeros((3, 3)), np.zeros((0, 3), int))
    with pytest.raises(errors.EmptyMeshError):
        check_mesh(np.zeros((0, 3)), np.zeros((0, 3), int))


def test_non_finite_vertex(ico):
    V, F = ico
    V = V.copy()
    V[5, 1] = np.nan
    with pytest.raises(errors.NonFiniteVertexError, match=r"vertex 5 has a non-finite coordinate \(nan\); 1 such"):
        check_mesh(V, F)


def test_face_index_out_of_range(ico):
    V, F = ico
    F = F.copy()
    F[100, 2] = len(V) + 50
    with pytest.raises(errors.FaceIndexError, match=f"face 100 refers to vertex {len(V) + 50} but the mesh has {len(V)} vertices"):
        check_mesh(V, F)
    F[100, 2] = -1
    with pytest.raises(errors.FaceIndexError):
        check_mesh(V, F)


def test_face_repeats_index(ico):
    V, F = ico
    F = F.copy()
    F[3, 1] = F[3, 0]
    with pytest.raises(errors.FaceIndexError, match="face 3 repeats a vertex index"):
        check_mesh(V, F)


def test_non_integer_face_index(ico):
    V, F = ico
    with pytest.raises(errors.FaceIndexError, match="non-integer"):
        check_mesh(V, F + 0.5)


def test_unreferenced_vertex(ico):
    V, F = ico
    with pytest.raises(errors.UnreferencedVertexError, match=f"1 vertices are used by no face \\(first: vertex {len(V)}\\)"):
        check_mesh(np.vstack([V, [[5.0, 5, 5]]]), F)


def test_non_manifold_edge(ico):
    V, F = ico
    a, b = F[0, 0], F[0, 1]
    fin = np.array([[a, b, len(V)]])
    with pytest.raises(errors.NonManifoldEdgeError, match="1 edges are shared by more than 2 faces"):
        check_mesh(np.vstack([V, [[2.0, 2, 2]]]), np.vstack([F, fin]))


def test_open_boundary(ico):
    V, F = ico
    with pytest.raises(errors.OpenBoundaryError, match="mesh is not closed: 3 boundary edges in 1 hole "):
        check_mesh(V, F[1:])
    # two separate holes
    far = np.flatnonzero(~np.isin(F, F[0]).any(axis=1))[0]
    keep = np.ones(len(F), bool)
    keep[[0, far]] = False
    with pytest.raises(errors.OpenBoundaryError, match="6 boundary edges in 2 holes"):
        check_mesh(V, F[keep])


def test_not_connected():
    V, F = two_spheres(touching=False)
    with pytest.raises(errors.NotConnectedError, match=r"2 connected components \(sizes 80, 80 faces\)"):
        check_mesh(V, F)


def test_non_manifold_vertex():
    V, F = two_spheres(touching=True)
    with pytest.raises(errors.NonManifoldVertexError, match="1 non-manifold vertices.*2 fans"):
        check_mesh(V, F)
    assert (vertex_fan_counts(F, len(V)) > 1).sum() == 1


def test_fan_counts_are_one_per_used_vertex_of_a_manifold(ico):
    V, F = ico
    fans = vertex_fan_counts(F, len(V) + 2)               # two vertices used by no face
    assert fans.dtype == np.int64
    assert list(fans[:len(V)]) == [1] * len(V) and list(fans[len(V):]) == [0, 0]
    Vp, Fp = two_spheres(touching=True)                   # one pinched vertex among manifold ones
    fans = vertex_fan_counts(Fp, len(Vp))
    assert sorted(set(fans.tolist())) == [1, 2] and (fans == 2).sum() == 1


def test_inconsistent_orientation(ico):
    V, F = ico
    F = F.copy()
    F[7] = F[7, [0, 2, 1]]
    with pytest.raises(errors.InconsistentOrientationError, match="3 edges are traversed in the same direction"):
        check_mesh(V, F)


def test_genus():
    V, F = torus()
    with pytest.raises(errors.GenusError, match=r"genus 1 \(Euler characteristic 0\): only genus-0"):
        check_mesh(V, F)


def test_degenerate_face(ico):
    V, F = ico
    V = V.copy()
    a, b, c = F[10]
    V[c] = V[a]  # face 10 (and its neighbours through edge a-c) become exactly flat
    with pytest.raises(errors.DegenerateFaceError, match="faces have zero area") as info:
        check_mesh(V, F)
    assert "first: face" in str(info.value)


def test_errors_are_typed_and_not_assertions(ico):
    V, F = ico
    with pytest.raises(errors.ArapSphereError):
        check_mesh(V, F[:, :2])
    assert issubclass(errors.GenusError, ValueError)


# ---------------------------------------------------------------- orientation and coercion


def test_orient_outward_flips_inverted_sphere(ico):
    V, F = ico
    inverted = F[:, ::-1]
    assert signed_volume(V, inverted) < 0
    F_out, flipped = orient_outward(V, inverted)
    assert flipped
    assert signed_volume(V, F_out) > 0
    np.testing.assert_array_equal(F_out[:, 0], inverted[:, 0])  # first corner kept
    same, flipped_again = orient_outward(V, F)
    assert not flipped_again and same is F


def test_validate_mesh_coerces_and_reorients(ico):
    V, F = ico
    V32 = np.asfortranarray(V.astype(np.float32))
    V_out, F_out, facts, reoriented = validate_mesh(V32, F[:, ::-1].astype(np.int32))
    assert V_out.dtype == np.float64 and V_out.flags.c_contiguous and V_out is not V32
    assert F_out.dtype == np.int64
    assert reoriented and facts.signed_volume > 0
    assert signed_volume(V_out, F_out) == pytest.approx(facts.signed_volume)


BROKEN = {
    "ok": lambda V, F: (V, F),
    "hole": lambda V, F: (V, F[1:]),
    "flip": lambda V, F: (V, np.vstack([F[:1, [0, 2, 1]], F[1:]])),
    "unreferenced": lambda V, F: (np.vstack([V, [[9.0, 9, 9]]]), F),
}


@pytest.mark.parametrize("kind", sorted(BROKEN))
def test_verdict_invariant_under_vertex_order(ico, kind):
    V, F = BROKEN[kind](*ico)
    rng = np.random.default_rng(1)

    def verdict(V, F):
        try:
            facts = check_mesh(V, F)
        except errors.InvalidMeshError as exc:
            return type(exc)
        return (facts.euler_characteristic, facts.n_edges, round(facts.signed_volume, 9))

    expected = verdict(V, F)
    for _ in range(3):
        perm = rng.permutation(len(V))          # new index of old vertex i is perm[i]
        V_perm = np.empty_like(V)
        V_perm[perm] = V
        assert verdict(V_perm, perm[F]) == expected
    rolled = np.roll(F, 1, axis=1)[rng.permutation(len(F))]  # face order and corner rotation
    assert verdict(V, rolled) == expected
