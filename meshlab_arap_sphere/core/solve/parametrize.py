"""The arrays-first entry point, ``parametrize(V, F) -> SphereMap``, and its stages.

Chain: validation -> start (initial map, or coarse-to-fine) -> ARAP sphere solver + flip
repair (a poor coarse-to-fine start raced by the harmonic one) -> polish (other starts when
it stalls) -> frame and certification.  Each stage is a function a test can call
(:func:`start_stage`, :func:`solve_stage`, :func:`poor_start_stage`, :func:`polish_stage`,
:func:`second_start_stage`, :func:`certify_stage`).
Cleaning belongs to the file pipeline (:mod:`meshlab_arap_sphere.apps.pipeline`).
"""
import dataclasses
import time
import warnings

import numpy as np

from ...errors import CertificationError, InitialMapError
from ...options import MappingOptions
from ..compiled import jit
from . import shortloop
from .arap import ArapSphereSolver
from .beside import loop_solver_beside
from .outcomes import LoopOutcome, PolishOutcome, SphereMap
from ..geometry.frame import in_frame
from ..geometry.linalg3 import unit_rows
from ..geometry.metrics import certify, large_triangle_warnings, map_report
from .polish import (DEFAULT_POLISH_ITERATIONS, ITERATION_CAP, REFUSED_START,
                     polish_map)
from .stopping import CRAWLING, crawl_rate
from .repair import repair_flips
from .sampling import polish_objective
from ..start_map.start import global_start_method, start_map, start_stage
from ..geometry.validation import orient_outward, validate_mesh


def _noop(_message):
    pass


def parametrize(V, F, options=None, *, log=None, assume_valid=False, **option_values):
    """Map a closed genus-0 triangle mesh onto a sphere as rigidly as possible.

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions.
    F : (m, 3) int
        Triangles; one closed, manifold, consistently oriented genus-0 surface.
        Inward orientation is accepted and reversed (see ``SphereMap.F``).
    options : MappingOptions, optional
        Every mapping option (:class:`~meshlab_arap_sphere.options.MappingOptions`
        holds their defaults, limits and help); keywords replace single
        fields (``parametrize(V, F, polish=False)``):

        * ``init``: the start ('auto' = 'progressive' from 2500 faces, the
          Tutte map under, :mod:`.jit`; 'progressive' is the coarse-to-fine
          start; 'conformal', 'tutte', 'harmonic': global maps of the whole
          mesh); a start that fails falls back to the others (:func:`start_stage`;
          a poor progressive start is raced by the harmonic one, :func:`poor_start_stage`).
        * ``mode``: 'certified' (the paper's local/global loop with a
          vanishing barrier and a flip-free line search) or 'paper' (the
          plain loop, then flip repair; if local repair fails, the certified
          loop is run).
        * ``max_iterations``, ``tolerance``, ``unit_sphere``, ``similarity``,
          ``frame`` (:mod:`.frame`); ``objective``, ``polish``, the weights
          (:func:`polish_stage`).
    log : callable(str), optional
        Progress messages.
    assume_valid : bool
        Skip validation (only the outward re-orientation is done): for callers
        that just validated the mesh, such as the file pipeline after
        :func:`~meshlab_arap_sphere.mesh.cleaning.clean_mesh`.

    Returns
    -------
    SphereMap

    Raises
    ------
    ValueError
        An unknown option or a value outside its limits.
    InvalidMeshError
        The mesh is not a closed manifold genus-0 triangle mesh (message
        states the measured fact).
    CertificationError
        No certified map could be produced.
    """
    options = MappingOptions.merged(options, **option_values)
    log = log or _noop
    t = time.perf_counter()
    if assume_valid:
        V = np.ascontiguousarray(V, dtype=np.float64)
        F, reoriented = orient_outward(V, np.ascontiguousarray(F, dtype=np.int64))
        facts = None
    else:
        V, F, facts, reoriented = validate_mesh(V, F)
    timings = {"validate": time.perf_counter() - t}
    if reoriented:
        log("input faces point inward: reversed their orientation")
    scale = working_scale(V)
    if scale != 1.0:
        log(f"the mesh is {scale:.3g} across: mapped at unit size, the sphere scaled back")
        V = V / scale
    if jit.compiled_for(len(F)):
        jit.prepare()                   # compile once after installing, before the clocks start

    U0, init_info, solver = _start_beside_loop_solver(V, F, options, log, timings)
    loop = solve_stage(V, F, U0, init_info, options, log, timings, solver=solver)
    loop = poor_start_stage(V, F, loop, options, log, timings)
    polished = polish_stage(V, F, loop, options, log, timings,
                            stop_when_crawling=options.mode == "certified")
    loop, polished = second_start_stage(V, F, loop, polished, options, log, timings)
    r0, loop.solver = loop.solver.r0, None      # its factorization is not needed to certify
    sphere = certify_stage(V, F, loop, polished, options, timings)
    found = large_triangle_warnings(V, F, sphere.U, r0)
    for message in found:
        warnings.warn(message, stacklevel=2)
    sphere.reoriented = bool(reoriented)
    sphere.warnings = found
    sphere.mesh_facts = facts.as_dict() if facts is not None else {}
    return _scaled_back(sphere, scale) if scale != 1.0 else sphere


def _start_beside_loop_solver(V, F, options, log, timings):
    """:func:`start_stage`'s (U0, info) and the loop's solver, made meanwhile for a large mesh
    (:mod:`.beside`; None for the others)."""
    beside = loop_solver_beside(V, F, options)
    try:
        U0, init_info = start_stage(V, F, options, log, timings)
    except Exception:
        if beside is not None:
            beside.discard()                    # no work left running behind an error
        raise
    return U0, init_info, beside.result() if beside is not None else None


#: meshes whose bounding box is larger or smaller than this are mapped at unit size: at
#: 1e20 the polish's first steps vanish under rounding (it then stopped at once)
WORKING_SIZE_RANGE = (1e-8, 1e8)


def working_scale(V):
    """1.0, or the power of two (exact to divide by) near the size of ``V`` (n, 3) outside
    :data:`WORKING_SIZE_RANGE`."""
    size = float((V.max(axis=0) - V.min(axis=0)).max()) if len(V) else 1.0
    low, high = WORKING_SIZE_RANGE
    if not np.isfinite(size) or size <= 0.0 or low <= size <= high:
        return 1.0
    return float(2.0 ** np.round(np.log2(size)))


def _scaled_back(sphere, scale):
    """``sphere`` of the mesh divided by ``scale``, in the input's units."""
    sphere.optimal_radius *= scale
    if not sphere.options.unit_sphere:
        sphere.U = sphere.U * scale
        sphere.radius *= scale
        sphere.certificate["radius"] *= scale
        sphere.metrics["radius_mean"] *= scale
    return sphere


# --------------------------------------------------------------------------
# stage 2: the ARAP loop and flip repair


def solve_stage(V, F, U0, init_info, options, log=_noop, timings=None, solver=None):
    """The ARAP loop from ``U0`` (paper Sec. 5-6), then flip repair (Sec. 7.3).

    With the polish on (and mode 'certified') the loop is the short one of
    :mod:`.shortloop` (at most min(``max_iterations``, 40) iterations, a stop
    at a relative decrease of ``tolerance`` raised to at least 1e-3, and,
    after its first step, before a step that raises the polish's objective):
    the polish does the rest faster.  In 'paper' mode the loop can fold faces; they are
    repaired locally and the certified loop continues from the repaired map
    (the harmonic re-solve squeezes the repaired region), or, if repair
    fails, the certified loop starts again from ``U0``.

    Parameters
    ----------
    V : (n, 3) float64; F : (m, 3) int64
    U0 : (n, 3) float64
        Bijective start (:func:`start_stage`).
    init_info : dict
        The start's info.
    options : MappingOptions
    log : callable(str)
    timings : dict, optional
        Receives ``arap`` and ``repair`` seconds.
    solver : ArapSphereSolver, optional
        The loop's solver of (V, F), fresh or with a factorization made already
        (:mod:`.beside`); default: made here.

    Returns
    -------
    LoopOutcome
    """
    timings = {} if timings is None else timings
    loop_options = dict(max_iterations=options.max_iterations, tolerance=options.tolerance,
                        similarity=options.similarity)
    t = time.perf_counter()
    solver = ArapSphereSolver(V, F) if solver is None else solver

    def progress(it, _U, paper, total, radius):
        if it % 25 == 0:
            log(f"  iteration {it}: energy {paper:.6g} (with barrier {total:.6g}), radius {radius:.6g}")

    objective = None
    if options.polish and options.mode == "certified":
        objective = polish_objective(V, F, options)
        result = solver.run(U0, short=True, callback=progress, similarity=options.similarity,
                            max_iterations=min(options.max_iterations, shortloop.MAX_ITERATIONS),
                            tolerance=max(options.tolerance, shortloop.TOLERANCE),
                            handover=lambda U: objective(unit_rows(U), gradient=False)[0])
    else:
        result = solver.run(U0, mode=options.mode, callback=progress, **loop_options)
    timings["arap"] = time.perf_counter() - t
    log(f"ARAP ({options.mode}): {result.iterations} iterations, radius {result.radius:.6g} "
        f"({timings['arap']:.2f} s)")

    t = time.perf_counter()
    U, repair_info = repair_flips(F, result.U)
    repair_info["fallback"] = None
    if repair_info["flipped_after"] > 0:
        log(f"flip repair left {repair_info['flipped_after']} flipped faces: "
            "re-running the certified solver from the initial map")
        solver = ArapSphereSolver(V, F)
        result = solver.run(U0, mode="certified", callback=progress, **loop_options)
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
        result = solver.run(U, mode="certified", callback=progress, **loop_options)
        U = result.U
        repair_info["polish_iterations"] = int(result.iterations)
        result.energy = history.energy + result.energy
        result.total_energy = history.total_energy + result.total_energy
        result.radius_history = history.radius_history + result.radius_history
        result.iterations += history.iterations
    timings["repair"] = time.perf_counter() - t
    return LoopOutcome(solver=solver, result=result, U=U, repair=repair_info, init=init_info,
                       objective=objective)


# --------------------------------------------------------------------------
# stage 3: the polish, and another start when the first is poor or the polish stalls


#: the rigidity objective P (D_rigidity + the weighted angle and area terms) over which the
#: progressive start's map after the short loop is far from a minimum: 0.66-8.7 on the clean and
#: hard shared meshes, 60 on a CAD scan whose polish crawled (docs/results.md "A poor start")
POOR_START_OBJECTIVE = 10.0


def poor_start_stage(V, F, loop, options, log=_noop, timings=None):
    """The harmonic start and the short loop, when 'auto''s coarse-to-fine start is poor.

    Only when the short loop's map from the progressive start has a rigidity objective over
    :data:`POOR_START_OBJECTIVE` (whatever ``options.objective``: the sampling one's barrier
    is huge at any start); the lower is kept, the other recorded as ``init['harmonic_start']``
    or ``init['first_start']``; ``timings['poor_start']`` holds the seconds.

    Parameters
    ----------
    V : (n, 3) float64; F : (m, 3) int64
    loop : LoopOutcome
        :func:`solve_stage`'s, from :func:`start_stage`'s map.
    options, log, timings : as for :func:`solve_stage`

    Returns
    -------
    LoopOutcome
    """
    if (loop.objective is None or options.init != "auto"
            or loop.init.get("used") != "progressive"):
        return loop
    rigidity = (loop.objective if options.objective == "rigidity" else     # the threshold's P
                polish_objective(V, F, dataclasses.replace(options, objective="rigidity")))
    first = float(rigidity(unit_rows(loop.U), gradient=False)[0])
    if first <= POOR_START_OBJECTIVE:
        return loop
    t = time.perf_counter()
    log(f"the progressive start's objective is {first:.4g}: trying the harmonic start")
    try:
        U0, info = start_map(V, F, "harmonic")
    except InitialMapError as exc:
        loop.init["harmonic_start"] = {"used": None, "kept": False, "reason": str(exc)}
        timings_add(timings, "poor_start", t)
        return loop
    other = solve_stage(V, F, U0, dict(info, requested=options.init), options, log, {})
    second = float(rigidity(unit_rows(other.U), gradient=False)[0])
    keep = second < first
    log(f"harmonic start: objective {second:.6g} against {first:.6g}: {'' if keep else 'not '}kept")
    timings_add(timings, "poor_start", t)
    if not keep:
        loop.init["harmonic_start"] = {"used": "harmonic", "kept": False, "objective": second}
        return loop
    other.init["first_start"] = {"used": "progressive", "objective": first, "kept": False,
                                 "stop_reason": "poor start"}
    return other


def timings_add(timings, key, since):
    """Add the seconds from ``since`` to ``timings[key]`` (``timings`` may be None)."""
    if timings is not None:
        timings[key] = timings.get(key, 0.0) + time.perf_counter() - since


def polish_stage(V, F, loop, options, log=_noop, timings=None, stop_when_crawling=False,
                 resume=None):
    """Lower the polish objective of ``options.objective`` from the loop's certified map.

    Through certified maps only (:func:`~meshlab_arap_sphere.core.polish.polish_map`),
    preconditioned with the loop's factorization.  ``options.polish`` False:
    the loop's own map; ``resume`` continues this loop's crawled PolishOutcome to the cap.

    Returns
    -------
    PolishOutcome
    """
    timings = {} if timings is None else timings
    outcome = PolishOutcome(U=loop.U, info=None, history=[],
                            optimal_radius=float(loop.result.radius))
    if not options.polish:
        return outcome
    t = time.perf_counter()
    solver = loop.solver
    start, done = (loop.U, 0) if resume is None else (resume.U, resume.info["iterations"])
    U_start = start * (solver.radius / np.linalg.norm(start, axis=1)[:, None])
    objective = loop.objective or polish_objective(V, F, options)
    solve = solver.preconditioner_solve()
    solver.release_assembly()       # the polish needs K's factorization only (memory at 2M)
    polished = polish_map(V, F, U_start, solve=solve, log=log,
                          max_iterations=DEFAULT_POLISH_ITERATIONS - done,
                          objective=objective, stop_when_crawling=stop_when_crawling)
    if resume is not None:
        polished.iterations += done
        polished.objective = resume.history + polished.objective[1:]
    outcome.info = {"iterations": polished.iterations, "converged": polished.converged,
                    "stop_reason": polished.stop_reason,
                    "objective": options.objective,
                    "angle_weight": objective.angle_weight,
                    "area_weight": objective.area_weight,
                    "stretch_weight": objective.stretch_weight,
                    "objective_before": polished.objective[0] if polished.objective else None,
                    "objective_after": polished.objective[-1] if polished.objective else None,
                    "used": bool(polished.iterations)}
    if polished.iterations:
        outcome.U = polished.U
        outcome.history = polished.objective
        outcome.optimal_radius = float(solver.optimal_radius(polished.U))
    timings["polish"] = time.perf_counter() - t
    return outcome


SECOND_START_AFTER = (ITERATION_CAP, REFUSED_START, CRAWLING)


def second_start_stage(V, F, loop, polished, options, log=_noop, timings=None):
    """Another start and the full certified loop, when the polish stopped at its cap or refused its start.

    A polish that has not converged in its iteration cap (slivers of 0.004
    degrees beside huge triangles: its K^{-1} preconditioner is then poor),
    or that crawls (:data:`~.stopping.CRAWLING`), is far from a minimum, and the
    short loop's map may lie in a poor basin; the full certified loop (Sec.
    5-6) from a global start (``options.init`` if global, else conformal)
    then the polish often ends much lower (a 16k CAD scan, before its start was
    raced: D_rigidity 27.8 from the progressive start, 0.667 from another).  The lower polish
    objective is kept (a crawling first polish only if the second is lower
    than it could fall by the cap at its rate; else it is resumed first); the
    report's ``init`` names both, ``timings['second_start']`` holds the
    other attempts' seconds (with a first polish resumed after them).  When the first start was that global map
    ('auto' on a small mesh, or requested), the second start is the
    progressive one; a polish that refused its start is replaced by it.  If the
    kept polish stalled after the second start's map too, the next global start of
    :data:`GLOBAL_FALLBACKS` is tried the same way (``init['third_start']``); not
    when the second start made no map (the global starts then failed alike on
    every shared mesh, docs/results.md "Thin shapes (issue 27)").

    Returns
    -------
    loop : LoopOutcome
    polished : PolishOutcome
        The kept candidate's.
    """
    timings = {} if timings is None else timings
    method = global_start_method(options.init)
    if loop.init.get("used") == method:
        method = "progressive"          # the first start was that global map ('auto', small mesh)
    first_used = loop.init.get("used")
    loop, polished, tried = _other_start(V, F, loop, polished, options, method, log, timings,
                                         "second_start")
    # the kept polish stalled after the second start's map too: one more global start (Y.off,
    # unraced: conformal D_rigidity 3.11 at the 2000-iteration cap, harmonic 0.667 in 229).
    # Not after a global start that made no map: conformal and harmonic failed on the same
    # shared meshes (cat, human_woman, plane, spheretext, sword: the harmonic flow starts
    # from the same crushed Tutte map), and the sword's failed harmonic start cost 7.8 s
    third = next((m for m in GLOBAL_FALLBACKS if m not in (method, first_used)), None)
    if third is not None and (tried == MAPPED or (tried and method == "progressive")):
        loop, polished, _ = _other_start(V, F, loop, polished, options, third, log, timings,
                                         "third_start")
    return loop, polished


#: the global starts a stalled polish falls back to, in turn
GLOBAL_FALLBACKS = ("conformal", "harmonic")
#: what :func:`_other_start` did with its start: made a map, or none (InitialMapError)
MAPPED, NO_MAP = "mapped", "no map"


def _other_start(V, F, loop, polished, options, method, log, timings, key):
    """The full certified loop and the polish from ``method``'s start when ``polished`` stalled;
    the lower objective kept, what was not kept recorded as ``loop.init[key]``.  Returns
    (loop, polished, :data:`MAPPED`, :data:`NO_MAP` or "" when ``method`` was not tried)."""
    info = polished.info
    if not info or options.mode != "certified" or info.get("stop_reason") not in SECOND_START_AFTER:
        return loop, polished, ""
    t = time.perf_counter()
    log(f"the polish stopped ({info['stop_reason']}, {info['iterations']} iterations): trying "
        f"the {method} start with the full certified loop")
    try:
        if method == "progressive":
            U0, second_info = start_stage(V, F, dataclasses.replace(options, init=method), log)
        else:
            U0, second_info = start_map(V, F, method)
    except InitialMapError as exc:
        loop.init[key] = {"used": None, "kept": False, "reason": str(exc)}
        if info["stop_reason"] == CRAWLING:     # no other map: the first polish goes on
            polished = polish_stage(V, F, loop, options, log, resume=polished)
        # with the resumed polish, as when the other map is not kept (it was in no timing)
        timings_add(timings, "second_start", t)
        return loop, polished, NO_MAP
    second_info = dict(second_info, requested=options.init)
    full_loop = dataclasses.replace(options, polish=False)
    objective = loop.objective or polish_objective(V, F, options)
    second_loop = solve_stage(V, F, U0, second_info, full_loop, log, {})
    second_loop.objective = objective
    second = polish_stage(V, F, second_loop, options, log, {})
    first_value, second_value = (float(objective(unit_rows(c.U), gradient=False)[0])
                                 for c in (polished, second))
    keep = second_value < first_value * (1.0 - _crawl_allowance(polished.info, polished.history))
    if not keep and info["stop_reason"] == CRAWLING:
        polished = polish_stage(V, F, loop, options, log, resume=polished)
        first_value = float(objective(unit_rows(polished.U), gradient=False)[0])
        keep = second_value < first_value
    log(f"{method} start: polish objective {second_value:.6g} against {first_value:.6g}: "
        f"{'kept' if keep else 'not kept'}")
    timings_add(timings, "second_start", t)
    if keep:
        second_info["first_start"] = {"objective": first_value, "stop_reason": info["stop_reason"],
                                      "used": loop.init.get("used"), "kept": False}
        second_loop.init = second_info
        return second_loop, second, MAPPED
    loop.init[key] = {"used": second_info.get("used"), "kept": False,
                      "objective": second_value, "first_objective": first_value}
    return loop, polished, MAPPED


def _crawl_allowance(info, history):
    """The share a crawling polish could still fall by the cap at its rate (at most 0.5)."""
    left = (DEFAULT_POLISH_ITERATIONS - info["iterations"]) / 100
    return min(0.5, crawl_rate(history) * left) if info["stop_reason"] == CRAWLING else 0.0


# --------------------------------------------------------------------------
# stage 4: the certificate


def certify_stage(V, F, loop, polished, options, timings=None):
    """Scale the final map to its radius, turn it to its frame, certify it and measure it.

    The polished map is certified; if it fails (not expected: every polish
    step keeps each face oriented and non-degenerate) the loop's certified
    map is used instead.

    Returns
    -------
    SphereMap

    Raises
    ------
    CertificationError
        Neither map is certified.
    """
    timings = {} if timings is None else timings
    t = time.perf_counter()
    polish_info, history_polish = polished.info, polished.history
    optimal_radius = polished.optimal_radius
    radius = 1.0 if options.unit_sphere else optimal_radius
    U, frame = in_frame(V, F, polished.U * (radius / np.linalg.norm(polished.U, axis=1)[:, None]),
                        options.frame)
    certificate = certify(U, F)
    if not certificate.certified and polish_info is not None and polish_info["used"]:
        polish_info.update(used=False, stop_reason="the polished map failed certification: "
                           + "; ".join(certificate.reasons))
        history_polish = []
        optimal_radius = float(loop.result.radius)
        radius = 1.0 if options.unit_sphere else optimal_radius
        U, frame = in_frame(V, F, loop.U * (radius / np.linalg.norm(loop.U, axis=1)[:, None]),
                            options.frame)
        certificate = certify(U, F)
    metrics = map_report(V, F, U, certificate)
    timings["certify"] = time.perf_counter() - t
    if not certificate.certified:
        raise CertificationError("the map could not be certified: " + "; ".join(certificate.reasons))
    result = loop.result
    return SphereMap(
        U=U, F=F, radius=radius, optimal_radius=optimal_radius, metrics=metrics,
        certificate=certificate.as_dict(),
        history={"energy": list(map(float, result.energy)),
                 "total_energy": list(map(float, result.total_energy)),
                 "radius": list(map(float, result.radius_history)),
                 "polish": list(map(float, history_polish))},
        iterations=int(result.iterations), init=loop.init, repair=loop.repair,
        reoriented=False, timings=timings, polish=polish_info, options=options, frame=frame)
