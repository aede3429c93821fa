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
* An OBJ whose ``v`` lines wrap numbers as ``name(number)`` (numpy >= 2's
  ``repr``: ``v np.float64(0.39) np.float64(-0.2) np.float64(0.1)``) is not
  given to pymeshlab: :func:`_read_wrapped_obj` parses its positions and
  triangles itself (non-finite coordinates, polygons and out-of-range indices
  are rejected with the fact).
* A failed pymeshlab call leaves global logger state behind that can later
  crash the interpreter; after every caught pymeshlab exception we run one
  successful filter on the same MeshSet (:func:`reset_after_failure`).
  A failed ``load_new_mesh`` also leaves the process's working directory in
  the file's folder; :func:`load_mesh` and :func:`save_mesh` restore it.
"""
from __future__ import annotations

import contextlib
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


#: ``name(number)`` as numpy >= 2 prints a scalar: ``np.float64(0.5)``, ``float(1e-3)``.
_WRAPPED_NUMBER = r"[A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)*\([ \t]*([^()\s]*)[ \t]*\)"
#: A ``v`` line holding at least one wrapped number (checked on the raw bytes).
_WRAPPED_V_LINE = re.compile(
    rb"^[ \t]*v[ \t][^\n]*?" + _WRAPPED_NUMBER.encode(), re.M)
_OBJ_VF_LINE = re.compile(r"^[ \t]*([vf])[ \t]+([^\n]*?)[ \t\r]*$", re.M)


def _has_wrapped_numbers(path: str) -> bool:
    """True if an OBJ file's ``v`` lines contain ``name(number)`` tokens."""
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError:
        return False
    return _WRAPPED_V_LINE.search(data) is not None


def _read_wrapped_obj(path: str, name: str):
    """Positions and triangles of an OBJ whose coordinates may be written as ``name(number)``.

    Only ``v`` and ``f`` lines are read (``vt``, ``vn``, groups, materials are
    ignored); ``f`` corners may be ``a``, ``a/b``, ``a//c`` or ``a/b/c``;
    positive indices number all ``v`` lines of the file, negative ones count
    back from the last ``v`` line before the face.

    Returns
    -------
    V : (n, 3) float64, F : (m, 3) int64 (0-based)

    Raises
    ------
    MeshInputError
        A coordinate that is not a finite number, a ``v`` line with fewer than
        3 numbers, a face with other than 3 corners, or a face index that is 0,
        not an integer, or outside the vertices defined before it.
    """
    with open(path, "rb") as fh:
        text = fh.read().decode("utf-8", "replace")
    kinds, bodies, line_of = [], [], []
    for match in _OBJ_VF_LINE.finditer(text):
        kinds.append(match.group(1))
        bodies.append(match.group(2))
        line_of.append(match.start())
    is_v = np.array([k == "v" for k in kinds], dtype=bool)

    def line_number(i):
        return text.count("\n", 0, line_of[i]) + 1

    # ---- vertices: unwrap name(number) in one pass over all v lines, then parse
    v_items = np.flatnonzero(is_v)
    v_text = re.sub(_WRAPPED_NUMBER, r"\1", "\n".join(bodies[i] for i in v_items))
    v_rows = v_text.split("\n") if len(v_items) else []
    rows = [row.split() for row in v_rows]
    short = [k for k, row in enumerate(rows) if len(row) < 3]
    if short:
        k = short[0]
        raise MeshInputError(
            f"{name}: line {line_number(v_items[k])}: vertex {k + 1} has fewer than 3 coordinates "
            f"({bodies[v_items[k]][:60]!r})")
    try:
        V = np.array([row[:3] for row in rows], dtype=np.str_).astype(np.float64).reshape(-1, 3)
    except ValueError:
        for k, row in enumerate(rows):
            try:
                [float(t) for t in row[:3]]
            except ValueError:
                raise MeshInputError(
                    f"{name}: line {line_number(v_items[k])}: vertex {k + 1} has a coordinate that "
                    f"is not a number ({bodies[v_items[k]][:60]!r})") from None
        raise
    bad = ~np.isfinite(V).all(axis=1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise MeshInputError(
            f"{name}: vertex {k + 1} (line {line_number(v_items[k])}) has coordinates {V[k].tolist()}, "
            f"not finite numbers ({int(bad.sum())} such vertices in all)")

    # ---- faces
    f_items = np.flatnonzero(~is_v)
    n_before = np.cumsum(is_v)[f_items]            # v lines defined before each face
    corners = [[t.split("/", 1)[0] for t in bodies[i].split()] for i in f_items]
    n_corners = np.array([len(c) for c in corners], dtype=np.int64)
    if (n_corners > 3).any():
        raise MeshInputError(
            f"{name}: {int((n_corners > 3).sum())} faces have more than 3 corners (e.g. quads): "
            "only triangle meshes are accepted; triangulate the mesh first")
    if (n_corners < 3).any():
        k = int(np.flatnonzero(n_corners < 3)[0])
        raise MeshInputError(
            f"{name}: line {line_number(f_items[k])}: face {k + 1} has {n_corners[k]} corners, "
            "a triangle needs 3")
    try:
        raw = np.array(corners, dtype=np.str_).astype(np.int64).reshape(-1, 3)
    except ValueError:
        k = next(k for k, c in enumerate(corners) if not all(re.fullmatch(r"[-+]?\d+", t) for t in c))
        raise MeshInputError(
            f"{name}: line {line_number(f_items[k])}: face {k + 1} has a vertex index that is "
            f"not an integer ({bodies[f_items[k]][:60]!r})") from None
    F = np.where(raw < 0, raw + n_before[:, None], raw - 1)   # 1-based, or relative when negative
    out_of_range = ((raw == 0) | (F < 0) | (F >= len(V))).any(axis=1)
    if out_of_range.any():
        k = int(np.flatnonzero(out_of_range)[0])
        j = int(np.flatnonzero((raw[k] == 0) | (F[k] < 0) | (F[k] >= len(V)))[0])
        raise MeshInputError(
            f"{name}: face {k + 1} (line {line_number(f_items[k])}: 'f {bodies[f_items[k]][:60]}') "
            f"refers to vertex {raw[k, j]}, which does not exist: the file has {len(V)} vertices "
            f"({int(n_before[k])} before this face); {int(out_of_range.sum())} such faces in all")
    return np.ascontiguousarray(V), np.ascontiguousarray(F, dtype=np.int64)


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

    ext = os.path.splitext(path)[1].lower()
    if ext == ".obj" and _has_wrapped_numbers(path):
        V, F = _read_wrapped_obj(path, name)
        if len(V) == 0:
            raise MeshInputError(f"{name}: the file contains no vertices")
        if len(F) == 0:
            raise MeshInputError(f"{name}: the file contains {len(V)} vertices but no faces (a point cloud?)")
        if len(V) > 1 and np.ptp(V, axis=0).max() == 0.0:
            raise MeshInputError(
                f"{name}: all {len(V)} vertices are at the same position {V[0].tolist()}")
        return V, F

    import pymeshlab

    ms = pymeshlab.MeshSet()
    try:
        with _KeepCwd():
            ms.load_new_mesh(path)
    except Exception as exc:  # pymeshlab raises PyMeshLabException (no public class)
        with _KeepCwd():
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
                                     f"({_short(exc)})") from None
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
