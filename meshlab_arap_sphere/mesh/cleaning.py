"""Turn a dirty triangle mesh into a valid closed genus-0 mesh, or refuse.

:func:`clean_mesh` leaves a mesh that already passes
:func:`~.validation.check_mesh` untouched (apart from an outward
re-orientation).  Otherwise it runs a chain of numpy steps and pymeshlab
filters, records each step that changed the mesh, and checks the result
again.  It refuses, with a typed error, what cleaning cannot fix honestly:
non-zero genus, two or more large components, and holes too large to fill.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from ..errors import (
    CleaningError,
    EmptyMeshError,
    FaceIndexError,
    GenusError,
    InvalidMeshError,
    NonFiniteVertexError,
    NotTriangulatedError,
    OpenBoundaryError,
)
from ..core.faces import mesh_degenerate_faces
from ..options import CleaningOptions
from ..core.validation import (
    _coerce_faces,
    _coerce_vertices,
    _edge_table,
    boundary_loops,
    check_mesh,
    count_of,
    face_areas,
    face_components,
    orient_outward,
    vertex_fan_counts,
)

__all__ = ["CleaningReport", "clean_mesh"]


@dataclass
class CleaningReport:
    """What :func:`clean_mesh` did.

    ``steps`` holds one dict per step that changed the mesh:
    ``{"step": name, "detail": one line, "count": int}``.
    """

    changed: bool = False
    steps: list = field(default_factory=list)
    vertices_before: int = 0
    vertices_after: int = 0
    faces_before: int = 0
    faces_after: int = 0
    #: what the final validation measured (MeshFacts.as_dict(), outward orientation)
    facts: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        """JSON-serialisable dict of the report."""
        return dataclasses.asdict(self)

    def add(self, step: str, detail: str, count: int) -> None:
        self.steps.append({"step": step, "detail": detail, "count": int(count)})
        self.changed = True


# --------------------------------------------------------------------------
# numpy steps
# --------------------------------------------------------------------------

def _remove_unreferenced(V, F):
    """Drop vertices no face uses, keeping the order of the others.

    Returns V2 (k, 3) float64, F2 (m, 3) int64, n_removed int.
    """
    used = np.zeros(len(V), dtype=bool)
    used[F.reshape(-1)] = True
    if used.all():
        return V, F, 0
    new_index = np.cumsum(used) - 1
    return V[used], new_index[F], int((~used).sum())


def _collapsed_faces(F):
    """(m,) bool: faces that repeat a vertex index."""
    return (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0])


def _duplicate_faces(F):
    """(m,) bool: faces using the same three vertices as an earlier face (either orientation)."""
    _, first = np.unique(np.sort(F, axis=1), axis=0, return_index=True)
    duplicate = np.ones(len(F), dtype=bool)
    duplicate[first] = False
    return duplicate


def _nonmanifold_vertex_mask(F, n_vertices):
    """(n,) bool: vertices with more than one fan or on an edge with more than two faces."""
    bad = vertex_fan_counts(F, n_vertices) > 1
    edges, _, valence = _edge_table(F, n_vertices)
    bad[edges[valence > 2].reshape(-1)] = True
    return bad


def _merge_coincident_vertices(V, F):
    """Merge vertices with identical coordinates wherever that keeps the mesh manifold.

    Merges every group of exactly coincident vertices into its first member,
    then reverts (un-merges) every group whose merged vertex became
    non-manifold (more than one fan, or on an edge with > 2 faces) and was not
    already, until no merge creates such a vertex.  This is how cow.off's
    coincident pair 621/2761 stays apart.

    Returns
    -------
    F2 : (m', 3) int64 faces (collapsed faces dropped); vertices are not renumbered.
    n_merged : int, number of vertices mapped onto another one.
    n_reverted_groups : int
    n_collapsed : int, faces dropped because they lost a corner.
    """
    n = len(V)
    identity = np.arange(n)
    _, first_index, group = np.unique(V, axis=0, return_index=True, return_inverse=True)
    group = group.reshape(-1)
    representative = first_index[group]
    if np.array_equal(representative, identity):
        return F, 0, 0, 0
    grouped = np.bincount(group)[group] > 1
    already_bad = _nonmanifold_vertex_mask(F, n)
    allowed = grouped.copy()
    n_reverted = 0
    for _ in range(20):
        target = np.where(allowed, representative, identity)
        merged = target[F]
        merged = merged[~_collapsed_faces(merged)]
        newly_bad = _nonmanifold_vertex_mask(merged, n) & ~already_bad & allowed
        if not newly_bad.any():
            break
        revert_groups = np.unique(group[newly_bad])
        n_reverted += len(revert_groups)
        allowed &= ~np.isin(group, revert_groups)
    else:  # pragma: no cover - defensive: give up merging
        target, allowed = identity, np.zeros(n, bool)
    merged = target[F]
    collapsed = _collapsed_faces(merged)
    return merged[~collapsed], int(np.count_nonzero(target != identity)), n_reverted, int(collapsed.sum())


def _flip_caps(V, F, rounds=8):
    """Remove zero-area *caps* (a corner on the segment between the other two) by edge flips.

    A cap (a, b, c) with c on segment ab and the face (b, a, d) across ab
    become (a, d, c) and (d, b, c): no face has zero area any more, the mesh
    stays closed and manifold, and no vertex is added or removed, so the
    vertices still correspond to the input's.  (Removing the cap instead
    opens a hole of zero area that no triangulation can close.)  A flip is
    skipped when edge cd exists already or it would not lower the number of
    zero-area faces; chains of caps on one line are undone over several rounds.

    Returns
    -------
    F2 : (m, 3) int64
    flips : int
    caps : int
        Zero-area faces before (those left are removed later as needles).
    """
    F = F.copy()
    flips = 0
    caps_before = int(mesh_degenerate_faces(face_areas(V, F)).sum())
    for _ in range(rounds):
        areas = face_areas(V, F)
        caps = np.flatnonzero(mesh_degenerate_faces(areas))
        if len(caps) == 0:
            break
        done = 0
        for f in caps:
            done += _flip_cap(V, F, int(f))
        flips += done
        if not done:
            break
    return F, flips, caps_before


def _flip_cap(V, F, f):
    """Flip the longest edge of the cap ``f`` in place; 1 if flipped, else 0."""
    corners = F[f]
    P = V[corners]
    lengths = np.linalg.norm(P[[1, 2, 0]] - P, axis=1)          # edge k: corner k -> k + 1
    k = int(np.argmax(lengths))
    a, b, c = corners[k], corners[(k + 1) % 3], corners[(k + 2) % 3]
    ab = V[b] - V[a]
    t = float(np.dot(V[c] - V[a], ab) / max(np.dot(ab, ab), 1e-300))
    if not 0.0 < t < 1.0:
        return 0                                                 # a needle, not a cap
    across = np.flatnonzero(((F[:, 0] == b) & (F[:, 1] == a)) | ((F[:, 1] == b) & (F[:, 2] == a))
                            | ((F[:, 2] == b) & (F[:, 0] == a)))
    if len(across) != 1:
        return 0                                                 # a boundary or non-manifold edge
    g = int(across[0])
    d = int(F[g][~np.isin(F[g], (a, b))][0])
    if np.any(np.isin(F, [c]).any(axis=1) & np.isin(F, [d]).any(axis=1)):
        return 0                                                 # edge cd exists already
    new = np.array([[a, d, c], [d, b, c]], dtype=np.int64)
    mean = face_areas(V, F).mean()
    zero_before = int(mesh_degenerate_faces(np.r_[face_areas(V, F[[f, g]]), mean])[:2].sum())
    zero_after = int(mesh_degenerate_faces(np.r_[face_areas(V, new), mean])[:2].sum())
    # progress: fewer zero-area faces, or two caps on one line turned (their longest
    # edges then border real faces, which the next round flips)
    if not (zero_after < zero_before or zero_after == zero_before == 2):
        return 0
    F[f], F[g] = new
    return 1


def _fill_small_holes(V, F, max_edges=8):
    """Close the small holes pymeshlab's hole filling leaves (up to ``max_edges`` edges).

    Each hole that is a simple loop is triangulated with the diagonals of least
    total squared length (dynamic programming over the polygon), never with a
    diagonal that is already a mesh edge or a zero-area face; the faces are
    oriented like their neighbours.

    Returns
    -------
    F2 : (m + k, 3) int64
    holes : int
        Holes closed.
    """
    boundary, _, hole_of_edge = boundary_loops(F, len(V))
    if len(boundary) == 0:
        return F, 0
    existing = {(int(i), int(j)) for i, j in np.sort(np.concatenate(
        [F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)}
    new_faces, closed = [], 0
    for hole in np.unique(hole_of_edge):
        edges = boundary[hole_of_edge == hole]
        if len(edges) > max_edges:
            continue
        loop = _boundary_loop(edges)
        if loop is None:
            continue
        faces = _triangulate_polygon(V, loop[::-1], existing)  # reversed: against the boundary
        if faces is not None:
            new_faces += faces
            closed += 1
    if not new_faces:
        return F, 0
    return np.vstack([F, np.asarray(new_faces, dtype=np.int64)]), closed


def _boundary_loop(edges):
    """Vertices of a hole in boundary order, or None when the hole is not one simple loop."""
    following = dict((int(t), int(h)) for t, h in edges)
    if len(following) != len(edges):
        return None
    loop = [int(edges[0][0])]
    while len(loop) <= len(edges):
        nxt = following.get(loop[-1])
        if nxt is None:
            return None
        if nxt == loop[0]:
            return loop if len(loop) == len(edges) else None
        loop.append(nxt)
    return None


def _triangulate_polygon(V, poly, existing):
    """Faces of the least-squared-diagonal triangulation of the polygon ``poly``, or None."""
    k = len(poly)
    P = V[poly]

    def diagonal(i, j):
        if j == i + 1 or (i == 0 and j == k - 1):
            return 0.0
        pair = (min(poly[i], poly[j]), max(poly[i], poly[j]))
        return np.inf if pair in existing else float(np.sum((P[i] - P[j]) ** 2))

    def area(i, j, m):
        return np.linalg.norm(np.cross(P[j] - P[i], P[m] - P[i]))

    scale = max(area(0, i, i + 1) for i in range(1, k - 1)) or 1.0
    cost = np.zeros((k, k))
    split = np.zeros((k, k), dtype=np.int64)
    for width in range(2, k):
        for i in range(k - width):
            j = i + width
            best, at = np.inf, -1
            for m in range(i + 1, j):
                if area(i, m, j) <= 1e-12 * scale:
                    continue
                value = cost[i, m] + cost[m, j] + diagonal(i, m) + diagonal(m, j)
                if value < best:
                    best, at = value, m
            cost[i, j], split[i, j] = best, at
    if not np.isfinite(cost[0, k - 1]):
        return None
    faces, stack = [], [(0, k - 1)]
    while stack:
        i, j = stack.pop()
        if j - i < 2:
            continue
        m = int(split[i, j])
        faces.append((poly[i], poly[m], poly[j]))
        stack += [(i, m), (m, j)]
    return faces


def _count_flipped(F_old, F_new):
    """Number of faces whose orientation differs (same faces in the same order)."""
    if F_old.shape != F_new.shape:
        return -1
    same = np.zeros(len(F_old), dtype=bool)
    for shift in range(3):  # three cyclic rotations, vectorised over faces
        same |= np.all(np.roll(F_old, shift, axis=1) == F_new, axis=1)
    return int((~same).sum())


# --------------------------------------------------------------------------
# pymeshlab steps
# --------------------------------------------------------------------------

def _pymeshlab_filter(V, F, filter_name, **params):
    """Apply one pymeshlab filter to (V, F) and return the new arrays.

    V : (n, 3) float64; F : (m, 3) int64.

    Returns
    -------
    V2 : (n', 3) float64; F2 : (m', 3) int64.
    """
    import pymeshlab

    from .io import reset_after_failure, short_error

    ms = pymeshlab.MeshSet()
    try:
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F), "cleaning")
        getattr(ms, filter_name)(**params)
        mesh = ms.current_mesh()
        mesh.compact()
        V2 = np.array(mesh.vertex_matrix(), dtype=np.float64, order="C")
        F2 = np.array(mesh.face_matrix(), dtype=np.int64, order="C")
    except Exception as exc:
        reset_after_failure(ms)
        raise CleaningError(f"pymeshlab {filter_name} failed: {short_error(exc)}") from None
    finally:
        ms.clear()
    return V2, F2


# --------------------------------------------------------------------------
# the chain
# --------------------------------------------------------------------------

def _refuse_unfixable(V, F, error):
    """Re-raise errors cleaning must not try to hide."""
    if isinstance(error, (EmptyMeshError, NotTriangulatedError, GenusError)):
        raise error
    if isinstance(error, NonFiniteVertexError):
        used = np.zeros(len(V), dtype=bool)
        used[F.reshape(-1)] = True
        if (~np.all(np.isfinite(V), axis=1) & used).any():
            raise error
    if isinstance(error, FaceIndexError) and ((F < 0) | (F >= len(V))).any():
        raise error


def clean_mesh(V, F, options=None):
    """Clean a triangle mesh into a closed, connected, manifold genus-0 mesh.

    Parameters
    ----------
    V : (n, 3) float64 vertex positions.
    F : (m, 3) int64 triangle faces.
    options : CleaningOptions, optional
        How far cleaning may go (:class:`~meshlab_arap_sphere.options.CleaningOptions`):
        ``max_hole_edges`` (holes with more boundary edges are not filled),
        ``max_hole_size`` (holes whose boundary is longer than this times the
        square root of the surface area are not filled either: a missing cap
        is not a scanning hole; reject_open_cap has 2.3, stanford-bunny's
        largest hole 0.48) and ``debris_fraction`` (a component with less
        than this fraction of the faces *and* of the area is debris and
        removed; every other component is large).

    Returns
    -------
    V2 : (n', 3) float64; F2 : (m', 3) int64, outward oriented.
    report : CleaningReport

    Raises
    ------
    GenusError
        Genus is not 0 (before or after cleaning).
    OpenBoundaryError
        A hole is too large to fill.
    CleaningError
        Two or more large components, or the cleaned mesh still fails
        :func:`~.validation.check_mesh` (message ``after cleaning: ...``).
    EmptyMeshError, NotTriangulatedError, NonFiniteVertexError, FaceIndexError
        Input defects cleaning does not guess around.
    """
    options = CleaningOptions() if options is None else options
    V = _coerce_vertices(V)
    F = _coerce_faces(F)
    report = CleaningReport(vertices_before=len(V), faces_before=len(F),
                            vertices_after=len(V), faces_after=len(F))
    try:
        facts = check_mesh(V, F)
    except InvalidMeshError as error:
        _refuse_unfixable(V, F, error)
        original_error = error
    else:
        F_out, flipped = orient_outward(V, F)
        if flipped:
            report.add("reorient", f"signed volume was negative: flipped all {len(F)} faces", len(F))
        report.facts = _outward_facts(facts, flipped)
        return V, F_out, report

    V, F = _drop_unused_and_duplicates(V, F, report)
    if len(F):
        F, flips, caps = _flip_caps(V, F)
        if flips:
            report.add("flip_zero_area_faces", f"turned {count_of(caps, 'zero-area face')} (a corner "
                       f"on the opposite edge) into proper faces by {count_of(flips, 'edge flip')}, "
                       "keeping every vertex", flips)
        V, F = _pymeshlab_step(V, F, report, "remove_null_faces", "removed zero-area faces",
                               "meshing_remove_null_faces")
        V, F = _remove_unreferenced_step(V, F, report, "left without faces")
    if len(F) == 0:
        raise CleaningError(f"after cleaning: no faces are left (before cleaning: {original_error})")
    V, F = _repair_and_close_holes(V, F, options, report)
    V, F = _reorient_step(V, F, report)
    V, F = _remove_unreferenced_step(V, F, report, "left without faces")
    return _checked_result(V, F, report, original_error)


def _remove_unreferenced_step(V, F, report, why="used by no face"):
    V, F, removed = _remove_unreferenced(V, F)
    if removed:
        report.add("remove_unreferenced_vertices", f"removed {removed} vertices {why}", removed)
    return V, F


def _drop_unused_and_duplicates(V, F, report):
    """Unreferenced vertices, exactly coincident vertices, collapsed and duplicate faces."""
    V, F = _remove_unreferenced_step(V, F, report)
    F, n_merged, n_reverted, n_collapsed = _merge_coincident_vertices(V, F)
    if n_merged:
        detail = f"merged {n_merged} vertices with identical coordinates"
        if n_reverted:
            detail += f"; kept {n_reverted} coincident groups apart because merging made them non-manifold"
        report.add("merge_duplicate_vertices", detail, n_merged)
        V, F, _ = _remove_unreferenced(V, F)
    if n_collapsed:
        report.add("remove_collapsed_faces", f"removed {n_collapsed} faces that lost a corner in the merge",
                   n_collapsed)
    collapsed = _collapsed_faces(F)
    if collapsed.any():
        F = F[~collapsed]
        report.add("remove_collapsed_faces", f"removed {int(collapsed.sum())} faces repeating a vertex index",
                   int(collapsed.sum()))
    duplicate = _duplicate_faces(F)
    if duplicate.any():
        F = F[~duplicate]
        report.add("remove_duplicate_faces", f"removed {int(duplicate.sum())} faces using the same 3 vertices "
                   "as another face", int(duplicate.sum()))
    return V, F


def _pymeshlab_step(V, F, report, step, what, filter_name, **params):
    """One pymeshlab filter on (V, F), recorded in ``report`` when it changed the counts."""
    n_v, n_f = len(V), len(F)
    V, F = _pymeshlab_filter(V, F, filter_name, **params)
    if (len(V), len(F)) != (n_v, n_f):
        report.add(step, f"{what}: vertices {n_v} -> {len(V)}, faces {n_f} -> {len(F)}",
                   abs(len(F) - n_f) or abs(len(V) - n_v))
    return V, F


def _reorient_step(V, F, report):
    F_before = F
    V, F = _pymeshlab_filter(V, F, "meshing_re_orient_faces_coherently")
    n_flipped = _count_flipped(F_before, F)
    if n_flipped:
        report.add("reorient", f"made orientation coherent: flipped {n_flipped} faces", n_flipped)
    return V, F


def _repair_and_close_holes(V, F, options, report):
    """Non-manifold repairs, debris removal and hole closing, up to three rounds."""
    max_hole_edges = options.max_hole_edges
    for _ in range(3):
        V, F = _pymeshlab_step(V, F, report, "repair_non_manifold_edges",
                               "removed faces on edges shared by more than 2 faces",
                               "meshing_repair_non_manifold_edges", method="Remove Faces")
        V, F = _pymeshlab_step(V, F, report, "split_non_manifold_vertices",
                               "split vertices whose faces form several fans",
                               "meshing_repair_non_manifold_vertices", vertdispratio=0.0)
        V, F, _ = _remove_unreferenced(V, F)
        V, F = _remove_debris(V, F, options.debris_fraction, report)
        boundary, hole_sizes, hole_of_edge = boundary_loops(F, len(V))
        if len(hole_sizes) == 0:
            break
        _refuse_large_holes(V, F, boundary, hole_of_edge, max_hole_edges, options.max_hole_size)
        V, F = _reorient_step(V, F, report)
        n_faces = len(F)
        V, F = _pymeshlab_step(V, F, report, "close_holes",
                               f"closed holes of up to {max_hole_edges} edges "
                               f"({count_of(len(hole_sizes), 'hole')}, {len(boundary)} boundary "
                               "edges)", "meshing_close_holes",
                               maxholesize=int(max_hole_edges), selected=False,
                               newfaceselected=False, selfintersection=True, refinehole=False)
        F, n_new = _fill_small_holes(V, F)
        if n_new:
            report.add("close_holes", f"closed {count_of(n_new, 'small hole')} that pymeshlab's "
                       "hole filling left (up to 8 edges)", n_new)
        if len(F) == n_faces:
            break
    return V, F


def _checked_result(V, F, report, original_error):
    """Validate the cleaned mesh, orient it outward and finish the report."""
    try:
        facts = check_mesh(V, F)
    except GenusError as error:
        raise GenusError(f"after cleaning: {error}") from None
    except InvalidMeshError as error:
        raise CleaningError(f"after cleaning: {error} (before cleaning: {original_error})") from None
    F, flipped = orient_outward(V, F)
    if flipped:
        report.add("reorient", f"signed volume was negative: flipped all {len(F)} faces", len(F))
    report.facts = _outward_facts(facts, flipped)
    report.vertices_after, report.faces_after = len(V), len(F)
    return V, np.ascontiguousarray(F, dtype=np.int64), report


def _outward_facts(facts, flipped):
    """The validation facts as a dict, for the outward-oriented result."""
    out = facts.as_dict()
    if flipped:
        out["signed_volume"] = -out["signed_volume"]
    return out


def _remove_debris(V, F, debris_fraction, report):
    """Remove small components; refuse when two or more components are large."""
    n_components, labels = face_components(F, len(V))
    if n_components <= 1:
        return V, F
    face_share = np.bincount(labels) / len(F)
    areas = face_areas(V, F)
    total_area = areas.sum()
    area_share = np.bincount(labels, weights=areas) / total_area if total_area > 0 else face_share
    large = (face_share >= debris_fraction) | (area_share >= debris_fraction)
    if large.sum() != 1:
        order = np.argsort(-face_share)
        sizes = ", ".join(f"{int(round(face_share[i] * len(F)))}" for i in order[:5])
        raise CleaningError(
            f"{n_components} connected components (sizes {sizes}{', ...' if n_components > 5 else ''} faces), "
            f"{int(large.sum())} of them large (at least {debris_fraction:.0%} of the faces or area): "
            "refusing to choose one")
    keep = large[labels]
    n_removed = int(n_components - 1)
    V, F, _ = _remove_unreferenced(V, F[keep])
    report.add("remove_debris", f"removed {n_removed} small components ({int((~keep).sum())} faces)",
               n_removed)
    return V, F


def _refuse_large_holes(V, F, boundary, hole_of_edge, max_hole_edges, max_hole_size):
    """Raise OpenBoundaryError when a hole is too large to fill (then none is filled)."""
    edge_counts = np.bincount(hole_of_edge)
    lengths = np.linalg.norm(V[boundary[:, 0]] - V[boundary[:, 1]], axis=1)
    perimeters = np.bincount(hole_of_edge, weights=lengths)
    ratio = perimeters / np.sqrt(max(face_areas(V, F).sum(), np.finfo(float).tiny))
    large = (edge_counts > max_hole_edges) | (ratio > max_hole_size)
    if not large.any():
        return
    h = int(np.argmax(np.where(large, edge_counts, -1)))
    n_large, n_holes = int(large.sum()), len(edge_counts)
    hole = (f"hole of {int(edge_counts[h])} edges (boundary length {perimeters[h]:.3g} = "
            f"{ratio[h]:.2f} x sqrt(surface area))")
    if n_large == 1:
        what = f"{'its' if n_holes == 1 else 'a'} {hole} is too large to fill"
    else:
        what = f"{n_large} of its {n_holes} holes are too large to fill, the largest a {hole}"
    others = n_holes - n_large
    raise OpenBoundaryError(
        f"mesh is not closed: {what}; the limits are {max_hole_edges} edges and "
        f"{max_hole_size:g} x sqrt(area) (raise them with --max-hole-edges N and --max-hole-size K, "
        "or the cleaning filter's max_hole_edges and max_hole_size)"
        + (f"; nothing was filled: the other {count_of(others, 'hole')} "
           f"{'is' if others == 1 else 'are'} within the limits, but a mesh is closed only when "
           "every hole can be" if others else ""))
