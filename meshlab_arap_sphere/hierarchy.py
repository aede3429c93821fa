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
import scipy.sparse as sp

from .errors import ArapSphereError
from .initial import _inverse_stereographic, _rotation_to_north

DEFAULT_AUTO_VERTICES = 5000      # hierarchy='auto': only above this many vertices ...
DEFAULT_AUTO_MAX_VERTICES = 200000  # ... and up to this many ...
DEFAULT_AUTO_CRUSHED = 0.02       # ... and when this share of the area is crushed by the start
DEFAULT_COARSE_VERTICES = 3000    # size of the coarsest level


class HierarchyError(ArapSphereError):
    """The coarse-to-fine start could not be built (the caller falls back)."""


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
# Tutte re-embedding with mean value weights


def folded_faces(U, F):
    """(m,) bool: faces a certified map may not have.

    Not positively oriented on the sphere (det[u0, u1, u2] <= 0, computed
    both as the certificate and as the solver's Jacobian determinant do),
    degenerate (doubled area <= 1e-12 x the largest, the certificate's test),
    or with its corners on one great circle (det <= 1e-6 x the product of the
    edge lengths: a flat chord triangle whose spherical triangle has no area;
    the solver's rounding can see it flipped).
    """
    from .metrics import degenerate_faces, face_orientation

    a, b, c = U[F[:, 0]], U[F[:, 1]], U[F[:, 2]]
    det = np.einsum("ij,ij->i", a, np.cross(b, c))
    edges = (np.linalg.norm(b - a, axis=1) * np.linalg.norm(c - b, axis=1)
             * np.linalg.norm(a - c, axis=1))
    return ((det <= 1e-6 * edges) | (face_orientation(U, F) <= 0)
            | degenerate_faces(U, F))


def _link_polygon(F, star_faces, pole):
    """Neighbours of ``pole`` in cyclic order (the boundary once its star is removed)."""
    nxt = {}
    for a, b, c in F[star_faces]:
        if a == pole:
            nxt[b] = c
        elif b == pole:
            nxt[c] = a
        else:
            nxt[a] = b
    start = next(iter(nxt))
    ring = [start]
    while True:
        q = nxt.get(ring[-1])
        if q is None or len(ring) > len(nxt):
            raise HierarchyError(f"vertex {pole}: its star is not a disk")
        if q == start:
            return np.asarray(ring, dtype=np.int64)
        ring.append(q)


def _mean_value_weights(xy, F, n):
    """Mean value coordinates w_ij = (tan(a/2) + tan(b/2)) / |x_j - x_i| (Floater 2003).

    Angles are signed by the triangle's orientation, so a folded triangle
    contributes negative terms.
    """
    P = xy[F]
    rows, cols, vals = [], [], []
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3
        u, v = P[:, b] - P[:, a], P[:, c] - P[:, a]
        lu, lv = np.linalg.norm(u, axis=1), np.linalg.norm(v, axis=1)
        half_tan = np.tan(0.5 * np.arctan2(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0],
                                           np.einsum("ij,ij->i", u, v)))
        rows += [F[:, a], F[:, a]]
        cols += [F[:, b], F[:, c]]
        vals += [half_tan / lu, half_tan / lv]
    W = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(n, n))
    W.sum_duplicates()
    return W


def _embed_from_pole(U, F, folded, pole, uniform):
    """One mean-value Tutte embedding of U from ``pole``.

    Returns None if the pole's link is not convex (nothing solved), False if
    the solve failed (singular or non-finite), else the new map.
    """
    from scipy.sparse.linalg import splu

    n = len(U)
    rotation = _rotation_to_north(U[pole])
    S = U @ rotation.T
    others = np.arange(n) != pole
    xy = np.zeros((n, 2))
    xy[others] = S[others, :2] / (1.0 - S[others, 2])[:, None]
    star = np.flatnonzero((F == pole).any(axis=1))
    ring = _link_polygon(F, star, pole)
    keep = np.ones(len(F), dtype=bool)
    keep[star] = False
    P = xy[F]
    area2 = ((P[:, 1, 0] - P[:, 0, 0]) * (P[:, 2, 1] - P[:, 0, 1])
             - (P[:, 1, 1] - P[:, 0, 1]) * (P[:, 2, 0] - P[:, 0, 0]))
    sign = np.sign(np.median(area2[keep & ~folded]))
    Q = xy[ring]
    e0, e1 = Q - np.roll(Q, 1, axis=0), np.roll(Q, -1, axis=0) - Q
    turn = e0[:, 0] * e1[:, 1] - e0[:, 1] * e1[:, 0]
    if not (np.all(turn > 0) or np.all(turn < 0)):
        return None
    plane = xy if sign > 0 else xy * np.array([1.0, -1.0])     # valid faces counter-clockwise
    W = _mean_value_weights(plane, F[keep], n)
    # Around folds mean value weights are negative or erratic: there the rows
    # become uniform (a plain Tutte patch).  Elsewhere the signed weights stay:
    # they reproduce the map exactly, also where a sliver's circumcircle holds
    # the pole and the projection turned the sliver over (negative weights).
    rows = np.repeat(np.arange(n), np.diff(W.indptr))
    degree = np.maximum(np.diff(W.indptr), 1)
    row_mean = np.asarray(abs(W).sum(axis=1)).ravel() / degree
    W.data = np.where(uniform[rows], row_mean[rows], W.data)
    boundary = np.r_[ring, pole]
    interior = np.setdiff1d(np.arange(n), boundary)
    L = (sp.diags(np.asarray(W.sum(axis=1)).ravel()) - W).tocsr()
    L_ii = L[interior][:, interior].tocsc()
    L_ib = L[interior][:, ring]
    solution = xy.copy()
    try:
        solution[interior] = splu(L_ii).solve(-(L_ib @ xy[ring]))
    except RuntimeError:                 # singular (weights of degenerate triangles)
        return False
    if not np.all(np.isfinite(solution)):
        return False
    S_new = np.empty_like(U)
    S_new[others] = _inverse_stereographic(solution[others])
    S_new[pole] = (0.0, 0.0, 1.0)
    return S_new @ rotation


def _gnomonic_patch_repair(U, F, folded, adjacency, max_rings=4):
    """Re-embed small patches around folds with their surroundings fixed.

    Each connected patch (the folded faces' vertices grown ring by ring) is
    projected gnomonically about its mean direction, where straight triangles
    are exactly the spherical ones (det[u0, u1, u2] has the sign of the planar
    orientation), and its vertices get a uniform Tutte embedding with every
    other vertex fixed.  A patch whose faces still fold grows by a ring and is
    solved again.  Nothing outside the patches moves.

    Returns
    -------
    U_new : (n, 3) float64
    patch_vertices : int
        Vertices re-embedded in all.
    """
    from scipy.sparse.csgraph import connected_components
    from scipy.sparse.linalg import splu

    n = len(U)
    U = U.copy()
    vertex_faces = sp.csr_matrix((np.ones(3 * len(F)), (F.ravel(), np.repeat(np.arange(len(F)), 3))),
                                 shape=(n, len(F)))
    seeds = np.zeros(n, dtype=bool)
    seeds[F[folded].ravel()] = True
    _, label = connected_components(adjacency[seeds][:, seeds], directed=False)
    seed_index = np.flatnonzero(seeds)
    moved = 0
    # every operation below is local to the patch (CSR rows), so many small
    # folds on a large mesh cost what the patches cost
    for component in range(label.max() + 1 if len(label) else 0):
        inside = seed_index[label == component]
        for _ in range(max_rings):
            inside = np.unique(adjacency[inside].indices)         # grow one ring
            faces = np.unique(vertex_faces[inside].indices)
            verts = np.unique(F[faces])
            centre = U[verts].sum(axis=0)
            centre /= np.linalg.norm(centre)
            if np.min(U[verts] @ centre) <= 0.2:                    # not within a cap
                break
            e1 = np.cross(centre, [1.0, 0.0, 0.0] if abs(centre[0]) < 0.9 else [0.0, 1.0, 0.0])
            e1 /= np.linalg.norm(e1)
            e2 = np.cross(centre, e1)
            P = U[verts]
            xy = np.c_[P @ e1, P @ e2] / (P @ centre)[:, None]
            free = np.isin(verts, inside)
            A = adjacency[verts][:, verts].tocsr()
            A.setdiag(0)
            A.eliminate_zeros()
            A.data[:] = 1.0
            L = (sp.diags(np.asarray(A.sum(axis=1)).ravel()) - A).tocsr()
            try:
                sol = splu(L[free][:, free].tocsc()).solve(-(L[free][:, ~free] @ xy[~free]))
            except RuntimeError:             # singular patch: leave it to the global pass
                break
            if not np.all(np.isfinite(sol)):
                break
            Pn = np.c_[sol, np.ones(len(sol))] @ np.vstack([e1, e2, centre])
            local = P.copy()
            local[free] = Pn / np.linalg.norm(Pn, axis=1)[:, None]
            if not folded_faces(local, np.searchsorted(verts, F[faces])).any():
                U[verts[free]] = local[free]
                moved += int(free.sum())
                break
    return U, moved


def tutte_reembed(U, F, *, passes=4, candidates=1, max_tries=200,
                  max_global_vertices=DEFAULT_AUTO_MAX_VERTICES):
    """A bijective sphere map close to ``U``, by local then global Tutte embeddings.

    First every fold gets a local fix (:func:`_gnomonic_patch_repair`: a
    Tutte patch with everything else fixed).  Where that leaves folds (a
    patch whose fixed rim is itself tangled, as where closest points jumped
    across an ear), the whole map is re-embedded from a pole with mean value
    weights, which moves the map far from the folds too (bunny_hr: median
    0.017 on the unit sphere).

    Parameters
    ----------
    U : (n, 3) float64
        Sphere map (unit vectors), possibly with folded faces.  A fold-free
        map is reproduced exactly.
    F : (m, 3) int64
    passes : int
        Re-embeddings at most.  Pass k gives uniform weights to the vertices
        within k - 1 rings of the faces still folded (pass 1: only their own
        vertices; a wider patch moves the map more, measured on bunny_hr:
        29 fine-level iterations with 0 rings, 62 with 2).
    candidates : int
        Poles tried per pass (a pass costs one sparse LU of the whole mesh).
    max_tries : int
        Poles examined (vertices far from folds, roundest link first); a pole
        is solved only if its link projects to a convex polygon.
    max_global_vertices : int
        Above this size only the local repair is tried (the global pass's
        sparse LU would need gigabytes).

    Returns
    -------
    U_new : (n, 3) float64
        Unit vectors, no folded face.
    info : dict
        ``folded_before``, ``patch_vertices`` (moved by the local fix),
        ``passes`` (global re-embeddings, 0 if the local fix sufficed),
        ``uniform_vertices`` (of the last pass), ``pole``.

    Raises
    ------
    HierarchyError
        Folds remain after ``passes`` passes, or after the local fix on a
        mesh above ``max_global_vertices``.

    Notes
    -----
    The sphere is rotated so that the pole vertex p is the north pole and
    projected stereographically from it; p's star is removed, its link is the
    boundary (fixed; it must be convex), every other vertex solves
    sum_j w_ij (x_j - x_i) = 0 with the mean value weights of the projected
    map.  Stereographic projection keeps a triangle's orientation unless its
    circumcircle contains the pole, so the result is checked on the sphere
    and a fold left (a sliver turned over) starts the next pass.
    """
    U = np.asarray(U, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    n = len(U)
    incidence = sp.csr_matrix((np.ones(3 * len(F)), (np.repeat(np.arange(len(F)), 3), F.ravel())),
                              shape=(len(F), n))
    adjacency = (incidence.T @ incidence).tocsr()
    edges = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    folded = folded_faces(U, F)
    info = {"folded_before": int(folded.sum()), "passes": 0, "uniform_vertices": 0, "pole": None,
            "patch_vertices": 0}
    if folded.any():
        # first the local fix: nothing far from the folds moves
        U, moved = _gnomonic_patch_repair(U, F, folded, adjacency)
        folded = folded_faces(U, F)             # the global passes see only what is left
        info["patch_vertices"] = moved
        if not folded.any():
            return U, info
        if n > max_global_vertices:
            # the global pass is a sparse LU of the whole mesh: ~1 s and
            # 0.8 GB at 119k vertices, over 7 GB at 477k
            raise HierarchyError(f"{int(folded.sum())} of {info['folded_before']} folded faces "
                                 "left after the local repair, and the global re-embedding is "
                                 f"not tried above {max_global_vertices} vertices ({n})")
    failures = []
    for k in range(passes):
        if not folded.any():
            return U, info
        seeds = np.zeros(n)
        seeds[F[folded].ravel()] = 1.0
        uniform = seeds.copy()
        for _ in range(k):
            uniform = adjacency @ uniform
        uniform = uniform > 0
        near_fold = (adjacency @ (adjacency @ seeds)) > 0          # within two rings
        # poles: far from folds, neighbours at the most equal distances (a
        # round link projects to a convex polygon)
        length = np.linalg.norm(U[edges[:, 0]] - U[edges[:, 1]], axis=1)
        longest = np.zeros(n)
        shortest = np.full(n, np.inf)
        np.maximum.at(longest, edges[:, 0], length)
        np.minimum.at(shortest, edges[:, 0], length)
        order = np.argsort(np.where(near_fold, np.inf, longest / np.maximum(shortest, 1e-300)),
                           kind="stable")
        best = None
        solves = 0
        for pole in order[:max_tries]:
            if near_fold[pole] or solves >= candidates:
                break
            U_new = _embed_from_pole(U, F, folded, pole, uniform)
            if U_new is None:
                continue
            solves += 1
            if U_new is False:
                failures.append(f"pass {k + 1}: pole {int(pole)}: singular embedding")
                continue
            left = folded_faces(U_new, F)
            if best is None or left.sum() < best[1].sum():
                best = (U_new, left, int(pole))
            if not left.any():
                break
        if best is None:
            failures.append(f"pass {k + 1}: no pole with a convex link")
            break
        U, folded, pole = best
        info.update(passes=k + 1, uniform_vertices=int(uniform.sum()), pole=pole)
        failures.append(f"pass {k + 1}: {int(folded.sum())} folded")
    if not folded.any():
        return U, info
    raise HierarchyError(f"{info['folded_before']} folded faces after prolongation could not all be "
                         "removed by Tutte re-embedding (" + "; ".join(failures) + ")")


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
