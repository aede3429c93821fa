"""The reference tetrahedra (layouts, inverses, volumes) and the radius step's energy, compiled.

:class:`.arap.ArapSphereSolver` needs, for every radius it tries, each
face's reference tetrahedron X_t (paper Sec. 5, Fig. 4;
:func:`.tetrahedra.reference_tetrahedra`), its inverse G_t (J_t = U_t G_t,
Eq. 4), G_t G_t^T (the entries of K, Eq. 10) and its volume.  In numpy the
tetrahedra and inverses are a chain of (m, 3, 3) temporaries (2.5 s a run at
537k vertices, levels included); here they are one pass, with the numpy
code's formulas in its order (bit-identical results), on large meshes a block of faces at a
time on the cores (:mod:`.blocks`: per-face outputs, so the same bits).  The radius step's
energy (:func:`radius_terms`, :func:`radius_energy`) is one pass for its
coefficients and then a light pass per radius tried.  Only used when numba is
installed.
"""
import math

import numpy as np

from .blocks import run_split
from .kernels import HAVE_NUMBA

if HAVE_NUMBA:
    from numba import njit

    @njit(cache=True, nogil=True, error_model="numpy")
    def _reference_numba(layout, radius, G, volume):
        r2 = radius * radius
        for t in range(layout.shape[0]):
            l1, x2, y2 = layout[t, 0], layout[t, 1], layout[t, 2]
            if layout[t, 5] <= 0.25 * r2:          # circumcentre on the axis
                ux, uy = layout[t, 3], layout[t, 4]
                h = math.sqrt(max(r2 - layout[t, 5], 0.0))
            else:                                  # a sliver: its centroid on the axis
                ux, uy = layout[t, 6], layout[t, 7]
                h = math.sqrt(max(r2 - layout[t, 8], 0.25 * r2))
            volume[t] = h * layout[t, 9] / 6.0
            a00, a01, a02 = -ux, l1 - ux, x2 - ux
            a10, a11, a12 = -uy, -uy, y2 - uy
            a20, a21, a22 = h, h, h
            c00 = a11 * a22 - a12 * a21            # cofactors, as linalg3.cofactor3
            c01 = a12 * a20 - a10 * a22
            c02 = a10 * a21 - a11 * a20
            det = a00 * c00 - a01 * (a10 * a22 - a12 * a20) + a02 * c02
            g = G[t]
            g[0, 0], g[1, 0], g[2, 0] = c00 / det, c01 / det, c02 / det
            g[0, 1] = (a02 * a21 - a01 * a22) / det
            g[1, 1] = (a00 * a22 - a02 * a20) / det
            g[2, 1] = (a01 * a20 - a00 * a21) / det
            g[0, 2] = (a01 * a12 - a02 * a11) / det
            g[1, 2] = (a02 * a10 - a00 * a12) / det
            g[2, 2] = (a00 * a11 - a01 * a10) / det

    @njit(cache=True, nogil=True, error_model="numpy")
    def _layouts_numba(V, F, out):
        # tetrahedra.triangle_layouts' operations in numpy's order (its norms sum x, y, z in
        # turn, its einsum x + z first): bit-identical layouts, so bit-identical K
        for t in range(F.shape[0]):
            i, j, k = F[t, 0], F[t, 1], F[t, 2]
            e10, e11, e12 = V[j, 0] - V[i, 0], V[j, 1] - V[i, 1], V[j, 2] - V[i, 2]
            e20, e21, e22 = V[k, 0] - V[i, 0], V[k, 1] - V[i, 1], V[k, 2] - V[i, 2]
            l1 = math.sqrt((e10 * e10 + e11 * e11) + e12 * e12)
            c0 = e11 * e22 - e12 * e21
            c1 = e12 * e20 - e10 * e22
            c2 = e10 * e21 - e11 * e20
            cross = math.sqrt((c0 * c0 + c1 * c1) + c2 * c2)
            x2 = ((e20 * e10 + e22 * e12) + e21 * e11) / l1
            y2 = cross / l1
            cx = 0.5 * l1
            cy = (x2 * x2 + y2 * y2 - x2 * l1) / (2.0 * y2)
            gx, gy = (l1 + x2) / 3.0, y2 / 3.0
            rg2 = ((gx * gx + gy * gy) + ((l1 - gx) ** 2 + gy * gy)
                   + ((x2 - gx) ** 2 + (y2 - gy) ** 2)) / 3.0
            out[t, 0], out[t, 1], out[t, 2], out[t, 3], out[t, 4] = l1, x2, y2, cx, cy
            out[t, 5], out[t, 6], out[t, 7] = cx * cx + cy * cy, gx, gy
            out[t, 8], out[t, 9] = rg2, cross

    @njit(cache=True, nogil=True, error_model="numpy")
    def _radius_terms_numba(D, F, layout, R, terms):
        for t in range(F.shape[0]):
            i, j, k = F[t, 0], F[t, 1], F[t, 2]
            l1, x2, y2 = layout[t, 0], layout[t, 1], layout[t, 2]
            for branch in range(2):                 # the circumcentre, the centroid on the axis
                ux, uy = layout[t, 3 + 3 * branch], layout[t, 4 + 3 * branch]
                a00, a01, a02 = -ux, l1 - ux, x2 - ux        # X at h = 1
                a10, a11, a12 = -uy, -uy, y2 - uy
                det = (a00 * (a11 - a12) - a01 * (a10 - a12) + a02 * (a10 - a11))
                # G = X^{-1} at h = 1 (its third column is divided by h at radius r)
                g = ((a11 - a12, a02 - a01, a01 * a12 - a02 * a11),
                     (a12 - a10, a00 - a02, a02 * a10 - a00 * a12),
                     (a10 - a11, a01 - a00, a00 * a11 - a01 * a10))
                alpha = beta = gamma = delta = 0.0
                for c in range(3):
                    di, dj, dk = D[i, c], D[j, c], D[k, c]
                    b0 = (di * g[0][0] + dj * g[1][0] + dk * g[2][0]) / det
                    b1 = (di * g[0][1] + dj * g[1][1] + dk * g[2][1]) / det
                    b2 = (di * g[0][2] + dj * g[1][2] + dk * g[2][2]) / det
                    alpha += b0 * b0 + b1 * b1
                    beta += b0 * R[t, c, 0] + b1 * R[t, c, 1]
                    gamma += b2 * b2
                    delta += b2 * R[t, c, 2]
                terms[t, 4 * branch], terms[t, 4 * branch + 1] = alpha, beta
                terms[t, 4 * branch + 2], terms[t, 4 * branch + 3] = gamma, delta
            kappa = 0.0
            for a in range(3):
                for b in range(3):
                    kappa += R[t, a, b] * R[t, a, b]
            terms[t, 8] = kappa

    @njit(cache=True, nogil=True, error_model="numpy")
    def _radius_energy_numba(terms, layout, radius):
        r2 = radius * radius
        total = 0.0
        for t in range(layout.shape[0]):
            if layout[t, 5] <= 0.25 * r2:
                h, b = math.sqrt(max(r2 - layout[t, 5], 0.0)), 0
            else:
                h, b = math.sqrt(max(r2 - layout[t, 8], 0.25 * r2)), 4
            e = (h * (r2 * terms[t, b] - 2.0 * radius * terms[t, b + 1] + terms[t, 8])
                 + r2 * terms[t, b + 2] / h - 2.0 * radius * terms[t, b + 3])
            total += layout[t, 9] / 6.0 * e
        return total


def reference_inverses(layout, radius):
    """G_t = X_t^{-1} and the volumes of the reference tetrahedra for ``radius``.

    Parameters
    ----------
    layout : (m, 10) float64
        :func:`.tetrahedra.triangle_layouts`.
    radius : float

    Returns
    -------
    G : (m, 3, 3) float64
    volume : (m,) float64
    """
    layout = np.ascontiguousarray(layout, dtype=np.float64)
    G, volume = np.empty((len(layout), 3, 3)), np.empty(len(layout))
    radius = float(radius)
    run_split(lambda b: _reference_numba(layout[b], radius, G[b], volume[b]), len(layout))
    return G, volume


def radius_terms(D, F, layout, R):
    """The coefficients of the radius step's energy at rotations R, (m, 9) float64.

    With the corners' directions ``D`` (n, 3) and the rotations ``R`` (m, 3, 3) fixed, a
    face's reference tetrahedron at radius r is X_t(r) = diag(1, 1, h_t(r)) X_t(1) (its
    corners' heights over the centre are all h), so G_t(r) = G_t(1) diag(1, 1, 1 / h); with
    A_t = D_t G_t(1), V_t ||r D_t G_t(r) - R_t||^2 is, per face,

        (area_t / 3) (h (r^2 alpha - 2 r beta + kappa) + r^2 gamma / h - 2 r delta),

    alpha = |a0|^2 + |a1|^2, beta = a0 . R0 + a1 . R1, gamma = |a2|^2, delta = a2 . R2 (a_k,
    R_k the k-th columns) and kappa = |R_t|^2.  Columns 0-3: alpha, beta, gamma, delta with
    the circumcentre on the axis, 4-7 with the centroid (:func:`.tetrahedra.reference_tetrahedra`
    picks one by the radius), 8: kappa.
    """
    terms = np.empty((len(F), 9))
    D, F = np.ascontiguousarray(D, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64)
    layout = np.ascontiguousarray(layout, dtype=np.float64)
    R = np.ascontiguousarray(R, dtype=np.float64)
    run_split(lambda b: _radius_terms_numba(D, F[b], layout[b], R[b], terms[b]), len(F))
    return terms


def radius_energy(terms, layout, radius):
    """The paper energy (Eq. 4) at ``radius`` from :func:`radius_terms`' coefficients, float."""
    return float(_radius_energy_numba(terms, np.ascontiguousarray(layout, dtype=np.float64),
                                      float(radius)))


def triangle_layouts(V, F):
    """As :func:`.tetrahedra.triangle_layouts` (each triangle's planar layout, (m, 10) float64),
    in one pass, bit-identical (docs/results.md, "The checks and the set-up")."""
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    out = np.empty((len(F), 10))
    run_split(lambda b: _layouts_numba(V, F[b], out[b]), len(F))
    return out
