"""The arrays-first entry point: ``parametrize(V, F) -> SphereMap``.

Chain: validation -> initial map -> ARAP sphere solver -> flip repair ->
polish on the paper's measures -> certification.  Cleaning (pymeshlab) is not
done here: it belongs to the file pipeline (:mod:`meshlab_arap_sphere.pipeline`),
which hands clean arrays to this function.
"""
import dataclasses
import time
import warnings
from typing import Optional

import numpy as np

from .arap import ArapSphereSolver
from .errors import CertificationError, InitialMapError
from .hierarchy import (DEFAULT_AUTO_CRUSHED, DEFAULT_AUTO_MAX_VERTICES, DEFAULT_AUTO_VERTICES,
                        HierarchyError,
                        crushed_share, hierarchical_start, tutte_reembed)
from .initial import initial_map, tutte_map
from .metrics import certify, map_report
from .polish import DEFAULT_ANGLE_WEIGHT, DEFAULT_AREA_WEIGHT, polish_map
from .repair import repair_flips
from .validation import orient_outward, validate_mesh

INIT_METHODS = ("auto", "conformal", "tutte", "harmonic")
DEFAULT_INIT = "conformal"      # 'auto': fastest start that reaches the targets
DEFAULT_MAX_ITERATIONS = 300
DEFAULT_TOLERANCE = 1e-4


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


def _noop(_message):
    pass


def start_map(V, F, method):
    """The initial map of ``method``, with one more fallback than :func:`initial_map`.

    Where the map and its Tutte fallback both have flipped faces (slivers
    whose straight stereographic images turn over: fandisk decimated to 606
    vertices, and decimated coarse levels), the Tutte map's few folds are
    removed by local and global Tutte re-embeddings
    (:func:`~meshlab_arap_sphere.hierarchy.tutte_reembed`).

    Returns
    -------
    U0 : (n, 3) float64
        Unit vectors, no flipped or degenerate face.
    info : dict
        As :func:`initial_map`'s, ``fallback_reason`` naming the re-embedding.

    Raises
    ------
    InitialMapError
        The re-embedding failed too.
    """
    try:
        return initial_map(V, F, method)
    except InitialMapError as exc:
        try:
            U0, fix = tutte_reembed(tutte_map(V, F), F)
        except HierarchyError as again:
            raise InitialMapError(f"{exc}; re-embedding the Tutte map's folds failed too: "
                                  f"{again}") from None
        return U0, {"used": "tutte", "fallback_reason": f"{exc}; {fix['folded_before']} "
                    "folded faces of the Tutte map re-embedded"}


def hierarchy_levels(hierarchy, n_vertices):
    """Number of levels for a ``hierarchy`` setting ('auto', 'off' or an int >= 1).

    'auto' gives the levels used *if* the start crushes part of the surface
    (see :func:`parametrize`): 2 from
    :data:`~meshlab_arap_sphere.hierarchy.DEFAULT_AUTO_VERTICES` (5k) to
    :data:`~meshlab_arap_sphere.hierarchy.DEFAULT_AUTO_MAX_VERTICES` (200k)
    vertices, else 1.  (Measured on bunny_hr subdivided to 119k vertices:
    2 levels 55 s, 3 levels 90 s, single level 72 s; the middle level of a
    3-level run starts from a prolongated map with hundreds of folds.  At
    477k vertices carrying a 3.7k-vertex map up took minutes: not on by
    default there.)
    """
    if hierarchy is None or hierarchy is False or hierarchy == "off":
        return 1
    if hierarchy == "auto":
        return 2 if DEFAULT_AUTO_VERTICES < n_vertices <= DEFAULT_AUTO_MAX_VERTICES else 1
    try:
        levels = int(hierarchy)
    except (TypeError, ValueError):
        levels = 0
    if levels < 1 or str(levels) != str(hierarchy).strip():
        raise ValueError(f"hierarchy must be 'auto', 'off' or a number of levels >= 1, got {hierarchy!r}")
    return levels


def parametrize(V, F, *, init="auto", mode="certified", max_iterations=DEFAULT_MAX_ITERATIONS,
                tolerance=DEFAULT_TOLERANCE, unit_sphere=False, similarity=0.0, log=None,
                assume_valid=False, hierarchy="auto", polish=True,
                polish_angle_weight=DEFAULT_ANGLE_WEIGHT, polish_area_weight=DEFAULT_AREA_WEIGHT):
    """Map a closed genus-0 triangle mesh onto a sphere as rigidly as possible.

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions.
    F : (m, 3) int
        Triangles; one closed, manifold, consistently oriented genus-0 surface.
        Inward orientation is accepted and reversed (see ``SphereMap.F``).
    init : {'auto', 'conformal', 'tutte', 'harmonic'}
        Initial map; any map with a flipped face falls back to 'tutte'.
    mode : {'certified', 'paper'}
        'certified' (default): the paper's local/global loop with a vanishing
        barrier and a flip-free line search.  'paper': the plain loop, then
        flip repair; if local repair fails, the certified loop is run.
    max_iterations : int
    tolerance : float
        Relative energy change at which a stage stops.
    unit_sphere : bool
        Scale the result to radius 1 (default: the optimal radius).
    similarity : float in [0, 1)
        Weight of the as-similar-as-possible term blended into the energy
        (ARAP/ASAP hybrid).  0 (default): the paper's energy.  About 0.5
        lowers the angle distortion at a small cost in rigidity (see README).
    log : callable(str), optional
        Progress messages.
    assume_valid : bool
        Skip validation (only the outward re-orientation is done): for callers
        that just validated the mesh, such as the file pipeline after
        :func:`~meshlab_arap_sphere.cleaning.clean_mesh`.
    hierarchy : {'auto', 'off'} or int
        Coarse-to-fine start (:mod:`~meshlab_arap_sphere.hierarchy`): the
        mesh is decimated, the coarse mesh mapped (``init``, certified loop)
        and its map carried to the input, which the loop then finishes.  An
        int is the number of levels including the input (1: off).  'auto'
        (default): the initial map is computed first, and the hierarchy
        (2 levels, from 5k to 200k vertices, see :func:`hierarchy_levels`) is
        used only if that map
        crushes at least 2 % of the area under 1/100 of its fair share (ears,
        fingers: there the loop would spend most iterations; where the start
        does not crush, the hierarchy only costs time).  If the carried map
        cannot be made bijective, the initial map is used and
        ``SphereMap.init['hierarchy_fallback']`` says why
        (``'hierarchy_skipped'``: why auto did not use it).
    polish : bool
        Finish with :func:`~meshlab_arap_sphere.polish.polish_map` (default):
        from the loop's certified map, lower D_rigidity + w_angle D_angle +
        w_area D_area (the paper's Sec. 8.1 measures, area matched) through
        certified maps only.  False: the map is the loop's own result.
    polish_angle_weight, polish_area_weight : float
        w_angle (default 0.3) and w_area (default 0.02) of the polish.

    Returns
    -------
    SphereMap

    Raises
    ------
    InvalidMeshError
        The mesh is not a closed manifold genus-0 triangle mesh (message
        states the measured fact).
    CertificationError
        No certified map could be produced.
    """
    if not 0.0 <= similarity < 1.0:
        raise ValueError(f"similarity must be in [0, 1), got {similarity!r}")
    if not 0.0 <= polish_angle_weight < np.inf:
        raise ValueError(f"polish_angle_weight must be finite and >= 0, got {polish_angle_weight!r}")
    if not 0.0 < polish_area_weight < np.inf:
        raise ValueError("polish_area_weight must be finite and > 0 (it is the polish's barrier "
                         f"against squeezed faces), got {polish_area_weight!r}")
    if init not in INIT_METHODS:
        raise ValueError(f"init must be one of {', '.join(INIT_METHODS)}, got {init!r}")
    log = log or _noop
    timings = {}
    t = time.perf_counter()
    if assume_valid:
        V = np.ascontiguousarray(V, dtype=np.float64)
        F, reoriented = orient_outward(V, np.ascontiguousarray(F, dtype=np.int64))
        facts = None
    else:
        V, F, facts, reoriented = validate_mesh(V, F)
    timings["validate"] = time.perf_counter() - t
    if reoriented:
        log("input faces point inward: reversed their orientation")

    levels = hierarchy_levels(hierarchy, len(V))
    init_name = DEFAULT_INIT if init == "auto" else init
    U0 = None
    init_info = None
    first_map = None
    if hierarchy == "auto" and levels > 1:
        # the hierarchy pays only where the start crushes part of the surface
        t = time.perf_counter()
        U0, init_info = start_map(V, F, init_name)
        init_info["requested"] = init
        timings["init"] = time.perf_counter() - t
        first_map = (U0, dict(init_info))           # reused if the hierarchy's start is refused
        crushed = crushed_share(V, F, U0)
        init_info["crushed_share"] = crushed
        if crushed < DEFAULT_AUTO_CRUSHED:
            init_info["hierarchy_skipped"] = (f"the start crushes {crushed:.4f} of the area "
                                              f"(< {DEFAULT_AUTO_CRUSHED})")
            levels = 1
    if levels > 1:
        t = time.perf_counter()
        coarse_init = {}

        def solve_level(Vl, Fl, start):
            if start is None:
                start, info = start_map(Vl, Fl, init_name)
                coarse_init.update(info)
            level_result = ArapSphereSolver(Vl, Fl).run(
                start, mode="certified", max_iterations=max_iterations, tolerance=tolerance,
                similarity=similarity)
            return level_result.U, {"iterations": int(level_result.iterations)}

        try:
            U_h, hierarchy_info = hierarchical_start(V, F, solve_level, levels=levels, log=log)
        except HierarchyError as exc:
            log(f"hierarchy not used: {exc}")
            if init_info is not None:
                init_info["hierarchy_fallback"] = str(exc)
            else:
                hierarchy_fallback = str(exc)
        else:
            U0 = U_h
            init_info = dict(coarse_init, requested=init, hierarchy=hierarchy_info,
                             **({"crushed_share": init_info["crushed_share"]} if init_info else {}))
            timings["hierarchy"] = time.perf_counter() - t
            log(f"hierarchy: {levels} levels "
                f"({', '.join(str(level['vertices']) for level in hierarchy_info['levels'])} "
                f"vertices; coarsest from {init_info['used']}), {timings['hierarchy']:.2f} s")
    if U0 is None:
        t = time.perf_counter()
        U0, init_info = start_map(V, F, init_name)
        init_info["requested"] = init
        if levels > 1:
            init_info["hierarchy_fallback"] = hierarchy_fallback
        timings["init"] = time.perf_counter() - t
    if "hierarchy" not in init_info:
        log(f"initial map: {init_info['used']} ({timings['init']:.2f} s)"
            + (f"; {init_info['fallback_reason']}" if init_info.get("fallback_reason") else ""))

    t = time.perf_counter()
    solver = ArapSphereSolver(V, F)
    if "hierarchy" in init_info and not solver.is_bijective_start(U0):
        # never expected (the hierarchy checks its result the same way);
        # kept so that a start the solver refuses can only cost time
        init_info = dict(init_info, hierarchy_fallback="the carried map has a face the solver "
                         "counts as flipped; started from the initial map")
        U0, fine_info = first_map if first_map is not None else start_map(V, F, init_name)
        init_info.update(used=fine_info["used"], fallback_reason=fine_info.get("fallback_reason"))
    found = _large_triangle_warning(V, F, solver.r0)
    for message in found:
        warnings.warn(message, stacklevel=2)

    def progress(it, _U, paper, total, radius):
        if it % 25 == 0:
            log(f"  iteration {it}: energy {paper:.6g} (with barrier {total:.6g}), radius {radius:.6g}")

    result = solver.run(U0, mode=mode, max_iterations=max_iterations, tolerance=tolerance,
                        similarity=similarity, callback=progress)
    timings["arap"] = time.perf_counter() - t
    log(f"ARAP ({mode}): {result.iterations} iterations, radius {result.radius:.6g} "
        f"({timings['arap']:.2f} s)")

    t = time.perf_counter()
    U, repair_info = repair_flips(F, result.U)
    repair_info["fallback"] = None
    if repair_info["flipped_after"] > 0:
        log(f"flip repair left {repair_info['flipped_after']} flipped faces: "
            "re-running the certified solver from the initial map")
        solver = ArapSphereSolver(V, F)
        result = solver.run(U0, mode="certified", max_iterations=max_iterations,
                            tolerance=tolerance, similarity=similarity, callback=progress)
        U = result.U
        repair_info["fallback"] = "certified solver"
    elif repair_info["flipped_before"]:
        log(f"flip repair: {repair_info['flipped_before']} flipped faces fixed "
            f"({repair_info['freed_vertices']} vertices re-solved); polishing with the "
            "certified loop")
        # The harmonic re-solve squeezes the repaired region (ears, fins); the
        # certified loop, started from this now bijective map, restores it
        # without folding anything again.
        history = result
        result = solver.run(U, mode="certified", max_iterations=max_iterations,
                            tolerance=tolerance, similarity=similarity, callback=progress)
        U = result.U
        repair_info["polish_iterations"] = int(result.iterations)
        result.energy = history.energy + result.energy
        result.total_energy = history.total_energy + result.total_energy
        result.radius_history = history.radius_history + result.radius_history
        result.iterations += history.iterations
    timings["repair"] = time.perf_counter() - t

    polish_info = None
    history_polish = []
    optimal_radius = float(result.radius)
    U_loop = U
    if polish:
        t = time.perf_counter()
        U_start = U * (solver.radius / np.linalg.norm(U, axis=1)[:, None])
        polished = polish_map(V, F, U_start, solve=solver.preconditioner_solve(),
                              angle_weight=polish_angle_weight, area_weight=polish_area_weight,
                              log=log)
        polish_info = {"iterations": polished.iterations, "converged": polished.converged,
                       "stop_reason": polished.stop_reason,
                       "angle_weight": float(polish_angle_weight),
                       "area_weight": float(polish_area_weight),
                       "objective_before": polished.objective[0] if polished.objective else None,
                       "objective_after": polished.objective[-1] if polished.objective else None,
                       "used": bool(polished.iterations)}
        if polished.iterations:
            U = polished.U
            history_polish = polished.objective
            # the paper's optimal radius (Sec. 6.2) of the polished shape
            optimal_radius = float(solver.optimal_radius(U))
        timings["polish"] = time.perf_counter() - t

    t = time.perf_counter()
    radius = 1.0 if unit_sphere else optimal_radius
    U = U * (radius / np.linalg.norm(U, axis=1)[:, None])
    certificate = certify(U, F)
    if not certificate.certified and polish_info is not None and polish_info["used"]:
        # Not expected (every polish step keeps each face oriented and
        # non-degenerate): the loop's certified map is written instead.
        polish_info.update(used=False, stop_reason="the polished map failed certification: "
                           + "; ".join(certificate.reasons))
        history_polish = []
        optimal_radius = float(result.radius)
        radius = 1.0 if unit_sphere else optimal_radius
        U = U_loop * (radius / np.linalg.norm(U_loop, axis=1)[:, None])
        certificate = certify(U, F)
    metrics = map_report(V, F, U, certificate)
    timings["certify"] = time.perf_counter() - t
    if not certificate.certified:
        raise CertificationError("the map could not be certified: " + "; ".join(certificate.reasons))
    return SphereMap(
        U=U, F=F, radius=radius, optimal_radius=optimal_radius, metrics=metrics,
        certificate=certificate.as_dict(),
        history={"energy": list(map(float, result.energy)),
                 "total_energy": list(map(float, result.total_energy)),
                 "radius": list(map(float, result.radius_history)),
                 "polish": list(map(float, history_polish))},
        iterations=int(result.iterations), init=init_info, repair=repair_info,
        reoriented=bool(reoriented), timings=timings, warnings=found,
        mesh_facts=facts.as_dict() if facts is not None else {}, polish=polish_info)


def _large_triangle_warning(V, F, r0, share_limit=0.05):
    """A warning when much of the surface is in triangles too large for the sphere.

    A triangle whose circumradius exceeds r0 / 2 cannot lie flat on the
    sphere with little distortion (the paper's isometric placement needs
    circumradius <= r); such meshes (long flat triangles on CAD ends) map with
    high distortion and should be remeshed first.
    """
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    lengths = (np.linalg.norm(b - a, axis=1) * np.linalg.norm(c - b, axis=1)
               * np.linalg.norm(a - c, axis=1))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    large = lengths / (4.0 * area) > 0.5 * r0
    share = float(area[large].sum() / area.sum())
    if share <= share_limit:
        return []
    return [f"{int(large.sum())} triangles ({100 * share:.0f}% of the area) have a circumradius "
            f"above half the sphere radius {r0:.4g}: they cannot lie flat on the sphere, expect "
            "high distortion; remesh the input finer for a better map"]
