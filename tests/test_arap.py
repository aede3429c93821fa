"""Invariants of the ARAP sphere solver and of parametrize()."""
import numpy as np
import pytest

from conftest import HUMAN, data_mesh, icosphere
from meshlab_arap_sphere.mesh.io import load_mesh
from meshlab_arap_sphere import parametrize
from meshlab_arap_sphere.core.arap import ArapSphereSolver
from meshlab_arap_sphere.core.linalg3 import polar_rotations
from meshlab_arap_sphere.core.tetrahedra import reference_tetrahedra
from meshlab_arap_sphere.core.initial import initial_map
from meshlab_arap_sphere.core import faces
from meshlab_arap_sphere.core.faces import flipped_faces
from meshlab_arap_sphere.core.metrics import certify, distortion_metrics


def random_rotation(seed):
    rng = np.random.default_rng(seed)
    Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
    Q *= np.sign(np.diag(R))
    if np.linalg.det(Q) < 0:
        Q[:, 0] *= -1
    return Q


def test_polar_rotations_match_signed_svd():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(500, 3, 3))
    J[:5] *= 1e-4                                  # tiny, still det > 0 or < 0
    R = polar_rotations(J)
    U, s, Vt = np.linalg.svd(J)
    d = np.sign(np.linalg.det(U @ Vt))
    U[:, :, 2] *= d[:, None]
    expected = U @ Vt
    assert np.allclose(R, expected, atol=1e-8)
    assert np.allclose(np.linalg.det(R), 1.0)


def test_reference_tetrahedra_are_isometric_and_on_the_sphere():
    V, F = icosphere(2)
    V = V * 2.0
    X, volume = reference_tetrahedra(V, F, radius=2.0)
    for i, j in ((0, 1), (1, 2), (2, 0)):
        ref = np.linalg.norm(X[:, :, i] - X[:, :, j], axis=1)
        mesh = np.linalg.norm(V[F[:, i]] - V[F[:, j]], axis=1)
        assert np.allclose(ref, mesh, rtol=1e-12)
    # corners at distance r (circumcentre on the axis)
    assert np.allclose(np.linalg.norm(X, axis=1), 2.0, rtol=1e-12)
    assert np.allclose(volume, np.abs(np.linalg.det(X)) / 6.0)


@pytest.mark.parametrize("use_kernels", [True, False])
@pytest.mark.parametrize("short", [True, False])
def test_certified_loops_refuse_a_start_with_a_flipped_face(use_kernels, short):
    V, F = icosphere(3)
    solver = ArapSphereSolver(V, F, use_kernels=use_kernels)
    U0 = V.copy()
    U0[F[0, 0]], U0[F[0, 1]] = V[F[0, 1]], V[F[0, 0]]      # swap two corners: faces turn over
    with pytest.raises(ValueError, match="flipped or degenerate triangles"):
        solver.run(U0, short=short)
    solver.run(V, short=short)                              # the same solver takes a good start


def test_icosphere_maps_to_itself():
    V, F = icosphere(3)
    sphere = parametrize(V, F)
    assert sphere.certificate["certified"]
    assert sphere.metrics["D_rigidity"] < 1e-3
    assert abs(sphere.metrics["D_angle"] - 2.0) < 1e-3
    # the map is the identity up to a rotation: orthogonal Procrustes
    U = sphere.U / sphere.radius
    H = U.T @ V
    W, _, Zt = np.linalg.svd(H)
    Q = W @ Zt
    assert np.abs(U @ Q - V).max() < 0.02


def test_energy_never_rises_at_fixed_radius(load_shared):
    V, F = load_shared("fish_low_resolution.obj")
    U0, _ = initial_map(V, F, "conformal")
    solver = ArapSphereSolver(V, F)
    result = solver.run(U0, optimize_radius=False, mu_decay=1.0, max_iterations=60,
                        tolerance=0.0)
    E = np.array(result.total_energy)
    assert len(E) > 10
    assert np.all(np.diff(E) <= 1e-12 * E[:-1])
    assert E[-1] < 0.1 * E[0]
    assert len(set(result.radius_history)) == 1


def test_radius_step_lowers_energy(load_shared):
    V, F = load_shared("spot.obj")
    U0, _ = initial_map(V, F, "conformal")
    solver = ArapSphereSolver(V, F)
    res = solver.run(U0, mode="paper", optimize_radius=False, max_iterations=30)
    before = solver.energies(res.U)[0]
    r_new = solver.optimal_radius(res.U)
    U_new = res.U * (r_new / solver.radius)
    solver.set_radius(r_new)
    after = solver.energies(U_new)[0]
    assert r_new != pytest.approx(solver.r0)
    assert after < before


def test_certified_mode_never_flips_where_the_paper_loop_folds(load_shared):
    V, F = load_shared("fish_low_resolution.obj")
    U0, _ = initial_map(V, F, "conformal")
    paper = ArapSphereSolver(V, F).run(U0, mode="paper", max_iterations=100)
    assert flipped_faces(paper.U, F).sum() > 0          # the paper loop folds the fins
    flips_seen = []
    res = ArapSphereSolver(V, F).run(
        U0, callback=lambda it, U, *rest: flips_seen.append(int(flipped_faces(U, F).sum())))
    assert len(flips_seen) > 50 and max(flips_seen) == 0   # at no iteration
    assert certify(res.U, F).certified
    assert distortion_metrics(V, F, res.U)["D_rigidity"] < 0.678


def test_paper_mode_is_repaired_and_certified(load_shared):
    V, F = load_shared("fish_low_resolution.obj")
    sphere = parametrize(V, F, mode="paper")
    assert sphere.certificate["certified"]
    assert sphere.repair["flipped_before"] > 0 and sphere.repair["fallback"] is None
    # the harmonic repair squeezes the fins; the certified polish undoes that
    assert sphere.repair["polish_iterations"] > 0
    assert sphere.metrics["collapse_share"] <= 0.02


def test_invariant_under_vertex_order_and_rigid_motion(load_shared):
    V, F = load_shared("spot.obj")
    base = parametrize(V, F, max_iterations=40)
    rng = np.random.default_rng(1)
    perm = rng.permutation(len(V))
    inverse = np.argsort(perm)
    V_perm = V[perm]
    F_perm = inverse[F][rng.permutation(len(F))]
    moved = V_perm @ random_rotation(2).T * 3.0 + np.array([10.0, -4.0, 2.5])
    other = parametrize(moved, F_perm, max_iterations=40)
    assert other.certificate["certified"]
    for key in ("D_rigidity", "D_angle", "D_area"):
        assert other.metrics[key] == pytest.approx(base.metrics[key], rel=2e-3)
    assert other.radius == pytest.approx(3.0 * base.radius, rel=2e-3)


def test_unit_sphere_option(load_shared):
    V, F = load_shared("fish_low_resolution.obj")
    sphere = parametrize(V, F, unit_sphere=True, max_iterations=30)
    assert np.allclose(np.linalg.norm(sphere.U, axis=1), 1.0, atol=1e-12)
    assert sphere.radius == 1.0 and sphere.optimal_radius > 0


def test_inward_mesh_is_reoriented_not_rejected():
    V, F = icosphere(2)
    sphere = parametrize(V, F[:, ::-1])
    assert sphere.reoriented
    assert sphere.certificate["certified"]
    assert np.array_equal(sphere.F, F[:, ::-1][:, [0, 2, 1]])


@pytest.mark.parametrize("backend", ["scipy", "cvxopt"])
def test_other_backends_give_the_same_map(load_shared, backend):
    pytest.importorskip(backend)
    V, F = load_shared("fish_low_resolution.obj")
    U0, _ = initial_map(V, F, "tutte")
    # first iterations: the same steps (the CG solves are inexact, so long
    # runs from a folded-looking start drift apart at rounding level and end
    # in equally good minima, compared below)
    a = ArapSphereSolver(V, F, backend="cholespy").run(U0, max_iterations=3)
    b = ArapSphereSolver(V, F, backend=backend).run(U0, max_iterations=3)
    assert np.allclose(a.U, b.U, atol=1e-6 * a.radius)
    a = ArapSphereSolver(V, F, backend="cholespy").run(U0)
    b = ArapSphereSolver(V, F, backend=backend).run(U0)
    assert abs(a.energy[-1] - b.energy[-1]) <= 1e-2 * a.energy[-1]
    assert abs(a.radius - b.radius) <= 1e-2 * a.radius


def test_right_hand_side_in_blocks_is_the_whole_ones(monkeypatch):
    """The compiled right-hand side and evaluation run a block of faces at a time (threads on
    large meshes): the same B and energies as in one pass, with and without weights and barrier."""
    from meshlab_arap_sphere.core import kernels
    from meshlab_arap_sphere.core.compiled import blocks
    if not kernels.HAVE_NUMBA:
        pytest.skip("numba not installed")
    V, F = load_mesh(data_mesh(HUMAN))
    solver = ArapSphereSolver(V, F, use_kernels=True)
    U0, _ = initial_map(V, F, "tutte")
    U = solver.project(U0)

    def outcome():
        paper, total, J, R = solver.energies(U, 1e-3)
        solver.set_weights(solver.barrier_weights(J, 1e-3))
        return [paper, total, J, R] + [solver.right_hand_side(J, R, mu, beta)
                                       for mu, beta in [(0.0, 0.0), (1e-3, 0.5)]]
    whole = outcome()
    monkeypatch.setattr(blocks, "MIN_BLOCK_FACES", 500)
    assert len(blocks.face_slices(len(F))) == blocks.MAX_BLOCKS
    in_blocks = outcome()
    for a, b in zip(whole, in_blocks):
        assert np.allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(a).max())
    assert np.array_equal(whole[2], in_blocks[2]) and np.array_equal(whole[3], in_blocks[3])


@pytest.mark.parametrize("use_kernels", [False, True])
def test_radius_step_energy_from_its_coefficients_is_the_direct_one(use_kernels):
    """The radius step's energy, from per-face coefficients made once, equals
    sum_t V_t(r) ||r D_t X_t(r)^{-1} - R_t||^2 made from the tetrahedra at each r, on both
    sides of the switch to centroid-centred tetrahedra (triangles of circumradius over r / 2)."""
    from meshlab_arap_sphere.core import kernels
    from meshlab_arap_sphere.core.compiled import kernels_numpy, kernels_tetra
    from meshlab_arap_sphere.core.linalg3 import inverse3
    if use_kernels and not kernels.HAVE_NUMBA:
        pytest.skip("numba not installed")
    source = kernels_tetra if use_kernels else kernels_numpy
    V, F = load_mesh(data_mesh(HUMAN))
    solver = ArapSphereSolver(V, F)
    U0, _ = initial_map(V, F, "tutte")
    U = solver.project(U0)
    R = solver.energies(U)[3]
    D = U / np.linalg.norm(U, axis=1)[:, None]
    terms = source.radius_terms(D, solver.F, solver.layout, R)
    rho2 = solver.layout[:, 5]
    switched = []
    for factor in (0.1, 0.2, 0.5, 1.0, 1.5):
        radius = factor * solver.r0
        X, volume = reference_tetrahedra(None, solver.F, radius, solver.layout)
        E = radius * (D[solver.F].transpose(0, 2, 1) @ inverse3(X)) - R
        direct = float(np.dot(volume, np.einsum("mij,mij->m", E, E)))
        switched.append(np.count_nonzero(rho2 > 0.25 * radius ** 2))
        assert source.radius_energy(terms, solver.layout, radius) == pytest.approx(direct, rel=1e-12)
    assert 0 < switched[0] < len(F) and switched[-1] == 0


@pytest.mark.parametrize("name", [HUMAN, "bimba.obj"])
def test_compiled_kernels_match_numpy(load_shared, name):
    """The numba kernels and the numpy code compute the same energies and steps (on meshes with
    slivers: the shipped decimated woman, and bimba from ../shared)."""
    from meshlab_arap_sphere.core import kernels
    from meshlab_arap_sphere.mesh.io import load_mesh
    if not kernels.HAVE_NUMBA:
        pytest.skip("numba not installed")
    V, F = load_mesh(data_mesh(name)) if name == HUMAN else load_shared(name)
    U0, _ = initial_map(V, F, "conformal")
    fast = ArapSphereSolver(V, F, use_kernels=True)
    slow = ArapSphereSolver(V, F, use_kernels=False)
    assert fast.compiled and not slow.compiled
    assert np.array_equal(fast.layout, slow.layout)     # bit for bit: K must be
    for radius in (0.3 * fast.r0, fast.r0):              # the slivers' branch at the small one
        for solver in (fast, slow):
            solver.set_radius(radius)
        assert np.array_equal(fast.G, slow.G) and np.array_equal(fast.volume, slow.volume)
        assert np.array_equal(fast.K.data, slow.K.data)
    U = fast.project(U0)
    beyond = []
    for mu, beta, knee in [(0.0, 0.0, np.inf), (1e-3, 0.0, np.inf), (1e-3, 0.5, np.inf),
                           (0.0, 0.5, np.inf), (1e-3, 0.0, 10.0), (1e-3, 0.5, 10.0)]:
        pf, tf, Jf, Rf = fast.energies(U, mu, similarity=beta, knee=knee)
        ps, ts, Js, Rs = slow.energies(U, mu, similarity=beta, knee=knee)
        assert pf == pytest.approx(ps, rel=1e-12)
        assert tf == pytest.approx(ts, rel=1e-10)
        assert np.allclose(Rf, Rs, atol=1e-11)
        Bf = fast.right_hand_side(Jf, Rf, mu, beta, knee=knee)
        Bs = slow.right_hand_side(Js, Rs, mu, beta, knee=knee)
        assert np.allclose(Bf, Bs, rtol=1e-9, atol=1e-9 * np.abs(Bs).max())
        beyond.append(np.count_nonzero(_inverse_norms2(Js) > knee))
        w = slow.barrier_weights(Js, 1e-3)
        assert np.allclose(fast.barrier_weights(Jf, 1e-3), w, rtol=1e-10)
        for solver in (fast, slow):
            solver.set_weights(w)
        Pf = fast.global_step(Jf, Rf, mu, beta, x0=U)
        Ps = slow.global_step(Js, Rs, mu, beta, x0=U)
        assert np.allclose(Pf, Ps, rtol=1e-8, atol=1e-8 * np.abs(Ps).max())
    assert 0 < beyond[-1] < len(F)          # the knee's two branches both checked
    assert fast.optimal_radius(U) == pytest.approx(slow.optimal_radius(U), rel=1e-9)
    # a flipped triangle: signed polar (det R = +1) on both paths
    Uf = U.copy()
    Uf[F[0, 0]], Uf[F[0, 1]] = U[F[0, 1]], U[F[0, 0]]
    pf, tf, _, Rf = fast.energies(Uf, 1e-3)
    ps, ts, _, Rs = slow.energies(Uf, 1e-3)
    assert tf == ts == np.inf and pf == pytest.approx(ps, rel=1e-12)
    assert np.allclose(np.linalg.det(Rf), 1.0) and np.allclose(Rf, Rs, atol=1e-11)
    # a rejected line-search trial stops at the bad face, on both paths; a feasible one does not
    for solver in (fast, slow):
        assert solver.energies(Uf, 1e-3, trial=True) == (np.inf, np.inf, None, None)
        trial = solver.energies(U, 1e-3, trial=True)
        assert np.isfinite(trial[1]) and trial[1] == solver.energies(U, 1e-3)[1]
    # the flip count used by the Moebius balancing
    from meshlab_arap_sphere.core.faces import flipped_faces
    rng = np.random.default_rng(0)
    P = rng.normal(size=(500, 3))
    T = rng.integers(0, 500, size=(2000, 3))
    assert faces.flipped_count(P, T) == int(flipped_faces(P, T).sum()) > 0
    assert faces.flipped_count(Uf, F) == int(flipped_faces(Uf, F).sum()) > 0


def _inverse_norms2(J):
    """||J_t^{-1}||_F^2 of (m, 3, 3) Jacobians, (m,)."""
    inverse = np.linalg.inv(J)
    return np.einsum("mij,mij->m", inverse, inverse)


@pytest.mark.parametrize("use_kernels", [False, True])
def test_the_barrier_with_a_knee_has_the_right_hand_side_as_its_half_gradient(use_kernels):
    """K U - B is half the gradient of the energy with barrier, also where the barrier's term turns
    logarithmic (the short loop's step is a descent direction only if it is): central differences
    along a random direction, the knee at the median face so both branches count."""
    from meshlab_arap_sphere.core import kernels
    if use_kernels and not kernels.HAVE_NUMBA:
        pytest.skip("numba not installed")
    V, F = load_mesh(data_mesh(HUMAN))
    solver = ArapSphereSolver(V, F, use_kernels=use_kernels)
    U = solver.project(initial_map(V, F, "conformal")[0])
    mu = 1e-2
    J, R = solver.energies(U, mu)[2:]
    knee = float(np.median(_inverse_norms2(J)))
    half_gradient = solver.K @ U - solver.right_hand_side(J, R, mu, knee=knee)
    D = np.random.default_rng(3).normal(size=U.shape)
    step = 1e-9 * solver.radius / np.abs(D).max()      # the conformal map has tiny faces
    rise, fall = (solver.energies(U + sign * step * D, mu, knee=knee)[1] for sign in (1, -1))
    slope = (rise - fall) / (2 * step)
    assert slope == pytest.approx(2 * float(np.sum(half_gradient * D)), rel=1e-5)
    assert solver.energies(U, mu, knee=knee)[1] < solver.energies(U, mu)[1]   # the knee acts


@pytest.fixture(scope="module")
def spot_progressive():
    """(V, F, U0, P) of the shipped spot (5856 faces), its progressive start and the polish's P."""
    from meshlab_arap_sphere.core.polish import PolishObjective
    from meshlab_arap_sphere.core.start import start_stage
    from meshlab_arap_sphere.mesh.io import load_mesh
    from meshlab_arap_sphere.options import MappingOptions

    V, F = load_mesh(str(data_mesh("spot.ply")))
    U0, _ = start_stage(V, F, MappingOptions(init="progressive"))
    objective = PolishObjective(V, F)
    return V, F, U0, lambda U: objective(U / np.linalg.norm(U, axis=1)[:, None], gradient=False)[0]


def _short_loop(V, F, U0, handover=None):
    """(result, P of every iterate after the start) of the short loop."""
    states = []
    result = ArapSphereSolver(V, F).run(U0, short=True, handover=handover,
                                        callback=lambda it, U, *rest: states.append(U))
    return result, states


def test_short_loop_hands_over_before_a_step_that_raises_the_polish_objective(spot_progressive):
    V, F, U0, P = spot_progressive
    plain, plain_states = _short_loop(V, F, U0)
    handed, handed_states = _short_loop(V, F, U0, handover=P)
    values = [P(U) for U in plain_states]
    assert plain.iterations >= 2 and values[1] > values[0]     # spot: P 1.2413 -> 1.2782
    assert handed.iterations == 1                                # the first step is always taken
    assert np.array_equal(handed.U, plain_states[0])
    assert certify(handed.U, F).certified


@pytest.mark.parametrize("trend, expected", [(+1, 1), (-1, None)])
def test_short_loop_handover_follows_the_objective_it_is_given(spot_progressive, trend, expected):
    """A rising objective stops the loop after its first step; a falling one never stops it."""
    V, F, U0, _ = spot_progressive
    calls = []

    def counter(_U):
        calls.append(None)
        return trend * len(calls)

    plain, _ = _short_loop(V, F, U0)
    handed, _ = _short_loop(V, F, U0, handover=counter)
    assert handed.iterations == (plain.iterations if expected is None else expected)


def _with_needles(U, F, count=5, squash=0.999):
    """U (unit rows) with ``count`` faces squashed into needles: one corner moved most of the way
    to the midpoint of the opposite edge (a move that would turn a face over is not made)."""
    U = U / np.linalg.norm(U, axis=1)[:, None]
    for t in np.random.default_rng(0).choice(len(F), count, replace=False):
        a, b, c = F[t]
        old = U[a].copy()
        U[a] = (1 - squash) * U[a] + squash * 0.5 * (U[b] + U[c])
        U[a] /= np.linalg.norm(U[a])
        if flipped_faces(U, F).any():
            U[a] = old
    return U


def test_short_loop_steps_from_a_start_with_needles(spot_progressive, monkeypatch):
    """A few needles in the start (corners under 0.5 degrees) do not stop the short loop: the
    barrier's pull is bounded there (BARRIER_KNEE).  With the plain barrier their pull
    dominates the step, every halving turns faces over, and the loop takes no step."""
    from meshlab_arap_sphere.core.solve import shortloop
    V, F, U0, _ = spot_progressive
    U = _with_needles(U0, F)
    _, _, J, _ = ArapSphereSolver(V, F).energies(U)
    assert _inverse_norms2(J).max() > 1e4 * shortloop.BARRIER_KNEE     # needles, well past it
    bounded = ArapSphereSolver(V, F).run(U, short=True)
    assert bounded.iterations >= 1 and bounded.total_energy[-1] < bounded.total_energy[0]
    assert certify(bounded.U, F).certified
    monkeypatch.setattr(shortloop, "BARRIER_KNEE", np.inf)
    assert ArapSphereSolver(V, F).run(U, short=True).iterations == 0
