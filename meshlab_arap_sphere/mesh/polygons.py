"""What a reader hands on: positions, faces of any corner count, and their fan triangulation."""
from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import MeshInputError

__all__ = ["MeshFile", "from_polygons"]


@dataclasses.dataclass(frozen=True)
class MeshFile:
    """A mesh as read from a file.

    Attributes
    ----------
    V : (n, 3) float64 positions, in the file's order.
    F : (m, 3) int64 triangles: the file's triangles, and its polygons fan-triangulated.
    polygons : int
        Faces of the file with more than 3 corners (each became corners - 2 triangles).
    reader : str
        'numpy' (this package's readers) or 'pymeshlab'.
    """

    V: np.ndarray
    F: np.ndarray
    polygons: int = 0
    reader: str = "numpy"

    def triangulation_note(self, name: str) -> str:
        """The sentence that tells the user about the triangulation ('' when there was none)."""
        if not self.polygons:
            return ""
        return (f"{name}: {self.polygons} faces with more than 3 corners were triangulated "
                f"(fan from each face's first corner): {len(self.F)} triangles")


def from_polygons(name, V, corners, counts, where=None) -> MeshFile:
    """MeshFile of positions and faces given as a flat corner list.

    Parameters
    ----------
    name : str
        The file's name, for messages.
    V : (n, 3) float64, finite.
    corners : (sum(counts),) int64 vertex indices, 0-based, face after face.
    counts : (k,) int64 corners of each face, all >= 3.
    where : callable(int) -> str, optional
        Where face ``i`` is in the file ('line 12'), for messages.

    Raises
    ------
    MeshInputError
        A corner outside ``[0, n)``, no vertices, or no faces.
    """
    V = np.ascontiguousarray(V, dtype=np.float64)
    if len(V) == 0:
        raise MeshInputError(f"{name}: the file contains no vertices")
    if len(counts) == 0:
        raise MeshInputError(f"{name}: the file contains {len(V)} vertices but no faces (a point cloud?)")
    bad = np.flatnonzero((corners < 0) | (corners >= len(V)))
    if len(bad):
        face = int(np.searchsorted(np.cumsum(counts), bad[0], side="right"))
        at = f" ({where(face)})" if where else ""
        raise MeshInputError(
            f"{name}: face {face + 1}{at} refers to vertex {int(corners[bad[0]])} (0-based), but the "
            f"file has {len(V)} vertices; {len(bad)} such corners in all")
    return MeshFile(V, fan_triangles(corners, counts), int(np.count_nonzero(counts > 3)))


def fan_triangles(corners, counts) -> np.ndarray:
    """(sum(counts - 2), 3) int64: face (c0, c1, ..., ck) as (c0, c1, c2), (c0, c2, c3), ...

    The order is the file's: each face's triangles in place of the face.
    """
    counts = np.asarray(counts, dtype=np.int64)
    corners = np.asarray(corners, dtype=np.int64)
    if np.all(counts == 3):
        return np.ascontiguousarray(corners).reshape(-1, 3)
    first = np.cumsum(counts) - counts                  # offset of each face's first corner
    per_face = counts - 2
    face = np.repeat(np.arange(len(counts)), per_face)
    k = np.arange(len(face)) - np.repeat(np.cumsum(per_face) - per_face, per_face)
    base = first[face]
    return np.stack([corners[base], corners[base + k + 1], corners[base + k + 2]], axis=1)
