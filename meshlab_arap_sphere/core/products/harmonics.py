"""Spherical-harmonic descriptors of a mapped surface (SPHARM): x, y, z as functions on the sphere.

A certified sphere map makes the surface three functions on the unit sphere.
Their coefficients in the real orthonormal spherical harmonics Y_lm (l <= L,
|m| <= l; scipy's ``sph_harm_y``) are fitted by least squares at the map's
vertices, each weighted by its share of the sphere's area, degree by degree
(the fit of degree l uses the first (l + 1)^2 functions), so the weighted
residual never rises with the degree.  Two maps in one frame (:mod:`.frame`)
give comparable coefficients.
"""
from __future__ import annotations

import numpy as np

from ..geometry.frame import vertex_area_weights

#: the degree used when none is asked for: 289 functions per coordinate
DEFAULT_DEGREE = 16


def real_harmonics(P, degree):
    """The real orthonormal spherical harmonics at unit vectors.

    Parameters
    ----------
    P : (k, 3) float64
        Points on the unit sphere.
    degree : int
        L >= 0.

    Returns
    -------
    (k, (L + 1)^2) float64
        Column l^2 + l + m holds Y_lm (m = -l..l): for m > 0 sqrt(2) (-1)^m Re Y_l^m,
        for m < 0 sqrt(2) (-1)^m Im Y_l^|m|, for m = 0 Y_l^0.
    """
    from scipy.special import sph_harm_y

    P = np.asarray(P, dtype=np.float64)
    polar = np.arccos(np.clip(P[:, 2], -1.0, 1.0))
    azimuth = np.arctan2(P[:, 1], P[:, 0])
    basis = np.empty((len(P), (degree + 1) ** 2))
    for l in range(degree + 1):
        basis[:, l * l + l] = sph_harm_y(l, 0, polar, azimuth).real
        for m in range(1, l + 1):
            value = sph_harm_y(l, m, polar, azimuth) * (np.sqrt(2.0) * (-1.0) ** m)
            basis[:, l * l + l + m] = value.real
            basis[:, l * l + l - m] = value.imag
    return basis


def sphere_vertex_weights(U, F):
    """(n,) float64: each vertex's share of the sphere's area (a third of its faces'), sum 1."""
    P = np.asarray(U, dtype=np.float64)
    P = P / np.linalg.norm(P, axis=1)[:, None]
    return vertex_area_weights(P, np.asarray(F, dtype=np.int64))


def fit_harmonics(V, U, degree=DEFAULT_DEGREE, weights=None):
    """Least-squares spherical-harmonic coefficients of the surface, degree by degree.

    Parameters
    ----------
    V : (n, 3) float64
        Surface positions.
    U : (n, 3) float64
        Their sphere map (any radius, centred at the origin).
    degree : int
        L >= 0; needs fewer than n unknowns, (L + 1)^2 < n.
    weights : (n,) float64, optional
        Quadrature weights (:func:`sphere_vertex_weights`); None: equal.

    Returns
    -------
    coefficients : ((L + 1)^2, 3) float64
        The degree-L fit of x, y, z.
    residuals : (L + 1,) float64
        Weighted RMS distance between the surface and the fit of each degree
        l = 0..L, at the vertices (input units).

    Raises
    ------
    ValueError
        A degree with as many unknowns as vertices or more.
    """
    V = np.asarray(V, dtype=np.float64)
    count = (degree + 1) ** 2
    if degree < 0 or count >= len(V):
        raise ValueError(f"degree {degree} needs {count} coefficients per coordinate; the mesh "
                         f"has {len(V)} vertices (at most degree {int(np.sqrt(len(V) - 1)) - 1})")
    P = np.asarray(U, dtype=np.float64)
    P = P / np.linalg.norm(P, axis=1)[:, None]
    w = np.full(len(V), 1.0 / len(V)) if weights is None else np.asarray(weights, float)
    w = w / w.sum()
    basis = real_harmonics(P, degree)
    weighted = basis * w[:, None]
    normal, rhs = weighted.T @ basis, weighted.T @ V
    residuals = np.empty(degree + 1)
    coefficients = None
    for l in range(degree + 1):
        k = (l + 1) ** 2
        coefficients = np.linalg.solve(normal[:k, :k], rhs[:k])
        error = V - basis[:, :k] @ coefficients
        residuals[l] = np.sqrt(w @ np.einsum("ij,ij->i", error, error))
    return coefficients, residuals


def reconstruct(coefficients, P, degree=None):
    """The surface of ``coefficients`` at sphere points, truncated to ``degree``.

    Parameters
    ----------
    coefficients : ((L + 1)^2, 3) float64
    P : (k, 3) float64
        Unit vectors, e.g. an icosphere's vertices.
    degree : int, optional
        Use the functions of degree <= this (default: all).

    Returns
    -------
    (k, 3) float64
    """
    full = int(round(np.sqrt(len(coefficients)))) - 1
    degree = full if degree is None else min(int(degree), full)
    return real_harmonics(P, degree) @ coefficients[:(degree + 1) ** 2]
