"""How far the polish's line search may step before a face turns over.

Along the line U + s D (before the radial projection) the orientation of face
(a, b, c) seen from the sphere's centre is the cubic

    p(s) = det[a + s da, b + s db, c + s dc] = c0 + c1 s + c2 s^2 + c3 s^3,

and its sign is the sign of the polish's test n_t . c_t > 0 on the projected
trial: the projection scales each corner by a positive factor, and
(b - a) x (c - a) . (a + b + c) = 3 det[a, b, c].  So the first step at which
a face turns is known without evaluating a trial.

The polish starts its backtracking at t 2^-h (:func:`safe_halvings`): the
halvings of its first step t that bring it to between a quarter and a half of
the first turning step.  Trials beyond it were infeasible or barely feasible
(the barrier terms of a nearly turned face dominate the objective there).
Measured (docs/results.md) against plain halving from t: spheretext 666 ->
238 polish iterations (its starts had taken 3.9 trials an iteration, 2.8 of
them turned), human_woman 533 -> 459, plane 116 -> 101, the fish 323 -> 290,
the same D_rigidity; the sliver-ridden Y.off 1.61 -> 0.667.  From the polish
starts of the hard meshes, starting at 0.3-0.5 of the exact turning step gave
spheretext 204-212 iterations, at 0.7 862.  Every trial is still checked in
full; this only decides where the backtracking starts.  The check runs in
every search (a pass over the faces, 18 ms at 328k).
"""
import numpy as np

from ..geometry.linalg3 import cross_columns, dot_columns


def turning_cubics(U, D, F):
    """Coefficients of p(s) per face, (4, m) float64 rows c0, c1, c2, c3 (module docstring).

    Parameters
    ----------
    U, D : (n, 3) float64
        Map (any radius) and direction.
    F : (m, 3) int64
    """
    corners = np.ascontiguousarray(F.T)
    UT, DT = np.ascontiguousarray(U.T), np.ascontiguousarray(D.T)    # (3, n): contiguous rows
    a, b, c = (UT.take(k, axis=1) for k in corners)
    da, db, dc = (DT.take(k, axis=1) for k in corners)
    bc, dbdc = cross_columns(b, c), cross_columns(db, dc)
    mixed = cross_columns(db, c)
    mixed += cross_columns(b, dc)
    out = np.empty((4, len(F)))
    out[0] = dot_columns(a, bc)
    out[1] = dot_columns(da, bc)
    out[1] += dot_columns(a, mixed)
    out[2] = dot_columns(da, mixed)
    out[2] += dot_columns(a, dbdc)
    out[3] = dot_columns(da, dbdc)
    return out


def safe_halvings(U, D, F, step, max_halvings):
    """Halvings h of ``step`` so that no face turns before about 2 to 4 times step 2^-h.

    On the grid s_j = step 2^-j (j = 0 .. max_halvings, the line search's
    trials) let j* be the largest j at which some face's p(s_j) <= 0: a face
    turns between s_(j*+1) and s_j*, and h = j* + 2.  h = 0 when p is positive
    at every grid point (all faces, or those whose bound
    c0 - |c1| s - |c2| s^2 - |c3| s^3 is not positive: the others cannot turn).

    Parameters
    ----------
    U, D : (n, 3) float64
        Positively oriented map and direction.
    F : (m, 3) int64
    step : float
        The line search's first step, > 0.
    max_halvings : int

    Returns
    -------
    int or None
        None when h would exceed ``max_halvings`` (a face turns within
        step 2^-(max_halvings - 1)).
    """
    c0, c1, c2, c3 = turning_cubics(U, D, F)
    slope = np.abs(c1) + step * (np.abs(c2) + step * np.abs(c3))
    near = c0 - step * slope <= 0.0
    worst = -1
    if near.any():
        deepest = deepest_grid_point(step, float((c0[near] / slope[near]).min()), max_halvings)
        grid = step * 0.5 ** np.arange(deepest + 1)
        c0, c1, c2, c3 = (c[near, None] for c in (c0, c1, c2, c3))
        turned = np.flatnonzero((((c3 * grid + c2) * grid + c1) * grid + c0 <= 0.0).any(axis=0))
        worst = int(turned.max()) if len(turned) else -1
    return halvings_before(worst, max_halvings)


def deepest_grid_point(step, safe, max_halvings):
    """The largest j <= max_halvings worth testing: p >= c0 - s slope > 0 for s < ``safe``
    = c0 / slope, so only s_j >= safe / 2 (a halving more for rounding) can turn."""
    if not safe > 0.0:
        return max_halvings
    return int(min(max_halvings, max(0.0, np.floor(np.log2(step / safe)) + 1)))


def halvings_before(worst, max_halvings):
    """h of :func:`safe_halvings` from j* (``worst``; -1: no face turns on the grid)."""
    if worst < 0:
        return 0
    return worst + 2 if worst + 2 <= max_halvings else None
