"""``arap-sphere batch``: statuses, resume after SIGKILL, dask, crash isolation, lock, symlinks.

The batch runs in a subprocess (``python -m meshlab_arap_sphere batch``) on a
tree mixing real meshes that come with the repository or with pymeshlab (the
sample fish, the shipped spot, pymeshlab's bone.ply with 359 unreferenced
vertices), a generated genus-4 surface and bad inputs made by
tests/bad_inputs.py; none needs ../shared.  One ``-j 2`` baseline run per
module is shared by several tests.
"""
import csv
import hashlib
import importlib.util
import json
import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import time

import pytest

import bad_inputs
from conftest import HUMAN, data_mesh, pymeshlab_sample

from meshlab_arap_sphere.apps.batch import files as batch_files
from meshlab_arap_sphere.apps.batch import lock, scan, summary, worker
from meshlab_arap_sphere.cli.common import EXIT_INPUTS_FAILED
from meshlab_arap_sphere.errors import BatchError
from meshlab_arap_sphere.mesh.io import STAGING_PREFIX

REPO = pathlib.Path(__file__).resolve().parents[1]

HAS_DASK = importlib.util.find_spec("distributed") is not None

#: rel path -> (source, expected status, reason substring or None, expect a cleaned mesh); the
#: source is a file name in the bad-inputs folder or one of SOURCES' keys
TREE = {
    "fish_low_resolution.obj": ("fish", "ok", None, False),
    "a/spot.ply": ("spot", "ok", None, False),
    "a/b/bone.ply": ("bone", "ok", None, True),
    "a/b/genus4.obj": ("genus4", "rejected", "genus 4", None),
    "bad/reject_empty.obj": ("reject_empty.obj", "rejected", "empty", None),
    "bad/reject_genus1_torus.obj": ("reject_genus1_torus.obj", "rejected", "genus 1", None),
    "bad/clean_inverted_sphere.obj": ("clean_inverted_sphere.obj", "ok", None, True),
    "bad/deeper/clean_small_hole.obj": ("clean_small_hole.obj", "ok", None, True),
}
METRICS = ("vertices", "radius", "D_area", "D_angle", "D_rigidity", "flips")


def run_batch(*args, env=None, timeout=600):
    full_env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    full_env.pop(worker.CRASH_HOOK_ENV, None)
    full_env.update(env or {})
    return subprocess.run([sys.executable, "-m", "meshlab_arap_sphere", "batch", *map(str, args)],
                          capture_output=True, text=True, env=full_env, timeout=timeout)


def read_summary(outdir):
    with open(outdir / "summary.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    return {r["path"]: r for r in rows}


def digest_tree(root):
    """{relative path: sha256} of every file below root (no symlink following)."""
    out = {}
    for dirpath, _dirs, files in os.walk(root):
        for name in files:
            p = os.path.join(dirpath, name)
            if os.path.islink(p):
                continue
            with open(p, "rb") as fh:
                out[os.path.relpath(p, root)] = hashlib.sha256(fh.read()).hexdigest()
    return out


SOURCES = {
    "fish": lambda bad_dir: REPO / "samples" / "fish.obj",
    "spot": lambda bad_dir: data_mesh("spot.ply"),
    "bone": lambda bad_dir: pymeshlab_sample("bone.ply"),
    "genus4": lambda bad_dir: bad_dir / "genus4.obj",
}


def make_tree(root, bad_dir, names=None):
    for rel, (src, *_rest) in TREE.items():
        if names is not None and rel not in names:
            continue
        src = SOURCES[src](bad_dir) if src in SOURCES else bad_dir / src
        dst = root / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dst)
    return root


def check_outputs_valid(outdir, summary):
    """Every ok row has a certified report whose recorded hashes match; nothing partial."""
    from meshlab_arap_sphere.mesh.io import load_mesh

    for dirpath, _dirs, files in os.walk(outdir):
        hidden = [f for f in files if f.startswith(".") and f != batch_files.LOCK_NAME
                  and not (f == batch_files.OUTDIR_MARKER and dirpath == str(outdir))]
        assert hidden == [], f"temporary files left in {dirpath}: {hidden}"
    for rel, row in summary.items():
        stem = os.path.splitext(rel)[0]
        sphere = outdir / (stem + ".sphere.ply")
        report = outdir / (stem + ".report.json")
        cleaned = outdir / (stem + ".cleaned.ply")
        if row["status"] != "ok":
            assert not sphere.exists() and not cleaned.exists(), rel
            continue
        data = json.loads(report.read_text())
        assert data["certificate"]["certified"] is True
        rec = data["batch"]
        assert rec["sphere"]["sha256"] == hashlib.sha256(sphere.read_bytes()).hexdigest()
        V, F = load_mesh(str(sphere))
        assert len(V) == data["vertices"] == int(row["vertices"])
        if TREE[rel][3]:
            assert rec["cleaned"] is not None and cleaned.exists()
            Vc, Fc = load_mesh(str(cleaned))
            assert len(Vc) == len(V) and (Fc == F).all()
        else:
            assert rec["cleaned"] is None and not cleaned.exists()


@pytest.fixture(scope="module")
def bad_dir(tmp_path_factory):
    """tests/bad_inputs.py's files, plus genus4.obj (a closed genus-4 surface)."""
    d = bad_inputs.write_bad_inputs(tmp_path_factory.mktemp("badinputs"))
    bad_inputs.write_obj(d / "genus4.obj", *bad_inputs.genus_surface(4))
    return d


@pytest.fixture(scope="module")
def baseline(tmp_path_factory, bad_dir):
    """The whole tree through ``-j 2`` once: (indir, outdir, completed process, input digests)."""
    root = tmp_path_factory.mktemp("baseline")
    indir = make_tree(root / "in", bad_dir)
    before = digest_tree(indir)
    outdir = root / "out"
    proc = run_batch(indir, "-o", outdir, "-j", 2)
    return indir, outdir, proc, before


def test_summary_rows_and_outputs(baseline):
    indir, outdir, proc, before = baseline
    assert proc.returncode == 0, proc.stderr
    summary = read_summary(outdir)
    assert sorted(summary) == sorted(TREE)
    for rel, (_src, status, reason, _cleaned) in TREE.items():
        row = summary[rel]
        assert row["status"] == status, (rel, row)
        if reason:
            assert reason in row["reason"], (rel, row["reason"])
        assert float(row["seconds"]) > 0
        if status == "ok":
            assert row["reason"] == ""
            assert int(row["flips"]) == 0
            assert float(row["radius"]) > 0
            assert float(row["D_rigidity"]) >= 0 and float(row["D_angle"]) >= 2 - 1e-9
        else:
            assert all(row[k] == "" for k in METRICS)
    check_outputs_valid(outdir, summary)
    meta = json.loads((outdir / "summary.json").read_text())
    assert meta["complete"] is True
    assert meta["counts"] == {"ok": 5, "rejected": 3, "failed": 0}
    assert "5 ok" in proc.stdout and "3 rejected" in proc.stdout
    assert not (outdir / batch_files.LOCK_NAME).exists()
    assert digest_tree(indir) == before, "an input was modified"


def test_resume_of_complete_batch_does_no_mapping_work(baseline, tmp_path):
    _indir, outdir, _proc, _before = baseline
    indir = baseline[0]
    out = tmp_path / "out"
    shutil.copytree(outdir, out)
    # tamper with one output and delete another report: only those two are redone
    sphere = out / "a" / "spot.sphere.ply"
    data = bytearray(sphere.read_bytes())
    data[-1] ^= 0xFF
    sphere.write_bytes(bytes(data))
    (out / "fish_low_resolution.report.json").unlink()
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*.report.json")}
    proc = run_batch(indir, "-o", out, "-j", 2, "--resume")
    assert proc.returncode == 0, proc.stderr
    summary = read_summary(out)
    assert {r: summary[r]["status"] for r in TREE} == {r: v[1] for r, v in TREE.items()}
    meta = {r["path"]: r for r in json.loads((out / "summary.json").read_text())["inputs"]}
    redone = {r for r, row in meta.items() if row["status"] == "ok" and not row["resumed"]}
    assert redone == {"a/spot.ply", "fish_low_resolution.obj"}
    for p, stamp in stamps.items():
        if p.name != "spot.report.json":
            assert p.stat().st_mtime_ns == stamp, f"{p} was rewritten"
    check_outputs_valid(out, summary)


def _published_reports(out):
    """The reports published below ``out`` (not those still in a staging folder).

    ``out`` may be live: a staging folder can vanish while it is walked.
    """
    found = []
    for dirpath, dirs, names in os.walk(out):
        dirs[:] = [d for d in dirs if not d.startswith(STAGING_PREFIX)]
        found += [pathlib.Path(dirpath, n) for n in names if n.endswith(".report.json")]
    return found


def test_kill9_mid_run_then_resume(tmp_path, bad_dir):
    indir = make_tree(tmp_path / "in", bad_dir)
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop(worker.CRASH_HOOK_ENV, None)
    proc = subprocess.Popen([sys.executable, "-m", "meshlab_arap_sphere", "batch", str(indir),
                             "-o", str(out), "-j", "2"], env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    try:
        while not _published_reports(out):
            assert proc.poll() is None, "batch ended before it could be killed"
            assert time.monotonic() < deadline
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert _published_reports(out)
    assert not (out / "summary.json").exists() or not json.loads(
        (out / "summary.json").read_text())["complete"]
    # what was certified before the kill must be reused, not recomputed
    finished = {p: p.stat().st_mtime_ns for p in _published_reports(out)}
    time.sleep(0.05)
    res = run_batch(indir, "-o", out, "-j", 2, "--resume")
    assert res.returncode == 0, res.stderr
    summary = read_summary(out)
    assert {r: summary[r]["status"] for r in TREE} == {r: v[1] for r, v in TREE.items()}
    check_outputs_valid(out, summary)
    meta = {r["path"]: r for r in json.loads((out / "summary.json").read_text())["inputs"]}
    for p, stamp in finished.items():
        rel = os.path.relpath(p, out).replace(os.sep, "/")
        rel = next(r for r in TREE if os.path.splitext(r)[0] + ".report.json" == rel)
        assert meta[rel]["resumed"] is True, rel
        assert p.stat().st_mtime_ns == stamp, f"{rel} was redone"
    assert not (out / batch_files.LOCK_NAME).exists()


@pytest.mark.skipif(not HAS_DASK, reason="dask.distributed not installed (pip install '.[dask]')")
def test_dask_local_matches_local_pool(baseline, tmp_path):
    indir, outdir, proc, _before = baseline
    assert proc.returncode == 0
    out = tmp_path / "dask_out"
    res = run_batch(indir, "-o", out, "--dask-local", 2)
    assert res.returncode == 0, res.stderr
    a, b = read_summary(outdir), read_summary(out)
    assert sorted(a) == sorted(b)
    for rel in a:
        assert a[rel]["status"] == b[rel]["status"], rel
        for key in METRICS:
            if a[rel][key] == "":
                assert b[rel][key] == ""
            else:
                assert float(b[rel][key]) == pytest.approx(float(a[rel][key]), rel=1e-9, abs=1e-9), (rel, key)
    check_outputs_valid(out, b)
    assert json.loads((out / "summary.json").read_text())["dask"] == "local:2"


def test_crash_hook_fails_only_its_file(tmp_path, bad_dir):
    names = {"a/spot.ply", "bad/reject_empty.obj", "bad/clean_inverted_sphere.obj"}
    indir = make_tree(tmp_path / "in", bad_dir, names)
    out = tmp_path / "out"
    res = run_batch(indir, "-o", out, "-j", 2, env={worker.CRASH_HOOK_ENV: "spot"})
    assert res.returncode == EXIT_INPUTS_FAILED
    assert res.stderr.strip().splitlines()[-1] == "error: 1 of 3 inputs failed"
    summary = read_summary(out)
    assert summary["a/spot.ply"]["status"] == "failed"
    assert "SIGKILL" in summary["a/spot.ply"]["reason"]
    assert summary["bad/reject_empty.obj"]["status"] == "rejected"
    assert summary["bad/clean_inverted_sphere.obj"]["status"] == "ok"
    assert not (out / "a" / "spot.sphere.ply").exists()
    assert not (out / "a" / "spot.report.json").exists()
    # --strict also counts the rejected input
    res = run_batch(indir, "-o", out, "--resume", "--strict", env={worker.CRASH_HOOK_ENV: "spot"})
    assert res.stderr.strip().splitlines()[-1] == "error: 2 of 3 inputs failed or were rejected"


def test_timeout_kills_the_worker(tmp_path):
    indir = tmp_path / "in"
    (indir / "a" / "b").mkdir(parents=True)
    shutil.copyfile(data_mesh(HUMAN), indir / "a" / "b" / "human.ply")   # 4-15 s of work
    out = tmp_path / "out"
    t0 = time.monotonic()
    res = run_batch(indir, "-o", out, "--timeout", "1")
    assert time.monotonic() - t0 < 60
    assert res.returncode == EXIT_INPUTS_FAILED
    summary = read_summary(out)
    assert summary["a/b/human.ply"]["status"] == "failed"
    assert summary["a/b/human.ply"]["reason"].startswith("timeout")
    assert res.stderr.strip().splitlines()[-1] == "error: 1 of 1 inputs failed"
    assert [p.name for p in (out / "a" / "b").iterdir()] == []


def test_lock_refused_while_held_and_stale_lock_taken_over(tmp_path, bad_dir):
    indir = make_tree(tmp_path / "in", bad_dir, {"bad/reject_empty.obj"})
    out = tmp_path / "out"
    out.mkdir()
    with lock.OutdirLock(str(out)):
        res = run_batch(indir, "-o", out)
        assert res.returncode == 1
        assert "in use by another batch" in res.stderr and f"pid {os.getpid()}" in res.stderr
        assert not (out / "summary.csv").exists()
        # a second in-process attempt is refused too
        with pytest.raises(BatchError):
            lock.OutdirLock(str(out)).acquire()
    assert not (out / batch_files.LOCK_NAME).exists()
    # a lock left by a dead process (no flock held) is taken over
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (out / batch_files.LOCK_NAME).write_text(f"{dead.pid} {socket.gethostname()}\n")
    res = run_batch(indir, "-o", out, "-v")
    assert res.returncode == 0, res.stderr
    assert "stale lock" in res.stderr
    assert read_summary(out)["bad/reject_empty.obj"]["status"] == "rejected"
    assert not (out / batch_files.LOCK_NAME).exists()


def test_symlinks_and_outdirs_in_indir(tmp_path, bad_dir):
    outside = tmp_path / "outside"
    outside.mkdir()
    shutil.copyfile(bad_dir / "clean_inverted_sphere.obj", outside / "secret.obj")
    indir = make_tree(tmp_path / "in", bad_dir, {"bad/clean_inverted_sphere.obj"})
    (indir / "escape.obj").symlink_to(outside / "secret.obj")
    (indir / "escape_dir").symlink_to(outside, target_is_directory=True)
    (indir / "bad" / "loop").symlink_to(indir, target_is_directory=True)
    (indir / "bad" / "dangling.obj").symlink_to(indir / "bad" / "nope.obj")
    (indir / "inner_link.obj").symlink_to(indir / "bad" / "clean_inverted_sphere.obj")
    outside_before = digest_tree(outside)
    # OUTDIR inside INDIR is refused before anything is written
    res = run_batch(indir, "-o", indir / "results")
    assert res.returncode == 1 and "inside INDIR" in res.stderr
    assert not (indir / "results").exists()
    out = tmp_path / "out"
    for extra in ((), ("--resume",)):
        res = run_batch(indir, "-o", out, *extra)
        assert res.returncode == 0, res.stderr
        summary = read_summary(out)
        assert sorted(summary) == ["bad/clean_inverted_sphere.obj"]
    skipped = {s["path"]: s["reason"] for s in json.loads((out / "summary.json").read_text())["skipped"]}
    assert "outside INDIR" in skipped["escape.obj"]
    assert "outside INDIR" in skipped["escape_dir"]
    assert "already visited" in skipped["bad/loop"]
    assert "broken symlink" in skipped["bad/dangling.obj"]
    assert "same file" in skipped["inner_link.obj"]
    assert digest_tree(outside) == outside_before and sorted(os.listdir(outside)) == ["secret.obj"]
    assert not list(out.rglob("*secret*")) and not (out / "escape_dir").exists()
    # that OUTDIR, moved into INDIR, is not taken for inputs by the next batch
    shutil.move(str(out), str(indir / "results"))
    out2 = tmp_path / "out2"
    res = run_batch(indir, "-o", out2)
    assert res.returncode == 0, res.stderr
    assert sorted(read_summary(out2)) == ["bad/clean_inverted_sphere.obj"]
    skipped = {s["path"]: s["reason"] for s in json.loads((out2 / "summary.json").read_text())["skipped"]}
    assert "OUTDIR" in skipped["results"]


def test_symlinked_folder_in_outdir_is_not_written_through(tmp_path, bad_dir):
    indir = make_tree(tmp_path / "in", bad_dir, {"bad/reject_empty.obj", "a/spot.ply"})
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    (out / "a").symlink_to(elsewhere, target_is_directory=True)
    res = run_batch(indir, "-o", out)
    assert res.returncode == EXIT_INPUTS_FAILED
    row = read_summary(out)["a/spot.ply"]
    assert row["status"] == "failed" and "outside OUTDIR" in row["reason"]
    assert os.listdir(elsewhere) == []


def test_usage_errors(tmp_path):
    res = run_batch(tmp_path / "missing", "-o", tmp_path / "out")
    assert res.returncode == 1 and "no such folder" in res.stderr
    (tmp_path / "empty").mkdir()
    res = run_batch(tmp_path / "empty", "-o", tmp_path / "empty")
    assert res.returncode == 1 and "must differ" in res.stderr
    res = run_batch(tmp_path / "empty", "-o", tmp_path / "out")
    assert res.returncode == 1 and "no mesh files" in res.stderr
    res = run_batch(tmp_path / "empty", "-o", tmp_path / "out", "--dask", "x", "--dask-local", "2")
    assert res.returncode == 2


def test_scan_and_plan_units(tmp_path):
    root = tmp_path / "in"
    (root / "s").mkdir(parents=True)
    for name in ("x.obj", "x.PLY", "y.off", "notes.txt", "s/z.stl"):
        (root / name).write_text("")
    inputs, skipped = scan.scan_inputs(str(root), str(tmp_path / "out"))
    assert [r for r, _p, _s in inputs] == ["s/z.stl", "x.PLY", "x.obj", "y.off"]
    assert skipped == []
    jobs = {j.rel: j for j in scan.plan_jobs(inputs, str(tmp_path / "out"))}
    assert os.path.basename(jobs["x.obj"].sphere) == "x.obj.sphere.ply"      # stem collision
    assert os.path.basename(jobs["x.PLY"].sphere) == "x.PLY.sphere.ply"
    assert os.path.basename(jobs["y.off"].sphere) == "y.sphere.ply"
    assert jobs["s/z.stl"].report == str(tmp_path / "out" / "s" / "z.report.json")
    inputs, _ = scan.scan_inputs(str(root), str(tmp_path / "out"), ["s/*", "*.txt"])
    assert [r for r, _p, _s in inputs] == ["notes.txt", "s/z.stl"]


def test_thumbnails_written_resumed_and_refused_without_matplotlib(tmp_path):
    pytest.importorskip("matplotlib")
    import matplotlib.image

    indir = tmp_path / "in"
    indir.mkdir()
    shutil.copy(REPO / "samples" / "fish.obj", indir / "fish.obj")
    out = tmp_path / "out"
    proc = run_batch(indir, "-o", out, "--thumbnails")
    assert proc.returncode == 0, proc.stderr
    thumb = out / "fish.thumb.png"
    image = matplotlib.image.imread(str(thumb))
    assert image.shape[:2] == (batch_files.THUMB_SIZE[1], batch_files.THUMB_SIZE[0])
    assert image[..., :3].std() > 0.05                        # not blank
    assert not [p for p in out.iterdir() if p.name.startswith(".")
                and p.name not in (batch_files.LOCK_NAME, batch_files.OUTDIR_MARKER)]
    with open(out / "summary.csv", encoding="utf-8") as fh:
        assert fh.readline().strip() == ",".join(summary.SUMMARY_FIELDS)   # summary unchanged
    report = json.loads((out / "fish.report.json").read_text())
    assert report["batch"]["thumbnail"]["sha256"] == hashlib.sha256(thumb.read_bytes()).hexdigest()

    def resumed(*extra):
        p = run_batch(indir, "-o", out, "--resume", *extra)
        assert p.returncode == 0, p.stderr
        return json.loads((out / "summary.json").read_text())["inputs"][0]["resumed"]

    assert resumed("--thumbnails")
    thumb.unlink()
    assert resumed()                                          # not asked for: not missing
    assert not thumb.exists()
    assert not resumed("--thumbnails") and thumb.exists()     # asked for and missing: redone

    # matplotlib missing: refused before anything is written
    fake = tmp_path / "no_mpl" / "matplotlib"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('matplotlib hidden by the test')\n")
    out2 = tmp_path / "out2"
    env = {"PYTHONPATH": str(fake.parent) + os.pathsep + str(REPO)}
    proc = run_batch(indir, "-o", out2, "--thumbnails", env=env)
    assert proc.returncode == 1 and "--thumbnails" in proc.stderr and "matplotlib" in proc.stderr
    assert not out2.exists()
    assert run_batch(indir, "-o", out2, env=env).returncode == 0 and not (out2 / "fish.thumb.png").exists()
