"""Generalized Procrustes analysis of sphere maps, arrays in and out: a collection aligned
to its mean (or to a template), its correspondence array and principal modes.

Every sphere is turned by :func:`.alignment.align_sphere` so that its remesh matches the
current template; the remeshes are aligned to it (rigidly or with scale) and averaged into
the next template, until the mean stops moving.  The first template is the first map's
canonical remesh; a given template is used as it is (one round).
"""
from __future__ import annotations

import numpy as np

from .alignment import (ALIGN_LEVEL, SphereLocator, _fit, align_sphere, apply_transform,
                        canonical_rotation, icosphere_weights, pull_back, similarity_transform)

__all__ = ["MEAN_TOL", "generalized_procrustes", "principal_modes"]

#: GPA stops when the mean moves by less (RMS, fraction of its bbox diagonal): far below the
#: residuals (0.5-3 % on deformed copies), above the refinement's own noise (about 3e-5)
MEAN_TOL = 1e-4


def _mean_shape(aligned, w, scale, sizes):
    """The average of aligned remeshes, centred; with scale at the average centroid size."""
    mean = aligned.mean(axis=0)
    mean -= w @ mean
    if scale:
        mean *= np.mean(sizes) / np.sqrt(w @ np.einsum("ij,ij->i", mean, mean))
    return mean


def _centroid_size(X, w):
    Xc = X - w @ X
    return float(np.sqrt(w @ np.einsum("ij,ij->i", Xc, Xc)))


def generalized_procrustes(maps, *, template=None, scale=True, level=ALIGN_LEVEL,
                           max_iterations=10, tol=MEAN_TOL, modes=5, log=None):
    """Align a collection of sphere maps to their mean (generalized Procrustes), or to a template.

    Parameters
    ----------
    maps : list of (V (n_j, 3) float64, F (m_j, 3) int64, U (n_j, 3) float64)
        Bijective sphere maps of closed genus-0 meshes.
    template : (V, F, U) or None
        A given template's map: every sphere is aligned to its remesh and
        no mean is iterated.  None: the collection's mean, starting from the
        first map's canonical remesh.
    scale : bool
        Models aligned with scale (similarity) or rigidly.
    level : int
        Icosphere level of the outputs (the iterations use ``min(level, ALIGN_LEVEL)``).
    max_iterations : int
        GPA rounds at most.
    tol : float
        Stop when the mean moves by less (RMS, fraction of its bbox diagonal).
    modes : int
        Principal modes kept.
    log : callable(str), optional

    Returns
    -------
    dict
        ``rotations`` (k, 3, 3) float64, ``transforms`` (list of
        :func:`similarity_transform` dicts), ``residuals`` (k,) float64 (RMS
        distance to the mean or template over its bbox diagonal),
        ``remeshes`` (k, N, 3) float64 (input coordinates), ``correspondence``
        (k, N, 3) float64 (aligned), ``mean`` (N, 3) float64, ``faces``
        (2N - 4, 3) int64 (the icosphere's), ``template`` (N, 3) float64 or
        None, ``modes`` (:func:`principal_modes`), ``rounds``, ``converged``,
        ``mean_changes`` (list of float).
    """
    log = log or (lambda _m: None)
    S, _, w = icosphere_weights(min(level, ALIGN_LEVEL))
    Q = [canonical_rotation(V, F, U) for V, F, U in maps]
    locators = [SphereLocator(U, F) for _, F, U in maps]
    if template is not None:
        Vt, Ft, Ut = template
        target = pull_back(Vt, Ft, Ut, canonical_rotation(Vt, Ft, Ut), S)
    else:
        target = pull_back(*maps[0], Q[0], S)
    rounds = 1 if template is not None else max_iterations
    changes, converged, found = [], template is not None, []
    for round_ in range(rounds):
        first = round_ == 0            # later rounds start from the last rotation
        found = [align_sphere(V, F, U, target, Q=Q[j], scale=scale, level=min(level, ALIGN_LEVEL),
                              search=first, icp_iterations=6 if first else 0,
                              locator=locators[j])
                 for j, (V, F, U) in enumerate(maps)]
        Q = [f["rotation"] for f in found]
        if template is not None:
            break
        remeshes = [pull_back(V, F, U, Q[j], S, locators[j]) for j, (V, F, U) in enumerate(maps)]
        aligned = np.array([apply_transform(X, f["transform"]) for X, f in zip(remeshes, found)])
        mean = _mean_shape(aligned, w, scale, [_centroid_size(X, w) for X in remeshes])
        # the mean's placement is free: keep it where the last one was
        mean = apply_transform(mean, similarity_transform(mean, target, w, False))
        changes.append(float(np.sqrt(w @ ((mean - target) ** 2).sum(1))
                             / np.linalg.norm(np.ptp(target, axis=0))))
        log(f"GPA round {round_ + 1}: the mean moved {changes[-1]:.2e} of its diagonal")
        target = mean
        if changes[-1] < tol:
            converged = True
            break
    out = _final_outputs(maps, Q, level, scale, template, modes, locators)
    out.update(rounds=1 if template is not None else len(changes), converged=converged, mean_changes=changes,
               iterations=[f["iterations"] for f in found],
               refinement_steps=[f["refinement_steps"] for f in found])
    return out


def _final_outputs(maps, Q, level, scale, template, modes, locators):
    """The remeshes at ``level`` with the found rotations, aligned to their mean or the template."""
    S, F_ico, w = icosphere_weights(level)
    remeshes = np.array([pull_back(V, F, U, Q[j], S, locators[j])
                         for j, (V, F, U) in enumerate(maps)])
    target = None
    if template is not None:
        Vt, Ft, Ut = template
        target = pull_back(Vt, Ft, Ut, canonical_rotation(Vt, Ft, Ut), S)
    reference = target if target is not None else remeshes[0]
    for _ in range(3 if target is None else 1):        # the mean of the output level's remeshes
        fits = [_fit(X, reference, w, scale)[0] for X in remeshes]
        aligned = np.array([apply_transform(X, t) for X, t in zip(remeshes, fits)])
        if target is None:
            mean = _mean_shape(aligned, w, scale, [_centroid_size(X, w) for X in remeshes])
            reference = apply_transform(mean, similarity_transform(mean, reference, w, False))
    mean = aligned.mean(axis=0) if target is not None else reference
    against = target if target is not None else mean
    diagonal = float(np.linalg.norm(np.ptp(against, axis=0)))
    residuals = np.sqrt(np.einsum("kij,kij->ki", aligned - against, aligned - against) @ w) / diagonal
    return {"rotations": np.array(Q), "transforms": fits, "residuals": residuals,
            "remeshes": remeshes, "correspondence": aligned, "mean": mean, "faces": F_ico,
            "template": target, "modes": principal_modes(aligned, modes)}


def principal_modes(aligned, count=5):
    """Principal modes of aligned shapes in correspondence (PCA of the stacked coordinates).

    Parameters
    ----------
    aligned : (k, N, 3) float64
    count : int
        Modes kept at most (and at most ``k - 1``).

    Returns
    -------
    dict
        ``mean`` (N, 3) float64, ``modes`` (c, N, 3) float64 (unit norm over
        all 3N coordinates), ``variances`` (c,) float64, ``explained`` (c,)
        float64 (fraction of the total variance), ``scores`` (k, c) float64.
    """
    k = len(aligned)
    flat = aligned.reshape(k, -1)
    mean = flat.mean(axis=0)
    c = int(max(0, min(count, k - 1)))
    if c == 0:
        return {"mean": mean.reshape(-1, 3), "modes": np.zeros((0,) + aligned.shape[1:]),
                "variances": np.zeros(0), "explained": np.zeros(0), "scores": np.zeros((k, 0))}
    _, values, right = np.linalg.svd(flat - mean, full_matrices=False)
    variances = values ** 2 / (k - 1)
    total = variances.sum()
    return {"mean": mean.reshape(-1, 3), "modes": right[:c].reshape(c, -1, 3),
            "variances": variances[:c], "explained": variances[:c] / total if total > 0
            else np.zeros(c), "scores": (flat - mean) @ right[:c].T}
