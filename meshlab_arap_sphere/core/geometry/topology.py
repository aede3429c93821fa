"""Array-returning helpers of the mesh checks (:mod:`.validation`) and of cleaning: areas, the
signed volume, the edge table, components, fans around vertices, boundary loops, repeated
half-edges and vertices that share a position.

Conventions
-----------
* Half-edge ``k`` of face ``f`` goes from ``F[f, k]`` to ``F[f, (k + 1) % 3]``;
  its index in the flat half-edge arrays is ``k * m + f`` (corner-major).
* Corner ``(f, k)`` is the use of vertex ``F[f, k]`` by face ``f``; its flat
  index is ``k * m + f`` as well (the corner at the start of half-edge k).
* Positive signed volume means outward-facing normals (counter-clockwise
  faces seen from outside).
"""
import numpy as np

from ..compiled import jit
from .faces import doubled_areas
from .sparse import connected_components


def count_of(count, noun):
    """``'1 hole'``, ``'3 holes'``: a count and its noun in the right number."""
    return f"{count} {noun}" + ("" if count == 1 else "s")


def face_areas(V, F):
    """Triangle areas.

    V : (n, 3) float64 vertex positions.
    F : (m, 3) int64 faces with indices in ``[0, n)``.

    Returns
    -------
    areas : (m,) float64
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if len(F) == 0:
        return np.zeros(0)
    return 0.5 * doubled_areas(V, F)


def signed_volume(V, F):
    """Signed enclosed volume, ``sum det(v0 - c, v1 - c, v2 - c) / 6``.

    V : (n, 3) float64; F : (m, 3) int64.  ``c`` is the mean of the referenced
    vertices (it makes the sum exact-translation invariant for closed meshes
    and well conditioned for meshes far from the origin).

    Returns
    -------
    volume : float (positive for outward-oriented closed meshes)
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if len(F) == 0:
        return 0.0
    referenced = np.zeros(len(V), dtype=bool)
    referenced[F.reshape(-1)] = True                 # a mask, not np.unique: no sort
    centre = V[referenced].mean(axis=0)
    compiled = jit.compiled_module("kernels_measures", len(F))
    if compiled is not None:
        return compiled.signed_volume_sum(V, F, centre) / 6.0
    a, b, c = (V[F[:, k]] - centre for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def _half_edges(F):
    """Directed half-edges of F.

    F : (m, 3) int64.

    Returns
    -------
    tails, heads : (3m,) int64 each, half-edge ``k * m + f`` goes
        ``F[f, k] -> F[f, (k + 1) % 3]``.
    """
    tails = F.T.reshape(-1)
    heads = F[:, [1, 2, 0]].T.reshape(-1)
    return tails, heads


def _edge_table(F, n_vertices):
    """Undirected edges of F and, for every half-edge, the edge it lies on.

    Returns
    -------
    edges : (e, 2) int64, sorted pairs (lo, hi), unique.
    edge_of_halfedge : (3m,) int64 index into ``edges``.
    valence : (e,) int64, number of half-edges (faces) on each edge.
    """
    tails, heads = _half_edges(F)
    lo = np.minimum(tails, heads)
    hi = np.maximum(tails, heads)
    keys = lo * np.int64(n_vertices) + hi
    unique_keys, edge_of_halfedge, valence = np.unique(keys, return_inverse=True, return_counts=True)
    edges = np.stack([unique_keys // n_vertices, unique_keys % n_vertices], axis=1)
    return edges, edge_of_halfedge.reshape(-1), valence


def _components(n_nodes, pairs, n_faces):
    """Connected components of an undirected graph given as (k, 2) node pairs, of a mesh of n_faces."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    return connected_components(n_nodes, pairs[:, 0], pairs[:, 1], n_faces)


def face_components(F, n_vertices):
    """Label faces by connected component (faces sharing a vertex are connected).

    F : (m, 3) int64 with indices in ``[0, n_vertices)``.

    Returns
    -------
    n_components : int
    face_labels : (m,) int64 component label of each face, in ``[0, n_components)``.
    """
    if len(F) == 0:
        return 0, np.zeros(0, dtype=np.int64)
    pairs = np.concatenate([F[:, [0, 1]], F[:, [1, 2]]])
    _, vertex_labels = _components(n_vertices, pairs, len(F))
    # relabel so that only components with faces count (isolated vertices are not components)
    used, face_labels = np.unique(vertex_labels[F[:, 0]], return_inverse=True)
    return len(used), face_labels.reshape(-1).astype(np.int64)


def vertex_fan_counts(F, n_vertices, edge_of_halfedge=None):
    """Number of corner fans around every vertex.

    Two corners of the same vertex are in the same fan when their faces share
    an edge through that vertex (for edges with more than two faces, the faces
    are chained in sorted order).  A manifold vertex has exactly one fan;
    unreferenced vertices have zero.

    F : (m, 3) int64.
    edge_of_halfedge : (3m,) int64, optional
        As :func:`_edge_table` returns it, when already computed.

    Returns
    -------
    fans : (n_vertices,) int64
    """
    m = len(F)
    if m == 0:
        return np.zeros(n_vertices, dtype=np.int64)
    tails, heads = _half_edges(F)
    corner_of_tail = np.arange(3 * m)                       # corner (f, k) at tail of half-edge (f, k)
    corner_of_head = (corner_of_tail + m) % (3 * m)         # corner (f, k+1) at its head
    if edge_of_halfedge is None:
        _, edge_of_halfedge, _ = _edge_table(F, n_vertices)
    # corner at the lower / higher endpoint of the undirected edge, per half-edge
    tail_is_lo = tails < heads
    corner_at_lo = np.where(tail_is_lo, corner_of_tail, corner_of_head)
    corner_at_hi = np.where(tail_is_lo, corner_of_head, corner_of_tail)
    order = np.argsort(edge_of_halfedge, kind="stable")
    same_edge = edge_of_halfedge[order[1:]] == edge_of_halfedge[order[:-1]]
    first, second = order[:-1][same_edge], order[1:][same_edge]
    links = np.concatenate([
        np.stack([corner_at_lo[first], corner_at_lo[second]], axis=1),
        np.stack([corner_at_hi[first], corner_at_hi[second]], axis=1),
    ])
    n_fans, corner_labels = _components(3 * m, links, m)
    corner_vertex = F.T.reshape(-1)
    used = np.zeros(n_vertices, dtype=np.int64)
    used[corner_vertex] = 1
    if n_fans == int(used.sum()):
        # corners of different vertices are never linked, so the fans add up to n_fans and a
        # used vertex has at least one: every used vertex has one (the manifold case, cheaply)
        return used
    fan_keys = np.unique(corner_vertex * np.int64(3 * m) + corner_labels)
    return np.bincount(fan_keys // (3 * m), minlength=n_vertices).astype(np.int64)


def boundary_loops(F, n_vertices):
    """Boundary edges grouped into holes.

    F : (m, 3) int64.

    Returns
    -------
    boundary_edges : (b, 2) int64 directed boundary half-edges (as in F).
    hole_sizes : (h,) int64 number of boundary edges per hole, largest first.
        Holes touching at a vertex count as one.
    hole_of_edge : (b,) int64 hole label per boundary edge (index into the
        unsorted labels; use with ``hole_sizes_unsorted``-style grouping).
    """
    if len(F) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64)
    tails, heads = _half_edges(F)
    _, edge_of_halfedge, valence = _edge_table(F, n_vertices)
    on_boundary = valence[edge_of_halfedge] == 1
    boundary = np.stack([tails[on_boundary], heads[on_boundary]], axis=1)
    if len(boundary) == 0:
        return boundary, np.zeros(0, np.int64), np.zeros(0, np.int64)
    _, vertex_labels = _components(n_vertices, boundary, len(F))
    used, hole_of_edge = np.unique(vertex_labels[boundary[:, 0]], return_inverse=True)
    sizes = np.bincount(hole_of_edge.reshape(-1), minlength=len(used))
    return boundary, np.sort(sizes)[::-1].astype(np.int64), hole_of_edge.reshape(-1).astype(np.int64)


def repeated_halfedges(F, n_vertices):
    """Directed half-edges that occur more than once.

    Returns
    -------
    repeated : (r, 2) int64 distinct (tail, head) pairs used by two or more faces.
    """
    if len(F) == 0:
        return np.zeros((0, 2), np.int64)
    tails, heads = _half_edges(F)
    keys, counts = np.unique(tails * np.int64(n_vertices) + heads, return_counts=True)
    repeated = keys[counts > 1]
    return np.stack([repeated // n_vertices, repeated % n_vertices], axis=1)


def shared_positions(V):
    """(n,) bool: the vertices of ``V`` (n, 3) float64 whose position another one has too.

    Rows are sorted by a 64-bit key of their bits (a sort of rows themselves took 4.7 s at 2.15M
    vertices), and only rows whose keys repeat are compared.
    """
    bits = (np.asarray(V, dtype=np.float64) + 0.0).view(np.uint64)   # + 0.0: -0.0 is 0.0
    key = ((bits[:, 0] * np.uint64(0x9E3779B97F4A7C15))
           ^ (bits[:, 1] * np.uint64(0xC2B2AE3D27D4EB4F)) ^ bits[:, 2])
    shared = np.zeros(len(V), dtype=bool)
    ordered = np.sort(key)
    if not (ordered[1:] == ordered[:-1]).any():
        return shared
    order = np.argsort(key, kind="stable")
    ordered = key[order]
    repeat = np.flatnonzero(ordered[1:] == ordered[:-1])
    candidates = np.unique(np.concatenate([order[repeat], order[repeat + 1]]))
    _, inverse, counts = np.unique(V[candidates], axis=0, return_inverse=True, return_counts=True)
    shared[candidates[counts[inverse.ravel()] > 1]] = True
    return shared
