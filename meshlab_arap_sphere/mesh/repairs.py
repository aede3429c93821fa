"""Repairs of the cleaning stage that keep the vertices: zero-area caps turned by edge flips,
small holes triangulated, and the refusal of holes too large to fill."""
from __future__ import annotations

import numpy as np

from ..core.geometry.faces import mesh_degenerate_faces
from ..core.geometry.topology import boundary_loops, count_of, face_areas
from ..errors import OpenBoundaryError

__all__ = ["flip_caps", "fill_small_holes", "refuse_large_holes"]


def flip_caps(V, F, rounds=8):
    """Remove zero-area *caps* (a corner on the segment between the other two) by edge flips.

    A cap (a, b, c) with c on segment ab and the face (b, a, d) across ab
    become (a, d, c) and (d, b, c): no face has zero area any more, the mesh
    stays closed and manifold, and no vertex is added or removed, so the
    vertices still correspond to the input's.  (Removing the cap instead
    opens a hole of zero area that no triangulation can close.)  A flip is
    skipped when edge cd exists already or it would not lower the number of
    zero-area faces; chains of caps on one line are undone over several rounds.
    Each round indexes only the faces around the caps (:class:`_CapNeighbourhood`),
    so a cap costs the size of its neighbourhood, not of the mesh.

    Returns
    -------
    F2 : (m, 3) int64
    flips : int
    caps : int
        Zero-area faces before (those left are removed later as needles).
    """
    F = F.copy()
    flips = 0
    areas = face_areas(V, F)
    caps_before = int(mesh_degenerate_faces(areas).sum())
    for _ in range(rounds):
        caps = np.flatnonzero(mesh_degenerate_faces(areas))
        if len(caps) == 0:
            break
        around, mean_area = _CapNeighbourhood(F, caps), float(areas.mean())
        done = 0
        for f in caps:
            done += _flip_cap(V, F, int(f), around, mean_area)
        flips += done
        if not done:
            break
        changed = np.fromiter(around.changed, dtype=np.int64)
        areas[changed] = face_areas(V, F[changed])      # the only faces a flip changes
    return F, flips, caps_before


class _CapNeighbourhood:
    """The faces around a round's caps: directed edge -> faces, and vertex -> faces.

    Complete for the round's cap vertices (every face holding one is indexed, and kept
    up to date through the flips); a question about other vertices only (a vertex a flip
    brought in) is answered by a scan of the mesh, as before.
    """

    def __init__(self, F, caps):
        self.complete = set(np.unique(F[caps]).tolist())
        near = np.flatnonzero(np.isin(F, list(self.complete)).any(axis=1))
        self.edge_faces, self.vertex_faces, self.changed = {}, {}, set()
        for g in near.tolist():
            self._add(F, g)

    def _sets_of(self, F, g):
        """The index's sets that face ``g`` belongs in: its directed edges' and its vertices'."""
        i, j, k = (int(x) for x in F[g])
        return ([self.edge_faces.setdefault(edge, set()) for edge in ((i, j), (j, k), (k, i))]
                + [self.vertex_faces.setdefault(u, set()) for u in (i, j, k)])

    def _add(self, F, g):
        for faces in self._sets_of(F, g):
            faces.add(g)

    def _remove(self, F, g):
        for faces in self._sets_of(F, g):
            faces.discard(g)

    def across(self, F, a, b):
        """The one face with the directed edge (b, a), or None (none, or more than one)."""
        if a in self.complete or b in self.complete:
            faces = self.edge_faces.get((b, a), ())
        else:
            faces = np.flatnonzero(((F[:, 0] == b) & (F[:, 1] == a)) | ((F[:, 1] == b) & (F[:, 2] == a))
                                   | ((F[:, 2] == b) & (F[:, 0] == a))).tolist()
        return next(iter(faces)) if len(faces) == 1 else None

    def joined(self, F, c, d):
        """Whether a face holds both c and d (edge cd exists)."""
        for u, v in ((c, d), (d, c)):
            if u in self.complete:
                return any(v in F[g] for g in self.vertex_faces.get(u, ()))
        return bool(np.any(np.isin(F, [c]).any(axis=1) & np.isin(F, [d]).any(axis=1)))

    def replace(self, F, f, g, new):
        self._remove(F, f)
        self._remove(F, g)
        F[f], F[g] = new
        self._add(F, f)
        self._add(F, g)
        self.changed.update((f, g))


def _flip_cap(V, F, f, around, mean_area):
    """Flip the longest edge of the cap ``f`` in place; 1 if flipped, else 0."""
    corners = F[f]
    P = V[corners]
    lengths = np.linalg.norm(P[[1, 2, 0]] - P, axis=1)          # edge k: corner k -> k + 1
    k = int(np.argmax(lengths))
    a, b, c = (int(x) for x in (corners[k], corners[(k + 1) % 3], corners[(k + 2) % 3]))
    ab = V[b] - V[a]
    t = float(np.dot(V[c] - V[a], ab) / max(np.dot(ab, ab), 1e-300))
    if not 0.0 < t < 1.0:
        return 0                                                 # a needle, not a cap
    g = around.across(F, a, b)
    if g is None:
        return 0                                                 # a boundary or non-manifold edge
    d = int(F[g][~np.isin(F[g], (a, b))][0])
    if around.joined(F, c, d):
        return 0                                                 # edge cd exists already
    new = np.array([[a, d, c], [d, b, c]], dtype=np.int64)
    zero_before = int(mesh_degenerate_faces(np.r_[face_areas(V, F[[f, g]]), mean_area])[:2].sum())
    zero_after = int(mesh_degenerate_faces(np.r_[face_areas(V, new), mean_area])[:2].sum())
    # progress: fewer zero-area faces, or two caps on one line turned (their longest
    # edges then border real faces, which the next round flips)
    if not (zero_after < zero_before or zero_after == zero_before == 2):
        return 0
    around.replace(F, f, g, new)
    return 1


def fill_small_holes(V, F, max_edges=8):
    """Close the holes pymeshlab's hole filling leaves, up to ``max_edges`` edges each.

    Each hole that is a simple loop is triangulated with the diagonals of least
    total squared length (dynamic programming over the polygon), never with a
    diagonal that is already a mesh edge (or one of an earlier hole's fill) or
    a zero-area face; the faces are oriented like their neighbours.  Cleaning
    passes its hole limit (``max_hole_edges``): pymeshlab refuses to fill a
    hole whose patch would intersect the surface (beetle.obj of
    common-3d-test-models: one of 11 edges), and such a hole is within the
    user's limits all the same.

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
            existing.update((min(a, b), max(a, b)) for face in faces
                            for a, b in ((face[0], face[1]), (face[1], face[2]), (face[2], face[0])))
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


def _diagonal_costs(P, poly, existing):
    """(k, k) squared lengths of the polygon's diagonals: 0 on its sides, inf on mesh edges."""
    k = len(poly)
    cost = np.sum((P[:, None, :] - P[None, :, :]) ** 2, axis=-1)
    sides = np.arange(k)
    cost[sides, (sides + 1) % k] = cost[(sides + 1) % k, sides] = 0.0
    for i in range(k):
        for j in range(i + 2, k - (i == 0)):
            if (min(poly[i], poly[j]), max(poly[i], poly[j])) in existing:
                cost[i, j] = cost[j, i] = np.inf
    return cost


def _triangulate_polygon(V, poly, existing):
    """Faces of the least-squared-diagonal triangulation of the polygon ``poly``, or None.

    O(k^3) work in O(k^2) vectorised steps (a 100-edge hole: about 0.2 s).
    """
    k = len(poly)
    P = V[poly]
    diagonal = _diagonal_costs(P, poly, existing)
    fan = np.linalg.norm(np.cross(P[1:-1] - P[0], P[2:] - P[0]), axis=1)
    scale = float(fan.max()) or 1.0
    cost = np.zeros((k, k))
    split = np.zeros((k, k), dtype=np.int64)
    for width in range(2, k):
        for i in range(k - width):
            j = i + width
            m = np.arange(i + 1, j)
            area = np.linalg.norm(np.cross(P[m] - P[i], P[j] - P[i]), axis=1)
            value = cost[i, m] + cost[m, j] + diagonal[i, m] + diagonal[m, j]
            value[area <= 1e-12 * scale] = np.inf
            at = int(np.argmin(value))
            cost[i, j], split[i, j] = value[at], m[at]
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


def refuse_large_holes(V, F, boundary, hole_of_edge, max_hole_edges, max_hole_size):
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
