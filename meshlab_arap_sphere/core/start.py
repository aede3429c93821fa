"""The start of the chain: a bijective sphere map to begin the ARAP loop from.

:func:`start_stage` returns the initial map of the requested method
(:mod:`.initial`, with the fold re-embedding of :mod:`.reembed` as the last
fallback, :func:`start_map`) or a coarse-to-fine start carried up from a
decimated copy (:mod:`.hierarchy`).
"""
import time

from ..errors import HierarchyError, InitialMapError
from ..options import MappingOptions
from .arap import ArapSphereSolver
from .hierarchy import (DEFAULT_AUTO_CRUSHED, DEFAULT_AUTO_MAX_VERTICES, DEFAULT_AUTO_VERTICES,
                        crushed_share, hierarchical_start)
from .initial import DEFAULT_METHOD, initial_map, tutte_map
from .reembed import tutte_reembed


def _noop(_message):
    pass


def start_map(V, F, method):
    """The initial map of ``method``, with one more fallback than :func:`initial_map`.

    Where the map and its Tutte fallback both have flipped faces (slivers
    whose straight stereographic images turn over: fandisk decimated to 606
    vertices, and decimated coarse levels), the Tutte map's few folds are
    removed by local and global Tutte re-embeddings
    (:func:`~meshlab_arap_sphere.core.reembed.tutte_reembed`).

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
    """Number of levels for a ``hierarchy`` setting ('auto', 'off' or an int >= 2).

    'auto' gives the levels used *if* the start crushes part of the surface
    (see :func:`start_stage`): 2 from
    :data:`~meshlab_arap_sphere.core.hierarchy.DEFAULT_AUTO_VERTICES` (5k) to
    :data:`~meshlab_arap_sphere.core.hierarchy.DEFAULT_AUTO_MAX_VERTICES` (200k)
    vertices, else 1.  (Measured on bunny_hr subdivided to 119k vertices:
    2 levels 55 s, 3 levels 90 s, single level 72 s; the middle level of a
    3-level run starts from a prolongated map with hundreds of folds.  At
    477k vertices carrying a 3.7k-vertex map up took minutes: not on by
    default there.)

    Raises
    ------
    ValueError
        Not 'auto', 'off' or an int >= 2.
    """
    spec = next(s for s in MappingOptions.specs() if s.name == "hierarchy")
    setting = spec.check(hierarchy)
    if setting == "off":
        return 1
    if setting == "auto":
        return 2 if DEFAULT_AUTO_VERTICES < n_vertices <= DEFAULT_AUTO_MAX_VERTICES else 1
    return setting



def start_stage(V, F, options, log=_noop, timings=None):
    """A bijective start map: the initial map, or the coarse-to-fine hierarchy's.

    With ``hierarchy='auto'`` the initial map is computed first, and the
    hierarchy (2 levels, from 5k to 200k vertices, see
    :func:`hierarchy_levels`) is used only if that map crushes at least 2 % of
    the area under 1/100 of its fair share (ears, fingers: there the loop
    would spend most iterations; where the start does not crush, the
    hierarchy only costs time).  If the carried map cannot be made
    bijective, the initial map is used and ``info['hierarchy_fallback']``
    says why (``'hierarchy_skipped'``: why auto did not use it).

    Parameters
    ----------
    V : (n, 3) float64; F : (m, 3) int64
        Valid, outward oriented.
    options : MappingOptions
    log : callable(str)
    timings : dict, optional
        Receives the ``init`` and ``hierarchy`` seconds.

    Returns
    -------
    U0 : (n, 3) float64
        Unit vectors, bijective.
    info : dict
        The report's ``init``.
    initial : (U, info) or None
        The initial map when it was computed but the hierarchy's start is
        used (:func:`solve_stage` falls back to it if the solver refuses
        that start).
    """
    timings = {} if timings is None else timings
    levels = hierarchy_levels(options.hierarchy, len(V))
    method = initial_method(options)
    initial = None
    if options.hierarchy == "auto" and levels > 1:
        # the hierarchy pays only where the start crushes part of the surface
        initial = _timed_start_map(V, F, method, options.init, timings)
        crushed = crushed_share(V, F, initial[0])
        initial[1]["crushed_share"] = crushed
        if crushed < DEFAULT_AUTO_CRUSHED:
            initial[1]["hierarchy_skipped"] = (f"the start crushes {crushed:.4f} of the area "
                                               f"(< {DEFAULT_AUTO_CRUSHED})")
            levels = 1
    fallback = None
    if levels > 1:
        try:
            U0, info = _hierarchy_start(V, F, options, method, levels, log, timings)
        except HierarchyError as exc:
            log(f"hierarchy not used: {exc}")
            fallback = str(exc)
        else:
            if initial is not None:
                info["crushed_share"] = initial[1]["crushed_share"]
            return U0, info, initial
    if initial is None:
        initial = _timed_start_map(V, F, method, options.init, timings)
    U0, info = initial
    if fallback is not None:
        info["hierarchy_fallback"] = fallback
    log(f"initial map: {info['used']} ({timings['init']:.2f} s)"
        + (f"; {info['fallback_reason']}" if info.get("fallback_reason") else ""))
    return U0, info, None


def initial_method(options):
    """The initial map method ``options.init`` stands for ('auto': the default method)."""
    return DEFAULT_METHOD if options.init == "auto" else options.init


def _timed_start_map(V, F, method, requested, timings):
    t = time.perf_counter()
    U0, info = start_map(V, F, method)
    info["requested"] = requested
    timings["init"] = time.perf_counter() - t
    return U0, info


def _hierarchy_start(V, F, options, method, levels, log, timings):
    """(U0, info) carried up from decimated copies; HierarchyError if it cannot be built."""
    t = time.perf_counter()
    coarse_init = {}

    def solve_level(Vl, Fl, start):
        if start is None:
            start, level_info = start_map(Vl, Fl, method)
            coarse_init.update(level_info)
        level_result = ArapSphereSolver(Vl, Fl).run(
            start, mode="certified", max_iterations=options.max_iterations,
            tolerance=options.tolerance, similarity=options.similarity)
        return level_result.U, {"iterations": int(level_result.iterations)}

    U0, hierarchy_info = hierarchical_start(V, F, solve_level, levels=levels, log=log)
    info = dict(coarse_init, requested=options.init, hierarchy=hierarchy_info)
    timings["hierarchy"] = time.perf_counter() - t
    log(f"hierarchy: {levels} levels "
        f"({', '.join(str(level['vertices']) for level in hierarchy_info['levels'])} "
        f"vertices; coarsest from {info['used']}), {timings['hierarchy']:.2f} s")
    return U0, info
