"""The few sparse-matrix operations the mapping path needs, in numpy.

The default run (progressive start, loop, polish, certificate) needs a
symmetric matrix with a fixed pattern (paper Eq. 10), its product with
(n, 3) blocks, its triplets for the Cholesky factorization, and the
connected components of a graph.  ``scipy.sparse`` provides all of it, but
importing it costs 0.2-0.3 s a process (its array-API layer imports every
numpy submodule), more than a 1k-vertex mesh takes to map; the global
starts and the flip repair, which slice Laplacians, still use scipy.
"""
import numpy as np

from ..compiled import jit


class CsrMatrix:
    """A square sparse matrix in compressed rows: the product with dense blocks and its triplets.

    Parameters
    ----------
    data : (nnz,) float64
    indices : (nnz,) int64 column of every entry, sorted within a row
    indptr : (n + 1,) int64 row starts
    rows : (nnz,) int64, optional
        Row of every entry (derived from ``indptr`` when omitted).
    matmul : callable(indptr, indices, data, X) -> K X, optional
        A compiled product (:func:`.kernels.csr_matmul`); default numpy's
        bincount, fine for small matrices (17x slower than compiled at 134k rows).
    """

    def __init__(self, data, indices, indptr, rows=None, matmul=None):
        self.data = np.asarray(data, dtype=np.float64)
        self.indices = indices
        self.indptr = indptr
        self.n = len(indptr) - 1
        self.shape = (self.n, self.n)
        self._rows = rows
        self._matmul = matmul

    @property
    def rows(self):
        """(nnz,) int64 row of every entry; derived when needed and then kept only for the
        numpy product (a compiled product and a factorization need it once: 120 MB at 2M rows)."""
        if self._rows is not None:
            return self._rows
        rows = np.repeat(np.arange(self.n), np.diff(self.indptr))
        if self._matmul is None:
            self._rows = rows
        return rows

    def __matmul__(self, X):
        """K X for X (n,) or (n, k) float64."""
        X = np.asarray(X, dtype=np.float64)
        if self._matmul is not None:
            return self._matmul(self.indptr, self.indices, self.data, X)
        if X.ndim == 1:
            return np.bincount(self.rows, weights=self.data * X[self.indices], minlength=self.n)
        products = self.data[:, None] * X[self.indices]
        return np.stack([np.bincount(self.rows, weights=products[:, c], minlength=self.n)
                         for c in range(X.shape[1])], axis=1)

    def to_scipy(self):
        """The same matrix as a scipy.sparse.csr_matrix (imports scipy)."""
        import scipy.sparse as sp

        return sp.csr_matrix((self.data, self.indices, self.indptr), shape=self.shape)

    def triplets(self):
        """(rows, cols, values): int64, int64, float64, each (nnz,), no duplicates."""
        return self.rows, self.indices, self.data


def triplets_of(K):
    """(rows, cols, values) of a :class:`CsrMatrix` or a scipy.sparse matrix."""
    if hasattr(K, "triplets"):
        return K.triplets()
    K = K.tocoo()
    return K.row, K.col, K.data


def csr_pattern(rows, cols, n):
    """The compressed-row pattern of the entries (rows[k], cols[k]) and where each entry lands.

    Parameters
    ----------
    rows, cols : (k,) int64 in ``[0, n)``, duplicates allowed
    n : int

    Returns
    -------
    indices : (nnz,) int64 sorted columns of the distinct entries, row by row
    indptr : (n + 1,) int64
    slot : (k,) int64 position of entry k in ``indices`` (duplicates share one):
        ``np.bincount(slot, values, minlength=nnz)`` sums the entries' values.
    """
    keys = rows.astype(np.int64) * np.int64(n) + cols
    distinct, slot = np.unique(keys, return_inverse=True)
    indices = distinct % n
    indptr = np.searchsorted(distinct // n, np.arange(n + 1))
    return indices, indptr, slot.reshape(-1)


def csr_from_triplets(rows, cols, values, n):
    """The (n, n) CsrMatrix summing ``values`` at (rows, cols) (duplicates add up)."""
    indices, indptr, slot = csr_pattern(rows, cols, n)
    data = np.bincount(slot, weights=values, minlength=len(indices))
    return CsrMatrix(data, indices, indptr)


def connected_components(n_nodes, tails, heads, n_faces=0):
    """Connected components of the undirected graph on ``n_nodes`` nodes with edges (tails[k], heads[k]).

    Hook and compress: every round each edge between two trees hangs the tree
    with the larger root under the other, then pointer jumping makes every
    tree a star, so the number of trees of a component at least halves per
    round (O(log n) rounds of vectorised passes).

    Parameters
    ----------
    n_nodes : int
    tails, heads : (k,) int64 in ``[0, n_nodes)``
    n_faces : int
        Faces of the mesh the graph comes from: for the meshes :mod:`.jit`
        compiles for, a compiled union-find (:mod:`.kernels_graph`) does it.

    Returns
    -------
    n_components : int
    labels : (n_nodes,) int64 in ``[0, n_components)``, numbered by the
        smallest node of each component (as scipy's ``connected_components``).
    """
    compiled = jit.compiled_module("kernels_graph", n_faces)
    if compiled is not None:
        jit.prepare()
        return compiled.connected_components(n_nodes, tails, heads)
    parent = np.arange(n_nodes)
    tails, heads = np.asarray(tails, dtype=np.int64), np.asarray(heads, dtype=np.int64)
    while True:
        root_t, root_h = parent[tails], parent[heads]
        apart = root_t != root_h
        if not apart.any():
            break
        tails, heads, root_t, root_h = tails[apart], heads[apart], root_t[apart], root_h[apart]
        parent[np.maximum(root_t, root_h)] = np.minimum(root_t, root_h)
        while True:
            grand = parent[parent]
            if (grand == parent).all():
                break
            parent = grand
    is_root = parent == np.arange(n_nodes)
    root_label = np.cumsum(is_root) - 1
    n_components = int(root_label[-1] + 1) if n_nodes else 0
    return n_components, root_label[parent]
