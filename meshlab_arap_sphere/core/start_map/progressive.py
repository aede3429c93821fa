"""Progressive (coarse-to-fine) start: a certified sphere map built from a tetrahedron up.

:func:`progressive_start` maps a closed genus-0 mesh onto the unit sphere
with every face exactly positively oriented and non-degenerate, without any
initial map of the whole mesh:

1. :func:`.decimate.decimate` removes vertices in rounds of independent
   half-edge collapses down to a tetrahedron (every level a closed genus-0
   manifold whose vertices are input vertices at their input positions);
2. the tetrahedron goes onto the unit sphere
   (:func:`.decimate.tetrahedron_embedding`);
3. the rounds are undone in reverse: each re-inserted vertex goes into the
   kernel of its ring (:func:`.placement.place_vertices`, exact orientation
   tests), so every level's map is certified;
4. some levels are optimised (:func:`optimisation_schedule`): every level
   up to ``small`` vertices, and above it the levels nearest n / growth^k.
   The default optimiser is 'polish': :func:`.polish.polish_map` (the paper's
   measures, the product's weights) for ``polish_iterations``, preconditioned
   with the level's ARAP matrix; 'arap' runs the certified loop
   (:class:`.arap.ArapSphereSolver`) instead, 'both' the loop then the polish.
   With the loop, the radius it finds (relative to the level's r0 =
   sqrt(area / 4 pi)) starts the next level and is returned for the caller's
   solver (``info['radius_ratio']``; 1.0 when no loop ran);
5. the needles the unoptimised rounds left on thin parts are re-placed
   (:func:`.relax.relax_needles`; ``info['relaxed']`` vertices).

Measured with the defaults, then :func:`.polish.polish_map` on the input level
straight from this start (no loop; shared hard meshes, fish, bunny_hr, igea):
every level certified, the checker's D_rigidity independent of the vertex
order (docs/results.md has the figures); the start takes 0.15-0.6 s up to
30k vertices and 2 s at 134k (decimation 0.6 s, placement 0.45 s there).  The first call compiles
the kernels of :mod:`.collapse`, :mod:`.decimate`, :mod:`.placement` and
:mod:`.orient` (about 25 s; cached on disk afterwards).
"""
import math
import time

import numpy as np

from ...errors import InitialMapError
from ...options import MappingOptions
from ..compiled import jit
from ..solve.arap import ArapSphereSolver
from .decimate import decimate, level_faces, level_mesh, tetrahedron_embedding
from ..geometry.faces import bad_faces, doubled_areas, has_bad_faces
from ..geometry.metrics import certify
from .placement import PLACEMENT_FAILED, place_vertices
from .relax import relax_needles
from ..solve.polish import polish_map

__all__ = ["OPTIMISERS", "optimisation_schedule", "progressive_start"]

#: the product's options: the polish weights and the loop tolerance come from here
_DEFAULTS = MappingOptions()
#: what runs on an optimised level
OPTIMISERS = ("polish", "arap", "both")


def _noop(_message):
    pass


def optimisation_schedule(hierarchy, growth=4.0, small=300):
    """Rounds (level indices > 0) above ``small`` vertices at which a level is optimised.

    For k = 1, 2, ... the level whose size is nearest (in log) to
    n / growth^k, while n / growth^k is above ``small``: anchored at the input,
    so with growth 2 the last optimised level has about n / 2 vertices (never
    0.75 n, which made the start cost most of a full solve).

    Returns
    -------
    list of int, increasing
    """
    if not growth > 1.0:
        raise ValueError(f"growth must be > 1, got {growth!r}")
    n = hierarchy.n_vertices
    sizes = np.array([hierarchy.level_size(r) for r in range(hierarchy.rounds + 1)])
    chosen = set()
    k = 1
    while n / growth ** k > small and len(sizes) > 1:
        target = n / growth ** k
        r = int(np.argmin(np.abs(np.log(sizes[1:] / target)))) + 1
        if sizes[r] > small:
            chosen.add(r)
        k += 1
    return sorted(chosen)


def _base_map(H, F, info, debug):
    """Unit-sphere map with the base tetrahedron placed (other rows zero); certified if debug."""
    if len(H.base_vertices) != 4:
        raise InitialMapError(
            f"progressive start: the decimation stopped at {len(H.base_vertices)} vertices "
            f"after {H.rounds} rounds (no collapse passed the last relaxation level; a "
            "tetrahedron needs 4)")
    U = np.zeros((H.n_vertices, 3))
    _, base_faces = level_mesh(H, F, H.rounds)
    try:
        U[H.base_vertices] = tetrahedron_embedding(base_faces)
    except ValueError as exc:
        raise InitialMapError(f"progressive start: {exc}") from None
    if debug:
        _certify_level(U[H.base_vertices], base_faces, H.rounds)
        info["certified_levels"] += 1
    return U


#: a level's polish stops when its objective fell by less than this (relative) in 10
#: iterations: looser than the finest mesh's (polish.DEFAULT_POLISH_TOLERANCE), whose polish
#: finishes the job; measured on the 15 shared meshes against 1e-5: D_rigidity the same to
#: 4 digits, bunny_hr 3 loop + 43 polish iterations instead of 5 + 54, the others within 10 %
LEVEL_POLISH_TOLERANCE = 1e-4
#: levels of fewer vertices polish for at most COARSE_LEVEL_POLISH_ITERATIONS: too coarse to
#: hold a thin part, they reach their lower P by stretching large triangles there, and the
#: vertices re-inserted into those make needles, so the finer levels start worse (the sword,
#: a dumbbell with a thin neck; docs/results.md "Shorter polishes on the coarse levels")
COARSE_LEVEL_VERTICES = 1000
COARSE_LEVEL_POLISH_ITERATIONS = 50


def _level_polish_cap(n_vertices, s):
    """The polish iterations of a level of ``n_vertices`` vertices (settings ``s``), int."""
    if n_vertices < COARSE_LEVEL_VERTICES:
        return min(s["polish_iterations"], COARSE_LEVEL_POLISH_ITERATIONS)
    return s["polish_iterations"]


def _level_radius(Vl, faces, radius_ratio):
    """Solver radius of a level for the propagated ratio (None: the solver's r0)."""
    if radius_ratio is None:
        return None
    area = 0.5 * doubled_areas(Vl, faces).sum()
    return radius_ratio * math.sqrt(area / (4.0 * math.pi))


def _optimise_level(Vl, faces, Ul, radius_ratio, iterations, s):
    """Optimise one level's certified map; returns (Ul unit vectors, radius_ratio, record)."""
    t, c = time.perf_counter(), time.process_time()
    # the levels are small, but the progressive start runs for the meshes that are mapped
    # compiled (jit.COMPILED_MIN_FACES), so numba's start-up is paid already
    solver = ArapSphereSolver(Vl, faces, radius=_level_radius(Vl, faces, radius_ratio),
                              use_kernels=True)
    its = pits = 0
    if s["optimiser"] in ("arap", "both"):
        try:
            result = solver.run(Ul, mode="certified", max_iterations=iterations,
                                tolerance=s["tolerance"], **s["level_options"])
        except ValueError as exc:
            raise InitialMapError(f"progressive start: the level's loop refused its start "
                                  f"({len(Vl)} vertices): {exc}") from None
        Ul = result.U / np.linalg.norm(result.U, axis=1)[:, None]
        its = int(result.iterations)
        if s["propagate_radius"]:
            radius_ratio = float(result.radius / solver.r0)
    if s["optimiser"] in ("polish", "both"):
        polished = polish_map(Vl, faces, Ul, solve=solver.preconditioner_solve(),
                              angle_weight=s["polish_angle_weight"],
                              area_weight=s["polish_area_weight"],
                              max_iterations=_level_polish_cap(len(Vl), s), use_kernels=True,
                              tolerance=LEVEL_POLISH_TOLERANCE, hessian_after=None)
        Ul = polished.U / np.linalg.norm(polished.U, axis=1)[:, None]
        pits = int(polished.iterations)
    record = {"vertices": int(len(Vl)), "iterations": its, "polish_iterations": pits,
              "seconds": time.perf_counter() - t, "cpu_seconds": time.process_time() - c}
    return Ul, radius_ratio, record


def _certify_level(Ul, faces, rnd):
    cert = certify(Ul, faces)
    if not cert.certified:
        raise InitialMapError(f"progressive start: level {rnd} ({len(Ul)} vertices) is not "
                              "certified: " + "; ".join(cert.reasons))


def _new_info(H, s):
    return {"used": "progressive", "levels": H.rounds + 1, "rounds": H.rounds,
            "base_vertices": int(len(H.base_vertices)),
            "relax_counts": np.bincount(H.relax, minlength=4).tolist(),
            "optimiser": s["optimiser"], "growth": float(s["growth"]), "optimised": [],
            "status_counts": [0, 0, 0, 0], "certified_levels": 0, "debug": bool(s["debug"]),
            "decimate_s": float(H.seconds), "decimate_cpu_s": float(H.cpu_seconds),
            "place_s": 0.0, "level_mesh_s": 0.0, "optimise_s": 0.0, "certify_s": 0.0}


def _place_round(U, V, H, rnd, beta, area_ref, info):
    t = time.perf_counter()
    status, _margins = place_vertices(U, V, H, rnd, beta=beta, area_ref=area_ref)
    info["place_s"] += time.perf_counter() - t
    counts = np.bincount(status, minlength=4)
    for i in range(4):
        info["status_counts"][i] += int(counts[i])
    if counts[PLACEMENT_FAILED]:
        raise InitialMapError(
            f"progressive start: {int(counts[PLACEMENT_FAILED])} of {len(status)} vertices "
            f"re-inserted at level {rnd} ({H.level_size(rnd)} vertices) found no valid "
            "position in the kernel of their ring")


def _log_level(log, rnd, record, small):
    if record["vertices"] > small:
        log(f"  level {rnd}: {record['vertices']} vertices, {record['iterations']} loop + "
            f"{record['polish_iterations']} polish iterations, {record['seconds']:.2f} s")


def _settings(growth, small, iterations, small_iterations, beta, optimiser, polish_iterations,
              polish_angle_weight, polish_area_weight, tolerance, propagate_radius,
              level_options, debug):
    if optimiser not in OPTIMISERS:
        raise ValueError(f"optimiser must be one of {', '.join(OPTIMISERS)}, got {optimiser!r}")
    if not 0.0 < beta < 1.0:
        raise ValueError(f"beta must be in (0, 1), got {beta!r}")
    if not growth > 1.0:
        raise ValueError(f"growth must be > 1, got {growth!r}")
    return dict(growth=growth, small=small, iterations=iterations,
                small_iterations=small_iterations, beta=beta, optimiser=optimiser,
                polish_iterations=polish_iterations, polish_angle_weight=polish_angle_weight,
                polish_area_weight=polish_area_weight, tolerance=tolerance,
                propagate_radius=propagate_radius, level_options=dict(level_options or {}),
                debug=debug)


def _refine(V, F, H, U, s, optimise_finest, callback, log, info):
    """Undo the rounds, optimising the scheduled levels; returns the radius ratio."""
    scheduled = set(optimisation_schedule(H, s["growth"], s["small"]))
    info["scheduled_sizes"] = sorted(H.level_size(r) for r in scheduled)

    def optimised(rnd):
        return (rnd > 0 or optimise_finest) and (H.level_size(rnd) <= s["small"] or rnd in scheduled)

    t = time.perf_counter()
    needed = [rnd for rnd in range(H.rounds) if optimised(rnd) or s["debug"]]
    faces_of = level_faces(H, F, needed + [H.rounds])
    info["level_mesh_s"] += time.perf_counter() - t
    radius_ratio = None
    base_faces = level_mesh(H, F, H.rounds, faces_of[H.rounds])[1]
    area_ref = float(doubled_areas(U[H.base_vertices], base_faces).max())
    for rnd in range(H.rounds - 1, -1, -1):
        _place_round(U, V, H, rnd, s["beta"], area_ref, info)
        optimise = optimised(rnd)
        if not (optimise or s["debug"]):
            continue            # the area reference stays the coarser (larger) level's: stricter
        size = H.level_size(rnd)
        t = time.perf_counter()
        verts, faces = level_mesh(H, F, rnd, faces_of.pop(rnd))
        info["level_mesh_s"] += time.perf_counter() - t
        Ul = U[verts]
        if optimise:
            k = s["small_iterations"] if size <= s["small"] else s["iterations"]
            Ul, radius_ratio, record = _optimise_level(V[verts], faces, Ul, radius_ratio, k, s)
            U[verts] = Ul
            info["optimised"].append(dict(record, level=rnd))
            _log_level(log, rnd, record, s["small"])
        if callback is not None:
            callback(rnd, verts, faces, Ul, optimise)
        t = time.perf_counter()
        area_ref = float(doubled_areas(Ul, faces).max())
        if s["debug"]:
            _certify_level(Ul, faces, rnd)
            info["certified_levels"] += 1
        info["certify_s"] += time.perf_counter() - t
    return radius_ratio


def progressive_start(V, F, *, optimiser="polish", growth=4.0, small=300, iterations=50,
                      small_iterations=30, polish_iterations=50,
                      polish_angle_weight=_DEFAULTS.polish_angle_weight,
                      polish_area_weight=_DEFAULTS.polish_area_weight, beta=0.5,
                      tolerance=_DEFAULTS.tolerance, propagate_radius=True, level_options=None,
                      hierarchy=None, optimise_finest=False, callback=None, log=None,
                      debug=False):
    """Certified unit-sphere map of a closed genus-0 mesh, coarse to fine (module docstring).

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
        Closed, manifold, genus 0, outward oriented (``validation.check_mesh``).
    optimiser : {'polish', 'arap', 'both'}
        On an optimised level: 'polish' ``polish_iterations`` of
        :func:`.polish.polish_map` (weights default to ``MappingOptions()``'s),
        preconditioned with the level's ARAP matrix; 'arap' the certified loop
        (``iterations``, ``small_iterations`` up to ``small`` vertices,
        ``tolerance``, ``level_options`` for ``ArapSphereSolver.run``);
        'both' the loop, then the polish.
    growth, small
        :func:`optimisation_schedule` (measured best growth: 4 with 'polish',
        2 with 'arap'); every level up to ``small`` vertices is optimised.
    beta : float in (0, 1)
        Placement margin relative to the kernel's best (:func:`.placement.place_vertices`).
    propagate_radius : bool
        With the loop: each level starts at the radius ratio the last loop ended at.
    hierarchy : :class:`.decimate.Hierarchy`, optional
        A precomputed ``decimate(V, F)``.
    optimise_finest : bool
        Optimise the input level too (by default the caller does).
    callback : callable(level, vertices, faces, U_level, optimised), optional
        Called on each level whose mesh is built (optimised levels; all with ``debug``).
    log : callable(str), optional
        A line for the decimation, one per optimised level above ``small``, one at the end.
    debug : bool
        Certify (:func:`.metrics.certify`) every level, the base included.

    Returns
    -------
    U : (n, 3) float64
        Unit vectors; no face is flipped or degenerate (``faces.bad_faces``).
    info : dict (JSON-able)
        ``used`` ('progressive'), ``levels``, ``rounds``, ``base_vertices``,
        ``relax_counts``, ``optimiser``, ``growth``, ``scheduled_sizes``,
        ``optimised`` (per level: ``level``, ``vertices``, ``iterations`` (loop),
        ``polish_iterations``, ``seconds``, ``cpu_seconds``), ``status_counts``
        (placements kept / pulled / centre / failed), ``certified_levels``,
        ``radius_ratio`` (the caller's solver radius over its r0; 1.0: none
        propagated), ``seconds``, ``decimate_s``, ``decimate_cpu_s``, ``place_s``,
        ``level_mesh_s``, ``optimise_s``, ``certify_s``, ``relaxed`` (vertices
        :func:`.relax.relax_needles` moved).

    Raises
    ------
    InitialMapError
        The decimation stopped above 4 vertices, a vertex found no valid position,
        a level's loop refused its start, a level was not certified (debug), or
        the final map has a bad face.
    """
    jit.prepare()
    log, t_all = log or _noop, time.perf_counter()
    s = _settings(growth, small, iterations, small_iterations, beta, optimiser,
                  polish_iterations, polish_angle_weight, polish_area_weight, tolerance,
                  propagate_radius, level_options, debug)
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    H = decimate(V, F) if hierarchy is None else hierarchy
    info = _new_info(H, s)
    log(f"progressive start: {H.rounds + 1} levels down to {len(H.base_vertices)} vertices "
        f"({H.seconds:.2f} s)")
    U = _base_map(H, F, info, debug)
    radius_ratio = _refine(V, F, H, U, s, optimise_finest, callback, log, info)
    U, info["relaxed"] = relax_needles(U, V, F)
    if has_bad_faces(U, F):
        raise InitialMapError(f"progressive start: {int(bad_faces(U, F).sum())} of {len(F)} "
                              "faces of the map are flipped or degenerate")
    info.update(radius_ratio=1.0 if radius_ratio is None else float(radius_ratio),
                optimise_s=float(sum(o["seconds"] for o in info["optimised"])),
                seconds=time.perf_counter() - t_all)
    log(f"progressive start: {len(info['optimised'])} levels optimised "
        f"({info['optimise_s']:.2f} s), {info['seconds']:.2f} s in all")
    return U, info
