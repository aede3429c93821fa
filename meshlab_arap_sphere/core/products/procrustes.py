"""Generalized Procrustes analysis of sphere maps, arrays in and out: a collection aligned
to its mean (or to a template), its correspondence array and principal modes.

Every sphere is turned by :func:`.alignment.align_sphere` so that its remesh matches the
current template; the remeshes are aligned to it (rigidly or with scale) and averaged into
the next template, until the mean stops moving.  The first template is the first map's
canonical remesh; a given template is used as it is (one round).  Then, unless
``register=False``, every sphere is registered non-rigidly to the template or mean
(:func:`.registration.register_sphere`; with the mean, twice: the mean of the registered
remeshes is the second round's template), and the remeshes are made at the warped samples.
"""
from __future__ import annotations

import numpy as np

from .alignment import (ALIGN_LEVEL, SphereLocator, _fit, align_sphere, apply_transform,
                        canonical_rotation, icosphere_weights, pull_back, similarity_transform)
from .registration import register_sphere, warped_samples

__all__ = ["MEAN_TOL", "generalized_procrustes", "principal_modes"]

#: registration rounds against the collection's mean (the second against the mean of the
#: registered remeshes); against a given template one
REGISTER_ROUNDS = 2
#: GPA stops when the mean moves by less (RMS, fraction of its bbox diagonal): far below the
#: residuals (0.5-3 % on deformed copies), above the refinement's own noise (3e-5 to 1.1e-4:
#: three sampling maps of the fish hover at 1.0e-4 from the second round on)
MEAN_TOL = 2e-4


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
                           max_iterations=10, tol=MEAN_TOL, modes=5, register=True, log=None):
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
    register : bool
        After the rotations, register every sphere non-rigidly to the template or mean
        (:func:`.registration.register_sphere`); False: the rotations alone.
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
        ``mean_changes`` (list of float), ``registrations`` (per mesh the
        :func:`.registration.register_sphere` figures without its ``samples``, or None),
        ``samples`` (k, N, 3) float64 (the remeshes' sample directions in each sphere's
        icosphere frame: the warped icosphere, or the icosphere itself).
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
    samples, registrations = None, None
    if register:
        samples, registrations = _register_all(maps, Q, target, template is None, scale,
                                               min(level, ALIGN_LEVEL), locators, log)
        samples = [warped_samples(q, min(level, ALIGN_LEVEL), level) for q in samples]
    out = _final_outputs(maps, Q, level, scale, template, modes, locators, samples)
    out.update(registrations=registrations,rounds=1 if template is not None else len(changes), converged=converged, mean_changes=changes,
               iterations=[f["iterations"] for f in found],
               refinement_steps=[f["refinement_steps"] for f in found])
    return out


def _register_all(maps, Q, target, mean, scale, level, locators, log):
    """(warped samples per mesh, their figures): every sphere registered to ``target`` (at
    ``level``); with ``mean``, again to the mean of the registered remeshes."""
    _, _, w = icosphere_weights(level)
    for round_ in range(REGISTER_ROUNDS if mean else 1):
        found = [register_sphere(V, F, U, Q[j], target, scale=scale, level=level,
                                 locator=locators[j]) for j, (V, F, U) in enumerate(maps)]
        log(f"registration round {round_ + 1}: residual median "
            f"{np.median([f['model_residual_after'] for f in found]):.2e} (before "
            f"{np.median([f['model_residual_before'] for f in found]):.2e}), largest "
            f"displacement {max(f['max_angle'] for f in found):.2f} deg")
        if mean and round_ + 1 < REGISTER_ROUNDS:
            remeshes = [pull_back(V, F, U, Q[j], found[j]["samples"], locators[j])
                        for j, (V, F, U) in enumerate(maps)]
            aligned = np.array([apply_transform(X, f["transform"]) for X, f in zip(remeshes, found)])
            new = _mean_shape(aligned, w, scale, [_centroid_size(X, w) for X in remeshes])
            target = apply_transform(new, similarity_transform(new, target, w, False))
    figures = [{k: v for k, v in f.items() if k not in ("samples", "transform")} for f in found]
    return [f["samples"] for f in found], figures


def _final_outputs(maps, Q, level, scale, template, modes, locators, samples=None):
    """The remeshes at ``level`` with the found rotations (at the warped ``samples`` when
    given), aligned to their mean or the template."""
    S, F_ico, w = icosphere_weights(level)
    samples = [S] * len(maps) if samples is None else samples
    remeshes = np.array([pull_back(V, F, U, Q[j], samples[j], locators[j])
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
            "samples": np.array(samples),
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
