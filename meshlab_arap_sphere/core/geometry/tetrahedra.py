"""Reference tetrahedra of the paper (Sec. 5, Fig. 4): each triangle laid isometrically
on the sphere of radius r, with the origin as the fourth vertex.

The planar layout of every triangle does not depend on r and is computed once
(:func:`triangle_layouts`); :func:`reference_tetrahedra` places it on a sphere.
"""
import numpy as np

def triangle_layouts(V, F):
    """Planar layout of every triangle, the radius-independent part of Fig. 4.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64

    Returns
    -------
    layout : (m, 10) float64
        Columns ``l1, x2, y2`` (corners at (0, 0), (l1, 0), (x2, y2)),
        ``cx, cy, rho2`` (circumcentre and squared circumradius),
        ``gx, gy, rg2`` (centroid and mean squared corner distance to it) and
        ``cross`` (twice the area).
    """
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = b - a, c - a
    l1 = np.linalg.norm(e1, axis=1)
    cross = np.linalg.norm(np.cross(e1, e2), axis=1)
    x2 = np.einsum("ij,ij->i", e2, e1) / l1
    y2 = cross / l1
    # circumcentre of (0,0), (l1,0), (x2,y2)
    cx = 0.5 * l1
    cy = (x2 * x2 + y2 * y2 - x2 * l1) / (2.0 * y2)
    rho2 = cx * cx + cy * cy
    gx, gy = (l1 + x2) / 3.0, y2 / 3.0
    rg2 = ((gx * gx + gy * gy) + ((l1 - gx) ** 2 + gy * gy) + ((x2 - gx) ** 2 + (y2 - gy) ** 2)) / 3.0
    return np.stack([l1, x2, y2, cx, cy, rho2, gx, gy, rg2, cross], axis=1)


def reference_tetrahedra(V, F, radius, layout=None):
    """Each triangle laid isometrically on the sphere, apex at the origin.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    radius : float
    layout : (m, 10) float64, optional
        :func:`triangle_layouts` of (V, F), when already computed.

    Returns
    -------
    X : (m, 3, 3) float64
        Columns are the reference positions of the triangle's three corners
        (in a local frame: the frame does not matter, R absorbs it).
    volume : (m,) float64
        Volume of the tetrahedron (triangle, origin), the weight V_T of Eq. 4.

    Notes
    -----
    The triangle's circumcentre lies on the axis through the origin, at height
    h = sqrt(r^2 - rho^2) (rho the circumradius), so its corners are at
    distance r.  A sliver's circumcentre is far outside the triangle; when
    rho > r / 2 the centroid is put on the axis instead (corners then at about
    distance r), which keeps the tetrahedron well shaped.
    """
    L = triangle_layouts(V, F) if layout is None else layout
    l1, x2, y2, cx, cy, rho2, gx, gy, rg2, cross = L.T
    r2 = radius * radius
    use_circ = rho2 <= 0.25 * r2
    centre_x = np.where(use_circ, cx, gx)
    centre_y = np.where(use_circ, cy, gy)
    h = np.where(use_circ, np.sqrt(np.maximum(r2 - rho2, 0.0)),
                 np.sqrt(np.maximum(r2 - rg2, 0.25 * r2)))
    X = np.empty((len(L), 3, 3))
    X[:, 0, 0] = -centre_x
    X[:, 0, 1] = l1 - centre_x
    X[:, 0, 2] = x2 - centre_x
    X[:, 1, 0] = -centre_y
    X[:, 1, 1] = -centre_y
    X[:, 1, 2] = y2 - centre_y
    X[:, 2, :] = h[:, None]
    volume = h * cross / 6.0              # (1/3) * base area (cross/2) * height
    return X, volume
