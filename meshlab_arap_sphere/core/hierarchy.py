"""Coarse-to-fine starts: map a decimated mesh, carry the map to the input.

A conformal or Tutte start crushes ears, fingers and fins into specks of the
sphere (area ratios of 1e-4 and less); the certified loop then spends most of
its iterations opening them, with a matrix that changes every step.  On a
mesh ten times coarser the same work is ten times cheaper.  So:

1. :func:`coarse_mesh` decimates the mesh with fast-simplification (quadric
   edge collapses) to a few thousand vertices and validates the result;
2. the coarse mesh gets its own initial map and certified ARAP map (the
   caller's ``solve``);
3. :func:`closest_points_on_mesh` finds for every fine vertex the closest
   point of the coarse surface, and :func:`prolongate` places the vertex at the
   same barycentric position of the coarse triangle's image on the sphere;
4. that map is near-bijective: a fine triangle can fold where closest points
   jump across a thin part (an ear seen from both sides).
   :func:`tutte_reembed` removes the folds: first each one locally, a Tutte
   patch in the gnomonic projection with everything around it fixed; where
   that is not enough (the patch's rim is itself tangled), the whole map is
   re-embedded: a Tutte embedding whose weights are the mean value
   coordinates of the prolongated map itself (stereographic plane, the star
   of one vertex removed).  Mean value coordinates reproduce a map exactly
   (linear precision, also with the signed weights of slivers the projection
   turns over), so where the prolongated map is fine it changes little;
   around folds the weights are uniform, a plain Tutte patch (positive
   weights: Floater's theorem is what makes it untangle).  The result is
   checked on the sphere.

With more than two levels the coarse map itself comes from a coarser one.
Any failure (decimation output not a closed genus-0 manifold after retries,
no usable pole, a fold left) raises :class:`HierarchyError`; the caller then
starts from the ordinary initial map, so the hierarchy can change speed and
the local minimum found, never certification.

Measured (bunny_hr, 30k vertices, conformal start crushing 10 % of the area):
29 fine-level iterations instead of 98, in-process 5.7 s instead of 14.1 s
(same run, a slow moment of the machine), D_rigidity 0.2400 against 0.2399.
"""
import time

import numpy as np

from ..errors import ArapSphereError, HierarchyError
from .reembed import tutte_reembed

DEFAULT_AUTO_VERTICES = 5000      # hierarchy='auto': only above this many vertices ...
DEFAULT_AUTO_MAX_VERTICES = 200000  # ... and up to this many ...
DEFAULT_AUTO_CRUSHED = 0.02       # ... and when this share of the area is crushed by the start
DEFAULT_COARSE_VERTICES = 3000    # size of the coarsest level


def crushed_share(V, F, U, ratio=0.01):
    """Share of the mesh area that the map ``U`` squeezes under ``ratio`` of its fair share.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    U : (n, 3) float64
        Sphere map (any radius).
    ratio : float

    Returns
    -------
    float in [0, 1]
        Sum of the mesh-area fractions of faces whose share of the sphere's
        area is below ``ratio`` x their share of the mesh's.  Measured for the
        conformal start: bunny_hr 0.10, hand 0.24, fish 0.22, spot 0.04; blob,
        bumpy-cube, igea, max-planck, moai 0.00, fandisk and bimba 0.005.
    """
    def areas(X):
        return 0.5 * np.linalg.norm(np.cross(X[F[:, 1]] - X[F[:, 0]], X[F[:, 2]] - X[F[:, 0]]), axis=1)

    mesh = areas(V)
    mesh = mesh / mesh.sum()
    sphere = areas(U / np.linalg.norm(U, axis=1)[:, None])
    sphere = sphere / sphere.sum()
    return float(mesh[sphere < ratio * mesh].sum())


# ---------------------------------------------------------------------------
# levels


def level_sizes(n_vertices, levels, coarse_vertices=DEFAULT_COARSE_VERTICES):
    """Vertex counts of the levels, coarsest first, the last being ``n_vertices``.

    Parameters
    ----------
    n_vertices : int
    levels : int
        Number of levels including the input (2: one coarse level).
    coarse_vertices : int

    Returns
    -------
    list of int
        Geometric progression from ``coarse_vertices`` (at most
        ``n_vertices / 2**(levels - 1)``) to ``n_vertices``.

    Raises
    ------
    HierarchyError
        The coarsest level would have fewer than 100 vertices.
    """
    if levels < 2:
        raise ValueError(f"a hierarchy needs at least 2 levels, got {levels}")
    # every level at least halves the vertex count
    coarse = min(int(coarse_vertices), n_vertices // 2 ** (levels - 1))
    if coarse < 100:
        raise HierarchyError(f"{n_vertices} vertices are too few for {levels} levels")
    ratio = (n_vertices / coarse) ** (1.0 / (levels - 1))
    sizes = [int(round(coarse * ratio ** k)) for k in range(levels - 1)]
    return sizes + [int(n_vertices)]


def coarse_mesh(V, F, target_vertices, retries=2):
    """Decimate (V, F) to about ``target_vertices`` vertices with fast-simplification.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    target_vertices : int
    retries : int
        Decimations of a jittered copy (1e-3 x the mean edge length, fixed
        seeds) to a 25 % larger target each, tried when the result is not a
        valid mesh.

    Returns
    -------
    Vc : (k, 3) float64
    Fc : (2 k - 4, 3) int64
        A closed, genus-0, consistently (outward) oriented manifold.

    Raises
    ------
    HierarchyError
        The decimated mesh is not a valid input (the measured defect is in
        the message).
    """
    import fast_simplification

    from .validation import check_mesh

    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    target_faces = max(2 * int(target_vertices) - 4, 8)
    edge = float(np.mean(np.linalg.norm(V[F[:, 1]] - V[F[:, 0]], axis=1)))
    problems = []
    for attempt in range(retries + 1):
        source = V
        if attempt:
            # Flat regions (a subdivided mesh) make quadric decimation put
            # vertices exactly on lines (zero-area faces), and some collapse
            # orders pinch edges; a tiny deterministic jitter of the input
            # (and a 25 % larger target) gives another decimation.  Only the
            # coarse map's start is affected, never the output mesh.
            rng = np.random.default_rng(attempt)
            source = V + (1e-3 * attempt * edge) * rng.standard_normal(V.shape)
        count = min(int(target_faces * (1.0 + 0.25 * attempt)), len(F) - 2)
        Vc, Fc = fast_simplification.simplify(source, F, target_count=count)
        Vc = np.asarray(Vc, dtype=np.float64)
        Fc = np.asarray(Fc, dtype=np.int64)
        try:
            check_mesh(Vc, Fc)
        except ArapSphereError as exc:
            problems.append(str(exc))
            continue
        return Vc, Fc
    raise HierarchyError(f"the decimated mesh ({len(Vc)} vertices) is not valid: {problems[0]}"
                         + (f" (and after {retries} jittered retries: {problems[-1]})"
                            if retries else ""))


# ---------------------------------------------------------------------------
# prolongation


def _closest_point_barycentrics(P, A, B, C):
    """Barycentrics of the closest point of triangles (A, B, C) to points P.

    Parameters
    ----------
    P, A, B, C : (k, 3) float64

    Returns
    -------
    bary : (k, 3) float64
    squared_distance : (k,) float64

    Notes
    -----
    The Voronoi-region case analysis of Ericson, *Real-Time Collision
    Detection*, Sec. 5.1.5, evaluated for all regions and selected by masks.
    """
    ab, ac = B - A, C - A
    ap, bp, cp = P - A, P - B, P - C
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = vb / denom
        w = vc / denom
        bary = np.stack([1.0 - v - w, v, w], axis=1)
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    zeros = np.zeros_like(d1)
    regions = [   # later entries win, as in Ericson's early returns read backwards
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), np.stack([zeros, 1 - t_bc, t_bc], 1)),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), np.stack([1 - t_ac, zeros, t_ac], 1)),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), np.stack([1 - t_ab, t_ab, zeros], 1)),
        ((d6 >= 0) & (d5 <= d6), np.stack([zeros, zeros, zeros + 1], 1)),
        ((d3 >= 0) & (d4 <= d3), np.stack([zeros, zeros + 1, zeros], 1)),
        ((d1 <= 0) & (d2 <= 0), np.stack([zeros + 1, zeros, zeros], 1)),
    ]
    for mask, value in regions:
        bary[mask] = value[mask]
    bary = np.nan_to_num(bary, nan=1.0 / 3.0)
    Q = bary[:, :1] * A + bary[:, 1:2] * B + bary[:, 2:] * C
    D = P - Q
    return bary, np.einsum("ij,ij->i", D, D)


def closest_points_on_mesh(V, F, P, k=12, chunk=65536):
    """Closest point of the surface (V, F) to each point of P, as face + barycentrics.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    P : (p, 3) float64
    k : int
        Candidate faces per point: those with the k nearest centroids.

    Returns
    -------
    face : (p,) int64
    bary : (p, 3) float64
    """
    from scipy.spatial import cKDTree

    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    P = np.asarray(P, dtype=np.float64)
    k = int(min(k, len(F)))
    _, cand = cKDTree(V[F].mean(axis=1)).query(P, k=k)
    cand = np.asarray(cand, dtype=np.int64).reshape(len(P), k)
    face = np.empty(len(P), dtype=np.int64)
    bary = np.empty((len(P), 3))
    for lo in range(0, len(P), chunk):
        sl = slice(lo, lo + chunk)
        Pc = P[sl]
        best = np.full(len(Pc), np.inf)
        for j in range(k):
            f = cand[sl, j]
            b, d = _closest_point_barycentrics(Pc, V[F[f, 0]], V[F[f, 1]], V[F[f, 2]])
            better = d < best
            best[better] = d[better]
            face[sl][better] = f[better]
            bary[sl][better] = b[better]
    return face, bary


def prolongate(U_coarse, F_coarse, face, bary):
    """Fine vertices at the barycentric positions of their coarse triangles' images.

    Parameters
    ----------
    U_coarse : (k, 3) float64
        Coarse sphere map (any radius).
    F_coarse : (mc, 3) int64
    face : (p,) int64
    bary : (p, 3) float64

    Returns
    -------
    (p, 3) float64 unit vectors.
    """
    Uc = U_coarse / np.linalg.norm(U_coarse, axis=1)[:, None]
    U = np.einsum("pi,pid->pd", bary, Uc[F_coarse[face]])
    return U / np.linalg.norm(U, axis=1)[:, None]


# ---------------------------------------------------------------------------
# the whole start


def hierarchical_start(V, F, solve, *, levels=2, coarse_vertices=DEFAULT_COARSE_VERTICES,
                       log=None):
    """Start map of (V, F) carried up from a decimated copy.

    Parameters
    ----------
    V : (n, 3) float64
        Valid closed genus-0 mesh, outward oriented.
    F : (m, 3) int64
    solve : callable(V, F, U0 or None) -> (U, info)
        Maps one level: with ``U0`` None from its own initial map, else from
        the bijective start ``U0``; returns a bijective map and a dict.
    levels : int
        Levels including the input (2: one coarse level).
    coarse_vertices : int
        Size of the coarsest level.

    Returns
    -------
    U0 : (n, 3) float64
        Bijective start for the input mesh (unit vectors).
    info : dict
        ``levels`` (per level: vertices, seconds, what the solve returned),
        ``folded_after_prolongation`` and ``uniform_vertices`` (see
        :func:`tutte_reembed`) for every level but the coarsest.

    Raises
    ------
    HierarchyError
    """
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # degenerate coarse triangles give inf/nan weights; every result is
        # checked, so they only make an attempt fail
        return _hierarchical_start(V, F, solve, levels, coarse_vertices, log)


def _hierarchical_start(V, F, solve, levels, coarse_vertices, log):
    log = log or (lambda _message: None)
    sizes = level_sizes(len(V), levels, coarse_vertices)
    meshes = [(V, F)]
    for size in reversed(sizes[:-1]):          # each level decimates the next finer one
        meshes.append(coarse_mesh(*meshes[-1], size))
    meshes.reverse()
    per_level = []
    U = None
    for index, (Vl, Fl) in enumerate(meshes):
        t = time.perf_counter()
        entry = {"vertices": int(len(Vl))}
        if index > 0:
            Vp, Fp = meshes[index - 1]
            face, bary = closest_points_on_mesh(Vp, Fp, Vl)
            U = prolongate(U, Fp, face, bary)
            U, fix = tutte_reembed(U, Fl)
            entry["folded_after_prolongation"] = fix["folded_before"]
            entry["uniform_vertices"] = fix["uniform_vertices"]
            entry["reembed_passes"] = fix["passes"]
        if index == len(meshes) - 1:
            entry["seconds"] = time.perf_counter() - t
            per_level.append(entry)
            break
        try:
            U, solved = solve(Vl, Fl, U)
        except (ArapSphereError, ValueError, RuntimeError, FloatingPointError) as exc:
            raise HierarchyError(f"level {index} ({len(Vl)} vertices): {exc}") from exc
        entry.update(solved)
        entry["seconds"] = time.perf_counter() - t
        per_level.append(entry)
        log(f"  hierarchy level {index}: {len(Vl)} vertices mapped ({entry['seconds']:.2f} s)")
    return U, {"levels": per_level}
