"""Distortion measures and the bijectivity certificate of a spherical map.

The distortion measures are those of Section 8.1 of the paper (following
Hormann/Sheffer and Praun/Hoppe): every triangle of the mesh and of the sphere
map is flattened into its own plane, the 2x2 Jacobian ``J_t`` between the two
flattenings gives signed singular values ``s1 >= |s2|`` and

    D_area     = sum_t rho_t (s1 s2 + 1 / (s1 s2))
    D_angle    = sum_t rho_t (s1 / s2 + s2 / s1)
    D_rigidity = sum_t rho_t ((s1 - 1)^2 + (s2 - 1)^2)

with ``rho_t`` the share of the mesh area in triangle ``t``.  The mesh is
centred and scaled to a unit bounding box, and the sphere is either rescaled
to the mesh's total area ('area matched') or divided by the same bounding-box
size ('raw').  Every convention here (thresholds, sign of flipped faces,
filtering of non-finite terms) is chosen to agree with the independent checker
``sphere_eval.py`` that ships with the shared data.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from ..compiled import jit
from .faces import (DEGENERATE_REL, SOURCE_DEGENERATE_REL, circumradii, degenerate_faces,
                    doubled_areas, edge_frames, flipped_faces)

#: a face is 'collapsed' when its sphere area is under this fraction of its
#: mesh area (after area matching).
COLLAPSE_RATIO = 0.01
#: faces with |s2| / s1 under this get their singular values from LAPACK (see
#: :func:`per_face_singular_values`), the others in closed form
_CLOSED_FORM_MIN_RATIO = 1e-6


# --------------------------------------------------------------------------
# per-face geometry
# --------------------------------------------------------------------------
def _flat_edges(edge1, edge2, doubled_area, side=None):
    """Flatten triangles into their own plane: edge1 = (l1, 0), edge2 = (x2, y2).

    Parameters
    ----------
    edge1, edge2 : (m, 3) float64
    doubled_area : (m,) float64
    side : (m,) float64 or None
        +1 / -1 per face; -1 mirrors the flattened triangle (flipped faces).

    Returns
    -------
    l1, x2, y2 : (m,) float64 each
    """
    length1 = np.linalg.norm(edge1, axis=1)
    safe_length1 = np.maximum(length1, 1e-300)
    x2 = np.einsum("ij,ij->i", edge2, edge1) / safe_length1
    y2 = doubled_area / safe_length1
    if side is not None:
        y2 = y2 * side
    return length1, x2, y2


def map_degree(U, F):
    """Topological degree of the map onto the sphere.

    Parameters
    ----------
    U : (n, 3) float64
        Points are projected radially onto the unit sphere first.
    F : (m, 3) int64

    Returns
    -------
    float
        Sum of the signed solid angles of the faces / 4 pi (Van Oosterom and
        Strackee); 1 for a bijective, positively oriented map.
    """
    P = U / np.linalg.norm(U, axis=1)[:, None]
    a, b, c = P[F[:, 0]], P[F[:, 1]], P[F[:, 2]]
    numerator = np.einsum("ij,ij->i", a, np.cross(b, c))
    denominator = (1.0 + np.einsum("ij,ij->i", a, b) + np.einsum("ij,ij->i", b, c)
                   + np.einsum("ij,ij->i", c, a))
    return float(np.sum(2.0 * np.arctan2(numerator, denominator)) / (4.0 * np.pi))


# --------------------------------------------------------------------------
# distortion
# --------------------------------------------------------------------------
def per_face_singular_values(V, F, U):
    """Signed singular values of the per-face Jacobian from mesh to map.

    Both triangles are flattened into 2D with their first edge on the x axis;
    a flipped map face (``face_orientation < 0``) is mirrored so that its
    Jacobian has negative determinant and ``s2 < 0``.  No rescaling is done
    here: pass ``V`` and ``U`` in the units to compare.

    Parameters
    ----------
    V : (n, 3) float64
        Mesh vertices.
    F : (m, 3) int64
        Triangles.
    U : (n, 3) float64
        Sphere map vertices.

    Returns
    -------
    s1 : (m,) float64
        Largest singular value (NaN on degenerate mesh faces).
    s2 : (m,) float64
        Smallest singular value times ``sign(det J)`` (NaN on degenerate mesh faces).
    weights : (m,) float64
        Share of the total area of the non-degenerate mesh faces (0 on
        degenerate mesh faces; mesh faces with doubled area
        ``<= 1e-14 * max`` count as degenerate, like the checker).
    """
    return _face_singular_values(V, F, U)


def _map_frames(U, F):
    """The map's faces for :func:`_singular_values`: edges, doubled areas and orientations
    (+1 or -1), (m, 3), (m, 3), (m,), (m,) float64.  Scale ``U`` before, as the checker does:
    differences of a crushed face's corners scaled after differencing moved D_area by 1e-3."""
    f1, f2, normal, map_area2 = edge_frames(U, F)
    # (u1 - u0) x (u2 - u0) . (u0 + u1 + u2) = 3 det, as face_orientation
    side = np.sign(np.einsum("ij,ij->i", normal, U[F[:, 0]] + U[F[:, 1]] + U[F[:, 2]]))
    side[side == 0] = 1.0
    return f1, f2, map_area2, side


def _singular_values(mesh_frames, map_frames):
    """:func:`per_face_singular_values` from :func:`.faces.edge_frames` of the mesh and
    :func:`_map_frames` of the map."""
    e1, e2, _, mesh_area2 = mesh_frames
    f1, f2, map_area2, side = map_frames
    valid = mesh_area2 > SOURCE_DEGENERATE_REL * mesh_area2.max()
    flat = (*_flat_edges(e1[valid], e2[valid], mesh_area2[valid]),
            *_flat_edges(f1[valid], f2[valid], map_area2[valid], side[valid]))
    largest, smallest = _closed_form(*flat)
    thin = _nearly_collapsed(largest, smallest)
    if np.any(thin):
        largest[thin], smallest[thin] = _lapack_singular_values(*(x[thin] for x in flat))
    return _spread(largest, smallest, valid, mesh_area2)


def _closed_form(l1, x2, y2, m1, m2, n2):
    """Signed singular values (s1, s2) of J = [[m1, m2], [0, n2]] [[l1, x2], [0, y2]]^{-1}."""
    # J = [[a, b], [0, d]]: s1 = (|(a+d, b)| + |(a-d, b)|) / 2, |s2| = |det| / s1, no batched SVD
    a, d = m1 / l1, n2 / y2
    b = (m2 - a * x2) / y2
    largest = 0.5 * (np.hypot(a + d, b) + np.hypot(a - d, b))
    smallest = np.divide(a * d, largest, out=np.zeros_like(largest), where=largest > 0)
    return largest, smallest


def _nearly_collapsed(largest, smallest):
    """The faces whose singular values go through LAPACK (bool): their 1 / (s1 s2) terms dominate
    D_area and D_angle, and agree with the checker's only so."""
    return ~(np.abs(smallest) > _CLOSED_FORM_MIN_RATIO * largest)


def _lapack_singular_values(l1, x2, y2, m1, m2, n2):
    """:func:`_closed_form`'s (s1, s2) by LAPACK's SVD, as the checker computes them."""
    map_flat, mesh_flat = np.zeros((2, len(l1), 2, 2))
    map_flat[:, 0, 0], map_flat[:, 0, 1], map_flat[:, 1, 1] = m1, m2, n2
    mesh_flat[:, 0, 0], mesh_flat[:, 0, 1], mesh_flat[:, 1, 1] = l1, x2, y2
    J = np.einsum("nij,njk->nik", map_flat, np.linalg.inv(mesh_flat))
    singular = np.linalg.svd(J, compute_uv=False)
    return singular[:, 0], singular[:, 1] * np.sign(np.linalg.det(J))


def _spread(largest, smallest, valid, mesh_area2):
    """(s1, s2, weights) on all faces from the values on the ``valid`` ones (NaN, weight 0 elsewhere)."""
    s1 = np.full(len(valid), np.nan)
    s2 = np.full(len(valid), np.nan)
    s1[valid] = largest
    s2[valid] = smallest
    return s1, s2, _area_weights(valid, mesh_area2)


def _area_weights(valid, mesh_area2):
    weights = np.zeros(len(valid))
    weights[valid] = mesh_area2[valid] / mesh_area2[valid].sum()
    return weights


def _compiled_singular_values(compiled, V_unit, F, U, mesh_area2):
    """:func:`_singular_values` of ``V_unit`` and ``U`` (scaled as compared) in compiled passes
    (:mod:`..compiled.kernels_measures`), the nearly collapsed faces through LAPACK."""
    valid = mesh_area2 > SOURCE_DEGENERATE_REL * mesh_area2.max()
    s1, s2 = compiled.singular_values(V_unit, U, F, mesh_area2, valid)
    thin = np.flatnonzero(valid & _nearly_collapsed(s1, s2))
    if len(thin):
        e1, e2, _, area2 = edge_frames(V_unit, F[thin])
        f1, f2, map_area2, side = _map_frames(U, F[thin])
        s1[thin], s2[thin] = _lapack_singular_values(*_flat_edges(e1, e2, area2),
                                                     *_flat_edges(f1, f2, map_area2, side))
    return s1, s2, _area_weights(valid, mesh_area2)


def _face_singular_values(V_unit, F, U, mesh_area2=None):
    """(s1, s2, weights) of :func:`per_face_singular_values`, compiled for the meshes numba maps;
    ``mesh_area2`` the doubled areas of ``V_unit``'s faces when already measured."""
    compiled = jit.compiled_module("kernels_measures", len(F))
    if compiled is None:
        return _singular_values(edge_frames(V_unit, F), _map_frames(U, F))
    mesh_area2 = compiled.doubled_areas(V_unit, F) if mesh_area2 is None else mesh_area2
    return _compiled_singular_values(compiled, V_unit, F, U, mesh_area2)


def normalised_mesh(V):
    """Centre ``V`` at its vertex mean and scale to a unit bounding box.

    Returns
    -------
    V_unit : (n, 3) float64
    box_size : float
        The largest bounding-box side of the input.
    """
    centred = V - V.mean(axis=0)
    box_size = float((centred.max(axis=0) - centred.min(axis=0)).max())
    return centred / box_size, box_size


_DISTORTION_KEYS = ("D_area", "D_angle", "D_rigidity", "D_rigidity_worst", "collapse_share",
                    "area_ratio_min", "stretch_L2", "stretch_Linf")


def _distortion_from_singular_values(s1, s2, weights):
    """The measures of :func:`distortion_metrics` from the faces' (s1, s2, weights), (m,) each."""
    compiled = jit.compiled_module("kernels_measures", len(s1))
    if compiled is not None:
        area, angle, rigidity, collapsed, inverse_sq, worst, ratio_min, inverse_max = \
            compiled.distortion_sums(s1, s2, weights, COLLAPSE_RATIO)
        return _distortion_dict(area, angle, rigidity, worst, collapsed, ratio_min,
                                np.sqrt(inverse_sq), inverse_max)
    valid = weights > 0
    s1, s2, w = s1[valid], s2[valid], weights[valid]
    with np.errstate(divide="ignore", invalid="ignore"):
        area_term = s1 * s2 + 1.0 / (s1 * s2)
        angle_term = s1 / s2 + s2 / s1
    rigidity_term = (s1 - 1.0) ** 2 + (s2 - 1.0) ** 2
    finite = np.isfinite(area_term) & np.isfinite(angle_term)
    area_ratio = np.abs(s1 * s2)  # map area / mesh area of each face
    # stretch of the inverse map (sphere -> surface; Sander et al. 2001, Praun-Hoppe 2003):
    # its singular values are 1/s2 >= 1/s1, what an icosphere pulled back samples
    with np.errstate(divide="ignore"):
        inverse_sq = 0.5 * (1.0 / (s1 * s1) + 1.0 / (s2 * s2))
        inverse_max = 1.0 / np.minimum(np.abs(s1), np.abs(s2))
    return _distortion_dict(np.sum(w[finite] * area_term[finite]),
                            np.sum(w[finite] * angle_term[finite]), np.sum(w * rigidity_term),
                            rigidity_term.max(), np.sum(w[area_ratio < COLLAPSE_RATIO]),
                            area_ratio.min(), np.sqrt(np.sum(w * inverse_sq)), inverse_max.max())


def _distortion_dict(*values):
    """The measures' dict, in :data:`_DISTORTION_KEYS` order, of their values (floats)."""
    return {key: float(value) for key, value in zip(_DISTORTION_KEYS, values)}


def _matched_singular_values(V_unit, F, U):
    """(s1, s2, weights, scale) with ``U`` scaled to the area of the unit-box mesh ``V_unit``."""
    mesh_area2 = doubled_areas(V_unit, F)
    scale = float(np.sqrt(mesh_area2.sum() / doubled_areas(U, F).sum()))
    return (*_face_singular_values(V_unit, F, U * scale, mesh_area2), scale)


def distortion_metrics(V, F, U, *, area_matched=True):
    """Section 8.1 distortion of a sphere map, the checker's conventions.

    Parameters
    ----------
    V : (n, 3) float64
        Mesh vertices (any placement and scale).
    F : (m, 3) int64
        Triangles.
    U : (n, 3) float64
        Sphere map, centred at the origin.
    area_matched : bool
        True: ``U`` is rescaled so that its total area equals the mesh's
        (after the mesh is scaled to a unit bounding box).  False ('raw'):
        ``U`` is divided by the mesh's bounding-box size, like the mesh.

    Returns
    -------
    dict
        ``D_area``, ``D_angle``, ``D_rigidity``, ``D_rigidity_worst``,
        ``collapse_share`` (mesh-area share of faces whose map area is under
        1/100 of their mesh area), ``area_ratio_min``, ``stretch_L2`` and
        ``stretch_Linf`` (the inverse map's L2 and worst stretch, Sander et
        al.: 1 for an isometry, growing where the sphere undersamples the
        mesh) and ``radius`` (mean vertex radius of the rescaled ``U``).
    """
    V_unit, box_size = normalised_mesh(np.asarray(V, float))
    U = np.asarray(U, float)
    if area_matched:
        s1, s2, weights, scale = _matched_singular_values(V_unit, F, U)
    else:
        scale = 1.0 / box_size
        s1, s2, weights = _face_singular_values(V_unit, F, U / box_size)
    out = _distortion_from_singular_values(s1, s2, weights)
    out["radius"] = scale * float(np.linalg.norm(U, axis=1).mean())
    return out


def per_face_rigidity(V, F, U):
    """Rigidity distortion of every face, for colouring (area matched).

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    U : (n, 3) float64

    Returns
    -------
    (m,) float64
        ``(s1 - 1)^2 + (s2 - 1)^2`` with ``U`` rescaled to the mesh's area
        and the mesh in a unit bounding box; NaN on degenerate mesh faces.
    """
    V_unit, _ = normalised_mesh(np.asarray(V, float))
    U = np.asarray(U, float)
    s1, s2, _, _ = _matched_singular_values(V_unit, F, U)
    return (s1 - 1.0) ** 2 + (s2 - 1.0) ** 2


# --------------------------------------------------------------------------
# certificate
# --------------------------------------------------------------------------
@dataclass
class Certificate:
    """Outcome of :func:`certify`.

    Attributes
    ----------
    certified : bool
        The map is a bijection onto an origin-centred sphere (see certify).
    flipped : int
        Faces with ``det[u0, u1, u2] < 0``.
    degenerate : int
        Faces with doubled area ``<= 1e-12 * max``.
    degree : float
        Topological degree (1 for a bijection).
    radius : float
        Mean vertex radius.
    radius_rel_spread : float
        ``(max |u| - min |u|) / mean |u|``.
    reasons : list of str
        One sentence per failed condition, with the measured value.
    """

    certified: bool
    flipped: int
    degenerate: int
    degree: float
    radius: float
    radius_rel_spread: float
    reasons: list = field(default_factory=list)

    def as_dict(self):
        """Plain dict (JSON serialisable) of the fields."""
        return asdict(self)


def _sphere_fit_centre(U):
    """Least-squares centre of the sphere through the points ``U`` (n, 3)."""
    design = np.c_[2.0 * U, np.ones(len(U))]
    solution, *_ = np.linalg.lstsq(design, np.einsum("ij,ij->i", U, U), rcond=None)
    return solution[:3]


def _face_counts(U, F):
    """(flipped, degenerate, degree) of :func:`certify`, in one compiled pass where
    :mod:`.jit` compiles (:mod:`.kernels_faces`)."""
    compiled = jit.compiled_module("kernels_faces", len(F))
    if compiled is not None:
        flipped, _, degenerate, degree = compiled.face_tests(U, F, DEGENERATE_REL)
        return flipped, degenerate, degree
    with np.errstate(divide="ignore", invalid="ignore"):
        degree = map_degree(U, F)
    return int(np.sum(flipped_faces(U, F))), int(np.sum(degenerate_faces(U, F))), degree


def certify(U, F, *, radius_tol=1e-9):
    """Check that ``U`` is a bijective, positively oriented sphere map.

    Parameters
    ----------
    U : (n, 3) float64
        Sphere map.
    F : (m, 3) int64
        Triangles, outward oriented on the mesh.
    radius_tol : float
        Largest allowed ``max_i | |u_i| - r_mean | / r_mean``.

    Returns
    -------
    Certificate
        ``certified`` iff no flipped face, no degenerate face,
        ``|degree - 1| < 1e-6`` and all vertices lie on the sphere of the mean
        radius centred at the origin (within ``radius_tol``, relative).
    """
    U = np.asarray(U, float)
    reasons = []
    if not np.all(np.isfinite(U)):
        bad = int(np.sum(~np.all(np.isfinite(U), axis=1)))
        return Certificate(False, -1, -1, float("nan"), float("nan"), float("nan"),
                           [f"{bad} vertices have non-finite coordinates"])
    radii = np.linalg.norm(U, axis=1)
    radius = float(radii.mean())
    if radius <= 0:
        return Certificate(False, -1, -1, float("nan"), radius, float("nan"),
                           ["all vertices are at the origin"])
    spread = float((radii.max() - radii.min()) / radius)
    worst_deviation = float(np.abs(radii - radius).max() / radius)
    flipped, degenerate, degree = _face_counts(U, F)
    if flipped:
        reasons.append(f"{flipped} of {len(F)} faces are flipped (det[u0,u1,u2] < 0)")
    if degenerate:
        reasons.append(f"{degenerate} of {len(F)} faces are degenerate "
                       f"(doubled area <= {DEGENERATE_REL:g} x the largest)")
    if not (abs(degree - 1.0) < 1e-6):
        reasons.append(f"map degree is {degree:.9g}, not 1")
    if not (worst_deviation <= radius_tol):
        centre = _sphere_fit_centre(U)
        reasons.append(
            f"vertex radii deviate from the mean radius {radius:.9g} by up to "
            f"{worst_deviation:.3g} (relative), above {radius_tol:g}; best-fit sphere "
            f"centre is ({centre[0]:.3g}, {centre[1]:.3g}, {centre[2]:.3g})")
    return Certificate(not reasons, flipped, degenerate, float(degree), radius, spread, reasons)


def map_report(V, F, U, certificate=None):
    """Certificate fields, area-matched distortion and a 'raw' sub-dict.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    U : (n, 3) float64
    certificate : Certificate, optional
        ``certify(U, F)`` if already computed.

    Returns
    -------
    dict
        Keys of :class:`Certificate`, the area-matched keys of
        :func:`distortion_metrics` (``radius`` is the area-matched radius),
        ``radius_mean`` (radius of ``U`` as given) and ``raw`` (distortion with
        ``U`` scaled like the mesh).
    """
    report = (certify(U, F) if certificate is None else certificate).as_dict()
    report["radius_mean"] = report.pop("radius")
    V_unit, box_size = normalised_mesh(np.asarray(V, float))
    U = np.asarray(U, float)
    s1, s2, weights, scale = _matched_singular_values(V_unit, F, U)
    mean_radius = float(np.linalg.norm(U, axis=1).mean())
    report.update(_distortion_from_singular_values(s1, s2, weights), radius=scale * mean_radius)
    s1_used, s2_used = s1[weights > 0], np.abs(s2[weights > 0])
    if np.all((s2_used > _CLOSED_FORM_MIN_RATIO * s1_used) & (s1_used * s2_used > 1e-8)):
        # no nearly collapsed face: the raw singular values are these times one factor
        to_raw = 1.0 / (box_size * scale)
        report["raw"] = dict(_distortion_from_singular_values(to_raw * s1, to_raw * s2, weights),
                             radius=mean_radius / box_size)
    else:                   # their terms are rounding noise of the scaled map: measure it anew
        report["raw"] = distortion_metrics(V, F, U, area_matched=False)
    return report


def large_triangle_warnings(V, F, U, r0, share_limit=0.05, rigidity_limit=0.5):
    """A warning when much of the surface is in triangles too large for the sphere, and they
    did map with high distortion.

    A triangle whose circumradius exceeds r0 / 2 cannot lie flat on the
    sphere with little distortion (the paper's isometric placement needs
    circumradius <= r); such meshes (long flat triangles on CAD ends) often
    map with high distortion and should be remeshed first.  The warning is
    given only when those triangles' measured rigidity distortion is high
    (a cube's six faces, for one, map without any).

    Parameters
    ----------
    V : (n, 3) float64; F : (m, 3) int64; U : (n, 3) float64
        The mesh and its sphere map.
    r0 : float
        The sphere radius of the mesh's area, sqrt(area / 4 pi).
    share_limit, rigidity_limit : float
        The area share of large triangles, and their mean rigidity distortion, up to which
        nothing is said.

    Returns
    -------
    list of str
        The warning, or nothing.
    """
    radius, area = circumradii(V, F)
    large = radius > 0.5 * r0
    share = float(area[large].sum() / area.sum())
    if share <= share_limit:
        return []
    rigidity = np.nan_to_num(per_face_rigidity(V, F, U)[large], nan=0.0)
    mean = float(np.dot(area[large], rigidity) / area[large].sum())
    if mean <= rigidity_limit:
        return []
    return [f"{int(large.sum())} triangles ({100 * share:.0f}% of the area) have a circumradius "
            f"above half the sphere radius {r0:.4g}: they cannot lie flat on the sphere and map "
            f"with rigidity distortion {mean:.2f} on average; remesh the input finer for a better "
            "map"]
