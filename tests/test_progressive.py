"""Progressive (coarse-to-fine) start: exact orientation, kernel placement, the decimation
hierarchy and the whole start, certified level by level."""
import inspect
import json
import os
import subprocess
import sys
import types
from fractions import Fraction

import numpy as np
import pytest

import bad_inputs
from conftest import HARD, HUMAN, REPO, data_mesh, icosphere
from meshlab_arap_sphere.core import progressive as progressive_module
from meshlab_arap_sphere.core.decimate import decimate, level_faces, level_mesh, tetrahedron_embedding
from meshlab_arap_sphere.core.faces import bad_faces
from meshlab_arap_sphere.core.metrics import certify, distortion_metrics
from meshlab_arap_sphere.core.orient import orient_det_float, orient_sign
from meshlab_arap_sphere.core.placement import (PLACED_CENTRE, PLACED_KEPT, PLACED_PULLED,
                                                PLACEMENT_FAILED, kernel_centres, place_in_kernel)
from meshlab_arap_sphere.core.progressive import optimisation_schedule, progressive_start
from meshlab_arap_sphere.core.start_map.start import LEVEL_POLISH_ITERATIONS
from meshlab_arap_sphere.core.validation import check_mesh
from meshlab_arap_sphere.errors import InitialMapError
from meshlab_arap_sphere.options import MappingOptions


def orient_sign_fraction(a, b, c):
    """Exact sign of det[a, b, c] in rational arithmetic (the reference)."""
    a, b, c = ([Fraction(float(x)) for x in v] for v in (a, b, c))
    det = (a[0] * (b[1] * c[2] - b[2] * c[1]) + a[1] * (b[2] * c[0] - b[0] * c[2])
           + a[2] * (b[0] * c[1] - b[1] * c[0]))
    return (det > 0) - (det < 0)


@pytest.fixture(scope="module")
def human():
    from meshlab_arap_sphere.core.validation import validate_mesh
    from meshlab_arap_sphere.mesh.io import load_mesh

    V, F, _facts, _reoriented = validate_mesh(*load_mesh(str(data_mesh(HUMAN))))
    return V, F


def _permuted(V, F, seed):
    """Vertices permuted, faces permuted and their corners rotated."""
    rng = np.random.default_rng(seed)
    perm = rng.permutation(len(V))
    inverse = np.empty_like(perm)
    inverse[perm] = np.arange(len(V))
    return V[perm], np.roll(inverse[F][rng.permutation(len(F))], int(rng.integers(1, 3)), axis=1)


# ---------------------------------------------------------------------------
# exact orientation


def _float_wrong_triangle():
    """Three unit vectors, c on the great circle through a and b up to rounding, where
    float64's a . (b x c) has the wrong sign (searched deterministically)."""
    rng = np.random.default_rng(7)
    while True:
        a, b = rng.normal(size=(2, 3))
        a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
        c = 0.3 * a + 0.7 * b
        c /= np.linalg.norm(c)
        exact = orient_sign_fraction(a, b, c)
        if exact != 0 and np.sign(orient_det_float(a, b, c)[0]) == -exact:
            return a, b, c, exact


def test_orient_sign_where_float64_gets_it_wrong():
    a, b, c, exact = _float_wrong_triangle()
    assert np.sign(orient_det_float(a, b, c)[0]) == -exact       # float64: the wrong sign
    assert orient_sign(a, b, c) == exact
    # odd permutations flip the sign, even ones keep it
    assert orient_sign(b, a, c) == -exact and orient_sign(b, c, a) == exact
    # the prototype's recorded case: float64 gives -5.55e-17, the determinant is positive
    A = np.array([0.7785526742713855, 0.4884356759263698, 0.3940638576008009])
    B = np.array([0.030973113235911596, 0.5957800109338783, -0.8025502132752212])
    C = np.array([0.368202724145574, 0.7496511917975605, -0.549954402262838])
    assert orient_det_float(A, B, C)[0] < 0
    assert orient_sign_fraction(A, B, C) == 1 and orient_sign(A, B, C) == 1


def test_orient_sign_matches_rational_arithmetic_on_near_degenerate_triples():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(400, 3))
    B = rng.normal(size=(400, 3))
    A /= np.linalg.norm(A, axis=1)[:, None]
    B /= np.linalg.norm(B, axis=1)[:, None]
    t = rng.uniform(0.1, 0.9, (400, 1))
    C = (1 - t) * A + t * B                 # on the great circle through a and b, up to rounding
    C /= np.linalg.norm(C, axis=1)[:, None]
    A[:5] = B[:5]                           # exactly zero determinants too
    got = orient_sign(A, B, C)
    want = np.array([orient_sign_fraction(a, b, c) for a, b, c in zip(A, B, C)])
    assert np.array_equal(got, want)
    assert np.sum(np.sign(orient_det_float(A, B, C)) != want) > 50     # float64 often wrong
    assert np.all(got[:5] == 0)


def test_orient_sign_extreme_magnitudes_use_rational_arithmetic():
    tiny = np.eye(3) * 1e-200                # products underflow in float64 (det 1e-600)
    assert orient_sign(tiny[0], tiny[1], tiny[2]) == 1
    assert orient_sign(tiny[1], tiny[0], tiny[2]) == -1
    mixed = np.array([[1.0, 1e-250, 0.0], [0.0, 1.0, 0.0], [1e-250, 0.0, 1e-300]])
    assert orient_sign(*mixed) == orient_sign_fraction(*mixed)
    with pytest.raises(ValueError, match="finite"):
        orient_sign(np.array([np.nan, 0, 0]), tiny[1], tiny[2])


# ---------------------------------------------------------------------------
# kernel placement


def _sliver_star(eps, scale=0.1):
    """A star-shaped hexagon (gnomonic plane about the north pole) whose kernel is about
    [-1, 1] x (0, eps): a thin sliver.  Returns the ring on the unit sphere."""
    pts = np.array([(-3, 0), (-1, 0), (3, -3), (3, eps), (1, eps), (-3, 3)], float)
    W = np.c_[pts * scale, np.ones(len(pts))]
    return W / np.linalg.norm(W, axis=1)[:, None]


def _star_positive(p, W):
    d = len(W)
    return np.all(orient_sign(np.repeat(p[None], d, 0), W, np.roll(W, -1, 0)) == 1)


@pytest.mark.parametrize("eps", [1e-3, 1e-6, 1e-9, 1e-12])
def test_kernel_placement_lands_inside_a_thin_sliver(eps):
    W = _sliver_star(eps)
    p, status, rel = place_in_kernel(W)
    assert p is not None and status == PLACED_CENTRE
    assert _star_positive(p, W)             # exactly inside
    y = p[1] / p[2] / 0.1                   # plane coordinate across the sliver
    assert 0.25 * eps < y < 0.75 * eps and rel > 0.99
    # a desired point outside the kernel is pulled in, to half the best margin
    p2, status2, rel2 = place_in_kernel(W, desired=np.array([0.0, 0.05, 1.0]), beta=0.5)
    assert status2 == PLACED_PULLED and rel2 >= 0.5 - 1e-6 and _star_positive(p2, W)
    # a desired point inside with enough margin is kept
    inside = np.array([0.0, 0.5 * eps * 0.1, 1.0])
    p3, status3, _ = place_in_kernel(W, desired=inside, beta=0.5)
    assert status3 == PLACED_KEPT and np.allclose(p3, inside / np.linalg.norm(inside))


def test_kernel_placement_refuses_an_empty_kernel():
    W = _sliver_star(-1e-3)                 # the two sliver edges cross: no kernel
    p, status, _ = place_in_kernel(W)
    assert p is None and status == PLACEMENT_FAILED
    centres, margins = kernel_centres([W])
    assert margins[0] == 0 and np.isnan(centres[0]).all()


def test_kernel_centres_are_optimal_on_random_rings():
    rng = np.random.default_rng(5)
    checked = 0
    for _ in range(50):
        d = int(rng.integers(3, 12))
        ang = np.sort(rng.uniform(0, 2 * np.pi, d))
        W = np.c_[rng.uniform(0.2, 0.6, d)[:, None] * np.c_[np.cos(ang), np.sin(ang)], np.ones(d)]
        W /= np.linalg.norm(W, axis=1)[:, None]
        c, m = kernel_centres([W])
        N = np.cross(W, np.roll(W, -1, 0))
        N /= np.linalg.norm(N, axis=1)[:, None]
        if not m[0] > 0:
            continue
        checked += 1
        assert abs(np.min(N @ c[0]) - m[0]) < 1e-12
        Q = c[0] + rng.normal(scale=0.05, size=(4000, 3)) * rng.uniform(0, 1, (4000, 1))
        Q /= np.linalg.norm(Q, axis=1)[:, None]
        assert np.max(np.min(Q @ N.T, axis=1)) <= m[0] + 1e-12     # no nearby direction is better
    assert checked > 20


def test_tetrahedron_embedding_is_certified_for_both_orientations():
    faces = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]])
    for f in (faces, faces[:, ::-1]):
        assert certify(tetrahedron_embedding(f), f).certified
    with pytest.raises(ValueError, match="consistently"):
        tetrahedron_embedding(np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 2, 3]]))


# ---------------------------------------------------------------------------
# the decimation hierarchy


def test_every_level_is_a_closed_genus0_manifold(human):
    V, F = human
    H = decimate(V, F)
    assert len(H.base_vertices) == 4 and H.rounds > 10
    for level in range(H.rounds + 1):
        verts, faces = level_mesh(H, F, level)
        assert len(verts) == H.level_size(level)
        facts = check_mesh(V[verts], faces)            # closed, manifold, genus 0, no zero area
        assert facts.signed_volume > 0                 # and still outward oriented
    # the one sweep from fine to coarse gives every level's faces, in the same order, as
    # building each level from the input (any subset of levels, in any order asked)
    rng = np.random.default_rng(0)
    for levels in (range(H.rounds + 1), rng.choice(H.rounds + 1, size=5, replace=False)):
        swept = level_faces(H, F, levels)
        assert sorted(swept) == sorted(set(int(level) for level in levels))
        for level, faces in swept.items():
            direct = level_faces(H, F, [level])[level]
            assert np.array_equal(faces, direct)
            assert np.array_equal(level_mesh(H, F, level, faces)[1], level_mesh(H, F, level)[1])
    for r in range(H.rounds):                          # each round an independent set
        removed = set(H.order[H.round_ptr[r]:H.round_ptr[r + 1]].tolist())
        for k in range(H.round_ptr[r], H.round_ptr[r + 1]):
            ring = H.ring_idx[H.ring_ptr[k]:H.ring_ptr[k + 1]]
            assert not removed.intersection(ring.tolist())
            assert ring[0] == H.parent[H.order[k]]


def test_optimisation_schedule_is_anchored_at_the_input(human):
    V, F = human
    H = decimate(V, F)
    sizes = [H.level_size(r) for r in optimisation_schedule(H, growth=2.0, small=300)]
    n = len(V)
    assert len(sizes) == 2 and sizes[-1] < 0.6 * n          # levels near n/2 and n/4, never 0.75 n
    assert all(s > 300 for s in sizes)
    assert abs(np.log(min(sizes, key=lambda s: abs(s - n / 2)) / (n / 2))) < 0.25
    assert optimisation_schedule(H, growth=4.0, small=n) == []


# ---------------------------------------------------------------------------
# the whole start


def test_progressive_start_is_certified_at_every_level(human):
    V, F = human
    levels = []

    def keep(level, verts, faces, U_level, optimised):
        levels.append((level, verts, faces, U_level.copy(), optimised))

    messages = []
    # the levels' polish as the mapping asks for it (start.LEVEL_POLISH_ITERATIONS)
    U, info = progressive_start(V, F, debug=True, callback=keep, log=messages.append,
                                polish_iterations=LEVEL_POLISH_ITERATIONS)
    assert info["used"] == "progressive" and info["certified_levels"] == info["levels"]
    assert len(levels) == info["levels"] - 1                 # every level but the base
    for level, verts, faces, U_level, _opt in levels:
        assert certify(U_level, faces).certified, level
        assert not bad_faces(U_level, faces).any()
    assert np.allclose(np.linalg.norm(U, axis=1), 1.0)
    assert not bad_faces(U, F).any() and certify(U, F).certified
    # the defaults are chain B: the polish on the levels, growth 4
    assert info["optimiser"] == "polish" and info["growth"] == 4.0
    assert all(o["polish_iterations"] > 0 and o["iterations"] == 0 for o in info["optimised"])
    # the coarse levels stop early (docs/results.md "Shorter polishes on the coarse levels"):
    # on this thin-limbed body some of them stop at their cap, not converged
    coarse = [o["polish_iterations"] for o in info["optimised"]
              if o["vertices"] < progressive_module.COARSE_LEVEL_VERTICES]
    assert LEVEL_POLISH_ITERATIONS > progressive_module.COARSE_LEVEL_POLISH_ITERATIONS
    assert max(coarse) == progressive_module.COARSE_LEVEL_POLISH_ITERATIONS
    assert info["radius_ratio"] == 1.0 and info["status_counts"][PLACEMENT_FAILED] == 0
    json.dumps(info)                                          # JSON-able
    assert len(messages) <= 2 + sum(o["vertices"] > 300 for o in info["optimised"])


def test_polish_weights_come_from_the_options():
    defaults = MappingOptions()
    params = inspect.signature(progressive_start).parameters
    assert params["polish_angle_weight"].default == defaults.polish_angle_weight
    assert params["polish_area_weight"].default == defaults.polish_area_weight
    assert params["optimiser"].default == "polish" and params["growth"].default == 4.0


def test_the_arap_optimiser_propagates_the_radius():
    V, F = icosphere(3)
    V = V * np.array([2.0, 1.0, 0.5])
    U, info = progressive_start(V, F, optimiser="arap", growth=2.0, small=100, debug=True)
    assert certify(U, F).certified
    assert all(o["iterations"] > 0 and o["polish_iterations"] == 0 for o in info["optimised"])
    assert info["radius_ratio"] != 1.0 and 0.5 <= info["radius_ratio"] <= 2.0


def test_the_start_does_not_depend_on_vertex_order(human):
    V, F = human
    values = []
    for seed in (None, 1, 2):
        Vp, Fp = (V, F) if seed is None else _permuted(V, F, seed)
        U, _info = progressive_start(Vp, Fp)
        assert certify(U, Fp).certified
        values.append(distortion_metrics(Vp, Fp, U)["D_rigidity"])
    assert max(values) / min(values) < 1.03, values       # measured: within 1 %


def test_failures_raise_initial_map_errors(monkeypatch):
    V, F = bad_inputs.torus(rings=12, sides=8)          # genus 1: no tetrahedron at the bottom
    with pytest.raises(InitialMapError, match="decimation stopped at"):
        progressive_start(V, F)
    V, F = icosphere(2)

    def nowhere(U, V, H, rnd, **_kw):
        return np.full(H.round_ptr[rnd + 1] - H.round_ptr[rnd], PLACEMENT_FAILED), None

    with monkeypatch.context() as m:
        m.setattr(progressive_module, "place_vertices", nowhere)
        with pytest.raises(InitialMapError, match="no valid position"):
            progressive_start(V, F)

    def mirrored(V, F, U0, **_kw):                       # an optimiser that turns the map over
        return types.SimpleNamespace(U=U0 * np.array([1.0, 1.0, -1.0]), iterations=1)

    with monkeypatch.context() as m:
        m.setattr(progressive_module, "polish_map", mirrored)
        with pytest.raises(InitialMapError, match="level .* is not certified"):
            progressive_start(V, F, debug=True)
    place = progressive_module.place_vertices

    def antipode_last(U, V, H, rnd, **kw):             # the last vertex placed at its antipode
        status, margins = place(U, V, H, rnd, **kw)
        if rnd == 0:
            U[H.order[-1]] *= -1.0
        return status, margins

    with monkeypatch.context() as m:
        m.setattr(progressive_module, "place_vertices", antipode_last)
        with pytest.raises(InitialMapError, match="faces of the map are flipped or degenerate"):
            progressive_start(V, F)


_FALLBACK = """
import json, sys
import numpy as np
sys.path.insert(0, {tests!r})
from conftest import icosphere
from meshlab_arap_sphere.core import kernels
from meshlab_arap_sphere.core.decimate import decimate
from meshlab_arap_sphere.core.progressive import progressive_start
assert not kernels.HAVE_NUMBA
V, F = icosphere(2)
V = V * np.array([1.6, 1.0, 0.7])
H = decimate(V, F)
U, info = progressive_start(V, F, hierarchy=H, debug=True)
np.savez({out!r}, U=U, order=H.order, ring_idx=H.ring_idx, round_ptr=H.round_ptr)
"""


def test_the_pure_python_fallback_gives_the_same_map(tmp_path):
    out = tmp_path / "fallback.npz"
    env = dict(os.environ, MESHLAB_ARAP_SPHERE_NO_NUMBA="1")
    code = _FALLBACK.format(tests=str(REPO / "tests"), out=str(out))
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    slow = np.load(out)
    V, F = icosphere(2)
    V = V * np.array([1.6, 1.0, 0.7])
    H = decimate(V, F)
    U, _info = progressive_start(V, F, hierarchy=H, debug=True)
    for key in ("order", "ring_idx", "round_ptr"):
        assert np.array_equal(getattr(H, key), slow[key]), key     # the same hierarchy
    assert np.abs(U - slow["U"]).max() < 1e-6                       # the same map, to rounding


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(p.name for p in HARD.glob("*")
                                        if p.suffix in (".obj", ".ply")) if HARD.exists() else [])
def test_progressive_start_on_the_shared_hard_meshes(name):
    from meshlab_arap_sphere.core.validation import validate_mesh
    from meshlab_arap_sphere.mesh.io import load_mesh

    V, F, _facts, _reoriented = validate_mesh(*load_mesh(str(HARD / name)))
    U, info = progressive_start(V, F, debug=True)
    assert info["certified_levels"] == info["levels"]
    assert certify(U, F).certified


# ---------------------------------------------------------------- vertices that share a position


def test_coincident_vertices_move_apart_for_the_start_only():
    from meshlab_arap_sphere.core.start_map.start import COINCIDENT_SHIFT, coincident_apart

    V, F = icosphere(2)
    assert coincident_apart(V, F) is V                  # nothing shared: the same array
    V, F, (i, j) = bad_inputs.coincident_trap()
    before = V.copy()
    moved = coincident_apart(V, F)
    np.testing.assert_array_equal(V, before)            # the caller's mesh is not touched
    others = np.setdiff1d(np.arange(len(V)), [i, j])
    np.testing.assert_array_equal(moved[others], V[others])
    for k in (i, j):
        ring = np.unique(F[(F == k).any(axis=1)])
        ring = ring[ring != k]
        np.testing.assert_allclose(moved[k], V[k] + COINCIDENT_SHIFT * (V[ring].mean(0) - V[k]),
                                   atol=1e-15)
    assert np.linalg.norm(moved[i] - moved[j]) > 0


def test_the_progressive_start_sees_coincident_vertices_apart(monkeypatch):
    """The coarse-to-fine start gets the moved copy (cow.obj's split pinch: its start's
    objective 16.8 at one point, 2.24 apart); the map is of the mesh as it is."""
    from meshlab_arap_sphere.core.start_map.start import start_stage

    V, F, (i, j) = bad_inputs.coincident_trap(3)
    seen, real = [], progressive_module.progressive_start

    def spying(V_, F_, **kwargs):
        seen.append(V_)
        return real(V_, F_, **kwargs)

    monkeypatch.setattr(progressive_module, "progressive_start", spying)
    U0, info = start_stage(V, F, MappingOptions(init="progressive"))
    assert info["used"] == "progressive"
    assert np.linalg.norm(seen[0][i] - seen[0][j]) > 0 and np.array_equal(V[i], V[j])
    assert certify(U0, F).certified
