"""Face predicates of meshes and sphere maps, and their tolerances: the one place that says
when a face is flipped, degenerate or folded.

A sphere map is certified (:func:`~meshlab_arap_sphere.core.metrics.certify`)
when no face is flipped or degenerate by the tests here, which follow the
independent checker's conventions (``sphere_eval.py`` shipped with the shared
data).  The other predicates are stricter versions for stages that need a
margin before the final certificate.
"""
import numpy as np

from ..compiled import jit

#: a face of a sphere map is degenerate when its doubled area is at most this
#: fraction of the largest doubled area (the checker's threshold)
DEGENERATE_REL = 1e-12
#: mesh faces at most this fraction of the largest doubled area are ignored by
#: the distortion measures (the checker's threshold)
SOURCE_DEGENERATE_REL = 1e-14
#: an input mesh face has zero area when its area is at most this fraction of
#: the mean face area (validation refuses such meshes)
MESH_DEGENERATE_REL = 1e-14
#: the polish keeps every doubled area above this many times the degenerate
#: threshold, so its maps pass the certificate with a margin
POLISH_AREA_MARGIN = 10.0
#: corners on one great circle: det[u0, u1, u2] at most this fraction of the
#: product of the edge lengths (a flat chord triangle; the solver's rounding
#: can see it flipped)
GREAT_CIRCLE_REL = 1e-6


def edge_frames(P, F):
    """Edge vectors, unnormalised normals and doubled areas of the faces.

    Parameters
    ----------
    P : (n, 3) float64
        Vertex positions.
    F : (m, 3) int64
        Triangles.

    Returns
    -------
    edge1, edge2 : (m, 3) float64
        ``p1 - p0`` and ``p2 - p0``.
    normal : (m, 3) float64
        ``edge1 x edge2`` (length = doubled area).
    doubled_area : (m,) float64
    """
    p0 = P[F[:, 0]]
    edge1 = P[F[:, 1]] - p0
    edge2 = P[F[:, 2]] - p0
    normal = np.cross(edge1, edge2)
    return edge1, edge2, normal, np.linalg.norm(normal, axis=1)


def doubled_areas(P, F):
    """Doubled face areas ``|(p1 - p0) x (p2 - p0)|``, (m,) float64 (the same bits compiled, for
    the meshes :mod:`.jit` compiles for)."""
    compiled = jit.compiled_module("kernels_measures", len(F))
    if compiled is None:
        return edge_frames(P, F)[3]
    return compiled.doubled_areas(P, F)


def circumradii(P, F):
    """Circumradius ``|e0| |e1| |e2| / (4 area)`` and area of every face of ``P`` (n, 3) on
    ``F`` (m, 3); (m,) float64 each (compiled for the meshes :mod:`.jit` compiles for)."""
    compiled = jit.compiled_module("kernels_measures", len(F))
    if compiled is not None:
        return compiled.circumradii(P, F)
    a, b, c = P[F[:, 0]], P[F[:, 1]], P[F[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    lengths = (np.linalg.norm(b - a, axis=1) * np.linalg.norm(c - b, axis=1)
               * np.linalg.norm(a - c, axis=1))
    return lengths / (4.0 * area), area


def face_orientation(U, F):
    """Signed orientation of every face of a map centred at the origin.

    Parameters
    ----------
    U : (n, 3) float64
        Sphere map (vertices on a sphere centred at the origin).
    F : (m, 3) int64
        Triangles, outward oriented on the mesh.

    Returns
    -------
    (m,) float64
        ``det[u0, u1, u2]``, computed as ``normal . centroid * 3`` like the
        checker; > 0 where the face keeps its orientation.
    """
    _, _, normal, _ = edge_frames(U, F)
    centroid_sum = U[F[:, 0]] + U[F[:, 1]] + U[F[:, 2]]
    # (u1-u0)x(u2-u0) . (u0+u1+u2) = 3 det[u0,u1,u2]; dividing by 3 gives det.
    return np.einsum("ij,ij->i", normal, centroid_sum) / 3.0


def flipped_faces(U, F):
    """(m,) bool: faces whose orientation is reversed, ``face_orientation(U, F) < 0``."""
    return face_orientation(U, F) < 0


def flipped_count(U, F):
    """Number of :func:`flipped_faces` (compiled for the meshes :mod:`.jit` compiles for), int."""
    compiled = jit.compiled_module("kernels_faces", len(F))
    if compiled is None:
        return int(np.sum(flipped_faces(U, F)))
    return compiled.face_tests(U, F, DEGENERATE_REL, with_degree=False)[0]


def degenerate_faces(U, F):
    """(m,) bool: doubled area ``<= DEGENERATE_REL x`` the largest (the checker's test)."""
    doubled = doubled_areas(U, F)
    largest = max(float(doubled.max()) if len(doubled) else 0.0, 1e-300)
    return doubled <= DEGENERATE_REL * largest


def bad_faces(U, F):
    """(m,) bool: faces a certified map may not have (not positively oriented, or degenerate)."""
    return (face_orientation(U, F) <= 0) | degenerate_faces(U, F)


def has_bad_faces(U, F):
    """Whether some face is one of :func:`bad_faces`, bool (one compiled pass for the meshes
    :mod:`.jit` compiles for: a certified map's check costs the mask's 2-3 passes otherwise)."""
    compiled = jit.compiled_module("kernels_faces", len(F))
    if compiled is None:
        return bool(bad_faces(U, F).any())
    _, not_positive, degenerate, _ = compiled.face_tests(U, F, DEGENERATE_REL, with_degree=False)
    return not_positive + degenerate > 0


def folded_faces(U, F):
    """(m,) bool: :func:`bad_faces`, or corners on one great circle.

    The great-circle test (det[u0, u1, u2] <= ``GREAT_CIRCLE_REL`` x the
    product of the edge lengths, det computed as the solver's Jacobian
    determinant does) catches flat chord triangles that the solver's rounding
    can see flipped: a map handed to the solver as a start must pass it.
    """
    a, b, c = U[F[:, 0]], U[F[:, 1]], U[F[:, 2]]
    det = np.einsum("ij,ij->i", a, np.cross(b, c))
    edges = (np.linalg.norm(b - a, axis=1) * np.linalg.norm(c - b, axis=1)
             * np.linalg.norm(a - c, axis=1))
    return (det <= GREAT_CIRCLE_REL * edges) | bad_faces(U, F)


def defect_counts(U, F):
    """(flipped, degenerate, non-finite vertices) of a candidate map; (-1, -1, k) if not finite."""
    if not np.all(np.isfinite(U)):
        return -1, -1, int(np.sum(~np.all(np.isfinite(U), axis=1)))
    return int(np.sum(flipped_faces(U, F))), int(np.sum(degenerate_faces(U, F))), 0


def mesh_degenerate_faces(areas):
    """(m,) bool: input mesh faces of zero area, ``areas <= MESH_DEGENERATE_REL x`` the mean."""
    return areas <= MESH_DEGENERATE_REL * areas.mean()
