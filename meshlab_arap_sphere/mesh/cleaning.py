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
)
from ..options import CleaningOptions
from ..core.geometry.topology import (
    _edge_table,
    boundary_loops,
    count_of,
    face_areas,
    face_components,
    shared_positions,
    vertex_fan_counts,
)
from ..core.geometry.validation import _coerce_faces, _coerce_vertices, check_mesh, orient_outward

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
    if not shared_positions(V).any():       # a sort of 64-bit keys, not of rows (seconds at 2M)
        return F, 0, 0, 0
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
        F_out, flipped = orient_outward(V, F, facts.signed_volume)
        if flipped:
            report.add("reorient", f"signed volume was negative: flipped all {len(F)} faces", len(F))
        report.facts = _outward_facts(facts, flipped)
        return V, F_out, report

    from .repairs import flip_caps       # only here: a mesh that is already valid needs no repairs

    V, F = _drop_unused_and_duplicates(V, F, report)
    if len(F):
        F, flips, caps = flip_caps(V, F)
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
    """Non-manifold repairs, debris removal and hole closing, up to three rounds.

    Holes are closed before non-manifold vertices are split: a vertex where two
    holes touch has its faces in two fans only until the holes are filled.
    Split first, it made one hole through both copies, and pymeshlab's fill of
    that hole had zero-area faces between them (56 of 60 pairs of faces
    meeting at one vertex of an icosphere; moai.obj with 25 random faces
    removed).  The holes are measured on the split mesh all the same (touching
    holes are separate holes there), and it is the one filled when nothing of
    the unsplit one could be (pymeshlab cannot re-orient it, or its only
    holes pass through a non-manifold vertex).
    """
    from .repairs import refuse_large_holes   # only on the repair path (see clean_mesh)
    for _ in range(3):
        V, F = _pymeshlab_step(V, F, report, "repair_non_manifold_edges",
                               "removed faces on edges shared by more than 2 faces",
                               "meshing_repair_non_manifold_edges", method="Remove Faces")
        V, F, _ = _remove_unreferenced(V, F)
        V, F = _remove_debris(V, F, options.debris_fraction, report)
        split_steps = CleaningReport()       # the report keeps only the attempt that is kept
        V_split, F_split = _split_non_manifold_vertices(V, F, options, split_steps)
        boundary, hole_sizes, hole_of_edge = boundary_loops(F_split, len(V_split))
        if len(hole_sizes) == 0:
            _keep_steps(report, split_steps)
            return V_split, F_split
        refuse_large_holes(V_split, F_split, boundary, hole_of_edge, options.max_hole_edges,
                           options.max_hole_size)
        unsplit_steps = CleaningReport()
        try:
            V_new, F_new, filled = _close_holes(V, F, len(hole_sizes), options, unsplit_steps)
        except CleaningError:                # pymeshlab cannot re-orient the unsplit mesh
            filled = False
        if filled:
            _keep_steps(report, unsplit_steps)
        else:                                # or no hole through a split vertex can be filled
            _keep_steps(report, split_steps)
            V_new, F_new, filled = _close_holes(V_split, F_split, len(hole_sizes), options,
                                                report)
        V, F = _split_non_manifold_vertices(V_new, F_new, options, report)
        if not filled:
            break
    return V, F


def _keep_steps(report, attempt):
    for step in attempt.steps:
        report.add(step["step"], step["detail"], step["count"])


def _split_non_manifold_vertices(V, F, options, report):
    V, F = _pymeshlab_step(V, F, report, "split_non_manifold_vertices",
                           "split vertices whose faces form several fans",
                           "meshing_repair_non_manifold_vertices", vertdispratio=0.0)
    V, F, _ = _remove_unreferenced(V, F)
    return _remove_debris(V, F, options.debris_fraction, report)


def _close_holes(V, F, n_holes, options, report):
    """Close the holes (within the limits): ``(V, F, filled)``, ``filled`` False when none was.

    A hole through both copies of a split vertex (see
    :func:`_repair_and_close_holes`) can still be filled with zero-area faces
    between them: after filling, coincident copies are merged where that
    keeps the mesh manifold, and the faces they collapse are removed.
    """
    from .repairs import fill_small_holes     # only on the repair path (see clean_mesh)

    max_hole_edges = options.max_hole_edges
    V, F = _reorient_step(V, F, report)
    n_faces = len(F)
    V, F = _pymeshlab_step(V, F, report, "close_holes",
                           f"closed holes of up to {max_hole_edges} edges "
                           f"({count_of(n_holes, 'hole')})", "meshing_close_holes",
                           maxholesize=int(max_hole_edges), selected=False,
                           newfaceselected=False, selfintersection=True, refinehole=False)
    F, n_new = fill_small_holes(V, F, max_edges=max_hole_edges)
    if n_new:
        report.add("close_holes", f"closed {count_of(n_new, 'hole')} that pymeshlab's "
                   "hole filling left, by least squared diagonals", n_new)
    if len(F) == n_faces:
        return V, F, False
    V, F = _drop_unused_and_duplicates(V, F, report)
    return V, F, True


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
