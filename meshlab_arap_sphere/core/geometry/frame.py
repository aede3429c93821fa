"""The canonical frame of a sphere map: the same shape gives the same sphere.

A sphere map is defined up to a rotation of the sphere, and the start decides
which (its pole, its decimation order, the input's placement).  Remeshes of
two copies of one shape correspond vertex for vertex only if their spheres
are turned alike.  The rule here:

1. the sphere is turned to face like the model: by the rotation that best
   aligns its points with the model's directions from its area centroid
   (orthogonal Procrustes, area weighted; :func:`model_alignment`), which every
   written sphere gets (``MappingOptions.frame``);
2. a remesh samples the sphere at an icosphere laid in the model's principal
   frame (:func:`principal_frame`): the area-weighted second moments of the
   surface about its area centroid, axes by decreasing moment; each axis
   points to the side of the larger third moment (the heavier tail), and
   where that is too small to tell (a shape symmetric about the plane) the
   first two axes fix the third by the right-hand rule and a symmetric first
   or second axis keeps its eigenvector's sign, both reported.

The written sphere then turns with the model, and the remesh with it: a
rotation, translation, vertex order or triangulation of the model changes
the remesh only as much as it changes the map itself.
"""
from __future__ import annotations

import numpy as np

from .faces import doubled_areas

#: a third moment under this fraction of (second moment)^(3/2) does not decide an axis' sign
SKEW_TIE = 1e-3


def vertex_area_weights(V, F):
    """Mesh area carried by each vertex (a third of every incident face).

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64

    Returns
    -------
    (n,) float64
        Non-negative, summing to 1.
    """
    weights = np.bincount(F.ravel(), weights=np.repeat(doubled_areas(V, F) / 6.0, 3),
                          minlength=len(V))
    return weights / weights.sum()


def principal_frame(V, F):
    """The model's principal frame (rule 1 of the module docstring).

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64

    Returns
    -------
    centre : (3,) float64
        Area centroid.
    axes : (3, 3) float64
        Rows: the principal axes, a right-handed orthonormal frame.
    ties : list of int
        Axes whose sign the third moment could not decide.
    """
    weights = vertex_area_weights(V, F)
    centre = weights @ V
    X = V - centre
    moments = (X * weights[:, None]).T @ X
    values, vectors = np.linalg.eigh(moments)
    axes = vectors[:, ::-1].T.copy()
    values = values[::-1]
    ties = []
    for k in range(3):
        projection = X @ axes[k]
        skew = float(weights @ projection ** 3)
        if abs(skew) > SKEW_TIE * max(values[k], 1e-300) ** 1.5:
            axes[k] *= np.sign(skew)
        else:
            ties.append(k)
    if np.linalg.det(axes) < 0:              # right-handed: the least decided axis gives way
        axes[ties[-1] if ties else 2] *= -1.0
    return centre, axes, ties


def model_alignment(V, F, U):
    """The rotation that turns the sphere map ``U`` to face like the model.

    Parameters
    ----------
    V : (n, 3) float64
        The mesh.
    F : (m, 3) int64
    U : (n, 3) float64
        Its sphere map, centred at the origin.

    Returns
    -------
    R : (3, 3) float64
        Proper rotation minimising the area-weighted squared distance between
        the points ``U @ R.T / |U|`` and the model's directions from its area
        centroid (orthogonal Procrustes).
    residual_degrees : float
        The area-weighted RMS angle between them after the rotation: how far
        the map is from the radial projection.
    """
    V = np.asarray(V, dtype=np.float64)
    weights = vertex_area_weights(V, F)
    target = V - (weights @ V) / weights.sum()
    target /= np.maximum(np.linalg.norm(target, axis=1), 1e-300)[:, None]
    sphere = np.asarray(U, dtype=np.float64)
    sphere = sphere / np.linalg.norm(sphere, axis=1)[:, None]
    # the polar factor of sum_i w_i t_i u_i^T, kept proper
    left, _, right = np.linalg.svd((target * weights[:, None]).T @ sphere)
    R = left @ np.diag([1.0, 1.0, np.sign(np.linalg.det(left @ right))]) @ right
    cosines = np.clip(np.einsum("ij,ij->i", sphere @ R.T, target), -1.0, 1.0)
    residual = float(np.degrees(np.sqrt(weights @ np.arccos(cosines) ** 2 / weights.sum())))
    return R, residual


def in_frame(V, F, U, frame):
    """``U`` turned to face like the model when ``frame`` is 'model' (rule 1), else ``U``.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    U : (n, 3) float64
    frame : str
        'model' or 'start' (``MappingOptions.frame``).

    Returns
    -------
    U : (n, 3) float64
    info : dict
        ``frame``, and for 'model' the ``rotation`` applied (3x3, rows) and
        ``residual_degrees`` (:func:`model_alignment`).
    """
    if frame != "model":
        return U, {"frame": frame}
    R, residual = model_alignment(V, F, U)
    return U @ R.T, {"frame": frame, "rotation": R.tolist(), "residual_degrees": residual}
