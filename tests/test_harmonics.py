"""Spherical-harmonic descriptors (core/products/harmonics.py), on shipped meshes only."""
import numpy as np
import pytest

from meshlab_arap_sphere import parametrize
from meshlab_arap_sphere.core.harmonics import (fit_harmonics, real_harmonics, reconstruct,
                                                sphere_vertex_weights)
from meshlab_arap_sphere.core.resample import icosphere
from meshlab_arap_sphere.mesh.io import load_mesh

from conftest import DATA, REPO

SHIPPED = [REPO / "samples" / "fish.obj", DATA / "spot.ply", DATA / "cat_1500.ply"]


@pytest.fixture(scope="module")
def spot_map():
    V, F = load_mesh(str(DATA / "spot.ply"))
    return V, parametrize(V, F)


def test_the_basis_is_orthonormal_on_the_sphere():
    P, F = icosphere(5)
    basis = real_harmonics(P, 6)
    gram = 4 * np.pi * (basis * sphere_vertex_weights(P, F)[:, None]).T @ basis
    assert np.abs(gram - np.eye(len(gram))).max() < 2e-3


def test_a_sphere_is_its_degree_one_harmonics():
    P, F = icosphere(3)
    coefficients, residuals = fit_harmonics(2.0 * P, P, 4, sphere_vertex_weights(P, F))
    assert residuals[0] > 1.0 and np.all(residuals[1:] < 1e-9)
    assert np.abs(coefficients[4:]).max() < 1e-9           # nothing above degree 1
    assert np.allclose(reconstruct(coefficients, P), 2.0 * P, atol=1e-9)


def test_coefficients_are_the_direct_least_squares_fit(spot_map):
    V, sphere = spot_map
    weights = sphere_vertex_weights(sphere.U, sphere.F)
    coefficients, residuals = fit_harmonics(V, sphere.U, 8, weights)
    P = sphere.U / np.linalg.norm(sphere.U, axis=1)[:, None]
    root = np.sqrt(weights)[:, None]
    direct, *_ = np.linalg.lstsq(real_harmonics(P, 8) * root, V * root, rcond=None)
    assert np.allclose(coefficients, direct, rtol=1e-7, atol=1e-9 * np.abs(direct).max())
    error = V - reconstruct(coefficients, P)
    assert residuals[-1] == pytest.approx(np.sqrt(weights @ (error ** 2).sum(axis=1)), rel=1e-9)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_reconstruction_error_falls_with_the_degree(path):
    V, F = load_mesh(str(path))
    sphere = parametrize(V, F, objective="sampling")
    _, residuals = fit_harmonics(V, sphere.U, 12, sphere_vertex_weights(sphere.U, sphere.F))
    assert np.all(np.diff(residuals) <= 1e-12 * residuals[0])
    diagonal = np.linalg.norm(V.max(axis=0) - V.min(axis=0))
    assert residuals[-1] < 0.05 * diagonal and residuals[-1] < 0.5 * residuals[2]


def test_too_high_a_degree_is_refused(spot_map):
    V, sphere = spot_map
    with pytest.raises(ValueError, match="coefficients per coordinate"):
        fit_harmonics(V[:50], sphere.U[:50], 8)
