"""Bounded scalar minimisation: Brent's method of golden sections and parabolic steps.

The method of ``scipy.optimize.minimize_scalar(method='bounded')``, written
out so that the mapping path does not import ``scipy.optimize`` (70-260 ms a
process); it takes the same steps.  Used by the radius step of the ARAP loop.
"""
import math

_GOLDEN = 0.5 * (3.0 - math.sqrt(5.0))
_SQRT_EPS = math.sqrt(2.2e-16)          # as scipy


def minimize_bounded(f, low, high, xatol=2e-4, max_evaluations=60):
    """A minimiser of the scalar function ``f`` on [low, high].

    Parameters
    ----------
    f : callable(float) -> float
    low, high : float
    xatol : float
        Absolute tolerance on the minimiser.
    max_evaluations : int

    Returns
    -------
    x, f(x) : float, float
    """
    a, b = low, high
    x = w = v = a + _GOLDEN * (b - a)
    fx = fw = fv = f(x)
    d = e = 0.0
    for _ in range(max_evaluations):
        mid = 0.5 * (a + b)
        tol1 = _SQRT_EPS * abs(x) + xatol / 3.0
        tol2 = 2.0 * tol1
        if abs(x - mid) <= tol2 - 0.5 * (b - a):
            break
        d, e = _next_step(a, b, x, w, v, fx, fw, fv, d, e, mid, tol1, tol2)
        u = x + (d if abs(d) >= tol1 else (tol1 if d >= 0 else -tol1))
        fu = f(u)
        if fu <= fx:
            if u >= x:
                a = x
            else:
                b = x
            v, fv, w, fw, x, fx = w, fw, x, fx, u, fu
        else:
            if u < x:
                a = u
            else:
                b = u
            if fu <= fw or w == x:
                v, fv, w, fw = w, fw, u, fu
            elif fu <= fv or v == x or v == w:
                v, fv = u, fu
    return x, fx


def _next_step(a, b, x, w, v, fx, fw, fv, d, e, mid, tol1, tol2):
    """(step, previous step): parabolic through (v, w, x) when it is safe, else golden."""
    if abs(e) > tol1:
        r = (x - w) * (fx - fv)
        q = (x - v) * (fx - fw)
        p = (x - v) * q - (x - w) * r
        q = 2.0 * (q - r)
        if q > 0.0:
            p = -p
        q = abs(q)
        if abs(p) < abs(0.5 * q * e) and q * (a - x) < p < q * (b - x):
            e, d = d, p / q
            u = x + d
            if (u - a) < tol2 or (b - u) < tol2:
                d = tol1 if mid >= x else -tol1
            return d, e
    e = (b - x) if x < mid else (a - x)
    return _GOLDEN * e, e
