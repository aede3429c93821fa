"""Bad and awkward input files for the tests, made with numpy alone.

The kinds are those of ``../shared/tools/make_bad_inputs.py`` (which the tests
may also run, as an extra, when ../shared is present).  Each file's name says
what the tool must do with it:

* ``reject_*``: a non-zero exit, one clear message naming the problem, no output;
* ``clean_*``: cleaned (or re-oriented) and mapped;
* ``any_*``: either, but a clear message and never a traceback.

``write_bad_inputs(folder, float_style)`` writes all of them.  Most files are
plain OBJ text with exact (``%.17g``) coordinates.  The three files the shared
tool writes by hand (``HAND_WRITTEN``) take their coordinates in
``float_style``: ``"numpy2"`` writes every coordinate as ``np.float64(0.5)``
(what ``'%r' % np.float64`` gives with numpy >= 2, and so what the shared tool
writes today), ``"legacy"`` as ``0.5`` (numpy 1's repr).

Further generated meshes for tests that the shared tool does not cover:
``genus_surface`` (closed, manifold, any genus), ``coincident_trap`` (valid,
but two vertices share a position: merging them breaks it) and
``pinched_sphere`` (one non-manifold vertex whose split gives a sphere).
"""
import os

import numpy as np

#: every file write_bad_inputs writes
NAMES = (
    "reject_genus1_torus.obj", "reject_open_cap.obj", "reject_two_components.obj",
    "reject_nan_vertex.obj", "reject_empty.obj", "reject_garbage.ply", "any_bad_index.obj",
    "reject_nonmanifold_vertex.obj", "clean_inverted_sphere.obj", "clean_triangle_soup.obj",
    "clean_small_hole.obj", "clean_with_debris.obj", "clean_unreferenced_vertex.obj",
)
#: the files whose coordinates follow ``float_style``
HAND_WRITTEN = ("any_bad_index.obj", "reject_nan_vertex.obj", "clean_triangle_soup.obj")
FLOAT_STYLES = ("numpy2", "legacy")
#: subdivision level of the sphere most files are made of: 642 vertices, 1280 faces
SPHERE_LEVEL = 3


# ---------------------------------------------------------------- meshes as arrays


def icosphere(level=SPHERE_LEVEL):
    """Unit icosphere (V, F), outward oriented: 10 * 4**level + 2 vertices."""
    t = (1 + 5 ** 0.5) / 2
    V = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    F = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    V /= np.linalg.norm(V, axis=1)[:, None]
    for _ in range(level):
        edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        unique, inverse = np.unique(edges, axis=0, return_inverse=True)
        mid = V[unique].mean(axis=1)
        mid /= np.linalg.norm(mid, axis=1)[:, None]
        m = inverse.reshape(3, -1).T + len(V)
        V = np.vstack([V, mid])
        a, b, c = F.T
        ab, bc, ca = m.T
        F = np.vstack([np.c_[a, ab, ca], np.c_[b, bc, ab], np.c_[c, ca, bc], np.c_[ab, bc, ca]])
    return V, F


def torus(rings=40, sides=20, major=1.0, minor=0.4):
    """Closed genus-1 torus grid, outward oriented."""
    u = 2 * np.pi * np.arange(rings) / rings
    v = 2 * np.pi * np.arange(sides) / sides
    uu, vv = np.meshgrid(u, v, indexing="ij")
    rho = major + minor * np.cos(vv)
    V = np.c_[(rho * np.cos(uu)).ravel(), (rho * np.sin(uu)).ravel(), (minor * np.sin(vv)).ravel()]
    i, j = np.meshgrid(np.arange(rings), np.arange(sides), indexing="ij")
    a = i * sides + j
    b = ((i + 1) % rings) * sides + j
    c = ((i + 1) % rings) * sides + (j + 1) % sides
    d = i * sides + (j + 1) % sides
    F = np.vstack([np.c_[a.ravel(), b.ravel(), c.ravel()], np.c_[a.ravel(), c.ravel(), d.ravel()]])
    return V, F


def genus_surface(genus):
    """Closed, manifold, outward-oriented triangle surface of the given genus.

    The boundary of a slab of unit cubes, 3 deep in y, 2 * genus + 1 long in
    x, with every other cube of the middle row removed (the holes): each
    exposed cube face is two triangles, and grid vertices are shared.
    """
    nx, ny = 2 * genus + 1, 3
    solid = np.ones((nx, ny), bool)
    solid[1::2, 1] = False                       # genus holes through the slab
    index = {}
    V, F = [], []

    def vertex(p):
        if p not in index:
            index[p] = len(V)
            V.append(p)
        return index[p]

    def filled(x, y, z):
        return 0 <= x < nx and 0 <= y < ny and z == 0 and solid[x, y]

    for x, y in zip(*np.nonzero(solid)):
        for axis in range(3):
            for side in (0, 1):
                step = [0, 0, 0]
                step[axis] = 1 if side else -1
                if filled(x + step[0], y + step[1], step[2]):
                    continue                      # an inner face
                u, w = [a for a in range(3) if a != axis]
                corners = []
                for du, dw in ((0, 0), (1, 0), (1, 1), (0, 1)):
                    p = [int(x), int(y), 0]
                    p[axis] += side
                    p[u] += du
                    p[w] += dw
                    corners.append(vertex(tuple(p)))
                # (u, w, axis) is a right-handed frame when w follows u cyclically: then the
                # square's corner order above turns about +axis
                outward_is_plus = (w - u) % 3 == 1
                if outward_is_plus != bool(side):
                    corners = corners[::-1]
                a, b, c, d = corners
                F += [(a, b, c), (a, c, d)]
    return np.array(V, float), np.array(F, np.int64)


def coincident_trap(level=2):
    """A valid sphere whose two antipodal vertices are both moved to the centre.

    Closed, manifold and genus 0 as it is, but two vertices have the same
    position: merging them would make one non-manifold vertex.  Returns
    (V, F, (i, j)).
    """
    V, F = icosphere(level)
    i, j = int(np.argmax(V[:, 2])), int(np.argmin(V[:, 2]))
    V = V.copy()
    V[[i, j]] = 0.0
    return V, F, (i, j)


def pinched_sphere(level=2):
    """``coincident_trap`` with the two coincident vertices made one.

    One non-manifold vertex (two fans of faces meet there) and Euler
    characteristic 1; splitting the vertex gives back a closed genus-0 mesh.
    Returns (V, F) with ``len(V)`` one less than the trap's.
    """
    V, F, (i, j) = coincident_trap(level)
    F = np.where(F == j, i, F)
    keep = np.ones(len(V), bool)
    keep[j] = False
    new_index = np.cumsum(keep) - 1
    return V[keep], new_index[F]


# ---------------------------------------------------------------- files


def _number(x, float_style):
    text = repr(float(x))
    return f"np.float64({text})" if float_style == "numpy2" else text


def write_obj(path, V, F, float_style=None, extra_lines=()):
    """OBJ with ``v`` and ``f`` lines only; exact coordinates unless ``float_style`` is given."""
    with open(path, "w", encoding="ascii") as fh:
        for v in np.asarray(V, float):
            if float_style is None:
                fh.write("v %.17g %.17g %.17g\n" % tuple(v))
            else:
                fh.write("v " + " ".join(_number(x, float_style) for x in v) + "\n")
        for f in np.asarray(F, np.int64) + 1:
            fh.write("f %d %d %d\n" % tuple(f))
        for line in extra_lines:
            fh.write(line + "\n")


def bad_meshes():
    """{name: (V, F)} of every array-made file (the others: reject_empty, reject_garbage)."""
    V, F = icosphere()
    out = {"reject_genus1_torus.obj": torus()}
    out["reject_open_cap.obj"] = (V, F[V[F].mean(axis=1)[:, 2] < 0.3])          # a cap cut off
    out["reject_two_components.obj"] = (np.vstack([V, V + [3.0, 0, 0]]), np.vstack([F, F + len(V)]))
    nan = V.copy()
    nan[5] = np.nan
    out["reject_nan_vertex.obj"] = (nan, F)
    out["any_bad_index.obj"] = (V, F)                                           # + one bad face line
    # two spheres touching at one vertex, which they share: a non-manifold vertex
    right, left = int(np.argmax(V[:, 0])), int(np.argmin(V[:, 0]))
    other = V - V[left] + V[right]
    F2 = F + len(V)
    F2[F2 == left + len(V)] = right
    out["reject_nonmanifold_vertex.obj"] = (np.vstack([V, other]), np.vstack([F, F2]))
    out["clean_inverted_sphere.obj"] = (V, F[:, ::-1])
    out["clean_triangle_soup.obj"] = (V[F].reshape(-1, 3), np.arange(3 * len(F)).reshape(-1, 3))
    out["clean_small_hole.obj"] = (V, F[~np.any(F == 7, axis=1)])               # one vertex star removed
    tetra = 5.0 + 0.01 * np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    out["clean_with_debris.obj"] = (np.vstack([V, tetra]), np.vstack(
        [F, len(V) + np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])]))
    out["clean_unreferenced_vertex.obj"] = (np.vstack([V, [[9.0, 9.0, 9.0]]]), F)
    return out


def write_bad_inputs(folder, float_style="numpy2"):
    """Write every file of ``NAMES`` into ``folder`` (created); returns the folder."""
    if float_style not in FLOAT_STYLES:
        raise ValueError(f"float_style must be one of {FLOAT_STYLES}, not {float_style!r}")
    os.makedirs(folder, exist_ok=True)
    for name, (V, F) in bad_meshes().items():
        style = float_style if name in HAND_WRITTEN else None
        extra = [f"f 1 2 {len(V) + 50}"] if name == "any_bad_index.obj" else ()
        write_obj(os.path.join(folder, name), V, F, style, extra)
    open(os.path.join(folder, "reject_empty.obj"), "w").close()
    noise = np.random.default_rng(12).integers(0, 256, 2000, dtype=np.uint8).tobytes()
    with open(os.path.join(folder, "reject_garbage.ply"), "wb") as fh:   # a header promising 10^8 vertices
        fh.write(b"ply\nformat binary_little_endian 1.0\nelement vertex 99999999\n" + noise)
    return folder


if __name__ == "__main__":
    import sys

    folder = write_bad_inputs(*sys.argv[1:3]) if len(sys.argv) > 1 else write_bad_inputs("badinputs")
    print("\n".join(sorted(os.listdir(folder))))
