"""The sparse Cholesky backends: the same solutions, the size rule of 'auto', and the switch to cholespy."""
import numpy as np
import pytest

from conftest import icosphere
from meshlab_arap_sphere.core import linsolve
from meshlab_arap_sphere.core.arap import ArapSphereSolver
from meshlab_arap_sphere.core.linsolve import SPDSolver

BACKENDS = ["cvxopt", "cholespy", "scipy"]


@pytest.fixture(scope="module")
def paper_matrix():
    """K of paper Eq. 10 for a stretched icosphere(3), (642, 642), and three right-hand sides."""
    V, F = icosphere(3)
    K = ArapSphereSolver(V * [1.0, 1.5, 0.7], F).K
    return K, np.random.default_rng(0).standard_normal((K.shape[0], 3))


def _relative_residual(K, X, B):
    return np.linalg.norm(K @ X - B) / np.linalg.norm(B)


@pytest.mark.parametrize("backend", BACKENDS)
def test_every_backend_solves_the_paper_matrix(paper_matrix, backend):
    pytest.importorskip(backend)
    K, B = paper_matrix
    solver = SPDSolver(K, backend=backend)
    assert solver.backend == backend
    assert _relative_residual(K, solver.solve(B), B) < 1e-12
    assert solver.solve(B[:, 1]).shape == (K.shape[0],)
    assert np.allclose(solver.solve(B[:, 1]), solver.solve(B)[:, 1], rtol=0, atol=1e-12)
    with_zero_column = B * [1.0, 0.0, 1.0]               # cvxopt's sparse right-hand side drops zeros
    X = solver.solve(with_zero_column)
    assert X.shape == B.shape and not X[:, 1].any()
    assert np.allclose(X[:, [0, 2]], solver.solve(B)[:, [0, 2]], rtol=0, atol=1e-12)


def test_auto_takes_cvxopt_from_the_size_and_cholespy_below(paper_matrix, monkeypatch):
    pytest.importorskip("cvxopt")
    K, _ = paper_matrix
    assert SPDSolver(K).backend == "cholespy"
    monkeypatch.setattr(linsolve, "SUPERNODAL_MIN_SIZE", K.shape[0])
    assert SPDSolver(K).backend == "cvxopt"


def test_auto_falls_back_when_cvxopt_is_missing(paper_matrix, monkeypatch):
    K, B = paper_matrix
    monkeypatch.setattr(linsolve, "SUPERNODAL_MIN_SIZE", 1)
    monkeypatch.setattr(linsolve, "_importable", lambda module: module != "cvxopt")
    solver = SPDSolver(K)
    assert solver.backend == "cholespy"
    assert _relative_residual(K, solver.solve(B), B) < 1e-12


def test_cvxopt_factorization_is_traded_for_cholespys_after_its_solves(paper_matrix, monkeypatch):
    pytest.importorskip("cvxopt")
    K, B = paper_matrix
    monkeypatch.setattr(linsolve, "SUPERNODAL_SOLVES", 3)
    solver = SPDSolver(K, backend="cvxopt")
    first = [solver.solve(B) for _ in range(3)]
    assert solver.backend == "cvxopt"
    after = solver.solve(B)
    assert solver.backend == "cholespy"
    assert np.allclose(after, first[0], rtol=0, atol=1e-12 * np.abs(after).max())


@pytest.mark.parametrize("backend", ["cvxopt", "cholespy"])
def test_an_indefinite_matrix_is_refused_alike(backend):
    pytest.importorskip(backend)
    import scipy.sparse as sp

    K = sp.csr_matrix(np.array([[2.0, 1.0, 0.0], [1.0, -3.0, 0.0], [0.0, 0.0, 1.0]]))
    with pytest.raises(ValueError, match="not positive definite"):
        SPDSolver(K, backend=backend)


def test_unknown_backend_is_refused(paper_matrix):
    with pytest.raises(ValueError, match="'cholmod'"):
        SPDSolver(paper_matrix[0], backend="cholmod")


def test_the_refactor_budget_follows_the_backends_cost(load_shared):
    """cvxopt's factorizations cost about 6 of its back-solves, cholespy's about 40: the certified
    loop's conjugate gradients, preconditioned with an older factorization, refactor sooner."""
    pytest.importorskip("cvxopt")
    from meshlab_arap_sphere.core.initial import initial_map

    V, F = load_shared("fish_low_resolution.obj")
    U0, _ = initial_map(V, F, "tutte")
    counts = {}
    for backend in ("cholespy", "cvxopt"):
        solver = ArapSphereSolver(V, F, backend=backend)
        solver.run(U0, mode="certified", max_iterations=60)
        counts[backend] = solver.factorizations
    assert counts["cvxopt"] > 1.5 * counts["cholespy"] > 1
