"""Reading and writing meshes: OBJ, OFF, PLY and STL with this package's readers
(:mod:`.plainfiles`), the other formats with pymeshlab.

Precision kept by :func:`save_mesh`:

======  =========================================================
.ply    binary little endian, ``double`` x/y/z: bit-exact round trip
.obj    ASCII, 17 significant digits: exact round trip
.off    ASCII, 17 significant digits: exact round trip
.stl    binary float32 (about 1e-7 relative); the reader merges and renumbers vertices
======  =========================================================

.ply, .obj and .off without per-vertex or per-face quality are written by
:mod:`.plainfiles` (no pymeshlab import); the others, and PLY with quality,
by pymeshlab (measured with pymeshlab 2025.7.post1, double-precision build).
Faces come back identical for .ply, .obj and .off.

Polygons: the package's readers fan-triangulate faces of more than 3
corners and count them (:func:`read_mesh`; :func:`load_mesh` warns).
pymeshlab triangulates the other formats on loading, as MeshLab does.

pymeshlab quirks handled here
-----------------------------
* A failed pymeshlab call leaves global logger state behind that can later
  crash the interpreter; after every caught pymeshlab exception we run one
  successful filter on the same MeshSet (:func:`reset_after_failure`).
  A failed ``load_new_mesh`` also leaves the process's working directory in
  the file's folder; :func:`load_mesh` and :func:`save_mesh` restore it.
"""
from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import tempfile
import warnings

import numpy as np

from ..errors import ArapSphereError, MeshInputError, SphereMismatchError
from .plainfiles import PLAIN_FORMATS, read_plain, write_plain
from .polygons import MeshFile

__all__ = ["load_mesh", "read_mesh", "save_mesh", "atomic_output", "atomic_write_text", "atomic_write_bytes",
           "write_json", "jsonable", "OutputSet", "reset_after_failure", "SAVE_FORMATS",
           "STAGING_PREFIX", "load_sphere_for"]

#: Extensions that store triangle faces and that pymeshlab can write.
SAVE_FORMATS = (".ply", ".obj", ".off", ".stl", ".wrl", ".dae", ".x3d")

_MAX_MESSAGE = 160
#: name prefix of the hidden folders :class:`OutputSet` stages files in
STAGING_PREFIX = ".arap-sphere-staging."


def short_error(exc: BaseException) -> str:
    """First meaningful line(s) of a pymeshlab exception, shortened."""
    text = " ".join(line.strip() for line in str(exc).splitlines() if line.strip())
    text = re.sub(r"Unable to open file: \S+ ?", "", text)
    return text[:_MAX_MESSAGE] + ("..." if len(text) > _MAX_MESSAGE else "")


class _KeepCwd:
    """Restore the working directory: a failed ``load_new_mesh`` leaves it in the file's folder."""

    def __enter__(self):
        try:
            self.cwd = os.getcwd()
        except OSError:
            self.cwd = None
        return self

    def __exit__(self, *exc):
        if self.cwd is not None:
            try:
                if os.getcwd() != self.cwd:
                    os.chdir(self.cwd)
            except OSError:
                os.chdir(self.cwd)
        return False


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


def load_mesh(path):
    """Read a triangle mesh's positions and faces, in the file's vertex order.

    Parameters
    ----------
    path : str or os.PathLike
        .obj, .off, .ply, .stl (this package's readers) or any other format
        pymeshlab reads. Texture coordinates and normals are ignored (no seam
        splitting); polygons are fan-triangulated, with a warning.

    Returns
    -------
    V : (n, 3) float64 vertex positions.
    F : (m, 3) int64 triangle faces.

    Raises
    ------
    MeshInputError
        See :func:`read_mesh`.
    """
    mesh = read_mesh(path)
    if mesh.polygons:
        warnings.warn(mesh.triangulation_note(os.path.basename(os.fspath(path))), stacklevel=2)
    return mesh.V, mesh.F


def read_mesh(path) -> MeshFile:
    """The mesh in ``path`` with what reading it did (polygons triangulated), without warning.

    Returns
    -------
    MeshFile
        V (n, 3) float64, F (m, 3) int64, ``polygons`` (faces of more than 3
        corners that were triangulated), ``reader``.

    Raises
    ------
    MeshInputError
        Missing or empty file, a directory, unsupported format, unreadable
        content (with the line and token for text formats), no faces (point
        cloud), non-finite coordinates, or all vertices at one position.
    """
    path = os.fspath(path)
    name = os.path.basename(path)
    if not os.path.exists(path):
        raise MeshInputError(f"{path}: no such file")
    if os.path.isdir(path):
        raise MeshInputError(f"{path}: is a directory, not a mesh file")
    if os.path.getsize(path) == 0:
        raise MeshInputError(f"{name}: the file is empty")
    mesh = read_plain(path)
    if mesh is None:
        mesh = _read_with_pymeshlab(path, name)
    _refuse_coincident(name, mesh.V)
    return mesh


def _read_with_pymeshlab(path, name) -> MeshFile:
    """MeshFile of a format this package has no reader for (pymeshlab triangulates on loading)."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    try:
        with _KeepCwd():
            ms.load_new_mesh(path)
    except Exception as exc:  # pymeshlab raises PyMeshLabException (no public class)
        with _KeepCwd():
            reset_after_failure(ms)
        raise MeshInputError(f"{name}: cannot be read as a mesh ({short_error(exc)})") from None
    try:
        mesh = ms.current_mesh()
        V = np.array(mesh.vertex_matrix(), dtype=np.float64, order="C")
        F = np.array(mesh.face_matrix(), dtype=np.int64, order="C")
    finally:
        ms.clear()
    if len(V) == 0:
        raise MeshInputError(f"{name}: the file contains no vertices")
    if len(F) == 0:
        raise MeshInputError(f"{name}: the file contains {len(V)} vertices but no faces (a point cloud?)")
    bad = ~np.isfinite(V).all(axis=1)
    if bad.any():
        raise MeshInputError(f"{name}: {int(bad.sum())} vertices have coordinates that are not finite "
                             f"numbers (vertex {int(np.flatnonzero(bad)[0]) + 1}: "
                             f"{V[bad][0].tolist()})")
    return MeshFile(V, F, 0, "pymeshlab")


def _refuse_coincident(name, V, why=""):
    """MeshInputError when all of the (n, 3) vertices ``V`` (n > 1) are at one position."""
    if len(V) > 1 and not (V != V[0]).any():            # np.ptp(axis=0) is 10x slower
        raise MeshInputError(
            f"{name}: all {len(V)} vertices are at the same position {V[0].tolist()}{why}")


def load_sphere_for(V, F, sphere_path):
    """Read a sphere mesh and check that it maps ``(V, F)``; return its (U, F_s).

    Raises
    ------
    SphereMismatchError
        Other vertex count or faces than ``(V, F)``.
    """
    U, F_s = load_mesh(sphere_path)
    name = os.path.basename(sphere_path)
    if len(U) != len(V):
        raise SphereMismatchError(
            f"{name} has {len(U)} vertices but the cleaned input has {len(V)}: it is not this "
            "mesh's sphere map (write it with `arap-sphere run INPUT -o SPHERE`)")
    same = len(F_s) == len(F) and np.array_equal(
        np.unique(np.sort(F_s, axis=1), axis=0), np.unique(np.sort(F, axis=1), axis=0))
    if not same:
        raise SphereMismatchError(
            f"{name} has {len(F_s)} faces that are not the cleaned input's {len(F)} faces: it is "
            "not this mesh's sphere map")
    return U, F_s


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


@contextlib.contextmanager
def atomic_output(path, suffix=None):
    """Context manager yielding a temporary path beside ``path``; on success the
    file gets the usual permissions (0666 less the umask; mkstemp makes 0600) and
    is renamed onto ``path`` in one step, on any failure it is removed.

    Parameters
    ----------
    path : str
        Final file name.
    suffix : str, optional
        Suffix of the temporary name (writers that pick the format by extension
        need the real one); default ``.tmp``.
    """
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    try:
        fd, tmp = tempfile.mkstemp(dir=directory, prefix="." + os.path.basename(path) + ".",
                                   suffix=suffix or ".tmp")
    except OSError as exc:
        raise ArapSphereError(f"{path}: cannot write ({exc.strerror})") from None
    os.close(fd)
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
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

    if ext in PLAIN_FORMATS and vertex_quality is None and face_quality is None:
        try:
            with atomic_output(path, suffix=ext) as tmp:
                write_plain(tmp, V, F)
        except OSError as exc:
            raise MeshInputError(f"{os.path.basename(path)}: cannot write ({exc.strerror})") from None
        return
    import pymeshlab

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

    ms = pymeshlab.MeshSet()
    try:
        with atomic_output(path, suffix=ext) as tmp:
            try:
                ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F, **mesh_kwargs), "mesh")
                with _KeepCwd():
                    _save_with_pymeshlab(ms, tmp, flags)
            except Exception as exc:
                with _KeepCwd():
                    reset_after_failure(ms)
                raise MeshInputError(f"{os.path.basename(path)}: pymeshlab could not write it "
                                     f"({short_error(exc)})") from None
            if not os.path.exists(tmp) or os.path.getsize(tmp) == 0:
                raise MeshInputError(f"{os.path.basename(path)}: pymeshlab wrote nothing")
    finally:
        ms.clear()


def atomic_write_text(path, text: str, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically (temporary file in the same directory + ``os.replace``).

    Raises
    ------
    ArapSphereError
        The directory does not exist or is not writable; no partial file is left.
    """
    try:
        with atomic_output(path) as tmp:
            with open(tmp, "w", encoding=encoding) as fh:
                fh.write(text)
                fh.flush()
                os.fsync(fh.fileno())
    except OSError as exc:
        raise ArapSphereError(f"{path}: cannot write ({exc.strerror})") from None


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_output`)."""
    with atomic_output(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)


def jsonable(value):
    """``value`` with numpy scalars and arrays made plain, and non-finite floats None."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return jsonable(value.item())
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def write_json(path, value) -> None:
    """Write :func:`jsonable` ``value`` as indented JSON, atomically."""
    atomic_write_text(path, json.dumps(jsonable(value), indent=1))


class OutputSet:
    """Write several output files all or nothing.

    Inside the ``with`` block every writer writes to :meth:`stage`'s path, a
    file of the same name in a hidden staging folder beside the final one
    (same filesystem; files a writer puts beside it, such as an .obj's .mtl,
    land there too).  When the block ends normally every staged file is
    renamed onto its final name; when it raises, the staging folders are
    removed and no file that existed before is touched.

    Examples
    --------
    >>> with OutputSet() as out:
    ...     save_mesh(out.stage("a.ply"), V, F)
    ...     write_json(out.stage("a.json"), report)
    """

    def __init__(self):
        self._folders = {}          # final directory -> staging folder

    def stage(self, path):
        """The staging path of the final output ``path`` (its directory must exist)."""
        path = os.fspath(path)
        directory = os.path.dirname(os.path.abspath(path))
        folder = self._folders.get(directory)
        if folder is None:
            try:
                folder = tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=directory)
            except OSError as exc:
                raise ArapSphereError(f"{path}: cannot write ({exc.strerror})") from None
            self._folders[directory] = folder
        return os.path.join(folder, os.path.basename(path))

    def commit(self):
        """Rename every staged file onto its final name; return the final paths."""
        written = []
        for directory, folder in self._folders.items():
            for name in sorted(os.listdir(folder)):
                final = os.path.join(directory, name)
                os.replace(os.path.join(folder, name), final)
                written.append(final)
        self.discard()
        return written

    def discard(self):
        """Remove the staging folders and what is in them."""
        for folder in self._folders.values():
            shutil.rmtree(folder, ignore_errors=True)
        self._folders = {}

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *_exc):
        if exc_type is None:
            self.commit()
        else:
            self.discard()
        return False
