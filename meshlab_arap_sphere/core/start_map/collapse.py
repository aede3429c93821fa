"""The compiled decimation of :mod:`.decimate`: rounds of independent half-edge collapses.

Compiled kernels (numba when available, plain Python otherwise) working on
the decimation's mutable state: the current faces ``Fc`` (corners rewritten
v -> u by each collapse) with their alive flags, the vertex -> face CSR
``vf_ptr`` / ``vf_idx`` rebuilt once per round, the quadrics ``Q``, and
work arrays whose rows are named below.  A round (``_greedy_pass``)
visits the alive vertices in order of their cheapest collapse cost (ties by
vertex index) and collapses each vertex v that is not blocked (a neighbour
of a vertex removed this round, or itself a target) into the cheapest ring
vertex u that passes

* the link condition on the current mesh: u and v have exactly the two
  opposite vertices as common neighbours (``_common_count`` counts the
  corners of u's current star, including those of the vertices u absorbed
  this round);
* the shape checks of the new faces (u, w_t, w_t+1) at the round's
  relaxation level (``_shape_ok``).

Each collapse records v's ring, counter-clockwise and starting at u, which
the progressive start re-inserts v into (:mod:`.placement`).
:func:`decimate_kernel` runs the rounds (one module, so that numba's cache,
which does not follow calls into other modules, never keeps a stale caller).
"""
import math

import numpy as np

from ..compiled.kernels import HAVE_NUMBA

if HAVE_NUMBA:
    from numba import njit

    _njit = njit(cache=True, nogil=True)
    #: the per-vertex helpers are inlined (numba IR) into ``_greedy_pass``: as calls the
    #: decimation took 25 % longer than the prototype's single kernel (bunny_hr, CPU time)
    _inline = njit(cache=True, nogil=True, inline="always")
else:  # pragma: no cover - exercised in a subprocess by the tests
    def _njit(fn):
        return fn

    _inline = _njit

#: rows of the integer work array (n columns): ring marks, next-in-ring scratch, the
#: ring, head and next of the absorbed lists, candidates, target order, blocked flags
MARK, NXT, RING, HEAD, NEXT, CAND, TORDER, BLOCKED = range(8)
WORK_INT_ROWS = 8
#: rows of the float work array: cheapest cost per vertex, target costs, old doubled areas
COST, TCOST, OLDA = range(3)
WORK_FLOAT_ROWS = 3
#: entries of the counter array: removed vertices, ring entries, alive vertices, mark stamp
REMOVED, RINGLEN, ALIVE, STAMP = range(4)


@_inline
def _face_geometry(V, a, b, c):
    """Doubled area, normal (unnormalised), sine of the smallest angle, longest edge."""
    e0x, e0y, e0z = V[b, 0] - V[a, 0], V[b, 1] - V[a, 1], V[b, 2] - V[a, 2]
    e1x, e1y, e1z = V[c, 0] - V[b, 0], V[c, 1] - V[b, 1], V[c, 2] - V[b, 2]
    e2x, e2y, e2z = V[a, 0] - V[c, 0], V[a, 1] - V[c, 1], V[a, 2] - V[c, 2]
    nx = e0y * (-e2z) - e0z * (-e2y)
    ny = e0z * (-e2x) - e0x * (-e2z)
    nz = e0x * (-e2y) - e0y * (-e2x)
    area2 = math.sqrt(nx * nx + ny * ny + nz * nz)
    l0 = math.sqrt(e0x * e0x + e0y * e0y + e0z * e0z)
    l1 = math.sqrt(e1x * e1x + e1y * e1y + e1z * e1z)
    l2 = math.sqrt(e2x * e2x + e2y * e2y + e2z * e2z)
    # the smallest angle is opposite the shortest edge: sin = area2 / (product of the others)
    if l0 <= l1 and l0 <= l2:
        den = l1 * l2
    elif l1 <= l2:
        den = l0 * l2
    else:
        den = l0 * l1
    s = area2 / den if den > 0.0 else 0.0
    return area2, nx, ny, nz, s, max(l0, max(l1, l2))


@_njit
def _quadrics(V, F):
    """Area-weighted plane quadrics (10 coefficients) of every vertex, (n, 10)."""
    n, m = V.shape[0], F.shape[0]
    Q = np.zeros((n, 10))
    total_area = 0.0
    for f in range(m):
        total_area += _face_geometry(V, F[f, 0], F[f, 1], F[f, 2])[0]
    mean_area = total_area / m
    for f in range(m):
        a, b, c = F[f, 0], F[f, 1], F[f, 2]
        a2, nx, ny, nz, s, lmax = _face_geometry(V, a, b, c)
        if a2 <= 0.0:
            continue
        nx, ny, nz = nx / a2, ny / a2, nz / a2
        d = -(nx * V[a, 0] + ny * V[a, 1] + nz * V[a, 2])
        w = a2 / mean_area
        q = np.array([nx * nx, nx * ny, nx * nz, nx * d, ny * ny, ny * nz, ny * d,
                      nz * nz, nz * d, d * d]) * w
        for cc in range(3):
            Q[F[f, cc]] += q
    return Q


@_inline
def _collapse_cost(Q, V, v, u, length_weight):
    """(Q_u + Q_v)(x_u) + length_weight |x_u - x_v|^2 (half-edge collapse v -> u)."""
    x, y, z = V[u, 0], V[u, 1], V[u, 2]
    q0 = Q[u, 0] + Q[v, 0]
    q1 = Q[u, 1] + Q[v, 1]
    q2 = Q[u, 2] + Q[v, 2]
    q3 = Q[u, 3] + Q[v, 3]
    q4 = Q[u, 4] + Q[v, 4]
    q5 = Q[u, 5] + Q[v, 5]
    q6 = Q[u, 6] + Q[v, 6]
    q7 = Q[u, 7] + Q[v, 7]
    q8 = Q[u, 8] + Q[v, 8]
    q9 = Q[u, 9] + Q[v, 9]
    c = (q0 * x * x + 2.0 * q1 * x * y + 2.0 * q2 * x * z + 2.0 * q3 * x + q4 * y * y
         + 2.0 * q5 * y * z + 2.0 * q6 * y + q7 * z * z + 2.0 * q8 * z + q9)
    dx, dy, dz = x - V[v, 0], y - V[v, 1], z - V[v, 2]
    return c + length_weight * (dx * dx + dy * dy + dz * dz)


@_njit
def _cheap_costs(Fc, vf_ptr, vf_idx, falive, valive, Q, V, length_weight, cost):
    """Smallest collapse cost of every alive vertex over its neighbours (no checks).

    Each neighbour u of v is the corner after v in exactly one face of v's
    star, so no ordered ring is needed.
    """
    for v in range(V.shape[0]):
        cost[v] = np.inf
        if not valive[v]:
            continue
        best = np.inf
        count = 0
        for k in range(vf_ptr[v], vf_ptr[v + 1]):
            f = vf_idx[k]
            if not falive[f]:
                continue
            count += 1
            if Fc[f, 0] == v:
                u = Fc[f, 1]
            elif Fc[f, 1] == v:
                u = Fc[f, 2]
            else:
                u = Fc[f, 0]
            best = min(best, _collapse_cost(Q, V, v, u, length_weight))
        if count >= 3:
            cost[v] = best


@_inline
def _ordered_ring(Fc, vf_ptr, vf_idx, falive, v, nxt, ring):
    """Counter-clockwise ring of v into ring[:d]; returns d (0 on a broken fan)."""
    d = 0
    first = -1
    for k in range(vf_ptr[v], vf_ptr[v + 1]):
        f = vf_idx[k]
        if not falive[f]:
            continue
        if Fc[f, 0] == v:
            a, b = Fc[f, 1], Fc[f, 2]
        elif Fc[f, 1] == v:
            a, b = Fc[f, 2], Fc[f, 0]
        else:
            a, b = Fc[f, 0], Fc[f, 1]
        nxt[a] = b
        if first < 0:
            first = a
        d += 1
    w = first
    for i in range(d):
        ring[i] = w
        w = nxt[w]
    ok = w == first
    for i in range(d):
        nxt[ring[i]] = -1
    return d if ok else 0


@_inline
def _common_count(Fc, vf_ptr, vf_idx, falive, u, head, nxt_absorbed, mark, stamp):
    """Occurrences of marked vertices among the corners of u's current star.

    u's current star is its own faces and those of the vertices collapsed into
    it this round (``head`` / ``nxt_absorbed``: a linked list per vertex).
    """
    count = 0
    y = u
    while y >= 0:
        for k in range(vf_ptr[y], vf_ptr[y + 1]):
            f = vf_idx[k]
            if not falive[f]:
                continue
            for c in range(3):
                w = Fc[f, c]
                if w != u and mark[w] == stamp:
                    count += 1
        y = head[u] if y == u else nxt_absorbed[y]
    return count


@_inline
def _star_geometry(V, v, ring, d, mark, stamp, old_n, old_a):
    """Mark v's ring, store its faces' normals and doubled areas; smallest sine of the star."""
    old_sin = 1.0
    for t in range(d):
        mark[ring[t]] = stamp
        a2o, ox, oy, oz, so, lo = _face_geometry(V, v, ring[t], ring[(t + 1) % d])
        old_n[t, 0] = ox
        old_n[t, 1] = oy
        old_n[t, 2] = oz
        old_a[t] = a2o
        old_sin = min(old_sin, so)
    return old_sin


@_inline
def _sorted_targets(Q, V, v, ring, d, length_weight, tcost, torder):
    """torder[:d]: ring positions in increasing collapse cost (insertion sort, stable)."""
    for t in range(d):
        tcost[t] = _collapse_cost(Q, V, v, ring[t], length_weight)
        torder[t] = t
    for t in range(1, d):
        key = torder[t]
        q = t - 1
        while q >= 0 and tcost[torder[q]] > tcost[key]:
            torder[q + 1] = torder[q]
            q -= 1
        torder[q + 1] = key


@_inline
def _shape_ok(V, cu, ring, d, old_n, old_a, need_sin, min_cos, check_angle):
    """Whether the faces (cu, ring[t], ring[t+1]) pass the 3D shape checks."""
    for t in range(d):
        a = ring[t]
        b = ring[(t + 1) % d]
        if a == cu or b == cu:
            continue
        a2n, nx, ny, nz, sn, lmax = _face_geometry(V, cu, a, b)
        if a2n <= 1e-12 * lmax * lmax:
            return False
        if check_angle and sn < need_sin:
            return False
        if min_cos > -1.5 and (nx * old_n[t, 0] + ny * old_n[t, 1]
                               + nz * old_n[t, 2]) < min_cos * a2n * old_a[t]:
            return False
    return True


@_inline
def _choose_target(V, Q, Fc, vf_ptr, vf_idx, falive, v, ring, d, level, relax, length_weight,
                   stamp, mark, head, nxt_absorbed, torder, tcost, old_a, old_n):
    """Cheapest ring vertex u that v may collapse into (link condition, shape); -1 if none."""
    old_sin = _star_geometry(V, v, ring, d, mark, stamp, old_n, old_a)
    need_sin = min(math.sin(relax[level, 0] * math.pi / 180.0), old_sin)
    min_cos = relax[level, 1]
    check_angle = level < relax.shape[0] - 1
    _sorted_targets(Q, V, v, ring, d, length_weight, tcost, torder)
    for jj in range(d):
        cu = ring[torder[jj]]
        if _common_count(Fc, vf_ptr, vf_idx, falive, cu, head, nxt_absorbed, mark, stamp) != 4:
            continue
        if _shape_ok(V, cu, ring, d, old_n, old_a, need_sin, min_cos, check_angle):
            return cu
    return -1


@_inline
def _record_ring(ring, d, u, st, ring_idx):
    """Append v's ring (d entries, rotated to start at u); returns ring_idx (maybe grown)."""
    ring_len = st[RINGLEN]
    if ring_len + d > ring_idx.shape[0]:
        grown = np.empty(2 * ring_idx.shape[0] + d, dtype=np.int64)
        grown[:ring_len] = ring_idx[:ring_len]
        ring_idx = grown
    j0 = 0
    for t in range(d):
        if ring[t] == u:
            j0 = t
    for t in range(d):
        ring_idx[ring_len + t] = ring[(j0 + t) % d]
    st[RINGLEN] = ring_len + d
    return ring_idx


@_inline
def _collapse(Fc, vf_ptr, vf_idx, falive, valive, Q, v, u, ring, d, rnd, st, record, ring_ptr,
              ring_idx, blocked, head, nxt_absorbed):
    """Collapse v -> u on the current mesh and record it; returns ring_idx (maybe grown)."""
    for t in range(vf_ptr[v], vf_ptr[v + 1]):
        f = vf_idx[t]
        if not falive[f]:
            continue
        if Fc[f, 0] == u or Fc[f, 1] == u or Fc[f, 2] == u:
            falive[f] = False
        else:
            for c in range(3):
                if Fc[f, c] == v:
                    Fc[f, c] = u
    ring_idx = _record_ring(ring, d, u, st, ring_idx)
    k = st[REMOVED]
    record[2, k] = v                    # order
    ring_ptr[k + 1] = st[RINGLEN]
    st[REMOVED] = k + 1
    record[0, v] = u                    # parent
    record[1, v] = rnd                  # removal round
    Q[u] += Q[v]
    valive[v] = False
    st[ALIVE] -= 1
    for t in range(d):
        blocked[ring[t]] = 1
    blocked[v] = 1
    nxt_absorbed[v] = head[u]
    head[u] = v
    return ring_idx


@_njit
def _greedy_pass(V, Q, Fc, vf_ptr, vf_idx, falive, valive, level, relax, target,
                 length_weight, rnd, st, record, ring_ptr, ring_idx, work_i, work_f, old_n):
    """One pass at relaxation ``level``: collapses in cost order; returns (removed, ring_idx)."""
    mark, nxt, ring, head, nxt_absorbed = (work_i[MARK], work_i[NXT], work_i[RING],
                                           work_i[HEAD], work_i[NEXT])
    cand, torder, blocked = work_i[CAND], work_i[TORDER], work_i[BLOCKED]
    cost, tcost, old_a = work_f[COST], work_f[TCOST], work_f[OLDA]
    _cheap_costs(Fc, vf_ptr, vf_idx, falive, valive, Q, V, length_weight, cost)
    nc = 0
    for v in range(V.shape[0]):
        if valive[v] and cost[v] < np.inf:
            cand[nc] = v
            nc += 1
    removed = 0
    if nc == 0:
        return removed, ring_idx
    sel = cand[:nc][np.argsort(cost[cand[:nc]], kind="mergesort")]
    for i in range(nc):
        if st[ALIVE] <= target or st[ALIVE] <= 4:
            break
        v = sel[i]
        if blocked[v]:
            continue
        d = _ordered_ring(Fc, vf_ptr, vf_idx, falive, v, nxt, ring)
        if d < 3:
            continue
        st[STAMP] += 1
        u = _choose_target(V, Q, Fc, vf_ptr, vf_idx, falive, v, ring, d, level, relax,
                           length_weight, st[STAMP], mark, head, nxt_absorbed, torder, tcost,
                           old_a, old_n)
        if u < 0:
            continue
        ring_idx = _collapse(Fc, vf_ptr, vf_idx, falive, valive, Q, v, u, ring, d, rnd, st,
                             record, ring_ptr, ring_idx, blocked, head, nxt_absorbed)
        removed += 1
    return removed, ring_idx


@_njit
def _end_round(record, start, stop, work_i):
    """Clear the round's absorbed lists and blocked flags."""
    for t in range(start, stop):
        v = record[2, t]
        work_i[HEAD, record[0, v]] = -1
        work_i[NEXT, v] = -1
    work_i[BLOCKED, :] = 0


@_njit
def _vertex_faces(Fc, falive, alive_faces, n_faces, n, vf_ptr, vf_idx):
    """Compact ``alive_faces`` and rebuild the vertex -> face CSR; returns the face count."""
    k = 0
    for i in range(n_faces):
        f = alive_faces[i]
        if falive[f]:
            alive_faces[k] = f
            k += 1
    vf_ptr[:] = 0
    for i in range(k):
        for c in range(3):
            vf_ptr[Fc[alive_faces[i], c] + 1] += 1
    for v in range(n):
        vf_ptr[v + 1] += vf_ptr[v]
    fill = vf_ptr[:n].copy()
    for i in range(k):
        f = alive_faces[i]
        for c in range(3):
            v = Fc[f, c]
            vf_idx[fill[v]] = f
            fill[v] += 1
    return k


@_njit
def _alive_face_array(Fc, falive, alive_faces, n_faces):
    k = 0
    for i in range(n_faces):
        if falive[alive_faces[i]]:
            k += 1
    out = np.empty((k, 3), dtype=np.int64)
    k = 0
    for i in range(n_faces):
        f = alive_faces[i]
        if falive[f]:
            out[k] = Fc[f]
            k += 1
    return out


@_njit
def decimate_kernel(V, F, target, relax, length_weight, max_rounds):
    """Rounds of ``_greedy_pass`` down to ``target`` vertices; the arrays of a Hierarchy."""
    n, m = V.shape[0], F.shape[0]
    Fc = F.copy()
    falive = np.ones(m, dtype=np.bool_)
    valive = np.ones(n, dtype=np.bool_)
    Q = _quadrics(V, F)
    record = -np.ones((3, n), dtype=np.int64)     # parent, removal round, removal order
    round_ptr = np.zeros(max_rounds + 1, dtype=np.int64)
    relax_used = np.zeros(max_rounds, dtype=np.int64)
    ring_ptr = np.zeros(n + 1, dtype=np.int64)
    ring_idx = np.empty(8 * n + 64, dtype=np.int64)
    st = np.zeros(4, dtype=np.int64)              # counters, see collapse.REMOVED ...
    st[ALIVE] = n
    work_i = np.zeros((WORK_INT_ROWS, n), dtype=np.int64)
    work_i[NXT, :] = -1
    work_i[HEAD, :] = -1
    work_i[NEXT, :] = -1
    work_f = np.empty((WORK_FLOAT_ROWS, n))
    old_n = np.empty((n, 3))
    vf_ptr = np.zeros(n + 1, dtype=np.int64)
    vf_idx = np.empty(3 * m, dtype=np.int64)
    alive_faces = np.arange(m)
    n_faces = m
    rounds = 0
    while st[ALIVE] > target and rounds < max_rounds:
        n_faces = _vertex_faces(Fc, falive, alive_faces, n_faces, n, vf_ptr, vf_idx)
        removed = 0
        for level in range(relax.shape[0]):
            removed, ring_idx = _greedy_pass(V, Q, Fc, vf_ptr, vf_idx, falive, valive, level,
                                             relax, target, length_weight, rounds, st, record,
                                             ring_ptr, ring_idx, work_i, work_f, old_n)
            if removed > 0:
                relax_used[rounds] = level
                break
        if removed == 0:
            break
        _end_round(record, round_ptr[rounds], st[REMOVED], work_i)
        rounds += 1
        round_ptr[rounds] = st[REMOVED]
    k = st[REMOVED]
    return (record[0].copy(), record[1].copy(), record[2, :k].copy(), round_ptr[:rounds + 1],
            ring_ptr[:k + 1], ring_idx[:st[RINGLEN]], relax_used[:rounds],
            _alive_face_array(Fc, falive, alive_faces, n_faces))
