"""Connected components with a compiled union-find, and the ARAP matrix's pattern from the faces,
for the meshes numba maps.

The checks of every input (:mod:`.validation`) label the components of
graphs as large as three nodes per face (the corners around each vertex).
numpy's hook-and-compress rounds (:func:`.sparse.connected_components`)
take about 0.4 s for one such graph at 537k vertices; one pass of
union-find takes a few hundredths.  :func:`face_pattern` builds K's pattern a
vertex at a time from the faces around it, not by a general sort of its 9 m
entries.  Only used when numba is installed.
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


if HAVE_NUMBA:
    @njit(cache=True, nogil=True)
    def _vertex_corners(F, n):
        """(start, corners): the corners (3 face + k) at each vertex, a counting sort."""
        start = np.zeros(n + 1, np.int64)
        for t in range(F.shape[0]):
            for a in range(3):
                start[F[t, a] + 1] += 1
        for v in range(n):
            start[v + 1] += start[v]
        fill = start[:-1].copy()
        corners = np.empty(3 * F.shape[0], np.int64)
        for t in range(F.shape[0]):
            for a in range(3):
                corners[fill[F[t, a]]] = 3 * t + a
                fill[F[t, a]] += 1
        return start, corners

    @njit(cache=True, nogil=True)
    def _sorted_ring(F, corners, lo, hi, ring):
        """The distinct corners of the faces in corners[lo:hi] into ring, sorted; their count."""
        d = 0
        for i in range(lo, hi):
            t = corners[i] // 3
            for b in range(3):
                c, j = F[t, b], d - 1
                while j >= 0 and ring[j] > c:          # insertion sort: rings are small
                    ring[j + 1] = ring[j]
                    j -= 1
                ring[j + 1] = c
                d += 1
        u = 0
        for i in range(d):
            if u == 0 or ring[i] != ring[u - 1]:
                ring[u] = ring[i]
                u += 1
        return u

    @njit(cache=True, nogil=True)
    def _face_pattern_numba(F, n):
        start, corners = _vertex_corners(F, n)
        indptr = np.zeros(n + 1, np.int64)
        indices = np.empty(9 * F.shape[0], np.int64)
        slot = np.empty(9 * F.shape[0], np.int64)
        ring = np.empty(64, np.int64)
        nnz = 0
        for v in range(n):
            lo, hi = start[v], start[v + 1]
            if 3 * (hi - lo) > ring.shape[0]:
                ring = np.empty(6 * (hi - lo), np.int64)
            u = _sorted_ring(F, corners, lo, hi, ring)
            indices[nnz:nnz + u] = ring[:u]
            for i in range(lo, hi):
                t, a = corners[i] // 3, corners[i] % 3
                for b in range(3):
                    low, high = 0, u - 1                 # F[t, b]'s place in the row
                    while low < high:
                        mid = (low + high) // 2
                        if ring[mid] < F[t, b]:
                            low = mid + 1
                        else:
                            high = mid
                    slot[9 * t + 3 * a + b] = nnz + low
            nnz += u
            indptr[v + 1] = nnz
        return indices[:nnz].copy(), indptr, slot


def face_pattern(F, n):
    """K's pattern, entries (F[t, a], F[t, b]) of every face t: as :func:`.sparse.csr_pattern` of
    them in face-major order, (indices, indptr, slot), slot[9 t + 3 a + b] the entry's place."""
    return _face_pattern_numba(np.ascontiguousarray(F, dtype=np.int64), int(n))
