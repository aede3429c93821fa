"""Where the polish's backtracking starts: short of the first face that turns along the step."""
import numpy as np
import pytest

from conftest import REPO, icosphere
from meshlab_arap_sphere.core import kernels, turning
from meshlab_arap_sphere.core.polish import PolishObjective, polish_map
from meshlab_arap_sphere.core.arap import ArapSphereSolver
from meshlab_arap_sphere.core.initial import tutte_map
from meshlab_arap_sphere.mesh.io import load_mesh

MAX_HALVINGS = 40
SAMPLE_FISH = REPO / "samples" / "fish.obj"
PATHS = [turning]
if kernels.HAVE_NUMBA:
    from meshlab_arap_sphere.core import kernels_polish
    PATHS.append(kernels_polish)


def _orientations(U, D, F, s):
    """det[a + s da, b + s db, c + s dc] per face, by numpy's determinant (not the cubic)."""
    P = U + s * D
    return np.linalg.det(P[F])


def _random_cases(count=30):
    V, F = icosphere(2)
    rng = np.random.default_rng(7)
    for k in range(count):
        D = rng.normal(size=V.shape) * 10.0 ** rng.uniform(-3, 1)
        yield V, D, F, float(10.0 ** rng.uniform(-2, 1))


def test_one_face_turning_at_two_thirds_of_the_step():
    U = np.eye(3)
    F = np.array([[0, 1, 2]])
    D = np.zeros((3, 3))
    D[2, 2] = -1.5                       # det = 1 - 1.5 s: turns at s = 2/3
    for path in PATHS:
        assert path.safe_halvings(U, D, F, 1.0, MAX_HALVINGS) == 2     # start at 1/4
        assert path.safe_halvings(U, D, F, 0.5, MAX_HALVINGS) == 0     # turns beyond 0.5
        assert path.safe_halvings(U, -D, F, 1.0, MAX_HALVINGS) == 0    # moves away
        assert path.safe_halvings(U, D * 1e12, F, 1.0, MAX_HALVINGS) is None


@pytest.mark.parametrize("path", PATHS, ids=lambda m: m.__name__.rsplit(".", 1)[-1])
def test_no_face_turns_up_to_twice_the_start_and_one_turns_beyond(path):
    seen = set()
    for U, D, F, step in _random_cases():
        h = path.safe_halvings(U, D, F, step, MAX_HALVINGS)
        seen.add(h if h in (None, 0) else "some")
        if h is None:
            assert np.any(_orientations(U, D, F, step * 0.5 ** (MAX_HALVINGS - 1)) <= 0)
            continue
        grid = step * 0.5 ** np.arange(max(h - 1, 0), MAX_HALVINGS + 1)
        assert all(np.all(_orientations(U, D, F, s) > 0) for s in grid)
        if h >= 2:
            assert np.any(_orientations(U, D, F, step * 0.5 ** (h - 2)) <= 0)
    assert seen == {0, "some"}            # both outcomes occur among the cases


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba not installed")
def test_compiled_grid_matches_numpy():
    for U, D, F, step in _random_cases():
        assert (kernels_polish.safe_halvings(U, D, F, step, MAX_HALVINGS)
                == turning.safe_halvings(U, D, F, step, MAX_HALVINGS))
        np.testing.assert_allclose(turning.turning_cubics(U, D, F)[0],
                                   np.linalg.det(U[F]), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("use_kernels", [False] + ([True] if kernels.HAVE_NUMBA else []))
def test_polish_from_a_crushed_start_wastes_few_trials(monkeypatch, use_kernels):
    """From the fish's Tutte map (faces squeezed a million times), in 150 iterations: backtracking
    from the full step tried 282-288 trials, 121-131 of them turned; now 152, none turned."""
    V, F = load_mesh(str(SAMPLE_FISH))
    solver = ArapSphereSolver(V, F)
    objective = PolishObjective(V, F, use_kernels=use_kernels)
    trials = []
    plain_trial = objective.trial

    def counted(U, direction, step):
        out = plain_trial(U, direction, step)
        trials.append(np.isfinite(out[1]))
        return out

    monkeypatch.setattr(objective, "trial", counted)
    result = polish_map(V, F, tutte_map(V, F) * solver.radius, solve=solver.preconditioner_solve(),
                        objective=objective, max_iterations=150)
    assert result.iterations == 150
    assert trials.count(False) < 0.2 * result.iterations
