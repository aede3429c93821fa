"""Charts of the unit sphere: stereographic projections and rotations to the pole."""
import numpy as np


def inverse_stereographic(xy):
    """(n, 2) plane -> (n, 3) unit sphere; the plane's infinity is the north pole."""
    r2 = np.einsum("ij,ij->i", xy, xy)
    return np.c_[2.0 * xy, r2 - 1.0] / (r2 + 1.0)[:, None]


def stereographic_from_south(U):
    """(n, 3) unit sphere -> (n, 2) plane, the north pole going to the origin."""
    return U[:, :2] / (1.0 + U[:, 2])[:, None]


def inverse_stereographic_from_south(xy):
    """(n, 2) plane -> (n, 3) unit sphere, inverse of :func:`stereographic_from_south`."""
    r2 = np.einsum("ij,ij->i", xy, xy)
    return np.c_[2.0 * xy, 1.0 - r2] / (1.0 + r2)[:, None]


def rotation_to_north(direction):
    """(3, 3) rotation taking the unit vector ``direction`` to (0, 0, 1)."""
    d = direction / np.linalg.norm(direction)
    north = np.array([0.0, 0.0, 1.0])
    axis = np.cross(d, north)
    s, c = np.linalg.norm(axis), float(d @ north)
    if s < 1e-15:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * (K @ K)
