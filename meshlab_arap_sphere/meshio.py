"""Reading and writing meshes with pymeshlab (the only I/O module).

Precision kept by :func:`save_mesh` (measured with pymeshlab 2025.7.post1,
double-precision build):

======  =========================================================
.ply    binary little endian, ``double`` x/y/z: bit-exact round trip
.obj    ASCII, 16 decimals after the point: about 1e-16 relative
.off    ASCII, 16 significant digits: about 1e-16 relative
.stl    binary float32 (about 1e-7 relative); the reader merges and renumbers vertices
======  =========================================================

Faces come back identical for .ply, .obj and .off.

pymeshlab quirks handled here
-----------------------------
* A vertex line pymeshlab cannot parse as finite numbers (``v nan nan nan``)
  is silently dropped together with its faces, and ``v np.float64(0.1) ...``
  is read as (0, 0, 0).  A face referring to a missing vertex is silently
  dropped.  :func:`load_mesh` compares the counts declared in the file (OBJ
  lines, OFF and PLY headers) with what was read, and rejects a mesh whose
  vertices all coincide.
* A failed pymeshlab call leaves global logger state behind that can later
  crash the interpreter; after every caught pymeshlab exception we run one
  successful filter on the same MeshSet (:func:`reset_after_failure`).
"""
from __future__ import annotations

import os
import re
import tempfile

import numpy as np

from .errors import ArapSphereError, MeshInputError

__all__ = ["load_mesh", "save_mesh", "atomic_write_text", "reset_after_failure", "SAVE_FORMATS"]

#: Extensions that store triangle faces and that pymeshlab can write.
SAVE_FORMATS = (".ply", ".obj", ".off", ".stl", ".wrl", ".dae", ".x3d")

_MAX_MESSAGE = 160


def _short(exc: BaseException) -> str:
    """First meaningful line(s) of a pymeshlab exception, shortened."""
    text = " ".join(line.strip() for line in str(exc).splitlines() if line.strip())
    text = re.sub(r"Unable to open file: \S+ ?", "", text)
    return text[:_MAX_MESSAGE] + ("..." if len(text) > _MAX_MESSAGE else "")


def reset_after_failure(ms) -> None:
    """Clear pymeshlab's global state left behind by a failed call on ``ms``.

    Loads a one-triangle mesh into ``ms`` and runs one successful filter
    (see notes "Robustness gotchas": the failed filter's logger redirection is
    only reset by the next successful filter on the same MeshSet).
    """
    import pymeshlab

    try:
        ms.clear()
        ms.add_mesh(pymeshlab.Mesh(np.eye(3), np.array([[0, 1, 2]], dtype=np.int32)), "reset")
        ms.get_topological_measures()
        ms.clear()
    except Exception:  # noqa: BLE001 - best effort; the original error is what matters
        pass


def _declared_counts(path: str, ext: str):
    """Vertex and face counts the file itself declares, or None when unknown.

    Returns
    -------
    n_vertices, n_faces : int or None each
    """
    try:
        if ext == ".obj":
            with open(path, "rb") as fh:
                data = b"\n" + fh.read()
            n_v = data.count(b"\nv ") + data.count(b"\nv\t")
            n_f = data.count(b"\nf ") + data.count(b"\nf\t")
            return n_v, n_f
        if ext == ".off":
            with open(path, "rb") as fh:
                head = fh.read(4096).decode("ascii", "replace")
            tokens = []
            for line in head.splitlines():
                line = line.split("#", 1)[0].strip()
                if line:
                    tokens.extend(line.split())
                if len(tokens) >= 4:
                    break
            if tokens and tokens[0].endswith("OFF"):
                numbers = tokens[1:3]
                if len(numbers) == 2 and all(t.isdigit() for t in numbers):
                    return int(numbers[0]), int(numbers[1])
            return None, None
        if ext == ".ply":
            with open(path, "rb") as fh:
                head = fh.read(65536)
            end = head.find(b"end_header")
            if end < 0:
                return None, None
            header = head[:end].decode("ascii", "replace")
            n_v = re.search(r"^element\s+vertex\s+(\d+)", header, re.M)
            n_f = re.search(r"^element\s+face\s+(\d+)", header, re.M)
            return (int(n_v.group(1)) if n_v else None), (int(n_f.group(1)) if n_f else None)
    except OSError:
        pass
    return None, None


def load_mesh(path):
    """Read a triangle mesh's positions and faces, in the file's vertex order.

    Parameters
    ----------
    path : str or os.PathLike
        Any format pymeshlab reads (.ply incl. tristrips, .obj, .off, .stl ...).
        Texture coordinates and normals are ignored (no seam splitting).

    Returns
    -------
    V : (n, 3) float64 vertex positions.
    F : (m, 3) int64 triangle faces.

    Raises
    ------
    MeshInputError
        Missing or empty file, unsupported format, unreadable content, no
        faces (point cloud), polygonal faces, or vertices/faces that
        pymeshlab silently dropped or could not parse.
    """
    path = os.fspath(path)
    name = os.path.basename(path)
    if not os.path.exists(path):
        raise MeshInputError(f"{path}: no such file")
    if os.path.isdir(path):
        raise MeshInputError(f"{path}: is a directory, not a mesh file")
    if os.path.getsize(path) == 0:
        raise MeshInputError(f"{name}: the file is empty")

    import pymeshlab

    ms = pymeshlab.MeshSet()
    try:
        ms.load_new_mesh(path)
    except Exception as exc:  # pymeshlab raises PyMeshLabException (no public class)
        reset_after_failure(ms)
        raise MeshInputError(f"{name}: cannot be read as a mesh ({_short(exc)})") from None
    try:
        mesh = ms.current_mesh()
        V = np.array(mesh.vertex_matrix(), dtype=np.float64, order="C")
        F = np.array(mesh.face_matrix(), dtype=np.int64, order="C")
        n_polygons = None
        if len(F):
            polygons = mesh.polygonal_face_list()
            n_polygons = len(polygons)
    finally:
        ms.clear()

    if len(V) == 0:
        raise MeshInputError(f"{name}: the file contains no vertices")
    if len(F) == 0:
        raise MeshInputError(f"{name}: the file contains {len(V)} vertices but no faces (a point cloud?)")
    if n_polygons is not None and n_polygons != len(F):
        n_big = sum(1 for p in polygons if len(p) > 3)
        raise MeshInputError(
            f"{name}: {n_big} faces have more than 3 corners (e.g. quads): only triangle meshes are "
            "accepted; triangulate the mesh first")

    if len(V) > 1 and np.all(np.isfinite(V)) and np.ptp(V, axis=0).max() == 0.0:
        raise MeshInputError(
            f"{name}: all {len(V)} vertices are at the same position {V[0].tolist()}: "
            "the coordinates could not be read")
    ext = os.path.splitext(path)[1].lower()
    declared_v, declared_f = _declared_counts(path, ext)
    if declared_v is not None and declared_v != len(V):
        raise MeshInputError(
            f"{name}: the file declares {declared_v} vertices but {len(V)} could be read "
            "(a coordinate is not a finite number?)")
    if declared_f is not None and declared_f != len(F):
        raise MeshInputError(
            f"{name}: the file declares {declared_f} faces but {len(F)} triangles could be read "
            "(a face refers to a missing vertex?)")
    return V, F


def _save_with_pymeshlab(ms, target: str, flags: dict) -> None:
    """save_current_mesh, dropping flags the format's writer does not know."""
    flags = dict(flags)
    for _ in range(len(flags) + 1):
        try:
            ms.save_current_mesh(target, **flags)
            return
        except Exception as exc:
            unknown = re.search(r"Parameter (\w+) not found", str(exc))
            if unknown and unknown.group(1) in flags:
                flags.pop(unknown.group(1))
                continue
            raise


def save_mesh(path, V, F, *, vertex_quality=None, face_quality=None) -> None:
    """Write a triangle mesh atomically (temporary file + ``os.replace``).

    Parameters
    ----------
    path : str or os.PathLike
        Output file; its extension chooses the format (see ``SAVE_FORMATS``).
    V : (n, 3) float64 vertex positions.
    F : (m, 3) int faces.
    vertex_quality : (n,) float64, optional
        Written as PLY ``quality`` per vertex (ignored by formats without it).
    face_quality : (m,) float64, optional
        Written as PLY ``quality`` per face.

    Raises
    ------
    MeshInputError
        Unsupported extension, missing output directory, bad array shapes, or
        pymeshlab failed to write.  No file (partial or temporary) is left.
    """
    import pymeshlab

    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in SAVE_FORMATS:
        raise MeshInputError(
            f"{os.path.basename(path)}: cannot save as '{ext or '(no extension)'}'; "
            f"use one of {', '.join(SAVE_FORMATS)}")
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise MeshInputError(f"{path}: output directory {directory} does not exist")
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or len(V) == 0:
        raise MeshInputError(f"cannot save: V has shape {V.shape} and F {F.shape}; expected (n, 3) and (m, 3)")
    if len(F) and (F.min() < 0 or F.max() >= len(V)):
        raise MeshInputError(f"cannot save: face indices span [{F.min()}, {F.max()}] but there are {len(V)} vertices")

    mesh_kwargs = {}
    if vertex_quality is not None:
        vertex_quality = np.ascontiguousarray(vertex_quality, dtype=np.float64).reshape(-1)
        if len(vertex_quality) != len(V):
            raise MeshInputError(f"vertex_quality has {len(vertex_quality)} values for {len(V)} vertices")
        mesh_kwargs["v_scalar_array"] = vertex_quality
    if face_quality is not None:
        face_quality = np.ascontiguousarray(face_quality, dtype=np.float64).reshape(-1)
        if len(face_quality) != len(F):
            raise MeshInputError(f"face_quality has {len(face_quality)} values for {len(F)} faces")
        mesh_kwargs["f_scalar_array"] = face_quality
    flags = dict(
        binary=True,
        save_vertex_color=False, save_vertex_normal=False, save_vertex_coord=False,
        save_vertex_flag=False, save_vertex_radius=False,
        save_vertex_quality=vertex_quality is not None,
        save_face_color=False, save_face_flag=False, save_face_quality=face_quality is not None,
        save_wedge_color=False, save_wedge_normal=False, save_wedge_texcoord=False,
        save_polygonal=False,
    )

    fd, tmp = tempfile.mkstemp(dir=directory, prefix="." + os.path.basename(path) + ".", suffix=ext)
    os.close(fd)
    ms = pymeshlab.MeshSet()
    try:
        try:
            ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F, **mesh_kwargs), "mesh")
            _save_with_pymeshlab(ms, tmp, flags)
        except Exception as exc:
            reset_after_failure(ms)
            raise MeshInputError(f"{os.path.basename(path)}: pymeshlab could not write it ({_short(exc)})") from None
        if not os.path.exists(tmp) or os.path.getsize(tmp) == 0:
            raise MeshInputError(f"{os.path.basename(path)}: pymeshlab wrote nothing")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    finally:
        ms.clear()


def atomic_write_text(path, text: str, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically (temporary file in the same directory + ``os.replace``).

    Raises
    ------
    ArapSphereError
        The directory does not exist or is not writable; no partial file is left.
    """
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    try:
        fd, tmp = tempfile.mkstemp(dir=directory, prefix="." + os.path.basename(path) + ".", suffix=".tmp")
    except OSError as exc:
        raise ArapSphereError(f"{path}: cannot write ({exc.strerror})") from None
    try:
        with os.fdopen(fd, "w", encoding=encoding) as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise ArapSphereError(f"{path}: cannot write ({exc.strerror})") from None
        raise
