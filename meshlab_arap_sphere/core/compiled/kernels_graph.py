"""Connected components with a compiled union-find, the ARAP matrix's pattern from the faces, a
nested-dissection ordering of it, and a one-pass test of a closed surface, for the meshes numba
maps.

The checks of every input (:mod:`.validation`) label the components of
graphs as large as three nodes per face (the corners around each vertex).
numpy's hook-and-compress rounds (:func:`.sparse.connected_components`)
take about 0.4 s for one such graph at 537k vertices; one pass of
union-find takes a few hundredths.  :func:`face_pattern` builds K's pattern a
vertex at a time from the faces around it, not by a general sort of its 9 m
entries.  :func:`nested_dissection` orders a mesh's unknowns for a sparse Cholesky
factorization by cutting the vertices at the median of their widest coordinate, again
and again.  Only used when numba is installed.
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


if HAVE_NUMBA:
    @njit(cache=True, nogil=True)
    def _widest_axis(X, verts, lo, hi):
        best, axis = -1.0, 0
        for a in range(3):
            low, high = np.inf, -np.inf
            for i in range(lo, hi):
                c = X[verts[i], a]
                low = min(low, c)
                high = max(high, c)
            if high - low > best:
                best, axis = high - low, a
        return axis

    @njit(cache=True, nogil=True)
    def _bisect(X, indptr, indices, verts, lo, hi, mark, buffer):
        """Reorder verts[lo:hi] as [A, B, S]: the lower half along the widest axis less the
        separator S (its vertices with a neighbour in the upper half B); returns (|A|, |B|)."""
        k = hi - lo
        axis = _widest_axis(X, verts, lo, hi)
        coords = np.empty(k)
        for i in range(k):
            coords[i] = X[verts[lo + i], axis]
        half = k // 2
        median = np.partition(coords, half)[half]
        below = 0
        for i in range(k):
            below += coords[i] < median
        ties = half - below                 # vertices at the median that go below: halves exact
        for i in range(k):
            v = verts[lo + i]
            lower = coords[i] < median or (coords[i] == median and ties > 0)
            if coords[i] == median and ties > 0:
                ties -= 1
            mark[v] = 1 if lower else 2
        separator = 0
        for i in range(lo, hi):
            v = verts[i]
            if mark[v] == 1:
                for p in range(indptr[v], indptr[v + 1]):
                    if mark[indices[p]] == 2:
                        mark[v] = 3
                        separator += 1
                        break
        size_a, size_b = half - separator, k - half
        slot = np.array([0, 0, size_a, size_a + size_b])
        for i in range(lo, hi):
            v = verts[i]
            buffer[slot[mark[v]]] = v
            slot[mark[v]] += 1
            mark[v] = 0
        verts[lo:hi] = buffer[:k]
        return size_a, size_b

    @njit(cache=True, nogil=True)
    def _nested_dissection_numba(X, indptr, indices, leaf):
        n = X.shape[0]
        verts = np.arange(n)
        mark = np.zeros(n, np.int8)
        buffer = np.empty(n, np.int64)
        stack = np.empty((n // max(leaf, 1) + 64, 2), np.int64)    # parts still to cut
        stack[0, 0], stack[0, 1], top = 0, n, int(n > leaf)
        while top > 0:
            top -= 1
            lo, hi = stack[top, 0], stack[top, 1]
            size_a, size_b = _bisect(X, indptr, indices, verts, lo, hi, mark, buffer)
            for first, size in ((lo, size_a), (lo + size_a, size_b)):
                if size > leaf:
                    stack[top, 0], stack[top, 1] = first, first + size
                    top += 1
        return verts


def nested_dissection(X, indptr, indices, leaf=16):
    """A fill-reducing elimination order of a mesh's unknowns, (n,) int64 (a permutation).

    Geometric nested dissection: the vertices are cut at the median of the coordinate along
    which they spread most, the lower half's vertices with a neighbour in the upper half form
    the separator, and each half is cut again until at most ``leaf`` vertices are left; a
    part's separator is eliminated after both halves.

    Parameters
    ----------
    X : (n, 3) float64
        Positions of the unknowns (a mesh's vertices).
    indptr : (n + 1,) int64; indices : (nnz,) int64
        The matrix's pattern in compressed rows (symmetric; the diagonal is ignored).
    leaf : int
    """
    return _nested_dissection_numba(np.ascontiguousarray(X, dtype=np.float64),
                                    np.asarray(indptr, dtype=np.int64),
                                    np.asarray(indices, dtype=np.int64), int(leaf))


if HAVE_NUMBA:
    @njit(cache=True, nogil=True)
    def _closed_surface_numba(F, n):
        """validation's closed, edge- and vertex-manifold, consistently oriented, connected."""
        m = F.shape[0]
        start, corners = _vertex_corners(F, n)
        out_stamp = np.full(n, -1, np.int64)      # v at w: v -> w seen
        in_stamp = np.full(n, -1, np.int64)       # v at w: w -> v seen
        in_corner = np.empty(n, np.int64)         # the corner at v of the face holding w -> v
        for v in range(n):
            lo, hi = start[v], start[v + 1]
            if hi == lo:
                return False
            for i in range(lo, hi):
                c = corners[i]
                t, a = c // 3, c % 3
                head = F[t, (a + 1) % 3]
                if out_stamp[head] == v:
                    return False                  # v -> head twice
                out_stamp[head] = v
            for i in range(lo, hi):
                c = corners[i]
                t, a = c // 3, c % 3
                tail = F[t, (a + 2) % 3]
                if out_stamp[tail] != v or in_stamp[tail] == v:
                    return False                  # tail -> v without v -> tail, or twice
                in_stamp[tail] = v
                in_corner[tail] = c
            c, steps = corners[lo], 0             # around v: each face to the one across v's edge
            while True:
                t, a = c // 3, c % 3
                c = in_corner[F[t, (a + 1) % 3]]
                steps += 1
                if c == corners[lo] or steps > hi - lo:
                    break
            if steps != hi - lo:
                return False                      # more than one fan
        parent = np.arange(n)
        for t in range(m):
            for a in range(2):
                x, y = _root(parent, F[t, a]), _root(parent, F[t, a + 1])
                if x != y:
                    parent[max(x, y)] = min(x, y)
        for v in range(n):
            if _root(parent, v) != 0:
                return False                      # more than one component
        return True


def closed_surface(F, n):
    """Whether the faces F (m, 3) int64 on n vertices form one closed, consistently oriented
    manifold surface (any genus), bool.

    Every vertex is used; every directed edge u -> v occurs once and so does v -> u (so each
    edge has two faces turning it opposite ways); the faces at each vertex form one fan
    (walked across its edges); one component.  O(m); the check that :func:`.validation.check_mesh`
    runs first on large meshes, whose own tests then say what is wrong when this is False.
    """
    return bool(_closed_surface_numba(np.ascontiguousarray(F, dtype=np.int64), int(n)))
