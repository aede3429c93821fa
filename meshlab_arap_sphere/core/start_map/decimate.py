"""Half-edge-collapse hierarchy of a closed genus-0 mesh, down to a tetrahedron.

:func:`decimate` removes vertices in *rounds*.  A collapse v -> u removes v
and keeps u at its input position, so every level's vertices are a subset of
the input's, at their input positions.  Each round collapses an independent
set of vertices (no two removed vertices adjacent: their stars are disjoint,
and the progressive start re-inserts them independently), greedily in order
of a quadric error (+ :data:`DEFAULT_LENGTH_WEIGHT` x squared length).  Each
collapse is checked when its turn comes, on the *current* mesh:

* the link condition (u and v have exactly the two opposite vertices as
  common neighbours) and more than 4 vertices left;
* the new 3D triangles: doubled area > 1e-12 l_max^2, smallest angle at least
  min(15 deg, the smallest angle of the star it replaces), normals within
  78 deg of the faces they replace; the angle and normal limits are relaxed
  in steps (:data:`DEFAULT_RELAX`) only for a round that would otherwise
  remove nothing.

Every level is then a closed, oriented genus-0 manifold with non-degenerate
triangles.  :func:`level_mesh` gives a level's vertices and faces,
:func:`tetrahedron_embedding` the base's positions on the unit sphere.

The rounds themselves are the kernels of :mod:`.collapse`.  The decimation is
serial and deterministic (ties in the cost order are broken by vertex index,
with or without numba); it costs 0.1 s at 30k vertices and 0.6 s at 134k,
and its first call compiles for about 15-20 s (cached on disk afterwards).
"""
import dataclasses
import math
import time

import numpy as np

from .collapse import decimate_kernel
from ..compiled.kernels import HAVE_NUMBA
from ..geometry.orient import orient_det_float, orient_sign

if HAVE_NUMBA:
    from numba import njit

    _njit = njit(cache=True, nogil=True)
else:  # pragma: no cover - exercised in a subprocess by the tests
    def _njit(fn):
        return fn

__all__ = ["DEFAULT_RELAX", "DEFAULT_LENGTH_WEIGHT", "Hierarchy", "decimate", "level_faces",
           "level_mesh", "tetrahedron_embedding"]

#: relaxation levels of the collapse's shape check, tried in order when a round removes
#: nothing: (minimum angle in degrees, minimum cosine between the new and old face
#: normals).  A new face needs a smallest angle of at least min(level angle, smallest
#: angle of the star it replaces).  The last level only refuses degenerate faces.
DEFAULT_RELAX = np.array([[15.0, 0.2], [5.0, 0.0], [1.0, -0.5], [0.0, -2.0]])
#: weight of the squared edge length (relative to the area-weighted quadric)
DEFAULT_LENGTH_WEIGHT = 0.1


@dataclasses.dataclass
class Hierarchy:
    """Collapse record of :func:`decimate`.

    Attributes
    ----------
    n_vertices : int
    parent : (n,) int64
        The vertex each removed vertex was collapsed into (-1: never removed).
    removal_round : (n,) int64
        Round in which each vertex was removed (-1: in the base mesh).
    order : (n - n_base,) int64
        Removed vertices in removal order; round r is
        ``order[round_ptr[r]:round_ptr[r + 1]]``.
    round_ptr : (rounds + 1,) int64
    ring_ptr, ring_idx : int64
        Ring of ``order[k]`` at its removal, counter-clockwise (faces
        (v, w_i, w_i+1) have the input's orientation), starting at its parent:
        ``ring_idx[ring_ptr[k]:ring_ptr[k + 1]]``.
    relax : (rounds,) int64
        Relaxation level used by each round (row of the relax table).
    base_vertices : (b,) int64
    base_faces : (2b - 4, 3) int64 (input vertex ids)
    seconds, cpu_seconds : float
        Wall-clock and process CPU time of the decimation.
    """

    n_vertices: int
    parent: np.ndarray
    removal_round: np.ndarray
    order: np.ndarray
    round_ptr: np.ndarray
    ring_ptr: np.ndarray
    ring_idx: np.ndarray
    relax: np.ndarray
    base_vertices: np.ndarray
    base_faces: np.ndarray
    seconds: float = 0.0
    cpu_seconds: float = 0.0

    @property
    def rounds(self):
        """Number of rounds (levels - 1)."""
        return len(self.round_ptr) - 1

    def level_size(self, level):
        """Vertices at ``level`` (0: the input, ``rounds``: the base)."""
        return self.n_vertices - int(self.round_ptr[level])


def decimate(V, F, *, target=4, relax=None, length_weight=DEFAULT_LENGTH_WEIGHT, max_rounds=10000):
    """Half-edge-collapse hierarchy of a closed genus-0 manifold (see the module docstring).

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
        Closed, manifold, genus 0, consistently oriented (:func:`.validation.check_mesh`).
    target : int
        Stop at this many vertices (4: a tetrahedron).
    relax : (k, 2) float64, optional
        Relaxation table, see :data:`DEFAULT_RELAX`.
    length_weight : float
        Weight of |x_u - x_v|^2 in the cost (the quadrics are weighted by the
        faces' doubled areas over their mean).
    max_rounds : int

    Returns
    -------
    Hierarchy
        The base has more than ``target`` vertices only when no collapse
        passed even the last relaxation level (the caller decides whether
        that is an error).
    """
    t, c = time.perf_counter(), time.process_time()
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    relax = DEFAULT_RELAX if relax is None else np.ascontiguousarray(relax, dtype=np.float64)
    parent, rround, order, round_ptr, ring_ptr, ring_idx, relax_used, base_faces = \
        decimate_kernel(V, F, int(target), relax, float(length_weight), int(max_rounds))
    return Hierarchy(n_vertices=len(V), parent=parent, removal_round=rround, order=order,
                     round_ptr=round_ptr, ring_ptr=ring_ptr, ring_idx=ring_idx,
                     relax=relax_used, base_vertices=np.nonzero(rround < 0)[0],
                     base_faces=base_faces, seconds=time.perf_counter() - t,
                     cpu_seconds=time.process_time() - c)


@_njit
def _level_faces_kernel(F, rround, parent, level):
    out = np.empty((F.shape[0], 3), dtype=np.int64)
    k = 0
    for f in range(F.shape[0]):
        r0 = F[f, 0]
        while rround[r0] >= 0 and rround[r0] < level:
            r0 = parent[r0]
        r1 = F[f, 1]
        while rround[r1] >= 0 and rround[r1] < level:
            r1 = parent[r1]
        r2 = F[f, 2]
        while rround[r2] >= 0 and rround[r2] < level:
            r2 = parent[r2]
        if r0 != r1 and r1 != r2 and r2 != r0:
            out[k, 0] = r0
            out[k, 1] = r1
            out[k, 2] = r2
            k += 1
    return out[:k]


def level_faces(hierarchy, F, levels):
    """Faces (input vertex ids) of several levels, in one sweep from fine to coarse.

    Each level's faces are those of the next finer one with every vertex
    removed in between replaced by its parent (a vertex removed in round r
    has a parent alive after r: one step), the ones that collapsed dropped;
    the same faces, in the same order, as from the input faces, but the
    sweep costs about the input's size once instead of once per level
    (537k vertices: 2.2 s for 28 levels).

    Parameters
    ----------
    hierarchy : Hierarchy
    F : (m, 3) int64
    levels : iterable of int

    Returns
    -------
    dict int -> (m_l, 3) int64
    """
    wanted = sorted(set(int(level) for level in levels))
    faces, at, out = np.ascontiguousarray(F, dtype=np.int64), 0, {}
    for level in wanted:
        if level != at:
            faces = _level_faces_kernel(faces, hierarchy.removal_round, hierarchy.parent, level)
            at = level
        out[level] = faces
    return out


def level_mesh(hierarchy, F, level, faces=None):
    """Vertices and faces of a level (0: the input, ``hierarchy.rounds``: the base).

    Parameters
    ----------
    hierarchy : Hierarchy
    F : (m, 3) int64
        The input faces the hierarchy was built from.
    level : int
    faces : (m_l, 3) int64, optional
        The level's faces in input ids, from :func:`level_faces`.

    Returns
    -------
    vertices : (n_l,) int64
        Input ids of the level's vertices (increasing).
    faces : (m_l, 3) int64
        The level's faces, indices into ``vertices``.
    """
    if faces is None:
        faces = level_faces(hierarchy, F, [level])[int(level)]
    present = (hierarchy.removal_round < 0) | (hierarchy.removal_round >= level)
    vertices = np.nonzero(present)[0]
    index = np.full(hierarchy.n_vertices, -1, dtype=np.int64)
    index[vertices] = np.arange(len(vertices))
    return vertices, index[faces]


def tetrahedron_embedding(faces):
    """Unit-sphere positions of a tetrahedron's 4 vertices with every face det > 0.

    Parameters
    ----------
    faces : (4, 3) int64
        Indices 0..3, consistently oriented.

    Returns
    -------
    (4, 3) float64

    Raises
    ------
    ValueError
        Not a consistently oriented tetrahedron on 0..3.
    """
    faces = np.asarray(faces)
    if faces.shape != (4, 3) or set(np.unique(faces).tolist()) != {0, 1, 2, 3}:
        raise ValueError("the base is not a tetrahedron on vertices 0..3")
    P = np.array([[1.0, 1.0, 1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0],
                  [-1.0, -1.0, 1.0]]) / math.sqrt(3.0)
    a, b, c = faces[0]
    if orient_sign(P[a], P[b], P[c]) < 0:
        P[[0, 1]] = P[[1, 0]]
    det = orient_det_float(P[faces[:, 0]], P[faces[:, 1]], P[faces[:, 2]])
    if not np.all(det > 0):
        raise ValueError("the base faces are not consistently oriented")
    return P
