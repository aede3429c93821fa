"""Spherical-harmonic descriptors of a mapped surface (SPHARM): x, y, z as functions on the sphere.

A certified sphere map makes the surface three functions on the unit sphere.
Their coefficients in the real orthonormal spherical harmonics Y_lm (l <= L,
|m| <= l; scipy's ``sph_harm_y``) are fitted by least squares at the map's
vertices, each weighted by its share of the sphere's area, degree by degree
(the fit of degree l uses the first (l + 1)^2 functions), so the weighted
residual never rises with the degree.  Two maps in one frame (:mod:`.frame`)
give comparable coefficients.

The basis is scipy's (``sph_harm_y``, maintained with scipy, already a
dependency); ``pyshtools`` would add a compiled dependency for grids this fit
does not use (the map's vertices are scattered points, not a Driscoll-Healy
or Gauss-Legendre grid).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ...errors import HarmonicDegreeError
from ..geometry.frame import vertex_area_weights

#: the degree used when none is asked for: 289 functions per coordinate
DEFAULT_DEGREE = 16


#: points per block of scipy's all-degrees evaluation (its complex (L+1, 2L+1, block) table)
_BLOCK = 8192


def _complex_harmonics(degree):
    """A function (polar, azimuth) -> Y_l^m for l <= degree, m = -l..l, as [l, m] (m mod 2L+1)."""
    try:
        from scipy.special import sph_harm_y_all
    except ImportError:                   # scipy < 1.15: the same values, one (l, m) at a time
        from scipy.special import sph_harm

        def sph_harm_y_all(L, M, polar, azimuth):
            table = np.zeros((L + 1, 2 * M + 1, len(polar)), dtype=np.complex128)
            for l in range(L + 1):
                for m in range(-l, l + 1):
                    table[l, m] = sph_harm(m, l, azimuth, polar)
            return table
    return lambda polar, azimuth: sph_harm_y_all(degree, degree, polar, azimuth)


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
    (k, (L + 1)^2) float64, column-major
        Column l^2 + l + m holds Y_lm (m = -l..l): for m > 0 sqrt(2) (-1)^m Re Y_l^m,
        for m < 0 sqrt(2) (-1)^m Im Y_l^|m|, for m = 0 Y_l^0 (scipy's
        ``sph_harm_y_all``, in blocks of points).
    """
    P = np.asarray(P, dtype=np.float64)
    polar = np.arccos(np.clip(P[:, 2], -1.0, 1.0))
    azimuth = np.arctan2(P[:, 1], P[:, 0])
    evaluate = _complex_harmonics(degree)
    basis = np.empty((len(P), (degree + 1) ** 2), order="F")
    for start in range(0, len(P), _BLOCK):
        rows = slice(start, start + _BLOCK)
        table = evaluate(polar[rows], azimuth[rows])
        for l in range(degree + 1):
            basis[rows, l * l + l] = table[l, 0].real
            m = np.arange(1, l + 1)
            value = table[l, 1:l + 1] * (np.sqrt(2.0) * (-1.0) ** m)[:, None]
            basis[rows, l * l + l + m] = value.real.T
            basis[rows, l * l + l - m] = value.imag.T
    return basis


def sphere_vertex_weights(U, F):
    """(n,) float64: each vertex's share of the sphere's area (a third of its faces'), sum 1."""
    P = np.asarray(U, dtype=np.float64)
    P = P / np.linalg.norm(P, axis=1)[:, None]
    return vertex_area_weights(P, np.asarray(F, dtype=np.int64))


def _degree_check(degree, n):
    """Raise HarmonicDegreeError unless 0 <= degree and (degree + 1)^2 < n."""
    top = max(int(np.sqrt(max(n - 1, 0))) - 1, -1)
    if degree < 0:
        raise HarmonicDegreeError(f"degree {degree} is below 0 (this mesh of {n} vertices "
                                  f"carries degrees 0..{top})")
    count = (int(degree) + 1) ** 2
    if count >= n:
        raise HarmonicDegreeError(
            f"degree {degree} needs {count} coefficients per coordinate; the mesh has {n} "
            f"vertices (at most degree {top}: (L + 1)^2 < {n})")


def _nested_fits(V, U, degree, weights):
    """The basis, the weights and the least-squares fit of every degree 0..L.

    Returns ``(basis, w, fits)``: basis (n, (L + 1)^2) at the unit vectors of
    ``U``, w (n,) the normalised weights, and ``fits`` a list whose entry l is
    the ((l + 1)^2, 3) fit of degree l.  One Cholesky factor of the weighted
    normal matrix serves every degree (the factor of a leading block is the
    leading block of the factor): one factorisation, then two triangular
    solves per degree.
    """
    from scipy.linalg import solve_triangular
    from scipy.linalg.blas import dsyrk

    V = np.asarray(V, dtype=np.float64)
    _degree_check(degree, len(V))
    P = np.asarray(U, dtype=np.float64)
    P = P / np.linalg.norm(P, axis=1)[:, None]
    w = np.full(len(V), 1.0 / len(V)) if weights is None else np.asarray(weights, float)
    w = w / w.sum()
    basis = real_harmonics(P, degree)
    root = np.sqrt(w)
    weighted = np.asfortranarray(basis * root[:, None])
    try:        # the lower triangle of weighted^T weighted (BLAS syrk: half a product's work)
        factor = np.linalg.cholesky(dsyrk(1.0, weighted, trans=1, lower=1))
    except np.linalg.LinAlgError:
        raise HarmonicDegreeError(
            f"degree {degree}: the {basis.shape[1]} harmonics are linearly dependent at the "
            f"{len(V)} vertices' sphere points (too few or too clustered); lower the degree") from None
    projection = solve_triangular(factor, weighted.T @ (V * root[:, None]), lower=True)
    fits = [solve_triangular(factor[:(l + 1) ** 2, :(l + 1) ** 2].T, projection[:(l + 1) ** 2],
                             lower=False) for l in range(degree + 1)]
    return basis, w, fits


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
    HarmonicDegreeError
        A degree below 0 or with as many unknowns as vertices or more (also a
        ValueError).
    """
    V = np.asarray(V, dtype=np.float64)
    basis, w, fits = _nested_fits(V, U, degree, weights)
    residuals = np.empty(degree + 1)
    for l, coefficients in enumerate(fits):
        error = V - basis[:, :len(coefficients)] @ coefficients
        residuals[l] = np.sqrt(w @ np.einsum("ij,ij->i", error, error))
    return fits[-1], residuals


class HarmonicReport(NamedTuple):
    """:func:`harmonic_reconstruction_errors`' result (fields documented there)."""

    coefficients: np.ndarray
    rms_error: np.ndarray
    max_error: np.ndarray
    diagonal: float


def harmonic_reconstruction_errors(V, U, degree=DEFAULT_DEGREE, weights=None):
    """The reconstruction error of every degree 0..L, in units of the bounding-box diagonal.

    Parameters
    ----------
    V : (n, 3) float64
        Surface positions.
    U : (n, 3) float64
        Their sphere map (any radius, centred at the origin).
    degree : int
        L >= 0, (L + 1)^2 < n.
    weights : (n,) float64, optional
        Quadrature weights (:func:`sphere_vertex_weights`); None: equal.

    Returns
    -------
    HarmonicReport
        ``coefficients`` ((L + 1)^2, 3) float64: the degree-L fit (as
        :func:`fit_harmonics`); ``rms_error`` (L + 1,) float64: entry l the
        weighted RMS distance, at the vertices, between the surface and its
        own least-squares fit of degree l; ``max_error`` (L + 1,) float64: the
        largest such distance; both divided by ``diagonal``, the bounding-box
        diagonal of ``V`` (input units).

    Notes
    -----
    Each degree is refitted, not truncated: the fit of degree l is the
    least-squares fit with the first (l + 1)^2 functions, so ``rms_error``
    never rises with l (``max_error`` usually falls but need not).  The
    truncation of the degree-L fit (``reconstruct(c, P, l)``) is the same only
    where the weighted basis is orthogonal at the vertices; the refits cost no
    more (one factorisation, :func:`_nested_fits`).

    Raises
    ------
    HarmonicDegreeError
        A degree below 0 or too high for the vertex count.
    """
    V = np.asarray(V, dtype=np.float64)
    basis, w, fits = _nested_fits(V, U, degree, weights)
    diagonal = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    scale = 1.0 / diagonal if diagonal > 0 else 1.0
    rms, worst = np.empty(degree + 1), np.empty(degree + 1)
    for l, coefficients in enumerate(fits):
        error = V - basis[:, :len(coefficients)] @ coefficients
        squared = np.einsum("ij,ij->i", error, error)
        rms[l] = np.sqrt(w @ squared) * scale
        worst[l] = np.sqrt(squared.max()) * scale
    return HarmonicReport(fits[-1], rms, worst, diagonal)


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
