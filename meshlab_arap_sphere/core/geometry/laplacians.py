"""Graph and cotangent Laplacians of a triangle mesh (:class:`.sparse.CsrMatrix`)."""
import numpy as np

from .sparse import csr_from_triplets
from .topology import _edge_table


def unique_edges(F):
    """Unique undirected edges (k, 2) int64 of the triangles F (m, 3), lexicographically sorted
    (:func:`.topology._edge_table`'s: not plain ``np.unique`` of the rows, which imports
    ``numpy.ma``, which the small meshes' path does not need)."""
    F = np.asarray(F, dtype=np.int64)
    if not F.size:
        return np.empty((0, 2), dtype=np.int64)
    return _edge_table(F, int(F.max()) + 1)[0]


def _with_diagonal(rows, cols, off_diagonal, n):
    """The (n, n) matrix of the off-diagonal entries with each row summing to 0."""
    diagonal = -np.bincount(rows, weights=off_diagonal, minlength=n)
    vertices = np.arange(n)
    return csr_from_triplets(np.concatenate([rows, vertices]), np.concatenate([cols, vertices]),
                             np.concatenate([off_diagonal, diagonal]), n)


def uniform_laplacian(F, n):
    """Graph Laplacian ``D - A`` of the mesh edges.

    Parameters
    ----------
    F : (m, 3) int64
    n : int
        Number of vertices.

    Returns
    -------
    (n, n) :class:`~meshlab_arap_sphere.core.sparse.CsrMatrix`, float64
        (``.to_scipy()`` for slicing.)
    """
    edges = unique_edges(F)
    i, j = edges[:, 0], edges[:, 1]
    return _with_diagonal(np.r_[i, j], np.r_[j, i], -np.ones(2 * len(edges)), n)


def cotan_laplacian(V, F):
    """Cotangent Laplacian (positive semidefinite convention).

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64

    Returns
    -------
    (n, n) :class:`~meshlab_arap_sphere.core.sparse.CsrMatrix`, float64
        ``L_ij = -(cot a_ij + cot b_ij) / 2`` off the diagonal, rows sum to 0;
        ``u^T L u / 2`` is the Dirichlet energy of the piecewise linear ``u``.
    """
    n = len(V)
    rows, cols, vals = [], [], []
    for k in range(3):  # three corners per face, vectorised over faces
        i, j, o = F[:, (k + 1) % 3], F[:, (k + 2) % 3], F[:, k]
        a, b = V[i] - V[o], V[j] - V[o]
        cot = np.einsum("ij,ij->i", a, b) / np.maximum(np.linalg.norm(np.cross(a, b), axis=1), 1e-300)
        rows += [i, j]
        cols += [j, i]
        vals += [-0.5 * cot, -0.5 * cot]
    return _with_diagonal(np.concatenate(rows), np.concatenate(cols), np.concatenate(vals), n)
