"""Per-face kernels of the polish (:mod:`.polish`), compiled with numba.

Serial loops on purpose: between these calls the polish runs numpy reductions and
back-substitutions, and numba's parallel regions there made each call up to 10x
slower on 2 cores (the OpenMP workers spin against BLAS threads).  The wrappers
run them on plain threads instead (:mod:`.blocks`): on large meshes a block of faces
at a time, with the same bits as one pass but for the order of the sums over faces;
from 16k faces the kernels whose results do not depend on the cut (per-face
outputs, per-face addends summed afterwards in face order, smallest step) one part
per thread, with the same bits as one pass.  Only used when numba is installed (the
polish has a numpy path of its own).
"""
import numpy as np

from .blocks import add_in_order, run_blocks, run_split, split_slices
from .kernels import HAVE_NUMBA, corner_sums
from ..solve.turning import halvings_before

if HAVE_NUMBA:
    from numba import njit

    _jit_serial = njit(cache=True, nogil=True, error_model="numpy")

    @njit(cache=True, inline="always")
    def _polish_face(U, F, t, a, b, c):
        """Edges e1 = (ax, ay, az), e2 = (bx, by, bz), normal n = e1 x e2,
        corner sum (cx, cy, cz) and its norm, and the Jacobian's columns
        j0 = e1 a, j1 = e1 b + e2 c of face t."""
        i, j, k = F[t, 0], F[t, 1], F[t, 2]
        ax, ay, az = U[j, 0] - U[i, 0], U[j, 1] - U[i, 1], U[j, 2] - U[i, 2]
        bx, by, bz = U[k, 0] - U[i, 0], U[k, 1] - U[i, 1], U[k, 2] - U[i, 2]
        nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
        cx = U[i, 0] + U[j, 0] + U[k, 0]
        cy = U[i, 1] + U[j, 1] + U[k, 1]
        cz = U[i, 2] + U[j, 2] + U[k, 2]
        cn = np.sqrt(cx * cx + cy * cy + cz * cz)
        p0, p1, p2 = ax * a, ay * a, az * a
        q0, q1, q2 = ax * b + bx * c, ay * b + by * c, az * b + bz * c
        return (ax, ay, az, bx, by, bz, nx, ny, nz, cx, cy, cz, cn,
                p0, p1, p2, q0, q1, q2)

    @_jit_serial
    def _polish_faces_numba(U, F, g00, g01, g11, out):
        for t in range(F.shape[0]):
            (ax, ay, az, bx, by, bz, nx, ny, nz, cx, cy, cz, cn,
             p0, p1, p2, q0, q1, q2) = _polish_face(U, F, t, g00[t], g01[t], g11[t])
            out[t, 0] = np.sqrt(nx * nx + ny * ny + nz * nz)
            out[t, 1] = (nx * cx + ny * cy + nz * cz) / max(cn, 1e-300)
            out[t, 2] = p0 * p0 + p1 * p1 + p2 * p2 + q0 * q0 + q1 * q1 + q2 * q2

    @_jit_serial
    def _polish_terms_numba(doubled, toward, frob, metric_frob, reference_area, weights, scale,
                            wa, wr, ws, density, split, power, d_frob, d_stretch, k_area, k_tow,
                            addends):
        """Sums of the polish terms; per-face partials into d_frob, k_area, k_tow, and with
        ``split`` the stretch's partial in its metric_frob into d_stretch (else into d_frob).
        With ``addends`` (m, 5) the five sums' per-face addends go there instead, in the
        order of the returned sums after P (for :func:`_add_addends_numba`)."""
        keep = addends.shape[0] > 0
        s2 = scale * scale
        value = rig_sum = ang_sum = area_sum = stretch_sum = d_scale = 0.0
        for t in range(doubled.shape[0]):
            w = weights[t]
            ref = reference_area[t]
            det = 0.5 * doubled[t] / ref
            rho = density[t]
            det_toward = 0.5 * toward[t] / (ref * rho)
            fr = frob[t]
            sum_sv = np.sqrt(fr + 2.0 * det)
            rig = s2 * fr - 2.0 * scale * sum_sv + 2.0
            ang = fr / det
            area_c = s2 * det_toward
            area = area_c + 1.0 / area_c
            stretch = 0.5 * rho * metric_frob[t] / (s2 * det * det)
            slope, stretch_slope = 1.0, stretch
            if power != 1.0:                   # the term stretch^power (PolishObjective)
                slope = power * stretch ** (power - 1.0)
                stretch_slope = slope * stretch
                stretch = stretch ** power
            if keep:
                addends[t, 0], addends[t, 1] = w * rig, w * ang
                addends[t, 2], addends[t, 3] = w * area, w * stretch
            else:
                rig_sum += w * rig
                ang_sum += w * ang
                area_sum += w * area
                stretch_sum += w * stretch
            if split:
                d_frob[t] = w * (s2 - scale / sum_sv + wa / det)
                d_stretch[t] = slope * w * ws * 0.5 * rho / (s2 * det * det)
            else:
                d_frob[t] = w * (s2 - scale / sum_sv + wa / det + ws * 0.5 * rho / (s2 * det * det))
            d_det = w * (-2.0 * scale / sum_sv - wa * fr / (det * det) - ws * 2.0 * stretch_slope / det)
            k_area[t] = 0.5 * d_det / ref
            k_tow[t] = 0.5 * w * wr * (s2 - 1.0 / (s2 * det_toward * det_toward)) / (ref * rho)
            scale_addend = w * (2.0 * scale * fr - 2.0 * sum_sv
                                + wr * (2.0 * scale * det_toward - 2.0 / (s2 * scale * det_toward))
                                - ws * 2.0 * stretch_slope / scale)
            if keep:
                addends[t, 4] = scale_addend
            else:
                d_scale += scale_addend
        value = rig_sum + wa * ang_sum + wr * area_sum + ws * stretch_sum
        return value, rig_sum, ang_sum, area_sum, stretch_sum, d_scale

    @_jit_serial
    def _add_addends_numba(addends, wa, wr, ws):
        """:func:`_polish_terms_numba`'s sums from its addends, added in face order as it does."""
        rig_sum = ang_sum = area_sum = stretch_sum = d_scale = 0.0
        for t in range(addends.shape[0]):
            rig_sum += addends[t, 0]
            ang_sum += addends[t, 1]
            area_sum += addends[t, 2]
            stretch_sum += addends[t, 3]
            d_scale += addends[t, 4]
        value = rig_sum + wa * ang_sum + wr * area_sum + ws * stretch_sum
        return value, rig_sum, ang_sum, area_sum, stretch_sum, d_scale

    @_jit_serial
    def _metric_frob_numba(U, F, g00, g01, g11, A, out):
        """tr(A_t adj(J_t^T J_t)) = A00 |j1|^2 - 2 A01 j0.j1 + A11 |j0|^2 of every face."""
        for t in range(F.shape[0]):
            (ax, ay, az, bx, by, bz, nx, ny, nz, cx, cy, cz, cn,
             p0, p1, p2, q0, q1, q2) = _polish_face(U, F, t, g00[t], g01[t], g11[t])
            out[t] = (A[t, 0] * (q0 * q0 + q1 * q1 + q2 * q2)
                      - 2.0 * A[t, 1] * (p0 * q0 + p1 * q1 + p2 * q2)
                      + A[t, 2] * (p0 * p0 + p1 * p1 + p2 * p2))

    @_jit_serial
    def _metric_corners_numba(U, F, g00, g01, g11, A, d_stretch, M):
        """Into M (m, 3, 3), corner by corner, each face's gradient of
        d_stretch_t tr(A_t adj(J_t^T J_t))."""
        for t in range(F.shape[0]):
            a, b, c = g00[t], g01[t], g11[t]
            (ax, ay, az, bx, by, bz, nx, ny, nz, cx, cy, cz, cn,
             p0, p1, p2, q0, q1, q2) = _polish_face(U, F, t, a, b, c)
            k00, k01, k11 = 2.0 * d_stretch[t] * A[t, 0], 2.0 * d_stretch[t] * A[t, 1], \
                2.0 * d_stretch[t] * A[t, 2]
            # d/dj0 = 2 (A11 j0 - A01 j1), d/dj1 = 2 (A00 j1 - A01 j0); j0 = e1 a, j1 = e1 b + e2 c
            u0, u1, u2 = k11 * p0 - k01 * q0, k11 * p1 - k01 * q1, k11 * p2 - k01 * q2
            w0, w1, w2 = k00 * q0 - k01 * p0, k00 * q1 - k01 * p1, k00 * q2 - k01 * p2
            x0, x1, x2 = u0 * a + w0 * b, u1 * a + w1 * b, u2 * a + w2 * b
            y0, y1, y2 = w0 * c, w1 * c, w2 * c
            M[t, 0, 0], M[t, 0, 1], M[t, 0, 2] = -(x0 + y0), -(x1 + y1), -(x2 + y2)
            M[t, 1, 0], M[t, 1, 1], M[t, 1, 2] = x0, x1, x2
            M[t, 2, 0], M[t, 2, 1], M[t, 2, 2] = y0, y1, y2

    @_jit_serial
    def _to_tangent_numba(U, B):
        """B less its component along U (unit rows), in place."""
        for v in range(U.shape[0]):
            d = B[v, 0] * U[v, 0] + B[v, 1] * U[v, 1] + B[v, 2] * U[v, 2]
            B[v, 0] -= U[v, 0] * d
            B[v, 1] -= U[v, 1] * d
            B[v, 2] -= U[v, 2] * d

    @njit(cache=True, inline="always")
    def _corner_gradients(geometry, a, b, c, f2, ka, kt):
        """The gradient at a face's three corners (9 floats, corner by corner) of its terms,
        from its geometry (:func:`_polish_face`) and the partials f2 = 2 dP/dfrob, ka and kt
        (per unit image area and area along the centroid)."""
        (ax, ay, az, bx, by, bz, nx, ny, nz, cx, cy, cz, cn,
         p0, p1, p2, q0, q1, q2) = geometry
        nn = np.sqrt(nx * nx + ny * ny + nz * nz)
        hx, hy, hz = nx / nn, ny / nn, nz / nn
        sx, sy, sz = cx / cn, cy / cn, cz / cn
        toward = nx * sx + ny * sy + nz * sz
        # d/de1 and d/de2 of frob, image area and area along the centroid
        x0 = f2 * (p0 * a + q0 * b) + ka * (by * hz - bz * hy) + kt * (by * sz - bz * sy)
        x1 = f2 * (p1 * a + q1 * b) + ka * (bz * hx - bx * hz) + kt * (bz * sx - bx * sz)
        x2 = f2 * (p2 * a + q2 * b) + ka * (bx * hy - by * hx) + kt * (bx * sy - by * sx)
        y0 = f2 * q0 * c + ka * (hy * az - hz * ay) + kt * (sy * az - sz * ay)
        y1 = f2 * q1 * c + ka * (hz * ax - hx * az) + kt * (sz * ax - sx * az)
        y2 = f2 * q2 * c + ka * (hx * ay - hy * ax) + kt * (sx * ay - sy * ax)
        w = kt / cn
        z0, z1, z2 = w * (nx - sx * toward), w * (ny - sy * toward), w * (nz - sz * toward)
        return (z0 - x0 - y0, z1 - x1 - y1, z2 - x2 - y2, z0 + x0, z1 + x1, z2 + x2,
                z0 + y0, z1 + y1, z2 + y2)

    @_jit_serial
    def _polish_corners_numba(U, F, g00, g01, g11, d_frob, k_area, k_area_shift, k_tow, M):
        """Into M (m, 3, 3), corner by corner, each face's gradient (:func:`_corner_gradients`)."""
        for t in range(F.shape[0]):
            a, b, c = g00[t], g01[t], g11[t]
            g = _corner_gradients(_polish_face(U, F, t, a, b, c), a, b, c, 2.0 * d_frob[t],
                                  k_area[t] + k_area_shift, k_tow[t])
            M[t, 0, 0], M[t, 0, 1], M[t, 0, 2] = g[0], g[1], g[2]
            M[t, 1, 0], M[t, 1, 1], M[t, 1, 2] = g[3], g[4], g[5]
            M[t, 2, 0], M[t, 2, 1], M[t, 2, 2] = g[6], g[7], g[8]

    #: entries of K^{-1} q updated together by each pair in the second loop (16 KB of them)
    _SECOND_LOOP_BLOCK = 2048

    #: no fastmath: reassociated dot products (1.6x faster again) changed the polish's
    #: course on sliver meshes (dirty Y.off: D_rigidity 1.61 -> 4.53 after 2000 iterations)
    @njit(cache=True, nogil=True)
    def _lbfgs_first_loop_numba(grad, S, Y, rho, order, alphas):
        # flat (3n,) vectors and (memory, 3n) pairs.  Each dot product is a serial sum, whose
        # latency sets the time; the update of q by one pair rides in the pass of the next
        # pair's dot, and gamma's s . y in the pass of the first: the same operations in the
        # same order as one pass per dot and per update, so the same bits, in fewer passes.
        # K^{-1} q is not needed here (the second loop makes it), so this part can run while
        # K^{-1} grad is being solved
        N, k = grad.shape[0], order.shape[0]
        q = grad.copy()
        sy = a = 0.0
        for idx in range(k - 1, -1, -1):
            p, a_last = order[idx], a
            a = 0.0
            if idx == k - 1:
                for v in range(N):
                    a += S[p, v] * q[v]
                    sy += S[p, v] * Y[p, v]
            else:
                r = order[idx + 1]
                for v in range(N):
                    q[v] -= a_last * Y[r, v]
                    a += S[p, v] * q[v]
            a *= rho[p]
            alphas[idx] = a
        return sy

    @njit(cache=True, nogil=True)
    def _lbfgs_second_loop_numba(K_grad, U, S, Y, KY, rho, order, alphas, sy, z):
        N, k = K_grad.shape[0], order.shape[0]
        # K^{-1} q = K^{-1} grad minus the first loop's combination of the pairs' K^{-1} y, each
        # entry updated pair by pair in the first loop's order.  Pair by pair over a block of
        # entries that stays in cache, not entry by entry: the same operations on each entry
        # in the same order (the same bits), as independent vector updates instead of one
        # chain of k subtractions per entry (docs/results.md "The second loop in blocks")
        K_q = np.empty(N)
        for start in range(0, N, _SECOND_LOOP_BLOCK):
            stop = min(start + _SECOND_LOOP_BLOCK, N)
            for v in range(start, stop):
                K_q[v] = K_grad[v]
            for idx in range(k - 1, -1, -1):
                a, p = alphas[idx], order[idx]
                for v in range(start, stop):
                    K_q[v] -= a * KY[p, v]
        # gamma's y . P_T K^{-1} y of the newest pair
        yky = 0.0
        if k > 0:
            newest = order[k - 1]
            for v in range(0, N, 3):
                d = (KY[newest, v] * U[v] + KY[newest, v + 1] * U[v + 1]
                     + KY[newest, v + 2] * U[v + 2])
                for c in range(3):
                    yky += Y[newest, v + c] * (KY[newest, v + c] - d * U[v + c])
        gamma = sy / yky if k > 0 else 1.0
        p = order[0] if k > 0 else -1         # the first pair of the second loop
        b = 0.0
        for v in range(0, N, 3):
            d = K_q[v] * U[v] + K_q[v + 1] * U[v + 1] + K_q[v + 2] * U[v + 2]
            for c in range(3):
                z[v + c] = gamma * (K_q[v + c] - d * U[v + c])
                if k > 0:
                    b += Y[p, v + c] * z[v + c]
        for idx in range(1, k + 1):
            r = order[idx - 1]
            b_last = alphas[idx - 1] - rho[r] * b
            b = 0.0
            if idx < k:
                p = order[idx]
                for v in range(N):
                    z[v] += b_last * S[r, v]
                    b += Y[p, v] * z[v]
            else:
                for v in range(N):
                    z[v] = -(z[v] + b_last * S[r, v])
        if k == 0:
            for v in range(N):
                z[v] = -z[v]

    @_jit_serial
    def _project_trial_numba(U, D, step, trial):
        for v in range(U.shape[0]):
            x, y, z = U[v, 0] + step * D[v, 0], U[v, 1] + step * D[v, 1], U[v, 2] + step * D[v, 2]
            r = np.sqrt(x * x + y * y + z * z)
            trial[v, 0], trial[v, 1], trial[v, 2] = x / r, y / r, z / r

    @_jit_serial
    def _trial_faces_numba(trial, F, g00, g01, g11, out):
        """(smallest, largest) doubled area of the faces into out; (-1, -1) at a turned face."""
        smallest, largest = np.inf, 0.0
        for t in range(F.shape[0]):
            (ax, ay, az, bx, by, bz, nx, ny, nz, cx, cy, cz, cn,
             p0, p1, p2, q0, q1, q2) = _polish_face(trial, F, t, g00[t], g01[t], g11[t])
            toward = (nx * cx + ny * cy + nz * cz) / max(cn, 1e-300)
            if not toward > 0.0:
                return -1.0, -1.0              # a turned face: the trial is rejected here
            doubled = np.sqrt(nx * nx + ny * ny + nz * nz)
            smallest, largest = min(smallest, doubled), max(largest, doubled)
            out[t, 0] = doubled
            out[t, 1] = toward
            out[t, 2] = p0 * p0 + p1 * p1 + p2 * p2 + q0 * q0 + q1 * q1 + q2 * q2
        return smallest, largest

    @_jit_serial
    def _turning_grid_numba(U, D, F, step, grid, max_halvings):
        """j* of turning.safe_halvings, face by face: only the grid points at or above
        half of c0 / slope are tested (``grid`` holds step 2^-j)."""
        worst = -1
        for t in range(F.shape[0]):
            i, j, k = F[t, 0], F[t, 1], F[t, 2]
            a0, a1, a2, b0, b1, b2 = U[i, 0], U[i, 1], U[i, 2], U[j, 0], U[j, 1], U[j, 2]
            c0, c1, c2, d0, d1, d2 = U[k, 0], U[k, 1], U[k, 2], D[i, 0], D[i, 1], D[i, 2]
            e0, e1, e2, f0, f1, f2 = D[j, 0], D[j, 1], D[j, 2], D[k, 0], D[k, 1], D[k, 2]
            x0, x1, x2 = b1 * c2 - b2 * c1, b2 * c0 - b0 * c2, b0 * c1 - b1 * c0      # b x c
            y0 = (e1 * c2 - e2 * c1) + (b1 * f2 - b2 * f1)                             # db x c
            y1 = (e2 * c0 - e0 * c2) + (b2 * f0 - b0 * f2)                             # + b x dc
            y2 = (e0 * c1 - e1 * c0) + (b0 * f1 - b1 * f0)
            z0, z1, z2 = e1 * f2 - e2 * f1, e2 * f0 - e0 * f2, e0 * f1 - e1 * f0      # db x dc
            k0 = a0 * x0 + a1 * x1 + a2 * x2
            k1 = (d0 * x0 + d1 * x1 + d2 * x2) + (a0 * y0 + a1 * y1 + a2 * y2)
            k2 = (d0 * y0 + d1 * y1 + d2 * y2) + (a0 * z0 + a1 * z1 + a2 * z2)
            k3 = d0 * z0 + d1 * z1 + d2 * z2
            slope = abs(k1) + step * (abs(k2) + step * abs(k3))
            if k0 - step * slope > 0.0:
                continue                       # cannot turn within the first step
            deepest, ratio = max_halvings, step * slope / k0 if k0 > 0.0 else np.inf
            if ratio < 2.0 ** max_halvings:
                deepest = max(0, int(np.floor(np.log2(ratio))) + 1)
            for h in range(deepest, worst, -1):
                s = grid[h]
                if ((k3 * s + k2) * s + k1) * s + k0 <= 0.0:
                    worst = h
                    break
        return worst


def polish_faces(U, F, g00, g01, g11):
    """Per face of the polish objective: |n_t|, n_t . c_t/|c_t| and ||J_t||_F^2, (m, 3) float64.

    ``g00, g01, g11`` (m,) are the entries of the flattened reference
    triangle's inverse, see :class:`meshlab_arap_sphere.polish.PolishObjective`.
    """
    out = np.empty((len(F), 3))
    run_split(lambda b: _polish_faces_numba(U, F[b], g00[b], g01[b], g11[b], out[b]), len(F))
    return out


def polish_trial(U, D, step, F, g00, g01, g11, margin):
    """The trial U + step D projected to the unit sphere, and its per-face geometry if feasible.

    Returns
    -------
    trial : (n, 3) float64
    geometry : (m, 3) float64 or None
        As :func:`polish_faces`; None when a face of the trial is turned
        (n_t . c_t <= 0: the pass stops there) or has a doubled area of at
        most ``margin`` times the largest.
    """
    trial, out = np.empty_like(U), np.empty((len(F), 3))
    run_split(lambda v: _project_trial_numba(U[v], D[v], float(step), trial[v]), len(U))
    ends = run_split(lambda b: _trial_faces_numba(trial, F[b], g00[b], g01[b], g11[b], out[b]),
                      len(F))
    smallest = min(e[0] for e in ends)
    largest = max(e[1] for e in ends)
    feasible = smallest >= 0.0 and smallest > margin * largest
    return trial, (out if feasible else None)


def polish_terms(doubled, toward, frob, reference_area, weights, scale, angle_weight,
                 area_weight, stretch_weight=0.0, density=None, metric_frob=None, stretch_power=1.0):
    """Polish objective from per-face geometry (see :class:`~meshlab_arap_sphere.polish.PolishObjective`).

    ``metric_frob`` (m,): the stretch's tr(A adj(J^T J)) in a target metric A
    (:func:`metric_frob`); None: ``frob`` (A = I).  ``stretch_power``: the stretch term's
    power p (p != 1 needs ``metric_frob``).

    Returns
    -------
    sums : tuple of float
        (P, D_rigidity, D_angle, D_area*, squared L2 stretch of the inverse map, dP/dscale).
    d_frob, k_area, k_tow : (m,) float64
        Per-face partial derivatives for :func:`polish_gradient` (``k_area``
        without the area matching's global term).
    d_stretch : (m,) float64, only with ``metric_frob``
        The partial in ``metric_frob`` (for :func:`metric_gradient`), then not in ``d_frob``.
    """
    m = len(doubled)
    d_frob, k_area, k_tow = np.empty(m), np.empty(m), np.empty(m)
    density = np.ones(m) if density is None else density
    split = metric_frob is not None
    d_stretch = np.empty(m if split else 0)
    metric_frob = metric_frob if split else frob
    constants = (float(scale), float(angle_weight), float(area_weight), float(stretch_weight))

    # split on the threads (mid-sized meshes): the sums' addends kept per face, then added in
    # face order, the one pass's bits; else the sums within each block (:mod:`.blocks`)
    addends = np.empty((m if split_slices(m) else 0, 5))

    def work(b):
        return _polish_terms_numba(doubled[b], toward[b], frob[b], metric_frob[b],
                                   reference_area[b], weights[b], *constants, density[b], split,
                                   float(stretch_power), d_frob[b], d_stretch[b], k_area[b],
                                   k_tow[b], addends[b])
    if len(addends):
        run_split(work, m)
        sums = _add_addends_numba(addends, *constants[1:])
    else:
        sums = add_in_order(run_blocks(work, m))
    if split:
        return sums, d_frob, k_area, k_tow, d_stretch
    return sums, d_frob, k_area, k_tow


def metric_frob(U, F, g00, g01, g11, A):
    """tr(A_t adj(J_t^T J_t)) of every face, (m,) float64; ``A`` (m, 3) holds (A00, A01, A11)."""
    out = np.empty(len(F))
    run_split(lambda b: _metric_frob_numba(U, F[b], g00[b], g01[b], g11[b], A[b], out[b]), len(F))
    return out


def metric_gradient(U, F, g00, g01, g11, A, d_stretch, B):
    """Adds to ``B`` (n, 3) the tangent gradient of sum_t d_stretch_t tr(A_t adj(J_t^T J_t))."""
    def corner_terms(b, M):
        _metric_corners_numba(U, F[b], g00[b], g01[b], g11[b], A[b], d_stretch[b], M)
    G = corner_sums(F, len(U), corner_terms)
    _to_tangent_numba(U, G)
    B += G
    return B


def polish_gradient(U, F, g00, g01, g11, d_frob, k_area, k_area_shift, k_tow):
    """Vertex gradient (n, 3) of the polish objective from its per-face partials, projected to
    the tangent planes at U (unit vectors); ``k_area_shift`` is added to every ``k_area``."""
    def corner_terms(b, M):
        _polish_corners_numba(U, F[b], g00[b], g01[b], g11[b], d_frob[b], k_area[b],
                              float(k_area_shift), k_tow[b], M)
    B = corner_sums(F, len(U), corner_terms)
    _to_tangent_numba(U, B)
    return B


def lbfgs_first_loop(grad, S, Y, rho, order):
    """The two-loop recursion's first loop without K^{-1} q: (alphas (k,) float64, s . y of the
    newest pair), for :func:`lbfgs_second_loop` (arguments as :func:`lbfgs_two_loop`'s)."""
    memory = S.shape[0]
    alphas = np.empty(len(order))
    sy = _lbfgs_first_loop_numba(grad.reshape(-1), S.reshape(memory, -1), Y.reshape(memory, -1),
                                 rho, order, alphas)
    return alphas, sy


def lbfgs_second_loop(K_grad, U, S, Y, KY, rho, order, first):
    """-H grad, (n, 3) float64, from :func:`lbfgs_first_loop`'s ``first`` of the same pairs."""
    memory = S.shape[0]
    z = np.empty(K_grad.size)
    alphas, sy = first
    _lbfgs_second_loop_numba(K_grad.reshape(-1), U.reshape(-1), S.reshape(memory, -1),
                             Y.reshape(memory, -1), KY.reshape(memory, -1), rho, order, alphas,
                             float(sy), z)
    return z.reshape(K_grad.shape)


def lbfgs_two_loop(grad, K_grad, U, S, Y, KY, rho, order):
    """-H grad by the L-BFGS two-loop recursion with H0 = gamma P_T K^{-1}, (n, 3) float64.

    ``S, Y, KY`` (memory, n, 3) hold the pairs s, y and K^{-1} y, ``rho``
    (memory,) their 1 / (y . s), ``order`` (k,) int64 the rows in use from
    the oldest to the newest; ``K_grad`` = K^{-1} grad; P_T projects onto
    the tangent planes at U.  Two passes per pair, no temporaries but q and
    K^{-1} q (the numpy recursion took 4.8 ms of a 22 ms iteration on bunny_hr).
    """
    first = lbfgs_first_loop(grad, S, Y, rho, order)
    return lbfgs_second_loop(K_grad, U, S, Y, KY, rho, order, first)


def safe_halvings(U, D, F, step, max_halvings):
    """:func:`.turning.safe_halvings`, compiled (the same result)."""
    grid = step * 0.5 ** np.arange(max_halvings + 1)
    worst = max(run_split(lambda b: _turning_grid_numba(U, D, F[b], float(step), grid,
                                                         int(max_halvings)), len(F)))
    return halvings_before(int(worst), max_halvings)
