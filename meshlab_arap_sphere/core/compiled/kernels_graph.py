"""Connected components of a graph with a compiled union-find, for the meshes numba maps.

The checks of every input (:mod:`.validation`) label the components of
graphs as large as three nodes per face (the corners around each vertex).
numpy's hook-and-compress rounds (:func:`.sparse.connected_components`)
take about 0.4 s for one such graph at 537k vertices; one pass of
union-find takes a few hundredths.  Only used when numba is installed.
"""
import numpy as np

from .kernels import HAVE_NUMBA

if HAVE_NUMBA:
    from numba import njit

    @njit(cache=True, nogil=True, inline="always")
    def _root(parent, a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]          # path halving
            a = parent[a]
        return a

    @njit(cache=True, nogil=True)
    def _components_numba(n_nodes, tails, heads):
        # the larger root always goes under the smaller and path halving only shortens paths,
        # so parent[i] <= i throughout: one increasing pass labels every node after its parent
        parent = np.arange(n_nodes)
        for k in range(tails.shape[0]):
            a = _root(parent, tails[k])
            b = _root(parent, heads[k])
            if a < b:
                parent[b] = a
            elif b < a:
                parent[a] = b
        labels = np.empty(n_nodes, np.int64)
        count = 0
        for i in range(n_nodes):
            if parent[i] == i:
                labels[i] = count
                count += 1
            else:
                labels[i] = labels[parent[i]]
        return count, labels


def connected_components(n_nodes, tails, heads):
    """As :func:`.sparse.connected_components`: (n_components, labels numbered by smallest node)."""
    return _components_numba(int(n_nodes), np.ascontiguousarray(tails, dtype=np.int64),
                             np.ascontiguousarray(heads, dtype=np.int64))
