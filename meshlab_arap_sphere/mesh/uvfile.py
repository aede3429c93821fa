"""Texture files of a sphere map: an .obj with longitude/latitude wedge texture
coordinates (and its material and checker image), and a minimal PNG writer.

The coordinates themselves are :func:`meshlab_arap_sphere.core.products.uv.sphere_wedge_uv`.
Every file is written atomically.
"""
from __future__ import annotations

import os
import struct
import zlib

from ..core.products.uv import checker_image, sphere_wedge_uv
from ..errors import MeshInputError
from .io import atomic_write_bytes

__all__ = ["write_png", "write_uv_obj"]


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
    atomic_write_bytes(path, data)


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
        atomic_write_bytes(os.path.join(directory, mtl_name), mtl.encode())
        files.append(os.path.join(directory, mtl_name))
        header += f"mtllib {mtl_name}\n"
    body = (header + _rows("v %.17g %.17g %.17g\n", V) + _rows("vt %.12g %.12g\n", vt)
            + ("usemtl sphere_uv\n" if image_name is not None else "")
            + _rows("f %d/%d %d/%d %d/%d\n", faces))
    atomic_write_bytes(path, body.encode())
    files.insert(0, path)
    if return_info:
        info.update(texcoords=int(len(vt)), files=files)
        return info
    return None
