"""Topological and geometric checks of triangle meshes (numpy; large meshes first take one
compiled pass).

A mesh can be mapped to the sphere when it is a closed, connected, edge- and
vertex-manifold, consistently oriented, genus-0 triangle mesh without
unreferenced vertices and without zero-area faces.  :func:`check_mesh` raises
the first violated condition as a typed :class:`~.errors.InvalidMeshError`
whose message states the measured fact; :func:`mesh_facts` measures the same
quantities without raising.

The array helpers (edge table, fans, boundary loops, areas, signed volume) are in
:mod:`.topology`, whose conventions for half-edges and corners the checks use.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..compiled import jit
from .faces import mesh_degenerate_faces
from .topology import (
    _edge_table, boundary_loops, count_of, face_areas, face_components, repeated_halfedges,
    signed_volume, vertex_fan_counts,
)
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
