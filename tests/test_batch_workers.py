"""Warm batch workers: reuse, isolation of crashes and hangs, the default per-mesh limit.

The jobs are planned as the batch plans them (:mod:`...batch.scan`,
``runner._specs``) and run in this process on the local pool or a local dask
cluster, so the tests can see which worker process mapped each input.  The
inputs are copies of the sample fish (mapped with numpy, about 0.5 s each).
"""
import importlib.util
import json
import os
import pathlib
import shutil
import subprocess
import sys

import pytest

from meshlab_arap_sphere.apps.batch import executors, limits, runner, scan, warm, worker

REPO = pathlib.Path(__file__).resolve().parents[1]
FISH = REPO / "samples" / "fish.obj"
HAS_DASK = importlib.util.find_spec("distributed") is not None


@pytest.fixture(autouse=True)
def worker_env(monkeypatch):
    """Workers import this checkout; no test hook leaks in from the environment."""
    monkeypatch.setenv("PYTHONPATH", str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    monkeypatch.delenv(worker.CRASH_HOOK_ENV, raising=False)
    monkeypatch.delenv(worker.HANG_HOOK_ENV, raising=False)
    yield
    warm.kill_live_workers()


def fish_specs(tmp_path, names, **settings):
    """The batch's job specs for copies of the fish named ``names`` (run in name order)."""
    indir, outdir = tmp_path / "in", tmp_path / "out"
    indir.mkdir()
    outdir.mkdir()
    for name in names:
        shutil.copyfile(FISH, indir / name)
    inputs, _ = scan.scan_inputs(str(indir), str(outdir))
    jobs = scan.plan_jobs(inputs, str(outdir))
    for job in jobs:
        scan.check_job_paths(job, str(outdir))
    batch = runner.BatchSettings(indir=str(indir), outdir=str(outdir), **settings)
    return runner._specs(batch, jobs, {}, {}, None, None)


def run_local(specs, jobs=1):
    results = {}
    executors.run_local(specs, jobs, lambda spec, result: results.__setitem__(spec["rel"], result),
                        lambda: None)
    return results


def test_one_worker_maps_many_meshes(tmp_path):
    results = run_local(fish_specs(tmp_path, ["a.obj", "b.obj", "c.obj"]))
    assert [r["status"] for r in results.values()] == ["ok"] * 3, results
    pids = {r["worker_pid"] for r in results.values()}
    assert len(pids) == 1 and os.getpid() not in pids
    assert not warm._LIVE                                  # stopped when the batch ended
    for rel in results:
        assert (tmp_path / "out" / rel.replace(".obj", ".sphere.ply")).exists()


def test_a_crash_kills_only_its_worker(tmp_path, monkeypatch):
    monkeypatch.setenv(worker.CRASH_HOOK_ENV, "b_crash")
    results = run_local(fish_specs(tmp_path, ["a.obj", "b_crash.obj", "c.obj", "d.obj"]))
    assert results["b_crash.obj"]["status"] == "failed"
    assert "SIGKILL" in results["b_crash.obj"]["reason"]
    assert not list((tmp_path / "out").glob("b_crash*"))
    assert [results[r]["status"] for r in ("a.obj", "c.obj", "d.obj")] == ["ok"] * 3
    # the input before the crash and the crash share a worker; a fresh one maps the rest
    assert results["a.obj"]["worker_pid"] == results["b_crash.obj"]["worker_pid"]
    assert results["c.obj"]["worker_pid"] == results["d.obj"]["worker_pid"]
    assert results["c.obj"]["worker_pid"] != results["a.obj"]["worker_pid"]


def test_a_rejected_input_retires_its_worker(tmp_path):
    specs = fish_specs(tmp_path, ["a.obj", "b_empty.obj", "c.obj"])
    (tmp_path / "in" / "b_empty.obj").write_text("")
    results = run_local(specs)
    assert results["b_empty.obj"]["status"] == "rejected" and "empty" in results["b_empty.obj"]["reason"]
    assert results["a.obj"]["worker_pid"] == results["b_empty.obj"]["worker_pid"]
    assert results["c.obj"]["status"] == "ok"
    assert results["c.obj"]["worker_pid"] != results["a.obj"]["worker_pid"]


def test_a_hanging_input_fails_at_the_default_limit_and_the_batch_goes_on(tmp_path, monkeypatch):
    monkeypatch.setattr(limits, "DEFAULT_TIMEOUT_BASE_S", 2.0)
    monkeypatch.setattr(limits, "DEFAULT_TIMEOUT_PER_MB_S", 0.0)
    monkeypatch.setenv(worker.HANG_HOOK_ENV, "a_hang")
    specs = fish_specs(tmp_path, ["a_hang.obj", "b.obj"])
    assert [s["timeout"] for s in specs] == [2.0, 2.0]
    results = run_local(specs)
    hung = results["a_hang.obj"]
    assert hung["status"] == "failed" and hung["reason"].startswith("timeout: killed after 2 s")
    assert "default limit" in hung["reason"] and "--timeout" in hung["reason"]
    assert 2.0 <= hung["seconds"] < 10
    assert results["b.obj"]["status"] == "ok"
    assert results["b.obj"]["worker_pid"] != hung["worker_pid"]
    assert not list((tmp_path / "out").glob("a_hang*"))


def test_default_limit_rule_and_override(tmp_path):
    assert limits.default_timeout(0) == limits.DEFAULT_TIMEOUT_BASE_S
    assert limits.default_timeout(1.5e6) == pytest.approx(
        limits.DEFAULT_TIMEOUT_BASE_S + 1.5 * limits.DEFAULT_TIMEOUT_PER_MB_S)
    # generous: the slowest valid shared mesh per MB (the 22k-vertex sword: 28 s, 1.49 MB)
    assert limits.default_timeout(1_493_473) > 5 * 28
    size = FISH.stat().st_size
    (spec,) = fish_specs(tmp_path, ["a.obj"])
    assert spec["timeout"] == limits.default_timeout(size) and "per MB" in spec["timeout_rule"]
    shutil.rmtree(tmp_path / "in")
    shutil.rmtree(tmp_path / "out")
    (spec,) = fish_specs(tmp_path, ["a.obj"], timeout=7.5)
    assert spec["timeout"] == 7.5 and spec["timeout_rule"] is None
    help_text = subprocess.run([sys.executable, "-m", "meshlab_arap_sphere", "batch", "--help"],
                               capture_output=True, text=True, check=True, cwd=REPO).stdout
    assert " ".join(limits.default_rule().split()) in " ".join(help_text.split())


def test_a_new_key_gets_a_new_worker(tmp_path):
    specs = fish_specs(tmp_path, ["a.obj", "b.obj"])
    specs[1]["threads"] = specs[0]["threads"] + 1              # started with other thread counts
    results = run_local(specs)
    assert results["a.obj"]["worker_pid"] != results["b.obj"]["worker_pid"]
    assert {r["status"] for r in results.values()} == {"ok"}


@pytest.mark.skipif(not HAS_DASK, reason="dask.distributed not installed (pip install '.[dask]')")
def test_dask_workers_are_warm_too(tmp_path):
    results = {}
    executors.run_dask(fish_specs(tmp_path, ["a.obj", "b.obj", "c.obj"], dask_local=1), None, 1,
                       lambda spec, result: results.__setitem__(spec["rel"], result),
                       lambda: None, lambda _message: None)
    assert [r["status"] for r in results.values()] == ["ok"] * 3, results
    assert len({r["worker_pid"] for r in results.values()}) == 1
    assert not warm._LIVE


def test_hang_through_the_command_line_then_resume(tmp_path):
    indir, out = tmp_path / "in", tmp_path / "out"
    indir.mkdir()
    for name in ("a_hang.obj", "b.obj"):
        shutil.copyfile(FISH, indir / name)

    def batch(*extra, env=()):
        return subprocess.run([sys.executable, "-m", "meshlab_arap_sphere", "batch", str(indir), "-o",
                               str(out), *extra], capture_output=True, text=True, timeout=300,
                              cwd=tmp_path, env=dict(os.environ, **dict(env)))

    res = batch("--timeout", "2", env={worker.HANG_HOOK_ENV: "a_hang"})
    assert res.returncode == 5 and res.stderr.strip().splitlines()[-1] == "error: 1 of 2 inputs failed"
    rows = {r["path"]: r for r in json.loads((out / "summary.json").read_text())["inputs"]}
    assert rows["a_hang.obj"]["status"] == "failed"
    assert rows["a_hang.obj"]["reason"] == "timeout: killed after 2 s"      # --timeout: no rule named
    assert rows["b.obj"]["status"] == "ok"
    res = batch("--resume")                                                    # the hang is gone
    assert res.returncode == 0, res.stderr
    rows = {r["path"]: r for r in json.loads((out / "summary.json").read_text())["inputs"]}
    assert rows["a_hang.obj"]["status"] == "ok" and not rows["a_hang.obj"]["resumed"]
    assert rows["b.obj"]["resumed"]
