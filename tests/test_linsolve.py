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


def _dense_fill(K, order):
    """Nonzeros of the Cholesky factor of the (dense) K in the elimination ``order``."""
    D = K.to_scipy().toarray()[np.ix_(order, order)]
    L = np.linalg.cholesky(D)
    return int(np.count_nonzero(np.abs(L) > 1e-14 * np.abs(L).max()))


def test_nested_dissection_factors_with_half_the_fill_of_a_banded_order():
    """The geometric nested dissection is a permutation whose factor of the paper's K has at
    most 0.6 times the fill of reverse Cuthill-McKee's (icosphere(4): 88.8k against 175k)."""
    from meshlab_arap_sphere.core.compiled import kernels_graph
    from scipy.sparse.csgraph import reverse_cuthill_mckee
    if not kernels_graph.HAVE_NUMBA:
        pytest.skip("numba not installed")
    V, F = icosphere(4)
    K = ArapSphereSolver(V * [1.0, 1.5, 0.7], F).K
    order = kernels_graph.nested_dissection(V, K.indptr, K.indices, linsolve.DISSECTION_LEAF)
    assert np.array_equal(np.sort(order), np.arange(len(V)))
    banded = reverse_cuthill_mckee(K.to_scipy(), symmetric_mode=True)
    assert _dense_fill(K, order) <= 0.6 * _dense_fill(K, banded)


@pytest.mark.parametrize("n", [0, 1, 16, 17, 1000])
def test_nested_dissection_of_coincident_points_is_a_permutation(n):
    """Ties at every median (all points at one place), parts at and just over the leaf size,
    and nothing at all: a permutation every time (the identity up to the leaf size)."""
    from meshlab_arap_sphere.core.compiled import kernels_graph
    if not kernels_graph.HAVE_NUMBA:
        pytest.skip("numba not installed")
    indptr = np.arange(n + 1) * 2 if n > 1 else np.zeros(n + 1, dtype=np.int64)
    indices = np.stack([(np.arange(n) - 1) % n, (np.arange(n) + 1) % n], axis=1).ravel() if n > 1 \
        else np.zeros(0, dtype=np.int64)                          # a cycle
    order = kernels_graph.nested_dissection(np.zeros((n, 3)), indptr, indices, 16)
    assert np.array_equal(np.sort(order), np.arange(n))
    if n <= 16:
        assert np.array_equal(order, np.arange(n))


def test_cvxopt_in_the_dissection_order_solves_alike_and_restores_cholmods_options(paper_matrix,
                                                                                   monkeypatch):
    """Given the unknowns' positions, cvxopt factors in the nested-dissection order: the same
    solutions as in AMD's, and CHOLMOD's options (one ordering method only) restored after."""
    cholmod = pytest.importorskip("cvxopt.cholmod")
    K, B = paper_matrix
    V, _ = icosphere(3)
    if linsolve.fill_reducing_order(K, V) is None:
        pytest.skip("numba not installed")
    ordered = []
    analyse = linsolve._symbolic_in_order
    monkeypatch.setattr(linsolve, "_symbolic_in_order",
                        lambda *args: ordered.append(args[2]) or analyse(*args))
    before = dict(cholmod.options)
    dissected = SPDSolver(K, backend="cvxopt", coordinates=V).solve(B)
    assert dict(cholmod.options) == before and len(ordered) == 1
    amd = SPDSolver(K, backend="cvxopt").solve(B)
    assert _relative_residual(K, dissected, B) < 1e-12
    assert np.allclose(dissected, amd, rtol=1e-10, atol=1e-12 * np.abs(amd).max())
