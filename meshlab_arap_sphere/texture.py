"""Spherical (longitude/latitude) wedge texture coordinates and a checker texture.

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

import os
import struct
import zlib

from .errors import MeshInputError

__all__ = ["lonlat_uv", "sphere_wedge_uv", "checker_image", "write_png", "write_uv_obj"]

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


def _atomic_write_bytes(path, data):
    from .meshio import atomic_output

    with atomic_output(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)


def write_png(path, image):
    """Write an 8-bit RGB or grey image as PNG (zlib only; atomic).

    Parameters
    ----------
    path : str
    image : (h, w, 3) or (h, w) uint8
    """
    import numpy as np

    image = np.ascontiguousarray(image, dtype=np.uint8)
    if image.ndim == 2:
        color_type, channels = 0, 1
    elif image.ndim == 3 and image.shape[2] == 3:
        color_type, channels = 2, 3
    else:
        raise ValueError(f"image must be (h, w) or (h, w, 3) uint8, got {image.shape}")
    h, w = image.shape[:2]
    raw = np.zeros((h, 1 + w * channels), dtype=np.uint8)   # filter byte 0 per row
    raw[:, 1:] = image.reshape(h, w * channels)

    def chunk(kind, body):
        return (struct.pack(">I", len(body)) + kind + body
                + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF))

    data = (b"\x89PNG\r\n\x1a\n"
            + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, color_type, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw.tobytes(), 9))
            + chunk(b"IEND", b""))
    _atomic_write_bytes(path, data)


def _rows(fmt, array):
    """``fmt`` applied to every row of a 2-D array, joined (no Python loop per row)."""
    array = array.reshape(len(array), -1)
    if len(array) == 0:
        return ""
    return (fmt * len(array)) % tuple(array.ravel().tolist())


def write_uv_obj(path, V, F, U, texture=None, *, return_info=False):
    """Write the mesh as OBJ with lon/lat wedge texture coordinates of its sphere map.

    Parameters
    ----------
    path : str
        Output ``.obj``.  With a texture, ``<stem>.mtl`` is written beside it
        (``mtllib`` + ``usemtl``, ``map_Kd`` the texture).
    V : (n, 3) float64
        Mesh positions (use the sphere ``U`` itself to texture the sphere).
    F : (m, 3) int
        Faces (shared by mesh and map).
    U : (n, 3) float64
        Sphere map.
    texture : None, 'checker' or str
        None: no material.  'checker': write ``<stem>_checker.png`` (see
        :func:`checker_image`) and reference it.  Any other string: an
        existing image file to reference (relative to the .obj's folder when
        possible).
    return_info : bool
        Also return the seam/pole counts and the written paths.

    Returns
    -------
    info : dict, only with ``return_info``
        ``seam_faces``, ``pole_corner_faces``, ``pole_interior_faces``,
        ``texcoords`` (distinct ``vt``), ``files`` (written paths).

    Raises
    ------
    MeshInputError
        Not an .obj path, missing directory, bad shapes or a missing texture file.
    """
    import numpy as np

    path = os.fspath(path)
    if os.path.splitext(path)[1].lower() != ".obj":
        raise MeshInputError(f"{path}: texture coordinates are written to an .obj file")
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise MeshInputError(f"{path}: output directory {directory} does not exist")
    V = np.asarray(V, dtype=np.float64)
    U = np.asarray(U, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if V.shape != U.shape or V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
        raise MeshInputError(f"V {V.shape}, U {U.shape} and F {F.shape}: expected (n, 3), (n, 3), (m, 3)")
    if len(F) and (F.min() < 0 or F.max() >= len(V)):
        raise MeshInputError(f"face indices span [{F.min()}, {F.max()}] but there are {len(V)} vertices")

    stem = os.path.splitext(os.path.basename(path))[0]
    files = []
    image_name = None
    if texture == "checker":
        image_name = stem + "_checker.png"
        write_png(os.path.join(directory, image_name), checker_image())
        files.append(os.path.join(directory, image_name))
    elif texture is not None:
        texture = os.fspath(texture)
        if not os.path.isfile(texture):
            raise MeshInputError(f"texture image not found: {texture}")
        image_name = os.path.relpath(os.path.abspath(texture), directory).replace(os.sep, "/")

    wedge, info = sphere_wedge_uv(U, F, return_info=True)
    flat = np.round(wedge.reshape(-1, 2), 12)
    vt, vt_index = np.unique(flat, axis=0, return_inverse=True)
    vt_index = vt_index.reshape(-1, 3) + 1
    faces = np.empty((len(F), 6), dtype=np.int64)
    faces[:, 0::2] = F + 1
    faces[:, 1::2] = vt_index
    header = "# meshlab-arap-sphere: longitude/latitude texture coordinates of the sphere map\n"
    if image_name is not None:
        mtl_name = stem + ".mtl"
        mtl = ("# meshlab-arap-sphere\nnewmtl sphere_uv\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nillum 1\n"
               f"map_Kd {image_name}\n")
        _atomic_write_bytes(os.path.join(directory, mtl_name), mtl.encode())
        files.append(os.path.join(directory, mtl_name))
        header += f"mtllib {mtl_name}\n"
    body = (header + _rows("v %.17g %.17g %.17g\n", V) + _rows("vt %.12g %.12g\n", vt)
            + ("usemtl sphere_uv\n" if image_name is not None else "")
            + _rows("f %d/%d %d/%d %d/%d\n", faces))
    _atomic_write_bytes(path, body.encode())
    files.insert(0, path)
    if return_info:
        info.update(texcoords=int(len(vt)), files=files)
        return info
    return None
