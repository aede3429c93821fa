"""The reference tetrahedra's inverses and volumes in one compiled pass per face.

:class:`.arap.ArapSphereSolver` needs, for every radius it tries, each
face's reference tetrahedron X_t (paper Sec. 5, Fig. 4;
:func:`.tetrahedra.reference_tetrahedra`), its inverse G_t (J_t = U_t G_t,
Eq. 4), G_t G_t^T (the entries of K, Eq. 10) and its volume.  In numpy the
tetrahedra and inverses are a chain of (m, 3, 3) temporaries (2.5 s a run at
537k vertices, levels included); here they are one pass, with the numpy
code's formulas in its order (bit-identical results).  Only used when numba
is installed.
"""
import math

import numpy as np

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
    _reference_numba(layout, float(radius), G, volume)
    return G, volume
