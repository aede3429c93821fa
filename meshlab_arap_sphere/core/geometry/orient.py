"""Exact orientation sign of three vectors: the sign of det[a, b, c] = a . (b x c).

The progressive start (:mod:`.progressive`) inserts vertices into the kernel
of their ring on the sphere; a face (p, w_i, w_i+1) is positively oriented iff
det[p, w_i, w_i+1] > 0, and in thin kernels that determinant is far below
float64's rounding of it.  :func:`orient_sign` gets the sign right for every
float64 input:

1. a float filter: the computed a . (b x c) differs from the exact value by
   at most 5 eps P + O(eps^2) (P the permanent, the same sum with absolute
   values) plus what underflow loses, so outside +-(8 eps P + 2^-1000
   (1 + |a|_1)) its sign is the exact sign;
2. inside, the six triple products are expanded exactly (Dekker/Veltkamp
   two-products, 4 doubles each) and summed exactly (Shewchuk's msum, the
   algorithm of ``math.fsum``): the sign of the most significant partial is
   the exact sign;
3. coordinates so small or so large that a triple product or its rounding
   error could underflow or overflow (a nonzero |x| outside
   [2^-200, 2^200]) go to rational arithmetic (:mod:`fractions`).

The compiled :func:`orient_filtered` (which returns 2 for case 3) and
:func:`star_ok` (which counts a 2 as "not positively oriented": a
conservative refusal) are called from the placement kernels of
:mod:`.placement`.
"""
import math
from fractions import Fraction

import numpy as np

from ..compiled.kernels import HAVE_NUMBA

if HAVE_NUMBA:
    from numba import njit

    _njit = njit(cache=True, nogil=True)
else:  # pragma: no cover - exercised in a subprocess by the tests
    def _njit(fn):
        return fn

__all__ = ["orient_sign", "orient_det_float"]

_EPS = 2.0 ** -53
#: |det_float - det| <= 5 eps P + O(eps^2): outside 8 eps P the float sign is exact
_ORIENT_BOUND = 8.0 * _EPS
_SPLITTER = 134217729.0             # 2^27 + 1 (Veltkamp split)
#: nonzero coordinates outside [_TINY, _HUGE] go to rational arithmetic (no triple
#: product or two-product term can underflow or overflow inside: every partial is a
#: multiple of 2^-759, far above the subnormals)
_TINY = 2.0 ** -200
_HUGE = 2.0 ** 200
#: the filter's bound gets _UNDERFLOW x (1 + |a0| + |a1| + |a2|): an operation loses at most
#: 2^-1075 to underflow (absolute), and the errors of b x c are multiplied by a
_UNDERFLOW = 2.0 ** -1000


@_njit
def _two_prod(a, b):
    """(p, e) with p = fl(a b) and p + e = a b exactly."""
    p = a * b
    t = _SPLITTER * a
    ahi = t - (t - a)
    alo = a - ahi
    t = _SPLITTER * b
    bhi = t - (t - b)
    blo = b - bhi
    err = alo * blo - (((p - ahi * bhi) - alo * bhi) - ahi * blo)
    return p, err


@_njit
def _exact_sum_sign(terms, k):
    """Sign of the exact sum of terms[:k] (Shewchuk's msum, as math.fsum)."""
    partials = np.empty(k + 1)
    npart = 0
    for t in range(k):
        x = terms[t]
        i = 0
        for j in range(npart):
            y = partials[j]
            if abs(x) < abs(y):
                x, y = y, x
            hi = x + y
            lo = y - (hi - x)
            if lo != 0.0:
                partials[i] = lo
                i += 1
            x = hi
        partials[i] = x
        npart = i + 1
    for j in range(npart - 1, -1, -1):
        if partials[j] > 0.0:
            return 1
        if partials[j] < 0.0:
            return -1
    return 0


@_njit
def _triple(a, b, c, sign, terms, k):
    """Append the exact expansion (4 doubles) of sign * a * b * c to terms at k."""
    p, e = _two_prod(a, b)
    p1, e1 = _two_prod(p, c)
    p2, e2 = _two_prod(e, c)
    terms[k] = sign * p1
    terms[k + 1] = sign * e1
    terms[k + 2] = sign * p2
    terms[k + 3] = sign * e2
    return k + 4


@_njit
def _orient_exact(a0, a1, a2, b0, b1, b2, c0, c1, c2):
    """Exact sign of det[a, b, c] (coordinates in the safe range, see the module)."""
    terms = np.empty(24)
    k = 0
    k = _triple(a0, b1, c2, 1.0, terms, k)
    k = _triple(a0, b2, c1, -1.0, terms, k)
    k = _triple(a1, b2, c0, 1.0, terms, k)
    k = _triple(a1, b0, c2, -1.0, terms, k)
    k = _triple(a2, b0, c1, 1.0, terms, k)
    k = _triple(a2, b1, c0, -1.0, terms, k)
    return _exact_sum_sign(terms, k)


@_njit
def _out_of_range(x):
    ax = abs(x)
    return x != 0.0 and (ax < _TINY or ax > _HUGE or not ax < math.inf)


@_njit
def orient_filtered(a0, a1, a2, b0, b1, b2, c0, c1, c2):
    """Exact sign of det[a, b, c]; 2 when it needs rational arithmetic (extreme values)."""
    t0 = b1 * c2 - b2 * c1
    t1 = b2 * c0 - b0 * c2
    t2 = b0 * c1 - b1 * c0
    det = a0 * t0 + a1 * t1 + a2 * t2
    perm = (abs(a0) * (abs(b1 * c2) + abs(b2 * c1)) + abs(a1) * (abs(b2 * c0) + abs(b0 * c2))
            + abs(a2) * (abs(b0 * c1) + abs(b1 * c0)))
    # (an inf or NaN anywhere: no decision here)
    bound = _ORIENT_BOUND * perm + _UNDERFLOW * (1.0 + abs(a0) + abs(a1) + abs(a2))
    if det > bound:
        return 1
    if det < -bound:
        return -1
    if (_out_of_range(a0) or _out_of_range(a1) or _out_of_range(a2) or _out_of_range(b0)
            or _out_of_range(b1) or _out_of_range(b2) or _out_of_range(c0)
            or _out_of_range(c1) or _out_of_range(c2)):
        return 2
    return _orient_exact(a0, a1, a2, b0, b1, b2, c0, c1, c2)


@_njit
def _orient_many(A, B, C, out):
    for i in range(A.shape[0]):
        out[i] = orient_filtered(A[i, 0], A[i, 1], A[i, 2], B[i, 0], B[i, 1], B[i, 2],
                                 C[i, 0], C[i, 1], C[i, 2])


@_njit
def star_ok(U, ring, d, px, py, pz, area_tol):
    """Whether every face (p, ring[i], ring[i+1]) of a star passes the certificate with margin.

    Exactly positively oriented (:func:`orient_filtered` == 1), positive by
    the certificate's float formula (:func:`.faces.face_orientation`, corners
    in the order (p, ring[i], ring[i+1])) and doubled area above
    ``area_tol``.  Used by the kernels of :mod:`.placement`.
    """
    for i in range(d):
        a = ring[i]
        b = ring[(i + 1) % d]
        s = orient_filtered(px, py, pz, U[a, 0], U[a, 1], U[a, 2], U[b, 0], U[b, 1], U[b, 2])
        if s != 1:
            return False
        # (b - a) x (c - a) . (a + b + c) > 0 and doubled area > area_tol, as faces.bad_faces
        e1x, e1y, e1z = U[a, 0] - px, U[a, 1] - py, U[a, 2] - pz
        e2x, e2y, e2z = U[b, 0] - px, U[b, 1] - py, U[b, 2] - pz
        nx = e1y * e2z - e1z * e2y
        ny = e1z * e2x - e1x * e2z
        nz = e1x * e2y - e1y * e2x
        if nx * (px + U[a, 0] + U[b, 0]) + ny * (py + U[a, 1] + U[b, 1]) \
                + nz * (pz + U[a, 2] + U[b, 2]) <= 0.0:
            return False
        if math.sqrt(nx * nx + ny * ny + nz * nz) <= area_tol:
            return False
    return True


def _orient_rational(a, b, c):
    """Sign of det[a, b, c] in rational arithmetic (finite float64 inputs)."""
    a, b, c = ([Fraction(float(x)) for x in v] for v in (a, b, c))
    det = (a[0] * (b[1] * c[2] - b[2] * c[1]) + a[1] * (b[2] * c[0] - b[0] * c[2])
           + a[2] * (b[0] * c[1] - b[1] * c[0]))
    return (det > 0) - (det < 0)


def orient_det_float(a, b, c):
    """Plain float64 det[a, b, c] = a . (b x c), (k,) float64 over rows (for comparison)."""
    a, b, c = (np.atleast_2d(np.asarray(x, dtype=np.float64)) for x in (a, b, c))
    return np.einsum("ij,ij->i", a, np.cross(b, c))


def orient_sign(a, b, c):
    """Exact sign of det[a, b, c] for float64 3-vectors (or (k, 3) arrays of them).

    See the module docstring for the method (float filter, exact expansion,
    rational arithmetic for extreme magnitudes).

    Parameters
    ----------
    a, b, c : (3,) or (k, 3) float64, finite

    Returns
    -------
    int or (k,) int64 array in {-1, 0, 1}

    Raises
    ------
    ValueError
        A coordinate is not finite.
    """
    scalar = np.ndim(a) == 1
    A, B, C = (np.ascontiguousarray(np.atleast_2d(x), dtype=np.float64) for x in (a, b, c))
    if not (np.isfinite(A).all() and np.isfinite(B).all() and np.isfinite(C).all()):
        raise ValueError("orient_sign needs finite coordinates")
    out = np.empty(len(A), dtype=np.int64)
    _orient_many(A, B, C, out)
    for i in np.nonzero(out == 2)[0]:
        out[i] = _orient_rational(A[i], B[i], C[i])
    return int(out[0]) if scalar else out
