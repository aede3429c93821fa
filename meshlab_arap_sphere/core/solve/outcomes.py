"""What the chain's stages hand on (:mod:`.parametrize`): the loop's and the polish's
outcomes, and the certified :class:`SphereMap` that ``parametrize`` returns.
"""
from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

from ...options import MappingOptions
from .arap import ArapSphereSolver
from .polish import PolishObjective


@dataclasses.dataclass
class SphereMap:
    """A certified spherical parametrization.

    Attributes
    ----------
    U : (n, 3) float64
        Sphere positions, centred at the origin, radius ``radius``.
    F : (m, 3) int64
        Faces of the map: the input's, reversed if the input was inward.
    radius : float
        Sphere radius in the input's units (1.0 with ``unit_sphere``).
    optimal_radius : float
        The radius minimising the ARAP energy (paper Sec. 6.2) of the final
        map, input units.
    metrics : dict
        Distortion measures (paper Sec. 8.1, mesh scaled to a unit bounding
        box, sphere area matched to the mesh) and the certificate fields.
    certificate : dict
    history : dict
        ``energy`` (paper energy per iteration), ``total_energy``, ``radius``,
        ``polish`` (the polish objective per polish iteration).
    iterations : int
    init : dict
        Which initial map was requested and used, and why it fell back.
    repair : dict
    polish : dict
        Iterations, objective before/after, why it stopped; ``None`` when off.
    reoriented : bool
        Whether the input faces were reversed (inward-facing input).
    timings : dict
        Seconds per stage.
    warnings : list of str
        "Works but suspicious" findings (also issued as Python warnings).
    mesh_facts : dict
        What validation measured (Euler characteristic, genus, signed volume, ...).
    options : MappingOptions
        The options the map was made with.
    frame : dict
        The sphere's rotation (:func:`~meshlab_arap_sphere.core.geometry.frame.in_frame`).
    """

    U: np.ndarray
    F: np.ndarray
    radius: float
    optimal_radius: float
    metrics: dict
    certificate: dict
    history: dict
    iterations: int
    init: dict
    repair: dict
    reoriented: bool
    timings: dict
    warnings: list = dataclasses.field(default_factory=list)
    mesh_facts: dict = dataclasses.field(default_factory=dict)
    polish: Optional[dict] = None
    options: Optional[MappingOptions] = None
    frame: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class LoopOutcome:
    """What :func:`solve_stage` hands on: the solver, its result, the loop's certified map.

    Attributes
    ----------
    solver : ArapSphereSolver or None
        Holds the factorization the polish reuses; :func:`.parametrize` drops it before
        certifying (the factorization is most of a large map's memory).
    result : ArapResult
        Histories merged over every run of the loop.
    U : (n, 3) float64
        The loop's map after flip repair (bijective).
    repair : dict
        What flip repair did.
    init : dict
        The start's info (updated if the solver refused the start).
    objective : PolishObjective or None
        The polish's P for this mesh and the options' weights when the loop
        used it (the short loop's handover); the polish reuses it.
    """

    solver: ArapSphereSolver
    result: object
    U: np.ndarray
    repair: dict
    init: dict
    objective: Optional[PolishObjective] = None


@dataclasses.dataclass
class PolishOutcome:
    """What :func:`polish_stage` hands to the certificate.

    Attributes
    ----------
    U : (n, 3) float64
        The polished map (the loop's when the polish is off or did nothing).
    info : dict or None
        Iterations, objective before/after, stop reason; None when off.
    history : list of float
        The polish objective per iteration.
    optimal_radius : float
        The paper's optimal radius (Sec. 6.2) of ``U``, input units.
    """

    U: np.ndarray
    info: Optional[dict]
    history: list
    optimal_radius: float
