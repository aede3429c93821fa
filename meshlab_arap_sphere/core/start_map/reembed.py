"""Re-embedding the folds of a nearly bijective sphere map with Tutte embeddings.

:func:`tutte_reembed` removes the folded faces of a map (a prolongated
coarse-to-fine map, or a Tutte map whose stereographic images of slivers
turned over): first each fold locally, a Tutte patch in the gnomonic
projection with everything around it fixed; where that is not enough (the
patch's rim is itself tangled), the whole map is re-embedded: a Tutte
embedding whose weights are the mean value coordinates of the map itself
(stereographic plane, the star of one vertex removed).  Mean value
coordinates reproduce a map exactly (linear precision, also with the signed
weights of slivers the projection turns over), so where the map is fine it
changes little; around folds the weights are uniform, a plain Tutte patch
(positive weights: Floater's theorem is what makes it untangle).

The global pass rotates the sphere so that the pole vertex p is the north
pole and projects stereographically from it; p's star is removed, its link
is the boundary (fixed; it must be convex), every other vertex solves
sum_j w_ij (x_j - x_i) = 0 with the mean value weights of the projected map.
Stereographic projection keeps a triangle's orientation unless its
circumcircle contains the pole, so the result is checked on the sphere and a
fold left (a sliver turned over) starts the next pass.
"""
import numpy as np
import scipy.sparse as sp

from ...errors import HierarchyError
from ..geometry.charts import inverse_stereographic, rotation_to_north
from ..geometry.faces import folded_faces

#: the global re-embedding is a sparse LU of the whole mesh: not tried above
#: this many vertices (~1 s and 0.8 GB at 119k vertices, over 7 GB at 477k)
MAX_GLOBAL_VERTICES = 200000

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
        # Two corners that project to one point (a Tutte map crushes long thin parts)
        # have no weight: NaN, as 0/0 was, without numpy's warning; the solve then
        # fails its finiteness check and the caller tries another pole.
        vals += [np.divide(half_tan, lu, out=np.full_like(lu, np.nan), where=lu > 0),
                 np.divide(half_tan, lv, out=np.full_like(lv, np.nan), where=lv > 0)]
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
    rotation = rotation_to_north(U[pole])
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
    S_new[others] = inverse_stereographic(solution[others])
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
                  max_global_vertices=MAX_GLOBAL_VERTICES):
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
    """
    U = np.asarray(U, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    n = len(U)
    incidence = sp.csr_matrix((np.ones(3 * len(F)), (np.repeat(np.arange(len(F)), 3), F.ravel())),
                              shape=(len(F), n))
    adjacency = (incidence.T @ incidence).tocsr()
    folded = folded_faces(U, F)
    info = {"folded_before": int(folded.sum()), "passes": 0, "uniform_vertices": 0, "pole": None,
            "patch_vertices": 0}
    if folded.any():
        # first the local fix: nothing far from the folds moves
        U, info["patch_vertices"] = _gnomonic_patch_repair(U, F, folded, adjacency)
        folded = folded_faces(U, F)             # the global passes see only what is left
        if folded.any() and n > max_global_vertices:
            raise HierarchyError(f"{int(folded.sum())} of {info['folded_before']} folded faces "
                                 "left after the local repair, and the global re-embedding is "
                                 f"not tried above {max_global_vertices} vertices ({n})")
    failures = []
    for k in range(passes):
        if not folded.any():
            return U, info
        best, uniform = _global_pass(U, F, folded, adjacency, k, candidates, max_tries, failures)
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


def _pole_order(U, F, near_fold):
    """Vertices far from folds, those whose neighbours are at the most equal distances first
    (a round link projects to a convex polygon)."""
    n = len(U)
    edges = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    length = np.linalg.norm(U[edges[:, 0]] - U[edges[:, 1]], axis=1)
    longest = np.zeros(n)
    shortest = np.full(n, np.inf)
    np.maximum.at(longest, edges[:, 0], length)
    np.minimum.at(shortest, edges[:, 0], length)
    return np.argsort(np.where(near_fold, np.inf, longest / np.maximum(shortest, 1e-300)),
                      kind="stable")


def _global_pass(U, F, folded, adjacency, k, candidates, max_tries, failures):
    """Pass ``k`` of :func:`tutte_reembed`: the best of up to ``candidates`` pole embeddings.

    Returns ``((U_new, folded_left, pole) or None, uniform)``; appends what
    failed to ``failures``.
    """
    seeds = np.zeros(len(U))
    seeds[F[folded].ravel()] = 1.0
    uniform = seeds.copy()
    for _ in range(k):
        uniform = adjacency @ uniform
    uniform = uniform > 0
    near_fold = (adjacency @ (adjacency @ seeds)) > 0          # within two rings
    best = None
    solves = 0
    for pole in _pole_order(U, F, near_fold)[:max_tries]:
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
    return best, uniform
