"""Smooth deformations of a mesh that keep its connectivity (vertex i stays vertex i), and
midpoint subdivision (the original vertices stay the first ones): known correspondences for
the alignment tests (tests/test_alignment.py, tests/test_collection.py)."""
import numpy as np


def bend(V, angle=0.4, axis=2, up=1):
    """Bend along the coordinate ``axis`` into a circular arc of ``angle`` radians, towards ``up``."""
    V = np.array(V, dtype=np.float64)
    centre = V.mean(axis=0)
    radius = np.ptp(V[:, axis]) / angle
    theta = (V[:, axis] - centre[axis]) / radius
    height = V[:, up] - centre[up]
    V[:, axis] = centre[axis] + (radius - height) * np.sin(theta)
    V[:, up] = centre[up] + radius - (radius - height) * np.cos(theta)
    return V


def twist(V, angle=0.5, axis=2):
    """Twist about the coordinate ``axis``: ``angle`` radians from one end to the other."""
    V = np.array(V, dtype=np.float64)
    centre = V.mean(axis=0)
    a, b = [i for i in range(3) if i != axis]
    theta = angle * (V[:, axis] - centre[axis]) / np.ptp(V[:, axis])
    x, y = V[:, a] - centre[a], V[:, b] - centre[b]
    V[:, a] = centre[a] + np.cos(theta) * x - np.sin(theta) * y
    V[:, b] = centre[b] + np.sin(theta) * x + np.cos(theta) * y
    return V


def stretch(V, factors=(1.2, 0.9, 1.0)):
    """Non-uniform scale along the coordinate axes."""
    return np.asarray(V, dtype=np.float64) * np.asarray(factors)


def raise_arms(V, angle=0.4, start=0.2, width=0.15):
    """Limb motion: every part beyond |x| > ``start`` (a body's arms, x across, y up) turned about
    the z axis through the shoulder height, blended smoothly over ``width``."""
    V = np.array(V, dtype=np.float64)
    pivot_y = np.percentile(V[:, 1], 80)
    for side in (1.0, -1.0):
        s = np.clip((side * V[:, 0] - start) / width, 0.0, 1.0)
        theta = side * angle * s * s * (3.0 - 2.0 * s)
        x, y = V[:, 0] - side * start, V[:, 1] - pivot_y
        V[:, 0] = side * start + np.cos(theta) * x - np.sin(theta) * y
        V[:, 1] = pivot_y + np.sin(theta) * x + np.cos(theta) * y
    return V


def midpoint_subdivision(V, F):
    """(V', F'): every triangle split in four at its edge midpoints; V' starts with V."""
    V = np.asarray(V, dtype=np.float64)
    edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    keys, inverse = np.unique(edges[:, 0] * len(V) + edges[:, 1], return_inverse=True)
    ends = np.stack([keys // len(V), keys % len(V)], axis=1)
    W = np.vstack([V, 0.5 * (V[ends[:, 0]] + V[ends[:, 1]])])
    m = inverse.reshape(3, -1).T + len(V)
    a, b, c = F.T
    ab, bc, ca = m.T
    return W, np.vstack([np.c_[a, ab, ca], np.c_[b, bc, ab], np.c_[c, ca, bc], np.c_[ab, bc, ca]])


def random_rotation(seed):
    Q, R = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    Q *= np.sign(np.diag(R))
    return Q if np.linalg.det(Q) > 0 else -Q


def angles_degrees(A, B):
    """(n,) float64: the angle between the directions of rows of A and B."""
    A = A / np.linalg.norm(A, axis=1)[:, None]
    B = B / np.linalg.norm(B, axis=1)[:, None]
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", A, B), -1.0, 1.0)))
