"""``arap-sphere collection`` (apps/collection.py): a folder of meshes in correspondence.

Generated folders of the shipped fish (samples/fish.obj) and smooth deformations of it,
no ../shared.  The slow test is the issue's: 20 meshes, killed with SIGKILL during the
maps and during the alignment, resumed without mapping again what was finished.
"""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import deformations as d
from meshlab_arap_sphere.core.geometry.validation import check_mesh
from meshlab_arap_sphere.core.products.harmonics import fit_harmonics, sphere_vertex_weights
from meshlab_arap_sphere.core.products.resample import icosphere
from meshlab_arap_sphere.mesh.io import load_mesh, save_mesh

from conftest import REPO, run_cli

FISH = REPO / "samples" / "fish.obj"


def _folder(root, count=4, bad=False):
    """``count`` copies of the fish, each deformed differently, in several formats and folders."""
    V, F = load_mesh(str(FISH))
    rng = np.random.default_rng(count)
    (root / "sub").mkdir(parents=True)
    for i in range(count):
        W = d.stretch(d.twist(d.bend(V, rng.uniform(0.0, 0.4)), rng.uniform(-0.4, 0.4)),
                      rng.uniform(0.9, 1.15, 3)) @ d.random_rotation(i).T + rng.normal(size=3)
        where = root / "sub" if i % 3 == 2 else root
        save_mesh(str(where / f"fish{i:02d}{('.ply', '.obj', '.off')[i % 3]}"), W, F)
    if bad:
        (root / "broken.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
        save_mesh(str(root / "fish00.stl"), V, F)          # a second input of stem fish00
    return root


def _tree(root):
    """{relative path: (size, mtime_ns)} of every file below ``root``.

    The tree may be live (a run writing it): a file published or removed between the walk
    and its stat is left out, not an error.
    """
    out = {}
    for dirpath, _, names in os.walk(root):
        for name in names:
            try:
                st = os.stat(os.path.join(dirpath, name))
            except FileNotFoundError:
                continue
            out[os.path.relpath(os.path.join(dirpath, name), root)] = (st.st_size, st.st_mtime_ns)
    return out


def _published(tree):
    """The part of a ``_tree`` outside the runs' staging directories."""
    return {p: v for p, v in tree.items() if "staging" not in p}


def _check_outputs(out, count, level, degree):
    n = 10 * 4 ** level + 2
    summary = json.loads((out / "collection.json").read_text())
    assert summary["aligned"] == count and summary["vertices"] == n
    assert summary["mean"] == {"closed": True, "genus": 0, "problem": None}
    mean, faces = load_mesh(str(out / "mean.ply"))
    assert check_mesh(mean, faces).genus == 0 and len(mean) == n
    correspondence = np.load(out / "correspondence.npy")
    assert correspondence.shape == (count, n, 3) and np.isfinite(correspondence).all()
    modes = np.load(out / "modes.npz")
    assert modes["modes"].shape == (min(5, count - 1), n, 3)
    assert np.all(np.diff(modes["variances"]) <= 0)
    harmonics = np.load(out / "harmonics.npz")
    assert harmonics["coefficients"].shape == (count, (degree + 1) ** 2, 3)
    assert np.all(np.diff(harmonics["residuals"], axis=1) <= 1e-12)
    S, F_ico = icosphere(level)          # the same fit as core/products/harmonics.py's
    direct, residuals = fit_harmonics(correspondence[-1], S, degree, sphere_vertex_weights(S, F_ico))
    assert np.allclose(harmonics["coefficients"][-1], direct, atol=1e-9 * np.abs(direct).max())
    assert np.allclose(harmonics["residuals"][-1], residuals)
    for entry in summary["meshes"]:
        V, G = load_mesh(str(out / entry["remesh"]))
        assert np.array_equal(G, faces) and len(V) == n        # one connectivity for all
        assert 0 <= entry["residual"] < 0.05
        assert len(entry["harmonic_residuals"]) == degree + 1
        if summary["registration"] == "nonrigid":          # the default
            reg = entry["registration"]
            assert not reg["folded"] and reg["max_angle"] < 30
            assert reg["model_residual_after"] <= reg["model_residual_before"] + 1e-12
        else:
            assert entry["registration"] is None
    return summary


def test_a_small_collection_finishes_and_resumes(tmp_path):
    indir = _folder(tmp_path / "in", 4, bad=True)
    before = _tree(indir)
    out = tmp_path / "out"
    t = time.perf_counter()
    proc = run_cli("collection", indir, "-o", out, "--level", "3", "--degree", "6", "-j", "2")
    first = time.perf_counter() - t
    assert proc.returncode == 0, proc.stderr
    assert "5 aligned, 1 left out" in proc.stdout and "mean closed genus 0" in proc.stdout
    summary = _check_outputs(out, 5, 3, 6)
    assert [e["path"] for e in summary["excluded"]] == ["broken.obj"]
    assert (out / "remeshes" / "sub" / "fish02.remesh.ply").exists()
    assert (out / "remeshes" / "fish00.ply.remesh.ply").exists()      # two of stem fish00
    assert (out / "remeshes" / "fish00.stl.remesh.ply").exists()
    spheres = {k: v for k, v in _tree(out / "maps").items() if k.endswith(".sphere.ply")}
    assert len(spheres) == 5
    array = np.load(out / "correspondence.npy")

    t = time.perf_counter()
    proc = run_cli("collection", indir, "-o", out, "--level", "3", "--degree", "6", "--resume")
    again = time.perf_counter() - t
    assert proc.returncode == 0, proc.stderr
    assert {k: v for k, v in _tree(out / "maps").items() if k.endswith(".sphere.ply")} == spheres
    assert json.loads((out / "maps" / "summary.json").read_text())["resumed"] == 5
    assert np.allclose(np.load(out / "correspondence.npy"), array, atol=1e-12)
    assert _tree(indir) == before                         # nothing of the inputs touched
    assert not [p for p in _tree(out) if os.path.basename(p).startswith(".arap-sphere-staging")]
    print(f"first run {first:.1f} s, resumed {again:.1f} s")


def test_a_template_is_used(tmp_path):
    indir = _folder(tmp_path / "in", 3)
    out = tmp_path / "out"
    proc = run_cli("collection", indir, "-o", out, "--level", "3", "--degree", "4",
                   "--template", FISH, "--align", "rigid", "--register", "rotation")
    assert proc.returncode == 0, proc.stderr
    summary = _check_outputs(out, 3, 3, 4)
    assert summary["template"] == str(FISH) and summary["alignment"] == "rigid"
    assert summary["registration"] == "rotation"
    assert all(e["scale"] == 1.0 for e in summary["meshes"])
    template, _ = load_mesh(str(out / "template.remesh.ply"))
    assert len(template) == 642


def _one_line_error(proc):
    assert proc.returncode == 1, (proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in proc.stderr
    return lines[0]


def test_bad_inputs_are_one_line_errors(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert "no mesh files" in _one_line_error(run_cli("collection", empty, "-o", tmp_path / "o1"))
    indir = _folder(tmp_path / "in", 2)
    before = _tree(indir)
    message = _one_line_error(run_cli("collection", indir, "-o", tmp_path / "o2",
                                      "--template", tmp_path / "missing.ply"))
    assert "template" in message and "no such file" in message
    garbage = tmp_path / "garbage.obj"
    garbage.write_text("this is not a mesh\n")
    assert "template" in _one_line_error(run_cli("collection", indir, "-o", tmp_path / "o3",
                                                 "--template", garbage))
    assert not (tmp_path / "o3" / "maps").exists()        # refused before any map
    assert "degree" in _one_line_error(run_cli("collection", indir, "-o", tmp_path / "o4",
                                               "--level", "1", "--degree", "9"))
    assert "inside INDIR" in _one_line_error(run_cli("collection", indir, "-o", indir / "out"))
    assert _tree(indir) == before and garbage.read_text() == "this is not a mesh\n"


def test_a_failed_input_is_left_out_with_exit_5(tmp_path):
    indir = _folder(tmp_path / "in", 3)
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               ARAP_SPHERE_TEST_CRASH="fish01")           # the batch worker's test hook
    proc = subprocess.run([sys.executable, "-m", "meshlab_arap_sphere", "collection", str(indir),
                           "-o", str(tmp_path / "out"), "--level", "2", "--degree", "3"],
                          capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 5, proc.stderr
    assert "1 of 3 inputs failed" in proc.stderr
    summary = _check_outputs(tmp_path / "out", 2, 2, 3)
    assert [(e["path"], e["status"]) for e in summary["excluded"]] == [("fish01.obj", "failed")]


def _start(*args):
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-m", "meshlab_arap_sphere", "collection", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True)


def _kill_when(proc, done, timeout=300):
    """SIGKILL ``proc``'s process group once ``done()`` holds; False if it ended first."""
    end = time.time() + timeout
    while time.time() < end and proc.poll() is None:
        if done():
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            return True
        time.sleep(0.05)
    proc.communicate()
    return False


@pytest.mark.slow
def test_twenty_meshes_resume_after_kill(tmp_path):
    indir = _folder(tmp_path / "in", 20)
    out = tmp_path / "out"
    args = (indir, "-o", out, "--level", "5", "-j", "2", "-v")
    reports = lambda: [p for p in _published(_tree(out / "maps")) if p.endswith(".report.json")] \
        if (out / "maps").exists() else []                              # noqa: E731
    assert _kill_when(_start(*args), lambda: len(reports()) >= 6), "finished before the kill"
    finished = {p: v for p, v in _published(_tree(out / "maps")).items() if p.endswith(".sphere.ply")
                and p.replace(".sphere.ply", ".report.json") in reports()}
    assert len(finished) >= 6

    # killed again in the alignment stage: once the maps are done, before the outputs
    proc = _start(*args, "--resume")
    mapped = lambda: len(reports()) == 20 and not (out / "collection.json").exists()  # noqa: E731
    killed_aligning = _kill_when(proc, lambda: mapped() and time.sleep(1.0) is None)
    now = _tree(out / "maps")
    assert all(now[p] == v for p, v in finished.items())     # the finished maps were not redone

    t = time.perf_counter()
    proc = run_cli("collection", *args, "--resume")
    assert proc.returncode == 0, proc.stderr
    summary = _check_outputs(out, 20, 5, 16)
    assert json.loads((out / "maps" / "summary.json").read_text())["resumed"] == 20
    assert all(_tree(out / "maps")[p] == v for p, v in finished.items())
    assert not [p for p in _tree(out) if "staging" in p or p.endswith(".tmp")]
    print(f"killed while aligning: {killed_aligning}; resumed: {time.perf_counter() - t:.1f} s, {summary['rounds']} rounds, residual "
          f"median {summary['residual_median']:.4f}, timings {summary['timings']}")
