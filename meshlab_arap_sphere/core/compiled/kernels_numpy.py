"""The per-triangle terms of the ARAP loop in vectorised numpy: the reference of :mod:`.kernels`.

Same functions and signatures as the compiled kernels (:func:`evaluate`,
:func:`rhs`, :func:`barrier_weights`, with the barrier's per-face :func:`barrier_term`; and as
:mod:`.kernels_tetra`'s, :func:`reference_inverses`, :func:`radius_terms` and
:func:`radius_energy`); the solver
uses these when numba is missing or disabled, and the tests check that both
give the same results to rounding.

- ``U`` : (n, 3) positions on the sphere,
- ``F`` : (m, 3) int64 faces,
- ``G`` : (m, 3, 3) inverses of the reference tetrahedra (J_t = U_t G_t, Eq. 4),
- ``volume`` : (m,) tetrahedron volumes (the weights V_t of Eq. 4).
"""
import numpy as np

from ..geometry.linalg3 import cofactor3, det3, inverse3, polar_rotations
from ..geometry.tetrahedra import reference_tetrahedra, triangle_layouts  # noqa: F401 (the solver's)


def jacobians(U, F, G):
    """J_t = U_t X_t^{-1}, (m, 3, 3); U_t has the mapped corners as columns."""
    return np.matmul(U[F].transpose(0, 2, 1), G)


def evaluate(U, F, G, volume, mu=0.0, similarity=0.0, infeasible_fast=False, knee=np.inf):
    """Jacobians, rotations (Eq. 8) and energies of the map ``U``.

    Returns
    -------
    paper : float
        sum_t V_t ||J_t - R_t||^2 (Eq. 4).
    total : float
        (1 - beta) ARAP + beta ASAP + mu barrier; ``inf`` when mu > 0 and a
        triangle is flipped or degenerate.
    J, R : (m, 3, 3) float64
        None with ``infeasible_fast``, mu > 0 and a flipped or degenerate face.
    """
    J = jacobians(U, F, G)
    if infeasible_fast and mu != 0.0 and np.any(det3(J) <= 0):
        return np.inf, np.inf, None, None              # a rejected trial: nothing else needed
    R = polar_rotations(J)
    D = J - R
    per_face = np.einsum("mij,mij->m", D, D)
    paper = float(np.dot(volume, per_face))
    total = paper
    if similarity:
        trace = np.einsum("mij,mij->m", R, J)
        asap = np.einsum("mij,mij->m", J, J) - trace * trace / 3.0
        total = float(np.dot(volume, (1.0 - similarity) * per_face + similarity * asap))
    if mu == 0.0:
        return paper, total, J, R
    det = det3(J)
    if np.any(det <= 0):
        return paper, np.inf, J, R
    C = cofactor3(J)
    inv_norm2 = np.einsum("mij,mij->m", C, C) / (det * det)
    total += mu * float(np.dot(volume, barrier_term(inv_norm2, knee) - 3.0))
    return paper, total, J, R


def rhs(J, R, G, F, n, volume, weights=None, mu=0.0, similarity=0.0, knee=np.inf):
    """Right-hand side B of the global step K U = B (Eq. 10), (n, 3) float64.

    The proxy's target is T_t = J_t - (dE_t / dJ_t) / (2 w_t V_t), so the
    proxy's gradient at the current map equals the energy's (``weights``
    None: all 1, the paper's matrix and, for mu = 0 and beta = 0, T_t = R_t).
    """
    if similarity:
        scale = np.einsum("mij,mij->m", R, J) / 3.0
        target = R * (1.0 - similarity + similarity * scale)[:, None, None]
    else:
        target = R
    half_grad = J - target
    if mu > 0.0:
        Jinv_T = cofactor3(J) / det3(J)[:, None, None]
        # d/dJ ||J^{-1}||^2 = -2 J^{-T} J^{-1} J^{-T}, times the barrier term's slope
        pull = mu * barrier_slope(np.einsum("mij,mij->m", Jinv_T, Jinv_T), knee)
        half_grad = half_grad - pull[:, None, None] * (Jinv_T @ Jinv_T.transpose(0, 2, 1) @ Jinv_T)
    if weights is None:
        T, wv = J - half_grad, volume
    else:
        T, wv = J - half_grad / weights[:, None, None], volume * weights
    M = ((G @ T.transpose(0, 2, 1)) * wv[:, None, None]).reshape(-1, 3)
    corners = F.reshape(-1)
    return np.stack([np.bincount(corners, weights=M[:, c], minlength=n) for c in range(3)], axis=1)


def barrier_term(inv_norm2, knee=np.inf):
    """The barrier's per-face term of s = ||J_t^{-1}||_F^2, (m,) float64.

    s itself up to ``knee``, knee (1 + ln(s / knee)) beyond: the same value and
    slope at the knee, and still infinite at a collapse, but a needle's pull
    (the slope times the gradient of s, which grows like 1 / sigma_min^3) then
    grows only like 1 / sigma_min.
    """
    s = np.asarray(inv_norm2, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(s > knee, knee * (1.0 + np.log(s / knee)), s)


def barrier_slope(inv_norm2, knee=np.inf):
    """d barrier_term / ds, (m,) float64: 1 up to ``knee``, knee / s beyond."""
    s = np.asarray(inv_norm2, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(s > knee, knee / s, 1.0)


def barrier_weights(J, mu, cap=1e30):
    """Per-face proxy stiffness 1 + 3 mu ||J^{-1}||_F^4, (m,) float64."""
    C = cofactor3(J)
    d = det3(J)
    inv2 = np.einsum("mij,mij->m", C, C) / (d * d)
    return np.minimum(1.0 + 3.0 * mu * inv2 * inv2, cap)


def radius_terms(D, F, layout, R):
    """As :func:`.kernels_tetra.radius_terms` (the radius step's coefficients), in numpy."""
    W = D[F].transpose(0, 2, 1)                 # (m, 3, 3): the corners' directions as columns
    terms = np.empty((len(F), 9))
    for branch, (ux, uy) in enumerate((layout[:, 3:5].T, layout[:, 6:8].T)):
        X = np.empty((len(F), 3, 3))           # the reference tetrahedra at h = 1
        X[:, 0, 0], X[:, 0, 1], X[:, 0, 2] = -ux, layout[:, 0] - ux, layout[:, 1] - ux
        X[:, 1, 0], X[:, 1, 1], X[:, 1, 2] = -uy, -uy, layout[:, 2] - uy
        X[:, 2, :] = 1.0
        A = W @ inverse3(X)
        terms[:, 4 * branch] = np.einsum("mck,mck->m", A[:, :, :2], A[:, :, :2])
        terms[:, 4 * branch + 1] = np.einsum("mck,mck->m", A[:, :, :2], R[:, :, :2])
        terms[:, 4 * branch + 2] = np.einsum("mc,mc->m", A[:, :, 2], A[:, :, 2])
        terms[:, 4 * branch + 3] = np.einsum("mc,mc->m", A[:, :, 2], R[:, :, 2])
    terms[:, 8] = np.einsum("mij,mij->m", R, R)
    return terms


def radius_energy(terms, layout, radius):
    """As :func:`.kernels_tetra.radius_energy` (Eq. 4 at ``radius`` from the coefficients)."""
    r2 = radius * radius
    circumcentre = layout[:, 5] <= 0.25 * r2
    h = np.where(circumcentre, np.sqrt(np.maximum(r2 - layout[:, 5], 0.0)),
                 np.sqrt(np.maximum(r2 - layout[:, 8], 0.25 * r2)))
    alpha, beta, gamma, delta = np.where(circumcentre, terms[:, 0:4].T, terms[:, 4:8].T)
    e = h * (r2 * alpha - 2.0 * radius * beta + terms[:, 8]) + r2 * gamma / h - 2.0 * radius * delta
    return float(np.dot(layout[:, 9] / 6.0, e))


def reference_inverses(layout, radius):
    """As :func:`.kernels_tetra.reference_inverses` (G and the volumes), in numpy."""
    X, volume = reference_tetrahedra(None, None, radius, layout)
    return inverse3(X), volume


def gram(G):
    """G_t G_t^T of (m, 3, 3) float64 G, row-major per face, (9 m,) float64.

    numpy's product on both paths: a compiled one differing in the last bit moved the hard
    meshes' polish counts by up to 13 % (K must be bit-identical).
    """
    return (G @ G.transpose(0, 2, 1)).reshape(-1)
