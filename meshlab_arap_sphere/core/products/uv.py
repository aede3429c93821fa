"""Spherical (longitude/latitude) wedge texture coordinates and a checker texture image.

``u = (longitude + pi) / (2 pi)``, ``v = (latitude + pi/2) / pi`` of the sphere
position of each corner (so ``v = 1`` is the north pole, at the top of an
image as OBJ's ``vt`` convention wants).  Two kinds of faces need care so that
no triangle stretches across the texture:

* **seam** faces straddle longitude +-180 deg: per face the corners' ``u`` are
  cut at the largest circular gap, i.e. the wrapped corners get ``u + 1``
  (values up to < 2).  The texture is meant to repeat in ``u``, which is
  OpenGL's default wrap mode and what MeshLab displays; the checker texture
  written here is periodic in ``u`` so ``u`` and ``u + 1`` look the same.
* **pole** faces: a corner at a pole has no longitude; it gets the mean ``u``
  of the face's two other (already unwrapped) corners.  A face that contains a
  pole in its interior (at most one per pole) cannot be unwrapped without
  distortion; it gets the minimal-span cut, and :func:`sphere_wedge_uv`
  reports how many there are.

numpy is imported inside the functions (``arap-sphere --help`` stays fast).
"""
from __future__ import annotations

__all__ = ["lonlat_uv", "sphere_wedge_uv", "checker_image"]

#: a corner whose distance from the polar axis is below this (unit sphere)
#: counts as being at the pole.
POLE_EPS = 1e-9


def lonlat_uv(U):
    """Longitude/latitude texture coordinates of sphere points.

    Parameters
    ----------
    U : (n, 3) float64
        Points of an origin-centred sphere (any radius).

    Returns
    -------
    uv : (n, 2) float64
        ``u`` in [0, 1) (longitude), ``v`` in [0, 1] (latitude, 1 at +z).
    at_pole : (n,) bool
        Points on the polar axis (longitude undefined; ``u`` is 0 there).
    """
    import numpy as np

    U = np.asarray(U, dtype=np.float64)
    r = np.linalg.norm(U, axis=1)
    X = U / r[:, None]
    rho = np.hypot(X[:, 0], X[:, 1])
    at_pole = rho < POLE_EPS
    u = (np.arctan2(X[:, 1], X[:, 0]) + np.pi) / (2.0 * np.pi)
    u = np.where(at_pole, 0.0, np.mod(u, 1.0))
    v = (np.arctan2(X[:, 2], rho) + 0.5 * np.pi) / np.pi
    return np.c_[u, v], at_pole


def sphere_wedge_uv(U, F, *, return_info=False):
    """Per-wedge lon/lat texture coordinates with seam and pole handling.

    Parameters
    ----------
    U : (n, 3) float64
        Sphere map (origin-centred).
    F : (m, 3) int
        Triangles.
    return_info : bool
        Also return ``{'seam_faces', 'pole_corner_faces', 'pole_interior_faces'}``.

    Returns
    -------
    wedge_uv : (m, 3, 2) float64
        Corner ``j`` of face ``f`` at ``wedge_uv[f, j]``; ``u`` in [0, 2)
        (seam faces have ``u > 1`` on their wrapped corners), ``v`` in [0, 1].
        Reshape to ``(3 m, 2)`` for pymeshlab's ``w_tex_coords_matrix``.
    info : dict, only with ``return_info``
    """
    import numpy as np

    F = np.asarray(F, dtype=np.int64)
    uv, at_pole = lonlat_uv(U)
    u = uv[F, 0].copy()                                   # (m, 3)
    v = uv[F, 1]
    pole = at_pole[F]                                     # (m, 3)
    pole_face = pole.any(axis=1)
    if pole_face.any():
        # a pole corner borrows a neighbour's u for the unwrap (replaced below)
        donor = np.argmin(pole, axis=1)                   # first non-pole corner
        u = np.where(pole, u[np.arange(len(F)), donor][:, None], u)
    # cut every face's corners at the largest circular gap of their u's
    s = np.sort(u, axis=1)
    gaps = np.stack([s[:, 1] - s[:, 0], s[:, 2] - s[:, 1], s[:, 0] + 1.0 - s[:, 2]], axis=1)
    cut = np.argmax(gaps, axis=1)                         # 2: no wrap; 0/1: wrap up to s[cut]
    threshold = np.where(cut == 2, -np.inf, s[np.arange(len(F)), np.minimum(cut, 1)])
    wrapped = u <= threshold[:, None]
    u = u + wrapped
    seam_faces = int(wrapped.any(axis=1).sum())
    if pole_face.any():
        others = np.where(pole, 0.0, u).sum(axis=1) / np.maximum((~pole).sum(axis=1), 1)
        u = np.where(pole, others[:, None], u)
    wedge = np.stack([u, v], axis=2)
    if not return_info:
        return wedge
    # faces whose interior contains a pole: the three corners go all round
    span = u.max(axis=1) - u.min(axis=1)
    interior = int(np.sum((span > 0.5) & ~pole_face))
    return wedge, {"seam_faces": seam_faces, "pole_corner_faces": int(pole_face.sum()),
                   "pole_interior_faces": interior}


def checker_image(width=1024, height=512, columns=16, rows=8, colors=((235, 235, 235), (40, 40, 40))):
    """A checkerboard for lon/lat texture coordinates.

    Parameters
    ----------
    width, height : int
        Pixels.
    columns, rows : int
        Squares across (longitude) and down (latitude); ``columns`` squares
        tile ``u`` in [0, 1], so the image is periodic in ``u``.
    colors : two RGB triples (0..255)

    Returns
    -------
    (height, width, 3) uint8
    """
    import numpy as np

    y, x = np.mgrid[0:height, 0:width]
    parity = ((x * columns) // width + (y * rows) // height) % 2
    palette = np.asarray(colors, dtype=np.uint8)
    image = palette[parity]
    # a red meridian at u = 0.5 (longitude 0) helps orientation
    image[:, (width // 2 - 1):(width // 2 + 1)] = (200, 30, 30)
    return image
