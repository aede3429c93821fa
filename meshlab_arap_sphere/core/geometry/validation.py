"""Topological and geometric checks of triangle meshes (numpy / scipy only).

A mesh can be mapped to the sphere when it is a closed, connected, edge- and
vertex-manifold, consistently oriented, genus-0 triangle mesh without
unreferenced vertices and without zero-area faces.  :func:`check_mesh` raises
the first violated condition as a typed :class:`~.errors.InvalidMeshError`
whose message states the measured fact; :func:`mesh_facts` measures the same
quantities without raising.

Conventions
-----------
* Half-edge ``k`` of face ``f`` goes from ``F[f, k]`` to ``F[f, (k + 1) % 3]``;
  its index in the flat half-edge arrays is ``k * m + f`` (corner-major).
* Corner ``(f, k)`` is the use of vertex ``F[f, k]`` by face ``f``; its flat
  index is ``k * m + f`` as well (the corner at the start of half-edge k).
* Positive signed volume means outward-facing normals (counter-clockwise
  faces seen from outside).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..compiled import jit
from .faces import mesh_degenerate_faces
from .sparse import connected_components
from ...errors import (
    DegenerateFaceError,
    EmptyMeshError,
    FaceIndexError,
    GenusError,
    InconsistentOrientationError,
    InvalidMeshError,
    NonFiniteVertexError,
    NonManifoldEdgeError,
    NonManifoldVertexError,
    NotConnectedError,
    NotTriangulatedError,
    OpenBoundaryError,
    UnreferencedVertexError,
)

__all__ = [
    "MeshFacts",
    "mesh_facts",
    "check_mesh",
    "orient_outward",
    "validate_mesh",
    "signed_volume",
    "face_areas",
    "boundary_loops",
]



@dataclass(frozen=True)
class MeshFacts:
    """Measured facts about a triangle mesh (see :func:`mesh_facts`).

    Counts are ``-1`` and floats ``nan`` when they could not be measured
    (e.g. F has the wrong shape).  ``genus`` is ``(2 C - chi - B) / 2`` with C
    components and B boundary loops; it is a float because a non-manifold
    mesh can give a non-integer value (cow.obj: 0.5).
    """

    n_vertices: int
    n_faces: int
    n_edges: int
    euler_characteristic: int
    genus: float
    n_components: int
    boundary_edges: int
    nonmanifold_edges: int
    nonmanifold_vertices: int
    signed_volume: float
    min_face_area: float

    def as_dict(self) -> dict:
        """Return the facts as a JSON-serialisable dict of plain Python numbers."""
        return dataclasses.asdict(self)


# --------------------------------------------------------------------------
# low-level, array-returning helpers (shared with cleaning.py)
# --------------------------------------------------------------------------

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
    e1 = V[F[:, 1]] - V[F[:, 0]]
    e2 = V[F[:, 2]] - V[F[:, 0]]
    return 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)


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


# --------------------------------------------------------------------------
# coercion
# --------------------------------------------------------------------------

def _coerce_faces(F):
    """F as an int64 (m, 3) array, raising NotTriangulatedError / FaceIndexError."""
    F = np.asarray(F)
    if F.ndim != 2:
        raise NotTriangulatedError(
            f"faces array has shape {F.shape}: expected an (m, 3) array of triangles")
    if F.shape[1] != 3 and F.shape[0] > 0:
        raise NotTriangulatedError(
            f"faces have {F.shape[1]} corners: only triangle meshes (3 corners per face) can be mapped")
    if F.size == 0:
        return np.zeros((0, 3), dtype=np.int64)
    if not (np.issubdtype(F.dtype, np.integer) or np.issubdtype(F.dtype, np.floating)):
        raise FaceIndexError(f"face indices have dtype {F.dtype}: expected integers")
    if np.issubdtype(F.dtype, np.floating):
        not_integral = ~np.isfinite(F) | (F != np.round(F))
        if not_integral.any():
            f = int(np.argmax(not_integral.any(axis=1)))
            raise FaceIndexError(f"face {f} has a non-integer vertex index {F[f].tolist()}")
    return np.ascontiguousarray(F, dtype=np.int64)


def _coerce_vertices(V):
    V = np.asarray(V)
    if V.ndim != 2 or (V.shape[1] != 3 and V.shape[0] > 0):
        raise InvalidMeshError(f"vertex array has shape {V.shape}: expected an (n, 3) array")
    if V.size and not np.issubdtype(V.dtype, np.number):
        raise InvalidMeshError(f"vertex array has dtype {V.dtype}: expected floats")
    return np.array(V, dtype=np.float64, order="C", copy=True).reshape(-1, 3)


# --------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------

def mesh_facts(V, F) -> MeshFacts:
    """Measure a mesh without raising (as far as possible).

    V : (n, 3) float64 vertex positions.
    F : (m, 3) int64 faces.  Faces with out-of-range indices are ignored for
        the topological counts.

    Returns
    -------
    MeshFacts

    Raises
    ------
    NotTriangulatedError, InvalidMeshError
        Only when V or F has a shape that cannot be measured at all.
    """
    V = _coerce_vertices(V)
    F = _coerce_faces(F)
    n, m = len(V), len(F)
    in_range = np.all((F >= 0) & (F < n), axis=1) if m else np.zeros(0, bool)
    Fv = F[in_range]
    if len(Fv) == 0:
        return MeshFacts(n, m, 0, n, float("nan"), 0, 0, 0, 0, 0.0, float("nan"))
    edges, _, valence = _edge_table(Fv, n)
    n_referenced = len(np.unique(Fv))
    n_edges = len(edges)
    chi = int(n_referenced - n_edges + len(Fv))
    n_components, _ = face_components(Fv, n)
    _, hole_sizes, _ = boundary_loops(Fv, n)
    genus = (2 * n_components - chi - len(hole_sizes)) / 2.0
    fans = vertex_fan_counts(Fv, n)
    finite = np.all(np.isfinite(V[Fv]), axis=(1, 2))
    areas = face_areas(V, Fv[finite])
    return MeshFacts(
        n_vertices=int(n),
        n_faces=int(m),
        n_edges=int(n_edges),
        euler_characteristic=chi,
        genus=float(genus),
        n_components=int(n_components),
        boundary_edges=int(np.count_nonzero(valence == 1)),
        nonmanifold_edges=int(np.count_nonzero(valence > 2)),
        nonmanifold_vertices=int(np.count_nonzero(fans > 1)),
        signed_volume=signed_volume(V, Fv[finite]) if finite.any() else float("nan"),
        min_face_area=float(areas.min()) if len(areas) else float("nan"),
    )


def check_mesh(V, F) -> MeshFacts:
    """Raise the first failing validity check; return the facts when all pass.

    V : (n, 3) float64 vertex positions.
    F : (m, 3) int64 triangle faces.

    Checks, in order: shapes (NotTriangulatedError / InvalidMeshError),
    EmptyMeshError, NonFiniteVertexError, FaceIndexError (out of range,
    repeated index in a face), UnreferencedVertexError, NonManifoldEdgeError,
    OpenBoundaryError, NotConnectedError, NonManifoldVertexError,
    InconsistentOrientationError, GenusError, DegenerateFaceError.  A negative
    signed volume (inward orientation) is not an error here; see
    :func:`orient_outward`.

    Returns
    -------
    MeshFacts
    """
    V = _coerce_vertices(V)
    F = _coerce_faces(F)
    n, m = len(V), len(F)
    if n == 0 or m == 0:
        raise EmptyMeshError(f"mesh is empty: {n} vertices and {m} faces")
    _check_indices(V, F)
    n_edges = _closed_surface_edges(F, n)

    chi = int(n - n_edges + m)
    if chi != 2:
        genus = (2 - chi) / 2
        raise GenusError(
            f"genus {genus:g} (Euler characteristic {chi}): only genus-0 meshes can be mapped to a sphere")

    areas = face_areas(V, F)
    degenerate = mesh_degenerate_faces(areas)
    if degenerate.any():
        f = int(np.argmax(degenerate))
        raise DegenerateFaceError(
            f"{int(degenerate.sum())} faces have zero area (first: face {f}, area {areas[f]:.3g}; "
            f"mean face area {areas.mean():.3g})")

    return MeshFacts(
        n_vertices=n, n_faces=m, n_edges=n_edges, euler_characteristic=chi, genus=0.0,
        n_components=1, boundary_edges=0, nonmanifold_edges=0, nonmanifold_vertices=0,
        signed_volume=signed_volume(V, F), min_face_area=float(areas.min()),
    )


def _check_indices(V, F):
    """Finite vertices, face indices in range and distinct, every vertex used."""
    n = len(V)
    bad_vertex = ~np.all(np.isfinite(V), axis=1)
    if bad_vertex.any():
        v = int(np.argmax(bad_vertex))
        kind = "nan" if np.isnan(V[v]).any() else "inf"
        raise NonFiniteVertexError(
            f"vertex {v} has a non-finite coordinate ({kind}); {int(bad_vertex.sum())} such vertices")
    out_of_range = (F < 0) | (F >= n)
    if out_of_range.any():
        f, k = (int(i) for i in np.argwhere(out_of_range)[0])
        raise FaceIndexError(
            f"face {f} refers to vertex {int(F[f, k])} but the mesh has {n} vertices "
            f"({int(out_of_range.any(axis=1).sum())} such faces)")
    repeated = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0])
    if repeated.any():
        f = int(np.argmax(repeated))
        raise FaceIndexError(
            f"face {f} repeats a vertex index {F[f].tolist()}; {int(repeated.sum())} such faces")
    referenced = np.zeros(n, dtype=bool)
    referenced[F.reshape(-1)] = True
    if not referenced.all():
        v = int(np.argmin(referenced))
        raise UnreferencedVertexError(
            f"{int((~referenced).sum())} vertices are used by no face (first: vertex {v})")


def _closed_surface_edges(F, n):
    """The edge count of a closed, manifold, connected, consistently oriented F, else the first
    failing check's error.  Meshes that :mod:`.jit` compiles for are tested in one compiled pass
    first (:func:`.kernels_graph.closed_surface`; 3m/2 edges when it holds), and only a mesh that
    fails it takes the sorting checks, which say what is wrong."""
    compiled = jit.compiled_module("kernels_graph", len(F))
    if compiled is not None:
        jit.prepare()
        if compiled.closed_surface(F, n):
            return 3 * len(F) // 2
    edges, edge_of_halfedge, valence = _edge_table(F, n)
    _check_closed_manifold(F, n, edges, valence, edge_of_halfedge)
    return len(edges)


def _check_closed_manifold(F, n, edges, valence, edge_of_halfedge):
    """Edge-manifold, closed, connected, vertex-manifold, consistently oriented."""
    if (valence > 2).any():
        e = int(np.argmax(valence > 2))
        raise NonManifoldEdgeError(
            f"{int((valence > 2).sum())} edges are shared by more than 2 faces "
            f"(first: edge {edges[e].tolist()} with {int(valence[e])} faces)")
    if (valence == 1).any():
        _, hole_sizes, _ = boundary_loops(F, n)
        raise OpenBoundaryError(
            f"mesh is not closed: {int((valence == 1).sum())} boundary edges in "
            f"{count_of(len(hole_sizes), 'hole')} "
            f"(largest hole: {int(hole_sizes[0])} edges)")
    n_components, face_labels = face_components(F, n)
    if n_components > 1:
        sizes = np.sort(np.bincount(face_labels))[::-1]
        shown = ", ".join(str(int(s)) for s in sizes[:5]) + (", ..." if len(sizes) > 5 else "")
        raise NotConnectedError(
            f"{n_components} connected components (sizes {shown} faces): "
            "only a single connected surface can be mapped to a sphere")
    fans = vertex_fan_counts(F, n, edge_of_halfedge)
    if (fans > 1).any():
        v = int(np.argmax(fans > 1))
        raise NonManifoldVertexError(
            f"{int((fans > 1).sum())} non-manifold vertices whose faces form more than one fan "
            f"(first: vertex {v} with {int(fans[v])} fans)")
    repeated_directed = repeated_halfedges(F, n)
    if len(repeated_directed):
        raise InconsistentOrientationError(
            f"faces are not consistently oriented: {len(repeated_directed)} edges are traversed in the "
            f"same direction by both of their faces (first: {repeated_directed[0].tolist()})")


def orient_outward(V, F, volume=None):
    """Flip every face when the signed volume is negative.

    V : (n, 3) float64; F : (m, 3) int64, consistently oriented and closed.
    volume : float, optional
        ``signed_volume(V, F)`` when already measured (``MeshFacts``).

    Returns
    -------
    F_out : (m, 3) int64, ``F[:, [0, 2, 1]]`` when flipped (first vertex kept),
        else ``F`` itself (not a copy).
    flipped : bool
    """
    F = np.asarray(F)
    if (signed_volume(V, F) if volume is None else volume) < 0:
        return np.ascontiguousarray(F[:, [0, 2, 1]]), True
    return F, False


def validate_mesh(V, F):
    """Coerce, check and orient a mesh outward.

    V : (n, 3) array-like of floats; F : (m, 3) array-like of integers.

    Returns
    -------
    V : (n, 3) float64, a C-contiguous copy.
    F : (m, 3) int64, outward oriented.
    facts : MeshFacts, measured after re-orientation.
    reoriented : bool, True when the faces were flipped.

    Raises
    ------
    InvalidMeshError subclass
        The first failing check of :func:`check_mesh`.
    """
    V = _coerce_vertices(V)
    F = _coerce_faces(F)
    facts = check_mesh(V, F)
    F_out, reoriented = orient_outward(V, F, facts.signed_volume)
    if reoriented:
        facts = dataclasses.replace(facts, signed_volume=-facts.signed_volume)
    return V, np.ascontiguousarray(F_out, dtype=np.int64), facts, reoriented
