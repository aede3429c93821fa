"""The ``arap-sphere`` command line contract (exit codes, messages, path checks).

Most tests run the CLI in a subprocess (``sys.executable -m meshlab_arap_sphere``)
so no console script has to be on PATH. Three groups:

* contract tests that never reach the pipeline (path checks, usage errors);
* in-process tests of the exception -> exit code mapping, with a stand-in
  ``meshlab_arap_sphere.apps.pipeline`` module, so they do not depend on the real one;
* end-to-end tests through the real ``map_file``.
"""
import json
import pathlib
import subprocess
import sys
import types

import numpy as np
import pytest

from conftest import run_cli
from meshlab_arap_sphere import __version__, cli
from meshlab_arap_sphere.errors import CertificationError, GenusError
from meshlab_arap_sphere.options import CleaningOptions

REPO = pathlib.Path(__file__).resolve().parents[1]
FISH = REPO / "samples" / "fish.obj"


def assert_one_error_line(proc, *fragments):
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, f"expected exactly one stderr line, got:\n{proc.stderr}"
    assert lines[0].startswith("error: "), lines[0]
    assert "Traceback" not in proc.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    assert proc.stdout == ""


def write_torus_obj(path, n_major=16, n_minor=8, R=1.0, r=0.35):
    """Closed, manifold, consistently oriented genus-1 torus (V - E + F = 0)."""
    i, j = np.meshgrid(np.arange(n_major), np.arange(n_minor), indexing="ij")
    u = 2 * np.pi * i.ravel() / n_major
    v = 2 * np.pi * j.ravel() / n_minor
    V = np.c_[(R + r * np.cos(v)) * np.cos(u), (R + r * np.cos(v)) * np.sin(u), r * np.sin(v)]
    a = (i * n_minor + j).ravel()
    b = (((i + 1) % n_major) * n_minor + j).ravel()
    c = (((i + 1) % n_major) * n_minor + (j + 1) % n_minor).ravel()
    d = (i * n_minor + (j + 1) % n_minor).ravel()
    F = np.vstack([np.c_[a, b, c], np.c_[a, c, d]])
    with open(path, "w") as fh:
        fh.writelines(f"v {x:.9g} {y:.9g} {z:.9g}\n" for x, y, z in V)
        fh.writelines(f"f {p + 1} {q + 1} {s + 1}\n" for p, q, s in F)
    assert len(V) - 3 * len(F) // 2 + len(F) == 0  # Euler characteristic of a torus
    return path


# ---------------------------------------------------------------- contract only

def test_console_command_runs_exit_handlers_and_keeps_the_exit_code(tmp_path):
    """The command ends with os._exit (Python's finalisation costs 0.3-0.4 s): exit handlers
    still run, the streams are flushed, and the exit code is main's."""
    marker = tmp_path / "exit-handler-ran"
    code = "\n".join([
        "import atexit, pathlib, sys",
        f"atexit.register(pathlib.Path({str(marker)!r}).touch)",
        "from meshlab_arap_sphere.cli import console_main",
        f"sys.argv = ['arap-sphere', 'run', {str(tmp_path / 'missing.obj')!r}, '-o', "
        f"{str(tmp_path / 'out.ply')!r}]",
        "console_main()"])
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    assert proc.stderr.startswith("error: ") and proc.stderr.count("\n") == 1
    assert marker.exists()


def test_help_exits_0():
    proc = run_cli("--help")
    assert proc.returncode == 0, proc.stderr
    assert "run" in proc.stdout
    proc = run_cli("run", "--help")
    assert proc.returncode == 0, proc.stderr
    for option in ("--output", "--init", "--report", "--cleaned", "--unit-sphere",
                   "--max-iterations", "--tolerance", "--verbose"):
        assert option in proc.stdout


def test_version_exits_0():
    proc = run_cli("--version")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"arap-sphere {__version__}"


def test_help_imports_no_heavy_modules():
    code = ("import sys\n"
            "from meshlab_arap_sphere import cli\n"
            "try:\n    cli.main(['--help'])\nexcept SystemExit:\n    pass\n"
            "heavy = sorted(m for m in ('numpy', 'scipy', 'pymeshlab') if m in sys.modules)\n"
            "print('HEAVY=' + ','.join(heavy))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=REPO, timeout=120)
    assert proc.returncode == 0, proc.stderr
    heavy = proc.stdout.splitlines()[-1].removeprefix("HEAVY=")
    assert heavy == "", (f"`arap-sphere --help` imports {heavy}; keep those imports inside "
                         "functions (or behind a PEP 562 __getattr__ in __init__.py)")


@pytest.mark.parametrize("argv", [
    [],                                           # no subcommand
    ["run"],                                      # no INPUT
    ["run", "in.obj"],                            # no -o
    ["run", "in.obj", "-o", "out.ply", "--init", "bogus"],
    ["run", "in.obj", "-o", "out.ply", "--max-iterations", "0"],
    ["run", "in.obj", "-o", "out.ply", "--max-iterations", "ten"],
    ["run", "in.obj", "-o", "out.ply", "--tolerance", "-1"],
    ["run", "in.obj", "-o", "out.ply", "--no-such-option"],
    ["run", "in.obj", "-o", "out.ply", "--init", "deep"],
])
def test_usage_error_exits_2(argv, tmp_path):
    proc = run_cli(*argv, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith("error: ") and "--help'" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "out.ply").exists()


def test_missing_input_exits_1(tmp_path):
    out = tmp_path / "out.ply"
    missing = tmp_path / "nope.obj"
    proc = run_cli("run", missing, "-o", out)
    assert proc.returncode == 1
    assert_one_error_line(proc, f"input file not found: {missing}")
    assert not out.exists()


def test_directory_input_exits_1(tmp_path):
    out = tmp_path / "out.ply"
    proc = run_cli("run", tmp_path, "-o", out)
    assert proc.returncode == 1
    assert_one_error_line(proc, "not a file")
    assert not out.exists()


def test_output_equal_to_input_is_refused(tmp_path):
    mesh = tmp_path / "fish.obj"
    mesh.write_bytes(FISH.read_bytes())
    before = mesh.read_bytes()
    for output in (mesh, tmp_path / "." / "fish.obj"):
        proc = run_cli("run", mesh, "-o", output)
        assert proc.returncode == 1
        assert_one_error_line(proc, "input")
        assert mesh.read_bytes() == before


def test_output_symlink_to_input_is_refused(tmp_path):
    mesh = tmp_path / "fish.obj"
    mesh.write_bytes(FISH.read_bytes())
    link = tmp_path / "link.obj"
    link.symlink_to(mesh)
    proc = run_cli("run", mesh, "-o", link)
    assert proc.returncode == 1
    assert_one_error_line(proc, "input")
    assert mesh.read_bytes() == FISH.read_bytes()


def test_cleaned_equal_to_input_is_refused(tmp_path):
    mesh = tmp_path / "fish.obj"
    mesh.write_bytes(FISH.read_bytes())
    proc = run_cli("run", mesh, "-o", tmp_path / "out.ply", "--cleaned", mesh)
    assert proc.returncode == 1
    assert_one_error_line(proc, "input")
    assert mesh.read_bytes() == FISH.read_bytes()
    assert not (tmp_path / "out.ply").exists()


@pytest.mark.parametrize("name", ["out.xyz", "out.glb", "out", "out.json"])
def test_unsupported_output_extension_is_refused(name, tmp_path):
    proc = run_cli("run", FISH, "-o", tmp_path / name)
    assert proc.returncode == 1
    assert_one_error_line(proc, "unsupported extension")
    assert not (tmp_path / name).exists()


def test_missing_output_directory_is_refused(tmp_path):
    out = tmp_path / "no" / "such" / "dir" / "out.ply"
    proc = run_cli("run", FISH, "-o", out)
    assert proc.returncode == 1
    assert_one_error_line(proc, "directory does not exist")
    assert not out.parent.exists()


# ------------------------------------- exit-code mapping, with a stand-in pipeline

FAKE_REPORT = {
    "certificate": {"certified": True, "flipped": 0},
    "metrics": {"D_rigidity": 0.1234, "D_angle": 2.011, "D_area": 2.1},
    "radius": 0.53291,
    "iterations": 17,
    "timings": {"total": 1.83},
    "vertices": 945,
}


@pytest.fixture
def fake_pipeline(monkeypatch):
    """Install a stand-in ``meshlab_arap_sphere.apps.pipeline``; returns its call log."""
    module = types.ModuleType("meshlab_arap_sphere.apps.pipeline")
    module.calls = []
    module.behaviour = lambda: dict(FAKE_REPORT)

    def map_file(input_path, output_path, **kwargs):
        module.calls.append((input_path, output_path, kwargs))
        kwargs["log"]("stand-in progress line")
        return module.behaviour()

    module.map_file = map_file
    monkeypatch.setitem(sys.modules, "meshlab_arap_sphere.apps.pipeline", module)
    # the stand-in maps nothing: no kernels to compile first
    monkeypatch.setattr("meshlab_arap_sphere.cli.run.prepare_kernels", lambda: None)
    return module


def test_run_calls_map_file_with_the_contract(fake_pipeline, tmp_path, capsys):
    out = tmp_path / "fish.sphere.ply"
    code = cli.main(["run", str(FISH), "-o", str(out), "--init", "tutte",
                     "--report", str(tmp_path / "r.json"), "--cleaned", str(tmp_path / "c.ply"),
                     "--unit-sphere", "--max-iterations", "50", "--tolerance", "1e-6"])
    assert code == 0
    (input_path, output_path, kwargs), = fake_pipeline.calls
    assert (input_path, output_path) == (str(FISH), str(out))
    log = kwargs.pop("log")
    assert callable(log)
    assert kwargs.pop("cleaning") == CleaningOptions()
    assert kwargs == {"init": "tutte", "report_path": str(tmp_path / "r.json"),
                      "cleaned_path": str(tmp_path / "c.ply"), "unit_sphere": True,
                      "max_iterations": 50, "tolerance": 1e-6,
                      "uv_path": None, "texture": None, "plots_prefix": None}
    captured = capsys.readouterr()
    assert captured.err == ""  # no -v: the log callable is silent
    assert captured.out == ("fish.obj: 945 vertices, radius 0.5329, D_rigidity 0.1234, "
                            "D_angle 2.01, D_area 2.10, 0 flips, certified, 1.8 s\n")


def test_run_defaults(fake_pipeline, tmp_path, capsys):
    assert cli.main(["run", str(FISH), "-o", str(tmp_path / "o.obj"), "-v"]) == 0
    (_, _, kwargs), = fake_pipeline.calls
    kwargs.pop("log")
    # no mapping option given: map_file's own defaults (MappingOptions) apply
    assert kwargs.pop("cleaning") == CleaningOptions()
    assert kwargs == {"report_path": None, "cleaned_path": None, "uv_path": None,
                      "texture": None, "plots_prefix": None}
    captured = capsys.readouterr()
    assert "stand-in progress line" in captured.err  # -v: progress on stderr
    assert len(captured.out.splitlines()) == 1


def _raise(exc):
    def behaviour():
        raise exc
    return behaviour


@pytest.mark.parametrize("exc, code, message", [
    (GenusError("genus 1 (Euler characteristic 0): only genus-0 meshes"), 1,
     "error: genus 1 (Euler characteristic 0): only genus-0 meshes"),
    (CertificationError("3 flipped faces\nafter repair"), 3,
     "error: 3 flipped faces after repair"),
    (ZeroDivisionError("division by zero"), 4,
     "error: internal error: ZeroDivisionError: division by zero (run with -v for a traceback)"),
    (KeyboardInterrupt(), 130, "error: interrupted"),
])
def test_exception_to_exit_code(fake_pipeline, tmp_path, capsys, exc, code, message):
    fake_pipeline.behaviour = _raise(exc)
    assert cli.main(["run", str(FISH), "-o", str(tmp_path / "o.ply")]) == code
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == message + "\n"


def test_internal_error_traceback_only_with_verbose(fake_pipeline, tmp_path, capsys):
    fake_pipeline.behaviour = _raise(RuntimeError("boom"))
    assert cli.main(["run", str(FISH), "-o", str(tmp_path / "o.ply"), "-v"]) == 4
    err = capsys.readouterr().err
    assert "Traceback" in err and "RuntimeError: boom" in err
    assert err.splitlines()[-1].startswith("error: internal error: RuntimeError: boom")


def test_uncertified_report_is_not_success(fake_pipeline, tmp_path, capsys):
    fake_pipeline.behaviour = lambda: dict(FAKE_REPORT, certificate={"certified": False})
    assert cli.main(["run", str(FISH), "-o", str(tmp_path / "o.ply")]) == 3
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.startswith("error: ") and len(captured.err.splitlines()) == 1


# ------------------------------------------------ end to end, real pipeline

def test_sample_fish_maps_and_is_certified(tmp_path):
    out = tmp_path / "fish.sphere.ply"
    report_path = tmp_path / "fish.report.json"
    proc = run_cli("run", FISH, "-o", out, "--report", report_path)
    assert proc.returncode == 0, proc.stderr
    assert out.is_file() and out.stat().st_size > 0
    report = json.loads(report_path.read_text())
    assert report["certificate"]["certified"] is True
    lines = proc.stdout.splitlines()
    assert len(lines) == 1 and lines[0].startswith("fish.obj: ") and "certified" in lines[0]


def test_torus_is_rejected(tmp_path):
    torus = write_torus_obj(tmp_path / "torus.obj")
    out = tmp_path / "torus.sphere.ply"
    proc = run_cli("run", torus, "-o", out, "--report", tmp_path / "torus.json")
    assert proc.returncode == 1, proc.stderr
    assert_one_error_line(proc)
    assert not out.exists()


def test_start_reaches_the_report(tmp_path):
    """'auto' (for the small fish the Tutte map, mapped without numba), the progressive start
    and a global one on request: the report says which was used."""
    from meshlab_arap_sphere.core.start import auto_start

    sample = REPO / "samples" / "fish.obj"
    report = tmp_path / "r.json"
    proc = run_cli("run", sample, "-o", tmp_path / "o.ply", "--report", report)
    assert proc.returncode == 0, proc.stderr
    facts = json.loads(report.read_text())
    assert facts["init"]["requested"] == "auto"
    assert facts["init"]["used"] == auto_start(facts["input"]["faces"]) == "tutte"
    proc = run_cli("run", sample, "-o", tmp_path / "o.ply", "--init", "progressive", "--report", report)
    assert proc.returncode == 0, proc.stderr
    init = json.loads(report.read_text())["init"]
    assert init["used"] == "progressive" and init["requested"] == "progressive"
    assert init["levels"] > 5 and all(level["seconds"] >= 0 for level in init["optimised"])
    proc = run_cli("run", sample, "-o", tmp_path / "o.ply", "--init", "tutte", "--report", report)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(report.read_text())["init"]["used"] == "tutte"

