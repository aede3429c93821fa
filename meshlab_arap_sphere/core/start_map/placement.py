"""Placing a re-inserted vertex inside the kernel of its ring on the sphere.

Undoing a round of the decimation (:mod:`.decimate`), each re-inserted vertex
sees a ring w_0 .. w_{d-1} already on the unit sphere; the face (p, w_i,
w_i+1) is positively oriented iff p . (w_i x w_i+1) > 0, so the valid
positions (the *kernel*) are an intersection of hemispheres.

* :func:`kernel_centres`: the spherical Chebyshev centre, the direction
  maximising the smallest margin min_i p . n_i (n_i the unit normal of the
  great circle through w_i, w_i+1): the direction of the minimum-norm point
  of the hull of the n_i (Wolfe's algorithm, relative coordinates).  That
  fixes it only to about eps / margin, so under a margin of 1e-6 a
  3-variable LP in the gnomonic plane at that centre refines it (kernels
  resolved down to about 1e-12).
* :func:`place_vertices`: each vertex goes to its mean value position (3D
  mean value weights applied to the ring on the sphere), pulled towards the
  centre until its margin is ``beta`` times the best; its star must pass
  :func:`.orient.star_ok` (exact orientation, the certificate's float
  formula, a degeneracy rule :data:`AREA_FACTOR` times the certificate's).
"""
import math

import numpy as np

from ..geometry.faces import DEGENERATE_REL
from ..compiled.blocks import run_split
from ..compiled.kernels import HAVE_NUMBA
from ..geometry.orient import star_ok

if HAVE_NUMBA:
    from numba import njit

    _njit = njit(cache=True, nogil=True)
else:  # pragma: no cover - exercised in a subprocess by the tests
    def _njit(fn):
        return fn

__all__ = ["AREA_FACTOR", "kernel_centres", "place_in_kernel", "place_vertices",
           "PLACED_KEPT", "PLACED_PULLED", "PLACED_CENTRE", "PLACEMENT_FAILED"]

#: a placed vertex's new faces need doubled areas above AREA_FACTOR x DEGENERATE_REL x the
#: coarser level's largest doubled area (the certificate: DEGENERATE_REL x the map's largest)
AREA_FACTOR = 100.0
#: placement status codes: mean value position kept, pulled towards the centre, the centre,
#: no valid position (empty kernel, or no candidate passed the checks)
PLACED_KEPT, PLACED_PULLED, PLACED_CENTRE, PLACEMENT_FAILED = range(4)
#: below this margin the minimum-norm direction is refined by the gnomonic LP ...
_REFINE_BELOW = 1e-6
#: ... on rings of at most this many vertices (the LP enumerates all triples)
_REFINE_MAX_DEGREE = 40


@_njit
def _affine_min_norm(P, S, ns, A, rhs, mu):
    """Affine minimum-norm point of P[S[:ns]] as weights mu[:ns]; False if S is dependent.

    Relative to the first point (x = p0 + sum_k mu_k (p_k - p0)): the Gram/KKT form
    loses accuracy like eps / |x|^2 in thin kernels, this form like eps / |x|.
    """
    nd = ns - 1
    b0 = S[0]
    for r in range(nd):
        for c in range(nd):
            acc = 0.0
            for q in range(3):
                acc += (P[S[r + 1], q] - P[b0, q]) * (P[S[c + 1], q] - P[b0, q])
            A[r, c] = acc
        acc = 0.0
        for q in range(3):
            acc -= (P[S[r + 1], q] - P[b0, q]) * P[b0, q]
        rhs[r] = acc
    for col in range(nd):                     # Gaussian elimination, partial pivoting
        piv = col
        for r in range(col + 1, nd):
            if abs(A[r, col]) > abs(A[piv, col]):
                piv = r
        if abs(A[piv, col]) <= 1e-14 * (abs(A[0, 0]) + 1e-300):
            return False
        if piv != col:
            for c in range(nd):
                A[col, c], A[piv, c] = A[piv, c], A[col, c]
            rhs[col], rhs[piv] = rhs[piv], rhs[col]
        for r in range(col + 1, nd):
            fac = A[r, col] / A[col, col]
            for c in range(col, nd):
                A[r, c] -= fac * A[col, c]
            rhs[r] -= fac * rhs[col]
    for r in range(nd - 1, -1, -1):
        acc = rhs[r]
        for c in range(r + 1, nd):
            acc -= A[r, c] * mu[c + 1]
        mu[r + 1] = acc / A[r, r]
    tot = 0.0
    for k in range(1, ns):
        tot += mu[k]
    mu[0] = 1.0 - tot
    return True


@_njit
def _wolfe_minor(P, S, lam, mu, ns, A, rhs):
    """Wolfe's minor cycles on the active set S[:ns] (weights lam); returns the new ns."""
    for _minor in range(10):
        if not _affine_min_norm(P, S, ns, A, rhs, mu):
            return ns - 1                     # affinely dependent: drop the newest point
        allpos = True
        for k in range(ns):
            if mu[k] <= 1e-14:
                allpos = False
        if allpos:
            for k in range(ns):
                lam[k] = mu[k]
            return ns
        theta = 1.0
        for k in range(ns):
            if mu[k] <= 1e-14:
                den = lam[k] - mu[k]
                if den > 0.0:
                    theta = min(theta, lam[k] / den)
        for k in range(ns):
            lam[k] = lam[k] + theta * (mu[k] - lam[k])
        w = 0
        for k in range(ns):
            if lam[k] > 1e-14:
                S[w] = S[k]
                lam[w] = lam[k]
                w += 1
        ns = w
        if ns == 0:
            return 0
        tot = 0.0
        for k in range(ns):
            tot += lam[k]
        for k in range(ns):
            lam[k] /= tot
    return ns


@_njit
def _combine(P, S, lam, ns, x):
    x[:] = 0.0
    for k in range(ns):
        for c in range(3):
            x[c] += lam[k] * P[S[k], c]


@_njit
def _min_norm_point(P, d, x):
    """Wolfe's algorithm: minimum-norm point of conv(P[:d]) (3D) into x; returns |x|.

    Returns -1 when the origin is (numerically) in the hull.
    """
    S = np.empty(5, dtype=np.int64)
    lam, mu, rhs, A = np.empty(5), np.empty(5), np.empty(5), np.empty((5, 5))
    scale, best, bestn = 0.0, 0, np.inf
    for i in range(d):
        nn = P[i, 0] ** 2 + P[i, 1] ** 2 + P[i, 2] ** 2
        scale = max(scale, nn)
        if nn < bestn:
            bestn = nn
            best = i
    S[0] = best
    lam[0] = 1.0
    ns = 1
    for _major in range(100):
        _combine(P, S, lam, ns, x)
        xx = x[0] * x[0] + x[1] * x[1] + x[2] * x[2]
        if xx <= 1e-28 * scale:
            return -1.0
        j = -1
        low = np.inf
        for i in range(d):
            val = P[i, 0] * x[0] + P[i, 1] * x[1] + P[i, 2] * x[2]
            if val < low:
                low = val
                j = i
        if xx - low <= 1e-12 * xx:
            break
        in_s = False
        for k in range(ns):
            if S[k] == j:
                in_s = True
        if in_s or ns == 4:
            break
        S[ns] = j
        lam[ns] = 0.0
        ns = _wolfe_minor(P, S, lam, mu, ns + 1, A, rhs)
        if ns == 0:
            return -1.0
    _combine(P, S, lam, ns, x)
    return math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])


@_njit
def _ring_normals(U, ring, d, N):
    """Unit normals of the ring's great circles into N[:d]; False if an edge is degenerate."""
    for i in range(d):
        a = ring[i]
        b = ring[(i + 1) % d]
        nx = U[a, 1] * U[b, 2] - U[a, 2] * U[b, 1]
        ny = U[a, 2] * U[b, 0] - U[a, 0] * U[b, 2]
        nz = U[a, 0] * U[b, 1] - U[a, 1] * U[b, 0]
        nn = math.sqrt(nx * nx + ny * ny + nz * nz)
        if nn <= 0.0:
            return False
        N[i, 0], N[i, 1], N[i, 2] = nx / nn, ny / nn, nz / nn
    return True


@_njit
def _margin(N, d, x, y, z):
    """Smallest normalised margin min_i n_i . p / |p| of the direction p = (x, y, z)."""
    nn = math.sqrt(x * x + y * y + z * z)
    low = np.inf
    for i in range(d):
        low = min(low, (N[i, 0] * x + N[i, 1] * y + N[i, 2] * z) / nn)
    return low


@_njit
def _tangent_frame(cx, cy, cz):
    """Orthonormal e1, e2 orthogonal to the unit vector c."""
    if abs(cx) < 0.6:
        ax, ay, az = 1.0, 0.0, 0.0
    elif abs(cy) < 0.6:
        ax, ay, az = 0.0, 1.0, 0.0
    else:
        ax, ay, az = 0.0, 0.0, 1.0
    e1x = ay * cz - az * cy
    e1y = az * cx - ax * cz
    e1z = ax * cy - ay * cx
    nn = math.sqrt(e1x * e1x + e1y * e1y + e1z * e1z)
    e1x, e1y, e1z = e1x / nn, e1y / nn, e1z / nn
    return e1x, e1y, e1z, cy * e1z - cz * e1y, cz * e1x - cx * e1z, cx * e1y - cy * e1x


@_njit
def _lp_best_vertex(A0, A1, B, L, d):
    """max t s.t. A0 x + A1 y + B >= t L over all vertices (triples); (t, x, y)."""
    best_t, bx, by = -np.inf, 0.0, 0.0
    for i in range(d):
        for j in range(i + 1, d):
            for k in range(j + 1, d):
                # rows [A0, A1, -L] (x, y, t) = -B, Cramer's rule
                m00, m01, m02, r0 = A0[i], A1[i], -L[i], -B[i]
                m10, m11, m12, r1 = A0[j], A1[j], -L[j], -B[j]
                m20, m21, m22, r2 = A0[k], A1[k], -L[k], -B[k]
                det = (m00 * (m11 * m22 - m12 * m21) - m01 * (m10 * m22 - m12 * m20)
                       + m02 * (m10 * m21 - m11 * m20))
                if abs(det) < 1e-12:
                    continue
                x = (r0 * (m11 * m22 - m12 * m21) - m01 * (r1 * m22 - m12 * r2)
                     + m02 * (r1 * m21 - m11 * r2)) / det
                y = (m00 * (r1 * m22 - m12 * r2) - r0 * (m10 * m22 - m12 * m20)
                     + m02 * (m10 * r2 - r1 * m20)) / det
                t = (m00 * (m11 * r2 - r1 * m21) - m01 * (m10 * r2 - r1 * m20)
                     + r0 * (m10 * m21 - m11 * m20)) / det
                if t <= best_t:
                    continue
                feasible = True
                for q in range(d):
                    if A0[q] * x + A1[q] * y + B[q] < t * L[q] - 1e-15 * (abs(t) * L[q] + 1e-300):
                        feasible = False
                        break
                if feasible:
                    best_t, bx, by = t, x, y
    return best_t, bx, by


@_njit
def _refine_centre(N, d, cx, cy, cz):
    """Chebyshev centre of the kernel in the gnomonic plane at the direction c.

    In the gnomonic plane at c (q = c + x e1 + y e2) the constraints n_i . q > 0
    are the half-planes A_i (x, y) + b_i > 0 with data of size 1, so the small LP
    max t s.t. A_i (x, y) + b_i >= t |A_i| (3 variables; optimum at a vertex)
    resolves kernels far thinner than the minimum-norm direction does.
    Returns the refined direction, or c when the LP found no vertex.
    """
    e1x, e1y, e1z, e2x, e2y, e2z = _tangent_frame(cx, cy, cz)
    A0 = np.empty(d)
    A1 = np.empty(d)
    B = np.empty(d)
    L = np.empty(d)
    for i in range(d):
        A0[i] = N[i, 0] * e1x + N[i, 1] * e1y + N[i, 2] * e1z
        A1[i] = N[i, 0] * e2x + N[i, 1] * e2y + N[i, 2] * e2z
        B[i] = N[i, 0] * cx + N[i, 1] * cy + N[i, 2] * cz
        L[i] = math.sqrt(A0[i] * A0[i] + A1[i] * A1[i])
    best_t, bx, by = _lp_best_vertex(A0, A1, B, L, d)
    if not best_t > 0.0:
        return cx, cy, cz
    px = cx + bx * e1x + by * e2x
    py = cy + bx * e1y + by * e2y
    pz = cz + bx * e1z + by * e2z
    nn = math.sqrt(px * px + py * py + pz * pz)
    return px / nn, py / nn, pz / nn


@_njit
def _centre(N, d, x):
    """(cx, cy, cz, margin) of the kernel of the great circles N[:d]; margin <= 0: empty."""
    mc = _min_norm_point(N, d, x)
    if mc <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    cx, cy, cz = x[0] / mc, x[1] / mc, x[2] / mc
    if mc < _REFINE_BELOW and d <= _REFINE_MAX_DEGREE:
        cx, cy, cz = _refine_centre(N, d, cx, cy, cz)
        mc = max(_margin(N, d, cx, cy, cz), 0.0)
    return cx, cy, cz, mc


@_njit
def _pulled(N, d, sx, sy, sz, cx, cy, cz, want):
    """Point of the chord from s to c nearest s with margin >= want (bisection), normalised.

    The margin is quasi-concave along the chord, so the accepted set is an
    interval containing the centre.  Returns (x, y, z, ok).
    """
    lo_t, hi_t = 0.0, 1.0
    for _bisection in range(40):
        t = 0.5 * (lo_t + hi_t)
        if _margin(N, d, (1 - t) * sx + t * cx, (1 - t) * sy + t * cy,
                   (1 - t) * sz + t * cz) >= want:
            hi_t = t
        else:
            lo_t = t
    qx = (1 - hi_t) * sx + hi_t * cx
    qy = (1 - hi_t) * sy + hi_t * cy
    qz = (1 - hi_t) * sz + hi_t * cz
    qn = math.sqrt(qx * qx + qy * qy + qz * qz)
    if qn > 0.0:
        return qx / qn, qy / qn, qz / qn, True
    return cx, cy, cz, False


@_njit
def _place_one(U, ring, d, N, x, sx, sy, sz, beta, area_tol):
    """Position in the kernel of ``ring`` (rows of U) near the desired direction s.

    Returns (px, py, pz, status, margin relative to the best); status as
    :data:`PLACED_KEPT` ... :data:`PLACEMENT_FAILED`.
    """
    if not _ring_normals(U, ring, d, N):
        return 0.0, 0.0, 0.0, PLACEMENT_FAILED, 0.0
    cx, cy, cz, mc = _centre(N, d, x)
    if mc <= 0.0:
        return 0.0, 0.0, 0.0, PLACEMENT_FAILED, 0.0
    nn = math.sqrt(sx * sx + sy * sy + sz * sz)
    px, py, pz = cx, cy, cz
    st = PLACED_CENTRE
    if nn > 0.0 and math.isfinite(nn):
        sx, sy, sz = sx / nn, sy / nn, sz / nn
        if _margin(N, d, sx, sy, sz) >= beta * mc:
            px, py, pz = sx, sy, sz
            st = PLACED_KEPT
        else:
            px, py, pz, ok = _pulled(N, d, sx, sy, sz, cx, cy, cz, beta * mc)
            st = PLACED_PULLED if ok else PLACED_CENTRE
    if not star_ok(U, ring, d, px, py, pz, area_tol):
        px, py, pz = cx, cy, cz
        st = PLACED_CENTRE
        if not star_ok(U, ring, d, px, py, pz, area_tol):
            return 0.0, 0.0, 0.0, PLACEMENT_FAILED, 0.0
    return px, py, pz, st, _margin(N, d, px, py, pz) / mc


@_njit
def _mean_value_direction(U, V, v, ring, d):
    """Sum of the ring's sphere positions with v's 3D mean value weights."""
    sx, sy, sz = 0.0, 0.0, 0.0
    for i in range(d):
        a = ring[(i + d - 1) % d]
        b = ring[i]
        c = ring[(i + 1) % d]
        bx, by, bz = V[b, 0] - V[v, 0], V[b, 1] - V[v, 1], V[b, 2] - V[v, 2]
        lb = math.sqrt(bx * bx + by * by + bz * bz)
        wsum = 0.0
        for o in (a, c):
            ox, oy, oz = V[o, 0] - V[v, 0], V[o, 1] - V[v, 1], V[o, 2] - V[v, 2]
            lo = math.sqrt(ox * ox + oy * oy + oz * oz)
            crx = by * oz - bz * oy
            cry = bz * ox - bx * oz
            crz = bx * oy - by * ox
            sn = math.sqrt(crx * crx + cry * cry + crz * crz)
            cs = bx * ox + by * oy + bz * oz
            wsum += sn / max(lb * lo + cs, 1e-12 * lb * lo)     # tan(angle / 2)
        w = wsum / max(lb, 1e-300)
        sx += w * U[b, 0]
        sy += w * U[b, 1]
        sz += w * U[b, 2]
    return sx, sy, sz


@_njit
def _place_kernel(U, V, order, lo, hi, ring_ptr, ring_idx, beta, area_tol, status, margins):
    """Place order[lo:hi] (rings ring_idx[ring_ptr[k]:ring_ptr[k + 1]]) into U."""
    maxd = 0
    for k in range(lo, hi):
        maxd = max(maxd, ring_ptr[k + 1] - ring_ptr[k])
    N = np.empty((maxd, 3))
    x = np.empty(3)
    for k in range(lo, hi):
        v = order[k]
        ring = ring_idx[ring_ptr[k]:ring_ptr[k + 1]]
        d = ring.shape[0]
        sx, sy, sz = _mean_value_direction(U, V, v, ring, d)
        px, py, pz, st, rel = _place_one(U, ring, d, N, x, sx, sy, sz, beta, area_tol)
        status[k - lo] = st
        if st != PLACEMENT_FAILED:
            U[v, 0] = px
            U[v, 1] = py
            U[v, 2] = pz
            margins[k - lo] = rel


def place_in_kernel(W, desired=None, *, beta=0.5, area_tol=0.0):
    """A point of the unit sphere inside the kernel of the ring ``W``.

    Parameters
    ----------
    W : (d, 3) float64
        Ring on the unit sphere, counter-clockwise (faces (p, w_i, w_i+1)
        must get det > 0).
    desired : (3,) float64, optional
        Preferred direction (default: the kernel's Chebyshev centre).
    beta : float in (0, 1)
        The desired point is pulled towards the centre until its margin is at
        least ``beta`` times the best.
    area_tol : float
        Every new face's doubled area must exceed this.

    Returns
    -------
    p : (3,) float64, or None (no valid position)
    status : int
        :data:`PLACED_KEPT` ... :data:`PLACEMENT_FAILED`.
    margin : float
        min_i det[p, w_i, w_i+1] / |w_i x w_i+1|, relative to the best.
    """
    W = np.ascontiguousarray(W, dtype=np.float64)
    d = len(W)
    sx, sy, sz = (0.0, 0.0, 0.0) if desired is None else (float(v) for v in desired)
    px, py, pz, st, rel = _place_one(W, np.arange(d), d, np.empty((d, 3)), np.empty(3),
                                     sx, sy, sz, float(beta), float(area_tol))
    if st == PLACEMENT_FAILED:
        return None, PLACEMENT_FAILED, 0.0
    return np.array([px, py, pz]), int(st), float(rel)


def kernel_centres(W_rings):
    """Spherical Chebyshev centres of rings given as a list of (d, 3) unit-vector arrays.

    Returns
    -------
    centres : (k, 3) float64
        The unit direction maximising min_i det[p, w_i, w_i+1] / |w_i x w_i+1|.
    margins : (k,) float64
        That margin (sine of the angular distance to the nearest edge's great
        circle); where the kernel is empty 0, and the centre NaN.
    """
    centres = np.full((len(W_rings), 3), np.nan)
    margins = np.zeros(len(W_rings))
    x = np.empty(3)
    for k, W in enumerate(W_rings):
        W = np.ascontiguousarray(W, dtype=np.float64)
        d = len(W)
        N = np.empty((d, 3))
        if not _ring_normals(W, np.arange(d), d, N):
            continue
        cx, cy, cz, mc = _centre(N, d, x)
        if mc > 0.0:
            centres[k] = cx, cy, cz
            margins[k] = _margin(N, d, cx, cy, cz)
    return centres, margins


def place_vertices(U, V, hierarchy, rnd, *, beta=0.5, area_ref=1.0):
    """Re-insert the vertices removed in round ``rnd`` of ``hierarchy``, in place.

    Parameters
    ----------
    U : (n, 3) float64
        Unit-sphere positions of level ``rnd + 1``'s vertices; the inserted rows are written.
    V : (n, 3) float64
        Input positions (for the mean value weights).
    hierarchy : :class:`.decimate.Hierarchy`; rnd : int
    beta : float in (0, 1)
        Smallest accepted margin, relative to the kernel's best.
    area_ref : float
        Largest doubled face area of the coarser level: a new face needs a
        doubled area above ``AREA_FACTOR * DEGENERATE_REL * area_ref``.

    Returns
    -------
    status : (k,) int64
        Per inserted vertex (``hierarchy.order`` of the round):
        :data:`PLACED_KEPT` ... :data:`PLACEMENT_FAILED` (U not changed there).
    margins : (k,) float64
        Margin of the placed vertex relative to the kernel's best.
    """
    lo, hi = int(hierarchy.round_ptr[rnd]), int(hierarchy.round_ptr[rnd + 1])
    status = np.zeros(hi - lo, dtype=np.int64)
    margins = np.zeros(hi - lo)
    area_tol = float(AREA_FACTOR * DEGENERATE_REL * area_ref)

    def place(block):
        _place_kernel(U, V, hierarchy.order, lo + block.start, lo + block.stop, hierarchy.ring_ptr,
                      hierarchy.ring_idx, float(beta), area_tol, status[block], margins[block])

    # a round's vertices are independent (no two adjacent, decimate.py): each reads only its
    # ring, of the coarser level, so blocks of them on the cores give one pass's bits
    run_split(place, hi - lo)
    return status, margins
