"""The per-face measures of a mesh and of its sphere map in compiled passes, for the meshes numba
maps: doubled areas, the polish's reference triangles, the signed volume, circumradii, the
smallest corner angles, the Jacobians' singular values and the distortion sums.

In numpy each measure is a chain of (m, 3) temporaries: the validation's areas
and volume, the frame's area weights, the certificate's distortion measures
and the large-triangle warning took 9 s of a 2.15M-vertex run's last 10 s
(docs/results.md, "The measures in compiled passes").  Here each is one pass
over the faces, a block of faces at a time on the cores (:mod:`.blocks`).  The
formulas are those of :mod:`..geometry.faces`, :mod:`..geometry.topology` and
:mod:`..geometry.metrics`, operation for operation: the per-face outputs are
numpy's bits, the sums over faces agree to rounding (added in another order).
Only used when numba is installed.
"""
import math

import numpy as np

from .blocks import run_blocks, run_split
from .kernels import HAVE_NUMBA

if HAVE_NUMBA:
    from numba import njit

    @njit(cache=True, inline="always")
    def _edges(P, i, j, k):
        """p_j - p_i and p_k - p_i, six floats."""
        return (P[j, 0] - P[i, 0], P[j, 1] - P[i, 1], P[j, 2] - P[i, 2],
                P[k, 0] - P[i, 0], P[k, 1] - P[i, 1], P[k, 2] - P[i, 2])

    @njit(cache=True, inline="always")
    def _cross(ax, ay, az, bx, by, bz):
        """a x b, np.cross's components."""
        return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx

    @njit(cache=True, inline="always")
    def _norm(x, y, z):
        """np.linalg.norm's: the squares summed x, y, z."""
        return math.sqrt(x * x + y * y + z * z)

    @njit(cache=True, nogil=True, error_model="numpy")
    def _doubled_areas_numba(P, F, out):
        for t in range(F.shape[0]):
            ax, ay, az, bx, by, bz = _edges(P, F[t, 0], F[t, 1], F[t, 2])
            nx, ny, nz = _cross(ax, ay, az, bx, by, bz)
            out[t] = _norm(nx, ny, nz)

    @njit(cache=True, nogil=True, error_model="numpy")
    def _flat_references_numba(P, F, doubled, length1, dot21):
        # numpy's order: its einsum's 3-column dot product sums (x, z) first, then y
        for t in range(F.shape[0]):
            ax, ay, az, bx, by, bz = _edges(P, F[t, 0], F[t, 1], F[t, 2])
            nx, ny, nz = _cross(ax, ay, az, bx, by, bz)
            doubled[t] = _norm(nx, ny, nz)
            length1[t] = _norm(ax, ay, az)
            dot21[t] = (bx * ax + bz * az) + by * ay

    @njit(cache=True, nogil=True, error_model="numpy")
    def _volume_numba(P, F, c0, c1, c2):
        total = 0.0
        for t in range(F.shape[0]):
            i, j, k = F[t, 0], F[t, 1], F[t, 2]
            ax, ay, az = P[i, 0] - c0, P[i, 1] - c1, P[i, 2] - c2
            bx, by, bz = P[j, 0] - c0, P[j, 1] - c1, P[j, 2] - c2
            qx, qy, qz = P[k, 0] - c0, P[k, 1] - c1, P[k, 2] - c2
            total += (ax * (by * qz - bz * qy) + ay * (bz * qx - bx * qz)
                      + az * (bx * qy - by * qx))
        return total

    @njit(cache=True, nogil=True, error_model="numpy")
    def _circumradii_numba(P, F, radius, area):
        for t in range(F.shape[0]):
            i, j, k = F[t, 0], F[t, 1], F[t, 2]
            ax, ay, az, bx, by, bz = _edges(P, i, j, k)
            nx, ny, nz = _cross(ax, ay, az, bx, by, bz)
            area[t] = 0.5 * _norm(nx, ny, nz)
            lengths = (_norm(ax, ay, az)
                       * _norm(P[k, 0] - P[j, 0], P[k, 1] - P[j, 1], P[k, 2] - P[j, 2])
                       * _norm(bx, by, bz))
            radius[t] = lengths / (4.0 * area[t])

    @njit(cache=True, nogil=True, error_model="numpy")
    def _smallest_corner_numba(X, F, out):
        # relax._corner_angles: corner k between edge k (to the next corner) and minus edge k - 1
        e = np.empty((3, 3))
        lengths = np.empty(3)
        for t in range(F.shape[0]):
            for k in range(3):
                a, b = F[t, k], F[t, (k + 1) % 3]
                for c in range(3):
                    e[k, c] = X[b, c] - X[a, c]
                lengths[k] = math.sqrt(e[k, 0] * e[k, 0] + e[k, 1] * e[k, 1] + e[k, 2] * e[k, 2])
            smallest = np.inf
            for k in range(3):
                p = (k + 2) % 3
                cosine = -(e[k, 0] * e[p, 0] + e[k, 1] * e[p, 1] + e[k, 2] * e[p, 2]) / max(
                    lengths[k] * lengths[p], 1e-300)
                smallest = min(smallest, math.acos(min(max(cosine, -1.0), 1.0)))
            out[t] = smallest

    @njit(cache=True, nogil=True, error_model="numpy")
    def _singular_values_numba(V, U, F, mesh_area2, valid, s1, s2):
        # metrics._singular_values: both triangles flattened with their first edge on x
        # (metrics._flat_edges), J = [[a, b], [0, d]] in closed form
        for t in range(F.shape[0]):
            if not valid[t]:
                s1[t] = s2[t] = np.nan
                continue
            i, j, k = F[t, 0], F[t, 1], F[t, 2]
            e1x, e1y, e1z, e2x, e2y, e2z = _edges(V, i, j, k)
            l1 = _norm(e1x, e1y, e1z)
            safe_l1 = max(l1, 1e-300)
            x2 = (e2x * e1x + e2y * e1y + e2z * e1z) / safe_l1
            y2 = mesh_area2[t] / safe_l1
            f1x, f1y, f1z, f2x, f2y, f2z = _edges(U, i, j, k)
            nx, ny, nz = _cross(f1x, f1y, f1z, f2x, f2y, f2z)
            orientation = (nx * (U[i, 0] + U[j, 0] + U[k, 0]) + ny * (U[i, 1] + U[j, 1] + U[k, 1])
                           + nz * (U[i, 2] + U[j, 2] + U[k, 2]))
            side = -1.0 if orientation < 0.0 else (1.0 if orientation >= 0.0 else np.nan)
            m1 = _norm(f1x, f1y, f1z)
            safe_m1 = max(m1, 1e-300)
            m2 = (f2x * f1x + f2y * f1y + f2z * f1z) / safe_m1
            n2 = _norm(nx, ny, nz) / safe_m1 * side
            a, d = m1 / l1, n2 / y2
            b = (m2 - a * x2) / y2
            largest = 0.5 * (math.hypot(a + d, b) + math.hypot(a - d, b))
            s1[t] = largest
            s2[t] = a * d / largest if largest > 0.0 else 0.0

    @njit(cache=True, nogil=True, error_model="numpy")
    def _distortion_sums_numba(s1, s2, w, collapse_ratio):
        # metrics._distortion_from_singular_values over the faces of weight > 0
        area = angle = rigidity = collapsed = inverse = 0.0
        worst_rigidity, ratio_min, inverse_max = -np.inf, np.inf, -np.inf
        unordered = False                  # a NaN among the maxima: numpy's max is NaN
        for t in range(s1.shape[0]):
            if not w[t] > 0.0:
                continue
            p, q = s1[t], s2[t]
            area_term = p * q + 1.0 / (p * q)
            angle_term = p / q + q / p
            if math.isfinite(area_term) and math.isfinite(angle_term):
                area += w[t] * area_term
                angle += w[t] * angle_term
            rigidity_term = (p - 1.0) ** 2 + (q - 1.0) ** 2
            rigidity += w[t] * rigidity_term
            ratio = abs(p * q)
            if ratio < collapse_ratio:
                collapsed += w[t]
            inverse += w[t] * (0.5 * (1.0 / (p * p) + 1.0 / (q * q)))
            stretch = 1.0 / min(abs(p), abs(q))
            unordered |= math.isnan(rigidity_term) or math.isnan(ratio) or math.isnan(stretch)
            worst_rigidity = max(worst_rigidity, rigidity_term)
            ratio_min = min(ratio_min, ratio)
            inverse_max = max(inverse_max, stretch)
        if unordered:
            worst_rigidity = ratio_min = inverse_max = np.nan
        return area, angle, rigidity, collapsed, inverse, worst_rigidity, ratio_min, inverse_max


def _faces(F):
    return np.ascontiguousarray(F, dtype=np.int64)


def _points(P):
    return np.ascontiguousarray(P, dtype=np.float64)


def doubled_areas(P, F):
    """``|(p1 - p0) x (p2 - p0)|`` of the faces ``F`` (m, 3) of ``P`` (n, 3), (m,) float64:
    :func:`..geometry.faces.doubled_areas`' bits."""
    P, F = _points(P), _faces(F)
    out = np.empty(len(F))
    run_split(lambda b: _doubled_areas_numba(P, F[b], out[b]), len(F))
    return out


def flat_references(P, F):
    """(doubled area, |p1 - p0|, (p2 - p0) . (p1 - p0)) of every face of ``P`` (n, 3) on ``F``
    (m, 3), (m,) float64 each: the polish's reference triangles (:class:`..solve.polish.
    PolishObjective`), numpy's bits."""
    P, F = _points(P), _faces(F)
    doubled, length1, dot21 = np.empty(len(F)), np.empty(len(F)), np.empty(len(F))
    run_split(lambda b: _flat_references_numba(P, F[b], doubled[b], length1[b], dot21[b]),
               len(F))
    return doubled, length1, dot21


def signed_volume_sum(P, F, centre):
    """``sum_t det(p0 - c, p1 - c, p2 - c)`` over the faces (six times the signed volume), float;
    :func:`..geometry.topology.signed_volume`'s terms, added block by block in face order."""
    P, F = _points(P), _faces(F)
    c0, c1, c2 = (float(x) for x in centre)
    parts = run_blocks(lambda b: _volume_numba(P, F[b], c0, c1, c2), len(F))
    return float(sum(parts))


def circumradii(P, F):
    """(circumradius, area) of every face, (m,) float64 each: ``|e0| |e1| |e2| / (4 area)``."""
    P, F = _points(P), _faces(F)
    radius, area = np.empty(len(F)), np.empty(len(F))
    run_split(lambda b: _circumradii_numba(P, F[b], radius[b], area[b]), len(F))
    return radius, area


def smallest_corner_angles(X, F):
    """The smallest corner angle of every face of ``X`` (n, 3) on ``F`` (m, 3), radians, (m,)."""
    X, F = _points(X), _faces(F)
    out = np.empty(len(F))
    run_split(lambda b: _smallest_corner_numba(X, F[b], out[b]), len(F))
    return out


def singular_values(V, U, F, mesh_area2, valid):
    """Closed-form signed singular values (s1, s2) of every face's Jacobian from ``V`` to ``U``.

    V, U : (n, 3) float64 (scaled as the measures compare them); F : (m, 3) int64;
    mesh_area2 : (m,) float64, the doubled areas of ``V``'s faces; valid : (m,) bool, the
    faces to measure (the others get NaN).  Nearly collapsed faces are left to the caller
    (:func:`..geometry.metrics._singular_values` sends them through LAPACK).
    """
    V, U, F = _points(V), _points(U), _faces(F)
    mesh_area2 = np.ascontiguousarray(mesh_area2, dtype=np.float64)
    valid = np.ascontiguousarray(valid, dtype=np.bool_)
    s1, s2 = np.empty(len(F)), np.empty(len(F))
    run_split(lambda b: _singular_values_numba(V, U, F[b], mesh_area2[b], valid[b], s1[b], s2[b]),
               len(F))
    return s1, s2


def distortion_sums(s1, s2, weights, collapse_ratio):
    """The sums and extremes of :func:`..geometry.metrics._distortion_from_singular_values`, in
    one serial pass: (area, angle, rigidity, collapsed share, inverse squared stretch, worst
    rigidity, smallest area ratio, largest inverse stretch), floats."""
    return _distortion_sums_numba(np.ascontiguousarray(s1, dtype=np.float64),
                                  np.ascontiguousarray(s2, dtype=np.float64),
                                  np.ascontiguousarray(weights, dtype=np.float64),
                                  float(collapse_ratio))
