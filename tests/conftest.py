"""Shared fixtures: test meshes, bad inputs and an independent map checker.

Meshes come from three places:

* ``../shared`` beside the checkout (``ARAP_SPHERE_SHARED`` overrides the
  folder; CI sets it to a missing one to run without it): the real meshes in
  ``meshes/{clean,dirty,hard}`` and the tools ``make_bad_inputs.py`` and
  ``sphere_eval.py``;
* the copies shipped in this repository (``samples/fish.obj``, ``tests/data``,
  see tests/data/README.md), which ``shared_mesh`` falls back to;
* the meshes pymeshlab installs with itself (``pymeshlab_sample``).

Bad inputs are made by ``tests/bad_inputs.py``; ``sphere_eval.py`` is replaced
by ``reference_evaluate`` below when ../shared is absent.  Only tests of large
meshes (most of them marked slow) skip without ../shared.
"""
import json
import os
import pathlib
import subprocess
import sys
import types

import numpy as np
import pytest

import bad_inputs

REPO = pathlib.Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data"
SHARED = pathlib.Path(os.environ.get("ARAP_SPHERE_SHARED", REPO.parent / "shared"))
CLEAN = SHARED / "meshes" / "clean"
DIRTY = SHARED / "meshes" / "dirty"
HARD = SHARED / "meshes" / "hard"
TOOLS = SHARED / "tools"
SHARED_BAD_INPUTS = TOOLS / "make_bad_inputs.py"
SPHERE_EVAL = TOOLS / "sphere_eval.py"
KINDS = {"clean": CLEAN, "dirty": DIRTY, "hard": HARD}

SMALL_CLEAN = ["fish_low_resolution.obj", "spot.obj"]
MEDIUM_CLEAN = ["fandisk.off", "hand_closed.obj", "bimba.obj", "max-planck.obj"]
LARGE_CLEAN = ["moai.obj", "blob.off", "bumpy-cube.obj", "bunny_hr.obj", "igea.ply"]

#: (kind, name in ../shared) -> the copy in this repository (same vertices and faces)
SHIPPED = {
    ("clean", "fish_low_resolution.obj"): REPO / "samples" / "fish.obj",
    ("clean", "spot.obj"): DATA / "spot.ply",
    ("dirty", "shark.ply"): DATA / "shark.ply",
    ("dirty", "target.ply"): DATA / "target.ply",
}
#: derived meshes only in this repository (decimated from ../shared/meshes/hard)
HUMAN = "human_woman_2k.ply"
CAT = "cat_1500.ply"


def run_cli(*args, cwd=None, timeout=600):
    """``python -m meshlab_arap_sphere ARGS`` in a fresh process, this checkout first on the path."""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "meshlab_arap_sphere", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, env=env, timeout=timeout)


def shared_mesh(name, kind="clean"):
    """Path of a ../shared mesh, else of its shipped copy; skip the test when neither exists."""
    path = KINDS[kind] / name
    if path.exists():
        return path
    shipped = SHIPPED.get((kind, name))
    if shipped is not None:
        assert shipped.exists(), f"shipped copy {shipped} is missing"
        return shipped
    pytest.skip(f"shared mesh {path} not available (and not shipped)")


def data_mesh(name):
    """Path of a mesh in tests/data (always there: a missing one is an error, not a skip)."""
    path = DATA / name
    assert path.exists(), f"{path} is missing"
    return path


def pymeshlab_sample(name):
    """Path of one of the meshes pymeshlab installs with itself (tests/sample_meshes)."""
    import pymeshlab

    path = pathlib.Path(pymeshlab.__file__).parent / "tests" / "sample_meshes" / name
    if not path.exists():
        pytest.skip(f"this pymeshlab has no sample mesh {name}")
    return path


@pytest.fixture
def load_shared():
    """Return a loader ``(name, kind='clean') -> (V, F)`` reading ``shared_mesh(name, kind)``."""
    from meshlab_arap_sphere.mesh.io import load_mesh

    def _load(name, kind="clean"):
        return load_mesh(str(shared_mesh(name, kind)))

    return _load


@pytest.fixture
def load_data():
    """Return a loader ``name -> (V, F)`` reading ``tests/data/name``."""
    from meshlab_arap_sphere.mesh.io import load_mesh

    return lambda name: load_mesh(str(data_mesh(name)))


def icosphere(level=2):
    """Unit icosphere (V, F) built with numpy only, outward oriented."""
    return bad_inputs.icosphere(level)


@pytest.fixture
def ico():
    return icosphere(3)


# ---------------------------------------------------------------- bad inputs


@pytest.fixture(scope="session")
def bad_input_dirs(tmp_path_factory):
    """{float style: folder} of tests/bad_inputs.py's files ('numpy2' as the shared tool writes them
    with numpy >= 2, 'legacy' with numpy 1's float repr)."""
    return {style: bad_inputs.write_bad_inputs(tmp_path_factory.mktemp(f"bad_{style}"), style)
            for style in bad_inputs.FLOAT_STYLES}


def run_shared_bad_inputs(folder, legacy=False):
    """Run ../shared/tools/make_bad_inputs.py into ``folder`` (numpy-1 float repr if ``legacy``)."""
    if not SHARED_BAD_INPUTS.exists():
        pytest.skip(f"{SHARED_BAD_INPUTS} not available")
    prelude = "np.set_printoptions(legacy='1.25')" if legacy else ""
    code = (f"import runpy, sys, numpy as np\n{prelude}\n"
            f"sys.argv = ['make_bad_inputs.py', {str(folder)!r}]\n"
            f"runpy.run_path({str(SHARED_BAD_INPUTS)!r}, run_name='__main__')\n")
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, timeout=300)
    return pathlib.Path(folder)


# ---------------------------------------------------------------- the independent checker


def _face_frames(P, F):
    a, b, c = P[F[:, 0]], P[F[:, 1]], P[F[:, 2]]
    return b - a, c - a


def _signed_singular_values(V, F, U):
    """Per face (s1, s2, mesh double area, sphere double area): the singular values of the
    map's Jacobian from the first fundamental forms, s2 negative on faces turned inside out."""
    e1, e2 = _face_frames(V, F)
    f1, f2 = _face_frames(U, F)
    dot = lambda x, y: np.einsum("ij,ij->i", x, y)   # noqa: E731
    g11, g12, g22 = dot(e1, e1), dot(e1, e2), dot(e2, e2)
    h11, h12, h22 = dot(f1, f1), dot(f1, f2), dot(f2, f2)
    normal = np.cross(f1, f2)
    a2 = np.linalg.norm(np.cross(e1, e2), axis=1)
    b2 = np.linalg.norm(normal, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        trace = (g22 * h11 - 2 * g12 * h12 + g11 * h22) / a2 ** 2     # s1^2 + s2^2
        product = b2 / a2                                            # s1 s2
        s1 = 0.5 * (np.sqrt(trace + 2 * product) + np.sqrt(np.maximum(trace - 2 * product, 0)))
        s2 = product / s1
    outward = np.sign(dot(normal, U[F].mean(axis=1)))
    outward[outward == 0] = 1.0
    return s1, s2 * outward, a2, b2


def _distortion(V, F, U):
    s1, s2, a2, _ = _signed_singular_values(V, F, U)
    ok = a2 > 1e-14 * a2.max()
    s1, s2 = s1[ok], s2[ok]
    w = a2[ok] / a2[ok].sum()
    with np.errstate(divide="ignore", invalid="ignore"):
        area = s1 * s2 + 1 / (s1 * s2)
        angle = s1 / s2 + s2 / s1
    rigidity = (s1 - 1) ** 2 + (s2 - 1) ** 2
    finite = np.isfinite(area) & np.isfinite(angle)
    ratio = np.abs(s1 * s2)
    return {"D_area": float(np.sum(w[finite] * area[finite])),
            "D_angle": float(np.sum(w[finite] * angle[finite])),
            "D_rigidity": float(np.sum(w * rigidity)), "D_rigidity_worst": float(rigidity.max()),
            "collapse_share": float(w[ratio < 0.01].sum()), "area_ratio_min": float(ratio.min())}


def map_degree(U, F):
    """Total signed solid angle of the map's spherical triangles over 4 pi."""
    P = U / np.linalg.norm(U, axis=1)[:, None]
    a, b, c = P[F[:, 0]], P[F[:, 1]], P[F[:, 2]]
    triple = np.einsum("ij,ij->i", a, np.cross(b, c))
    cosines = 1 + np.einsum("ij,ij->i", a, b) + np.einsum("ij,ij->i", b, c) + np.einsum("ij,ij->i", c, a)
    return float(2 * np.arctan2(triple, cosines).sum() / (4 * np.pi))


def reference_evaluate(V, F, U):
    """The figures ``sphere_eval.py`` prints, computed independently of the package.

    The paper's measures (area weighted; 'raw': mesh and sphere scaled by the
    mesh's largest bounding-box side, 'area_matched': sphere scaled to the
    mesh's area), flipped and degenerate sphere faces, radius spread, degree.
    The singular values come from the faces' first fundamental forms (not from
    flattened frames, as in sphere_eval.py); the two agree (tested) except on
    a sphere face with an edge of length 0, where this gives the true rank-1
    Jacobian and sphere_eval.py a zero one.
    """
    V = np.asarray(V, float)
    U = np.asarray(U, float)
    F = np.asarray(F, np.int64)
    V = V - V.mean(axis=0)
    norm = np.ptp(V, axis=0).max()
    V = V / norm
    r = np.linalg.norm(U, axis=1)
    _, _, a2, b2 = _signed_singular_values(V, F, U)
    normal = np.cross(*_face_frames(U, F))
    out = {"vertices": len(V), "faces": len(F), "radius_mean": float(r.mean()),
           "radius_rel_spread": float(np.ptp(r) / r.mean()),
           "flipped": int(np.sum(np.einsum("ij,ij->i", normal, U[F].mean(axis=1)) < 0)),
           "degenerate": int(np.sum(b2 <= 1e-12 * max(b2.max(), 1e-300))),
           "degree": map_degree(U, F)}
    out["raw"] = dict(_distortion(V, F, U / norm), radius=float(r.mean() / norm))
    scale = np.sqrt(a2.sum() / b2.sum())
    out["area_matched"] = dict(_distortion(V, F, U * scale), radius=float(r.mean() * scale))
    return out


#: what the tests use as ``sphere_eval`` when ../shared is absent (same interface: ``evaluate``)
REFERENCE_CHECKER = types.SimpleNamespace(evaluate=reference_evaluate, __name__="reference_evaluate")


def _pymeshlab_arrays(path):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(path))
    m = ms.current_mesh()
    return np.array(m.vertex_matrix(), np.float64), np.array(m.face_matrix(), np.int64)


def check_sphere_files(mesh_path, sphere_path):
    """Independent check of a written map: ``sphere_eval.py MESH SPHERE --json`` when ../shared
    has it, else ``reference_evaluate`` on the files read by pymeshlab (not by the package)."""
    if SPHERE_EVAL.exists():
        proc = subprocess.run([sys.executable, str(SPHERE_EVAL), str(mesh_path), str(sphere_path), "--json"],
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, (proc.stdout, proc.stderr[-3000:])
        return json.loads(proc.stdout)
    V, F = _pymeshlab_arrays(mesh_path)
    U, G = _pymeshlab_arrays(sphere_path)
    assert len(V) == len(U) and np.array_equal(F, G), "mesh and sphere differ in vertices or faces"
    return reference_evaluate(V, F, U)


def assert_bijective_files(mesh_path, sphere_path):
    """The written sphere covers the sphere once, with no flipped or degenerate face."""
    ev = check_sphere_files(mesh_path, sphere_path)
    assert ev["flipped"] == 0 and ev["degenerate"] == 0, ev
    assert abs(ev["degree"] - 1) < 1e-6, ev
    return ev
