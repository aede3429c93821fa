"""Spherical-harmonic descriptors (core/products/harmonics.py), on shipped meshes only."""
import numpy as np
import pytest

from meshlab_arap_sphere import parametrize
from meshlab_arap_sphere.core.harmonics import (fit_harmonics, harmonic_reconstruction_errors,
                                                real_harmonics, reconstruct, sphere_vertex_weights)
from meshlab_arap_sphere.core.resample import icosphere
from meshlab_arap_sphere.errors import HarmonicDegreeError
from meshlab_arap_sphere.mesh.io import load_mesh

from conftest import DATA, LARGE_CLEAN, MEDIUM_CLEAN, REPO, SMALL_CLEAN, shared_mesh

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
    with pytest.raises(HarmonicDegreeError, match="degree 7 needs 64 coefficients per coordinate; "
                                                  "the mesh has 50 vertices .at most degree 6"):
        harmonic_reconstruction_errors(V[:50], sphere.U[:50], 7)
    with pytest.raises(HarmonicDegreeError, match="degree -1 is below 0"):
        harmonic_reconstruction_errors(V, sphere.U, -1)
    harmonic_reconstruction_errors(V[:50], sphere.U[:50], 6)        # 49 < 50: accepted


def _direct_fit(V, U, weights, degree):
    """numpy's lstsq on the weighted basis of degree ``degree``: coefficients, weighted RMS, max."""
    P = U / np.linalg.norm(U, axis=1)[:, None]
    root = np.sqrt(weights / weights.sum())[:, None]
    basis = real_harmonics(P, degree)
    direct, *_ = np.linalg.lstsq(basis * root, V * root, rcond=None)
    distance = np.linalg.norm(V - basis @ direct, axis=1)
    return direct, np.sqrt((root[:, 0] ** 2) @ distance ** 2), distance.max()


def test_the_report_is_each_degree_own_least_squares_fit(spot_map):
    """Every degree is refitted: its errors are those of numpy's lstsq at that degree."""
    V, sphere = spot_map
    weights = sphere_vertex_weights(sphere.U, sphere.F)
    report = harmonic_reconstruction_errors(V, sphere.U, 10, weights)
    diagonal = np.linalg.norm(V.max(axis=0) - V.min(axis=0))
    assert report.diagonal == pytest.approx(diagonal)
    assert report.coefficients.shape == (121, 3)
    assert np.array_equal(report.coefficients, fit_harmonics(V, sphere.U, 10, weights)[0])
    for degree in (0, 1, 4, 10):
        direct, rms, worst = _direct_fit(V, sphere.U, weights, degree)
        assert report.rms_error[degree] == pytest.approx(rms / diagonal, rel=1e-7)
        assert report.max_error[degree] == pytest.approx(worst / diagonal, rel=1e-6)
    direct = _direct_fit(V, sphere.U, weights, 10)[0]
    assert np.allclose(report.coefficients, direct, rtol=1e-7, atol=1e-9 * np.abs(direct).max())
    # the truncation of the degree-10 fit is close to, but not, the degree-4 fit
    truncated = V - reconstruct(report.coefficients, sphere.U / sphere.radius, 4)
    truncated_rms = np.sqrt(weights @ (truncated ** 2).sum(axis=1)) / diagonal
    assert truncated_rms >= report.rms_error[4] * (1 - 1e-12)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_the_reported_error_falls_with_the_degree(path):
    V, F = load_mesh(str(path))
    sphere = parametrize(V, F)
    report = harmonic_reconstruction_errors(V, sphere.U, 12, sphere_vertex_weights(sphere.U, sphere.F))
    assert np.all(np.diff(report.rms_error) <= 1e-12)
    assert report.rms_error[12] < 0.5 * report.rms_error[2] and report.rms_error[12] < 0.02
    assert report.max_error[12] < report.max_error[1]
    assert np.all(report.max_error >= report.rms_error)


@pytest.mark.slow
@pytest.mark.parametrize("name", SMALL_CLEAN + MEDIUM_CLEAN + LARGE_CLEAN)
def test_the_error_falls_with_the_degree_on_every_shared_clean_mesh(name):
    """Every ../shared clean mesh (igea_faces.ply is igea.ply again): mapped, then degrees 0..16;
    without ../shared the shipped copies, and the others skip."""
    V, F = load_mesh(str(shared_mesh(name)))
    sphere = parametrize(V, F)
    report = harmonic_reconstruction_errors(V, sphere.U, 16, sphere_vertex_weights(sphere.U, sphere.F))
    assert np.all(np.diff(report.rms_error) <= 1e-12)
    assert report.rms_error[16] < 0.5 * report.rms_error[2]
    assert report.max_error[16] < report.max_error[1]
