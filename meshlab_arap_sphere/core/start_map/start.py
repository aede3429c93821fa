"""The start of the chain: a bijective sphere map to begin the ARAP loop from.

``init='progressive'`` (and ``'auto'`` for the meshes mapped with the compiled
kernels, :mod:`.jit`) is the coarse-to-fine start of
:mod:`.progressive`: the mesh decimated to a tetrahedron by half-edge
collapses, the collapses undone one independent set at a time with every
re-inserted vertex strictly inside the kernel of its ring on the sphere, and
the levels optimised on the way, so that no triangle is ever squeezed
towards floating-point resolution; every level is a certified map.  The
global maps of the whole fine mesh (:mod:`.initial`: conformal, Tutte,
harmonic) crush long thin parts (arms, tails, wings, embossed text) below
floating-point resolution, so they are offered on request and as fallbacks,
and for ``'auto'`` on the small meshes mapped without numba (under
``jit.COMPILED_MIN_FACES`` faces): there the Tutte map is tried first and
kept only when the polish can start from it (no triangle under the polish's
area limit; a decimated 4000-face woman's Tutte map has one at 1e-11 of the
largest), else the progressive start is used.  On the 15 shared meshes
decimated to 1500 and 3800 faces, the Tutte start and the numpy polish end
at the progressive start's D_rigidity to 4 digits (docs/results.md).

Whatever is asked for, a valid mesh never ends without a start: when the
requested start fails, the others are tried in turn, and the report's
``init`` says which was used and why.
"""
import time

import numpy as np

from ...errors import HierarchyError, InitialMapError
from ...options import MappingOptions
from ..compiled import jit
from ..geometry.faces import DEGENERATE_REL, POLISH_AREA_MARGIN, doubled_areas
from ..geometry.topology import shared_positions
from .initial import DEFAULT_METHOD, initial_map

#: 'auto' means this start (for the meshes mapped with the compiled kernels)
AUTO_START = "progressive"
#: and this one for the small meshes mapped with numpy (one sparse solve)
SMALL_AUTO_START = "tutte"
#: a global start of a small mesh is kept by 'auto' when its smallest triangle has more than
#: this fraction of the largest one's area: the polish's own limit (the fish's Tutte map
#: has 3.4e-11 and gives the progressive start's map)
SMALL_START_MIN_AREA = POLISH_AREA_MARGIN * DEGENERATE_REL
#: polish iterations on each optimised level of the progressive start (converged levels stop
#: sooner; those under progressive.COARSE_LEVEL_VERTICES vertices after
#: progressive.COARSE_LEVEL_POLISH_ITERATIONS: docs/results.md "Shorter polishes on the
#: coarse levels")
LEVEL_POLISH_ITERATIONS = 300


def _noop(_message):
    pass


def start_map(V, F, method):
    """The initial map of ``method``, with one more fallback than :func:`initial_map`.

    Where the map and its Tutte fallback both have flipped faces (slivers
    whose straight stereographic images turn over: fandisk decimated to 606
    vertices), the Tutte map's few folds are removed by local and global
    Tutte re-embeddings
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
        from .reembed import tutte_reembed          # here: it imports scipy.sparse

        try:
            U0, fix = tutte_reembed(exc.tutte_map, F)     # the folded Tutte map initial_map tried
        except HierarchyError as again:
            raise InitialMapError(f"{exc}; re-embedding the Tutte map's folds failed too: "
                                  f"{again}") from None
        return U0, {"used": "tutte", "fallback_reason": f"{exc}; {fix['folded_before']} "
                    "folded faces of the Tutte map re-embedded"}


#: how far a vertex that shares its position with another moves for the progressive start:
#: this share of the way to the centroid of its ring (docs/results.md "Coincident vertices")
COINCIDENT_SHIFT = 1e-2


def coincident_apart(V, F, shift=COINCIDENT_SHIFT):
    """V with every vertex whose position another shares moved toward its ring's centroid.

    A pinch that cleaning split (two fans of one vertex) leaves two vertices at one point, and
    the progressive start's map from it was poor (a split cow: objective 16.8 after the short
    loop, 2.24 with the two apart; no level of its hierarchy joins them by an edge).

    Parameters
    ----------
    V : (n, 3) float64; F : (m, 3) int64
    shift : float
        The share of the way to the ring's centroid.

    Returns
    -------
    (n, 3) float64
        ``V`` itself when no two vertices coincide, else a moved copy.
    """
    shared = shared_positions(V)
    if not shared.any():
        return V
    edges = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    ring_sum, degree = np.zeros_like(V), np.zeros(len(V))
    np.add.at(ring_sum, edges[:, 0], V[edges[:, 1]])
    np.add.at(degree, edges[:, 0], 1.0)
    moved = V.copy()
    centroid = ring_sum[shared] / degree[shared, None]
    moved[shared] += shift * (centroid - V[shared])
    return moved


def _progressive(V, F, options, log):
    from .progressive import progressive_start      # here: it imports numba

    V = coincident_apart(V, F)
    U0, info = progressive_start(V, F, polish_angle_weight=options.polish_angle_weight,
                                 polish_area_weight=options.polish_area_weight,
                                 polish_iterations=LEVEL_POLISH_ITERATIONS, log=log)
    return U0, dict(info, used="progressive")


def global_start_method(init):
    """The global start (of the whole mesh) for an ``init`` option value."""
    return init if init not in ("auto", "progressive") else DEFAULT_METHOD


def auto_start(n_faces):
    """The start 'auto' tries first for a mesh of ``n_faces`` faces."""
    return AUTO_START if jit.compiled_for(n_faces) else SMALL_AUTO_START


def start_order(init, n_faces=None):
    """The starts tried, in order, for an ``init`` option value (and the mesh's face count)."""
    requested = init
    if init == "auto":
        requested = AUTO_START if n_faces is None else auto_start(n_faces)
    return [requested] + (["progressive"] if requested != "progressive"
                          else [global_start_method(init)])


def _small_start(V, F, method):
    """'auto''s global start of a small mesh: InitialMapError when the polish could not start from it."""
    U0, info = start_map(V, F, method)
    doubled = doubled_areas(U0, F)
    smallest = float(doubled.min() / doubled.max())
    if not smallest > SMALL_START_MIN_AREA:
        raise InitialMapError(f"its smallest triangle has {smallest:.1e} of the largest one's area "
                              f"(the polish needs more than {SMALL_START_MIN_AREA:g}: crushed)")
    return U0, info


def start_stage(V, F, options=None, log=_noop, timings=None):
    """A bijective start map for ``options.init``; the others are fallbacks.

    Parameters
    ----------
    V : (n, 3) float64; F : (m, 3) int64
        Valid, outward oriented.
    options : MappingOptions, optional
    log : callable(str)
    timings : dict, optional
        Receives the ``init`` seconds.

    Returns
    -------
    U0 : (n, 3) float64
        Unit vectors, bijective.
    info : dict
        The report's ``init``: ``requested``, ``used``, ``fallback_reason``
        (None, or why the requested start was not used), ``seconds``, and
        for the progressive start its ``levels`` and per-level seconds.

    Raises
    ------
    InitialMapError
        Every start failed (not expected for a valid mesh: the progressive
        start does not fail on valid input).
    """
    options = MappingOptions() if options is None else options
    timings = {} if timings is None else timings
    t = time.perf_counter()
    failures = []
    for method in start_order(options.init, len(F)):
        try:
            if method == "progressive":
                U0, info = _progressive(V, F, options, log)
            elif options.init == "auto" and not failures:
                U0, info = _small_start(V, F, method)
            else:
                U0, info = start_map(V, F, method)
        except InitialMapError as exc:
            failures.append(f"the {method} start failed: {exc}")
            log(failures[-1])
            continue
        info = dict(info, requested=options.init, seconds=time.perf_counter() - t)
        if failures:
            info["fallback_reason"] = "; ".join(failures + [info.get("fallback_reason") or ""]).rstrip("; ")
        timings["init"] = info["seconds"]
        log(f"start: {info['used']} ({timings['init']:.2f} s)"
            + (f"; {info['fallback_reason']}" if info.get("fallback_reason") else ""))
        return U0, info
    raise InitialMapError("no start map could be built: " + "; ".join(failures))
