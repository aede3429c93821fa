"""Remeshing through the sphere: pull an icosphere back onto the surface.

A certified spherical map ``U`` of a closed genus-0 mesh ``(V, F)`` is a
bijection between the surface and the sphere (each flat mesh triangle goes to
the central projection of the flat chord triangle ``U[F]``).  Every vertex of
an icosphere of level ``L`` (``10 * 4**L + 2`` vertices) is located in the
spherical triangulation and placed at the same barycentric combination of the
original surface positions; the icosphere's faces are kept, so the result is
closed, manifold and genus 0, with subdivision connectivity (the start of
multiresolution editing, compression and geometry images).

Arrays first: :func:`icosphere`, :func:`locate_points_on_sphere_map`,
:func:`resample_through_sphere`, :func:`hausdorff_report`.  The command line
(``arap-sphere remesh``) is :func:`add_remesh_parser` / :func:`cmd_remesh`.

numpy, scipy and pymeshlab are imported inside the functions so that
``arap-sphere --help`` (which registers this module's parser) stays fast.
"""
from __future__ import annotations

import json
import os
import time

from .errors import CertificationError, SphereMismatchError

__all__ = ["icosphere", "icosphere_level_for", "locate_points_on_sphere_map",
           "resample_through_sphere", "hausdorff_report", "remesh_file",
           "SphereMismatchError", "add_remesh_parser", "cmd_remesh"]

#: default icosphere level of ``arap-sphere remesh`` (40962 vertices).
DEFAULT_LEVEL = 6
#: largest accepted level (10 * 4**9 + 2 = 2.6 M vertices).
MAX_LEVEL = 9


# --------------------------------------------------------------------------
# icosphere
# --------------------------------------------------------------------------
def icosphere(level):
    """Unit icosphere by ``level`` rounds of 1-to-4 subdivision.

    Parameters
    ----------
    level : int >= 0

    Returns
    -------
    V : (10 * 4**level + 2, 3) float64
        Unit vectors.
    F : (20 * 4**level, 3) int64
        Outward (counter-clockwise seen from outside) triangles.
    """
    import numpy as np

    level = int(level)
    if level < 0:
        raise ValueError(f"icosphere level must be >= 0, got {level}")
    t = (1.0 + 5.0 ** 0.5) / 2.0
    V = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0],
                  [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], dtype=np.float64)
    F = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
                  [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
                  [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
                  [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]], dtype=np.int64)
    V /= np.linalg.norm(V, axis=1)[:, None]
    for _ in range(level):
        edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        keys = edges[:, 0] * len(V) + edges[:, 1]
        uniq, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
        ends = edges[first]
        mid = V[ends[:, 0]] + V[ends[:, 1]]
        mid /= np.linalg.norm(mid, axis=1)[:, None]
        m = inverse.reshape(3, -1).T + len(V)          # (faces, 3): midpoints of ab, bc, ca
        V = np.vstack([V, mid])
        a, b, c = F.T
        ab, bc, ca = m.T
        F = np.vstack([np.c_[a, ab, ca], np.c_[b, bc, ab], np.c_[c, ca, bc], np.c_[ab, bc, ca]])
    return V, F


def icosphere_level_for(n_vertices):
    """Smallest icosphere level with at least ``n_vertices`` vertices.

    Parameters
    ----------
    n_vertices : int >= 1

    Returns
    -------
    int
        ``L`` with ``10 * 4**L + 2 >= n_vertices`` (capped at ``MAX_LEVEL``).
    """
    level = 0
    while 10 * 4 ** level + 2 < n_vertices and level < MAX_LEVEL:
        level += 1
    return level


# --------------------------------------------------------------------------
# point location
# --------------------------------------------------------------------------
def _unit_rows(X):
    import numpy as np

    X = np.asarray(X, dtype=np.float64)
    return X / np.linalg.norm(X, axis=1)[:, None]


def _gnomonic_scores(P, cross, faces):
    """Barycentrics of points in candidate faces (central projection).

    Parameters
    ----------
    P : (n, 3) float64 unit points.
    cross : (m, 3, 3) float64
        Per face the rows ``u1 x u2``, ``u2 x u0``, ``u0 x u1``.
    faces : (n, k) int64 candidate face indices.

    Returns
    -------
    bary : (n, k, 3) float64
        ``lambda_i = det(p, u_{i+1}, u_{i+2}) / sum_j det(...)``: the
        barycentrics of the point where the ray through ``p`` meets the plane
        of the chord triangle.
    score : (n, k) float64
        ``min_i lambda_i`` (>= 0 inside), ``-inf`` when the ray hits the
        triangle's plane behind the origin (the antipodal side).
    """
    import numpy as np

    raw = np.einsum("nd,nkjd->nkj", P, cross[faces])
    total = raw.sum(axis=2)
    front = total > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        bary = raw / np.where(front, total, 1.0)[..., None]
    score = np.where(front, bary.min(axis=2), -np.inf)
    return bary, score


def locate_points_on_sphere_map(U, F, P, *, k=8, tol=1e-9, return_info=False):
    """Find the spherical triangle of a sphere map containing each point.

    Parameters
    ----------
    U : (n, 3) float64
        A bijective, origin-centred sphere map (any radius), e.g. a certified
        :class:`~meshlab_arap_sphere.SphereMap`'s ``U`` or a Tutte map.
    F : (m, 3) int
        Its positively oriented triangles.
    P : (p, 3) float64
        Query directions (normalised internally; zero rows are not allowed).
    k : int
        Nearest face centroids tested first (a KD-tree on the normalised
        centroids).  Points not inside any of them are located exactly: a
        face can contain ``p`` only if ``|p - c_f| <= r_f``, ``r_f`` the
        chord radius of the face's bounding cap, so faces are grouped by
        ``r_f`` (powers of two) and each group's KD-tree is searched with a
        ball of that group's largest ``r_f``.
    tol : float
        A point counts as inside a face when all its barycentrics are
        ``>= -tol`` (points on edges and vertices are found).
    return_info : bool
        Also return a dict ``{'knn_hits', 'fallback', 'worst_score'}``.

    Returns
    -------
    face : (p,) int64
        Containing face of each point.
    bary : (p, 3) float64
        Barycentrics in that face (clipped to >= 0, summing to 1) of the
        point where the ray through ``p`` meets the flat chord triangle
        (gnomonic barycentrics: exact inverse of the piecewise-linear map).
    info : dict, only with ``return_info``

    Raises
    ------
    CertificationError
        Some point lies in no face by more than ``1e-6`` (the map is not a
        bijection onto the sphere: flipped faces or a gap).
    """
    import numpy as np
    from scipy.spatial import cKDTree

    U = _unit_rows(U)
    F = np.asarray(F, dtype=np.int64)
    P = _unit_rows(P)
    a, b, c = U[F[:, 0]], U[F[:, 1]], U[F[:, 2]]
    cross = np.stack([np.cross(b, c), np.cross(c, a), np.cross(a, b)], axis=1)
    centroid = _unit_rows(a + b + c)
    tree = cKDTree(centroid)
    k = int(min(max(k, 1), len(F)))
    _, cand = tree.query(P, k=k)
    cand = np.asarray(cand, dtype=np.int64).reshape(len(P), k)

    face = np.empty(len(P), dtype=np.int64)
    bary = np.empty((len(P), 3), dtype=np.float64)
    best_score = np.empty(len(P), dtype=np.float64)
    for lo in range(0, len(P), 65536):           # chunks bound the (n, k, 3) temporaries
        sl = slice(lo, lo + 65536)
        b_all, s_all = _gnomonic_scores(P[sl], cross, cand[sl])
        j = np.argmax(s_all, axis=1)
        rows = np.arange(len(j))
        face[sl] = cand[sl][rows, j]
        bary[sl] = b_all[rows, j]
        best_score[sl] = s_all[rows, j]
    miss = np.flatnonzero(best_score < -tol)
    knn_hits = len(P) - len(miss)

    if len(miss):
        # exact: faces grouped by bounding-cap chord radius (factor-2 classes)
        radius = np.sqrt(np.max(np.stack([((a - centroid) ** 2).sum(1),
                                          ((b - centroid) ** 2).sum(1),
                                          ((c - centroid) ** 2).sum(1)]), axis=0))
        huge = radius > 1.3   # cap near a hemisphere: containment in the cap is not implied
        cls = np.floor(np.log2(np.maximum(radius, 1e-300))).astype(np.int64)
        cls[huge] = np.iinfo(np.int64).max
        Pm = P[miss]
        pair_point, pair_face = [], []
        for value in np.unique(cls):
            members = np.flatnonzero(cls == value)
            if value == np.iinfo(np.int64).max:
                pi = np.repeat(np.arange(len(Pm)), len(members))
                pf = np.tile(members, len(Pm))
            else:
                r = radius[members].max() * (1 + 1e-9) + 1e-12
                hits = cKDTree(centroid[members]).query_ball_point(Pm, r)
                lengths = np.fromiter((len(h) for h in hits), dtype=np.int64, count=len(hits))
                if lengths.sum() == 0:
                    continue
                pi = np.repeat(np.arange(len(Pm)), lengths)
                pf = members[np.concatenate([np.asarray(h, dtype=np.int64) for h in hits if h])]
            pair_point.append(pi)
            pair_face.append(pf)
        if pair_point:
            pi = np.concatenate(pair_point)
            pf = np.concatenate(pair_face)
            b_pairs, s_pairs = _gnomonic_scores(Pm[pi], cross, pf[:, None])
            s_pairs = s_pairs[:, 0]
            b_pairs = b_pairs[:, 0]
            order = np.lexsort((-s_pairs, pi))            # best score first per point
            first = order[np.r_[True, pi[order][1:] != pi[order][:-1]]]
            improve = s_pairs[first] > best_score[miss[pi[first]]]
            sel = first[improve]
            tgt = miss[pi[sel]]
            face[tgt] = pf[sel]
            bary[tgt] = b_pairs[sel]
            best_score[tgt] = s_pairs[sel]
    worst = float(best_score.min()) if len(P) else 0.0
    if worst < -1e-6:
        n_bad = int(np.sum(best_score < -1e-6))
        raise CertificationError(
            f"{n_bad} of {len(P)} points lie in no triangle of the sphere map (worst barycentric "
            f"{worst:.3g}): the map is not a bijection onto the sphere")
    bary = np.clip(bary, 0.0, None)
    bary /= bary.sum(axis=1, keepdims=True)
    if return_info:
        return face, bary, {"knn_hits": int(knn_hits), "fallback": int(len(miss)), "worst_score": worst}
    return face, bary


# --------------------------------------------------------------------------
# resampling
# --------------------------------------------------------------------------
def resample_through_sphere(V, F, U, level=DEFAULT_LEVEL, *, return_info=False):
    """Pull an icosphere back onto the surface through a sphere map.

    Parameters
    ----------
    V : (n, 3) float64
        Surface positions.
    F : (m, 3) int
        Faces of both the surface and the sphere map.
    U : (n, 3) float64
        Bijective origin-centred sphere map of ``(V, F)``.
    level : int
        Icosphere level; the output has ``10 * 4**level + 2`` vertices.
    return_info : bool
        Also return the point-location info dict (see
        :func:`locate_points_on_sphere_map`) plus ``seconds``.

    Returns
    -------
    V_new : (10 * 4**level + 2, 3) float64
        Surface points: each icosphere vertex at the barycentric combination
        of ``V`` over the face of ``U`` that contains it.
    F_ico : (20 * 4**level, 3) int64
        The icosphere's faces (closed, manifold, genus 0; outward when the
        map is positively oriented).
    info : dict, only with ``return_info``
    """
    import numpy as np

    t = time.perf_counter()
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    S, F_ico = icosphere(level)
    face, bary, info = locate_points_on_sphere_map(U, F, S, return_info=True)
    V_new = np.einsum("pi,pid->pd", bary, V[F[face]])
    info["seconds"] = time.perf_counter() - t
    if return_info:
        return V_new, F_ico, info
    return V_new, F_ico


def hausdorff_report(V_ref, F_ref, V_new, F_new, *, samples=None):
    """Two-sided Hausdorff distance with pymeshlab, relative to the reference diagonal.

    Parameters
    ----------
    V_ref : (n, 3) float64; F_ref : (m, 3) int
        Reference (input) mesh.
    V_new : (n', 3) float64; F_new : (m', 3) int
        Remeshed surface.
    samples : int, optional
        Face samples per direction (vertices are always sampled too);
        default ``max(100000, n, n')``.

    Returns
    -------
    dict
        ``diagonal`` (bounding-box diagonal of the reference),
        ``new_to_input`` and ``input_to_new`` (pymeshlab's ``RMS``, ``max``,
        ``mean``, ``n_samples``, absolute units), and the relative
        ``rms_rel`` (the larger RMS of both directions / diagonal) and
        ``max_rel`` (the larger max / diagonal).
    """
    import numpy as np
    import pymeshlab

    V_ref = np.ascontiguousarray(V_ref, dtype=np.float64)
    V_new = np.ascontiguousarray(V_new, dtype=np.float64)
    diagonal = float(np.linalg.norm(V_ref.max(axis=0) - V_ref.min(axis=0)))
    samples = int(samples or max(100000, len(V_ref), len(V_new)))
    ms = pymeshlab.MeshSet()
    try:
        ms.add_mesh(pymeshlab.Mesh(V_ref, np.ascontiguousarray(F_ref, dtype=np.int32)), "input")
        ms.add_mesh(pymeshlab.Mesh(V_new, np.ascontiguousarray(F_new, dtype=np.int32)), "remeshed")
        out = {}
        for name, sampled, target in (("new_to_input", 1, 0), ("input_to_new", 0, 1)):
            r = ms.get_hausdorff_distance(sampledmesh=sampled, targetmesh=target, savesample=False,
                                          samplevert=True, sampleedge=False, samplefauxedge=False,
                                          sampleface=True, samplenum=samples,
                                          maxdist=pymeshlab.PureValue(2.0 * diagonal))
            out[name] = {key: float(r[key]) for key in ("RMS", "max", "mean", "min")}
            out[name]["n_samples"] = int(r["n_samples"])
    finally:
        ms.clear()
    out["diagonal"] = diagonal
    out["rms_rel"] = max(out["new_to_input"]["RMS"], out["input_to_new"]["RMS"]) / diagonal
    out["max_rel"] = max(out["new_to_input"]["max"], out["input_to_new"]["max"]) / diagonal
    return out


# --------------------------------------------------------------------------
# file level
# --------------------------------------------------------------------------
def _load_sphere_for(V, F, sphere_path):
    """Read a sphere mesh and check that it maps ``(V, F)``; return its (U, F_s)."""
    import numpy as np

    from .meshio import load_mesh

    U, F_s = load_mesh(sphere_path)
    name = os.path.basename(sphere_path)
    if len(U) != len(V):
        raise SphereMismatchError(
            f"{name} has {len(U)} vertices but the cleaned input has {len(V)}: it is not this "
            "mesh's sphere map (write it with `arap-sphere run INPUT -o SPHERE`)")
    same = len(F_s) == len(F) and np.array_equal(
        np.unique(np.sort(F_s, axis=1), axis=0), np.unique(np.sort(F, axis=1), axis=0))
    if not same:
        raise SphereMismatchError(
            f"{name} has {len(F_s)} faces that are not the cleaned input's {len(F)} faces: it is "
            "not this mesh's sphere map")
    return U, F_s


def remesh_file(input_path, output_path, *, level=DEFAULT_LEVEL, sphere_path=None,
                report_path=None, log=None):
    """Load, clean, map (or reuse ``sphere_path``), remesh and write ``output_path``.

    Parameters
    ----------
    input_path, output_path : str
    level : int
        Icosphere level (``10 * 4**level + 2`` output vertices).
    sphere_path : str, optional
        A sphere mesh written earlier (``arap-sphere run``) for this input:
        same vertex count and faces as the cleaned input, same vertex order.
        It must certify (bijective); otherwise :func:`parametrize` is run.
    report_path : str, optional
        JSON report (Hausdorff distances, sizes, timings).
    log : callable(str), optional

    Returns
    -------
    dict
        The report.

    Raises
    ------
    MeshInputError, InvalidMeshError
        Unreadable or invalid input; ``SphereMismatchError`` for a sphere
        that does not belong to the input.
    CertificationError
        The given sphere is not a certified map.
    """

    from .cleaning import clean_mesh
    from .meshio import atomic_write_text, load_mesh, save_mesh
    from .metrics import certify
    from .validation import check_mesh

    log = log or (lambda _m: None)
    timings = {}
    t0 = time.perf_counter()
    V, F = load_mesh(input_path)
    U = None
    if sphere_path is not None:
        try:        # an input that already matches the sphere (e.g. run --cleaned) needs no cleaning
            U, F_map = _load_sphere_for(V, F, sphere_path)
        except SphereMismatchError:
            U = None
    if U is None:
        V, F, _cleaning = clean_mesh(V, F)
    timings["load_clean"] = time.perf_counter() - t0
    log(f"loaded{' and cleaned' if U is None else ''} {input_path}: {len(V)} vertices "
        f"({timings['load_clean']:.2f} s)")

    t = time.perf_counter()
    if sphere_path is not None:
        if U is None:
            U, F_map = _load_sphere_for(V, F, sphere_path)
        cert = certify(U, F_map, radius_tol=1e-6)
        if not cert.certified:
            raise CertificationError(
                f"{os.path.basename(sphere_path)} is not a certified sphere map: "
                + "; ".join(cert.reasons))
        timings["sphere_load"] = time.perf_counter() - t
        log(f"reusing the sphere {sphere_path} ({timings['sphere_load']:.2f} s)")
    else:
        from .api import parametrize

        # The loop's own map, not the polished one: the polish trades area
        # uniformity for angle and rigidity, and an icosphere pulled back
        # through it samples squeezed fins and fingers sparsely (level 6,
        # bbox-relative: hand_closed RMS 0.025 % -> 0.095 %, max 0.56 % ->
        # 1.28 %; fish max 0.71 % -> 1.62 %).
        sphere = parametrize(V, F, log=log, polish=False)
        U, F_map = sphere.U, sphere.F
        timings["parametrize"] = time.perf_counter() - t
        log(f"computed the sphere map ({timings['parametrize']:.2f} s)")

    t = time.perf_counter()
    V_new, F_new, info = resample_through_sphere(V, F_map, U, level, return_info=True)
    timings["resample"] = time.perf_counter() - t
    log(f"icosphere level {level}: {len(V_new)} vertices located ({info['fallback']} by the "
        f"exact fallback; {timings['resample']:.2f} s)")

    t = time.perf_counter()
    facts = check_mesh(V_new, F_new)
    timings["validate"] = time.perf_counter() - t
    t = time.perf_counter()
    hd = hausdorff_report(V, F_map, V_new, F_new)
    timings["hausdorff"] = time.perf_counter() - t
    t = time.perf_counter()
    save_mesh(output_path, V_new, F_new)
    timings["save"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t0
    report = {
        "input": os.path.abspath(input_path), "output": os.path.abspath(output_path),
        "sphere": os.path.abspath(sphere_path) if sphere_path else None,
        "level": int(level), "input_vertices": int(len(V)), "input_faces": int(len(F)),
        "vertices": int(len(V_new)), "faces": int(len(F_new)),
        "genus": int(getattr(facts, "genus", 0)),
        "location": info, "hausdorff": hd, "timings": timings,
    }
    if report_path:
        atomic_write_text(report_path, json.dumps(report, indent=1))
    return report


def format_remesh_summary(name, report):
    """One stdout line summarising :func:`remesh_file`'s report."""
    hd = report["hausdorff"]
    return (f"{name}: level {report['level']}, {report['vertices']} vertices, "
            f"{report['faces']} faces, closed genus {report['genus']}, Hausdorff RMS "
            f"{100 * hd['rms_rel']:.3f}% max {100 * hd['max_rel']:.3f}% of the bbox diagonal, "
            f"{report['timings']['total']:.1f} s")


# --------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------
def _level_type(text):
    import argparse

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 0 <= value <= MAX_LEVEL:
        raise argparse.ArgumentTypeError(f"must be in 0..{MAX_LEVEL}, got {value}")
    return value


def add_remesh_parser(subparsers):
    """Register ``arap-sphere remesh`` on an argparse subparsers object."""
    from .cli import _positive_int

    p = subparsers.add_parser(
        "remesh",
        help="resample a mesh onto icosphere connectivity through its sphere map",
        description="Map INPUT onto the sphere (or reuse --sphere), locate every vertex of an "
                    "icosphere in the spherical triangulation and place it on the surface. "
                    "OUTPUT has the icosphere's faces: closed, manifold, genus 0. Prints the "
                    "two-sided Hausdorff distance to INPUT (RMS and max, %% of the bbox diagonal).")
    p.add_argument("input", metavar="INPUT", help="input mesh (any format pymeshlab reads)")
    p.add_argument("-o", "--output", metavar="OUTPUT", required=True,
                   help="remeshed output (.ply .obj .off .stl); never the input")
    size = p.add_mutually_exclusive_group()
    size.add_argument("--level", type=_level_type, metavar="L",
                      help=f"icosphere level, 10*4^L+2 vertices (default {DEFAULT_LEVEL}: 40962)")
    size.add_argument("--vertices", type=_positive_int, metavar="N",
                      help="smallest icosphere level with at least N vertices")
    p.add_argument("--sphere", metavar="SPHERE",
                   help="reuse this sphere mesh (from `arap-sphere run`) of the same cleaned "
                        "input instead of computing the map")
    p.add_argument("--report", metavar="REPORT.json", help="write a JSON report here")
    p.add_argument("-v", "--verbose", action="store_true", help="progress on stderr")
    p.set_defaults(func=cmd_remesh)
    return p


def cmd_remesh(args, log):
    """Run ``arap-sphere remesh``; return the exit code (0)."""
    from .cli import EXIT_OK, OUTPUT_EXTENSIONS, PathError, _check_writable_target

    if not os.path.isfile(args.input):
        raise PathError(f"input file not found: {args.input}")
    _check_writable_target(args.output, "output", args.input, OUTPUT_EXTENSIONS)
    if args.sphere is not None and not os.path.isfile(args.sphere):
        raise PathError(f"sphere file not found: {args.sphere}")
    if args.report is not None:
        _check_writable_target(args.report, "report", args.input)
    if args.level is not None:
        level = args.level
    elif args.vertices is not None:
        level = icosphere_level_for(args.vertices)
    else:
        level = DEFAULT_LEVEL
    report = remesh_file(args.input, args.output, level=level, sphere_path=args.sphere,
                         report_path=args.report, log=log)
    print(format_remesh_summary(os.path.basename(args.input), report), flush=True)
    return EXIT_OK
