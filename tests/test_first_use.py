"""What a new user meets: one test for each defect found on first use (each failed before its fix).

Only the sample fish, generated meshes and pymeshlab's own sample meshes are
used: these run in a fresh clone without ../shared.
"""
import csv
import io
import json
import os
import pathlib

import numpy as np
import pytest

from conftest import icosphere, run_cli

REPO = pathlib.Path(__file__).resolve().parents[1]
FISH = REPO / "samples" / "fish.obj"


def write_obj(path, V, F):
    with open(path, "w") as fh:
        fh.writelines(f"v {x!r} {y!r} {z!r}\n" for x, y, z in np.asarray(V, float).tolist())
        fh.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in np.asarray(F).tolist())
    return path


# --------------------------------------------------------------------------
# no output lost or mismatched


def test_a_late_failure_keeps_a_file_that_was_there(tmp_path, monkeypatch):
    """A failure after the map is made (writing the plots) leaves the old OUTPUT as it was."""
    pytest.importorskip("matplotlib")
    from meshlab_arap_sphere.apps import pipeline, render

    keep = tmp_path / "keep.ply"
    keep.write_bytes(b"an earlier result")

    def broken_plots(*_args, **_kwargs):
        raise OSError("disk full (injected)")

    monkeypatch.setattr(render, "write_plots", broken_plots)
    with pytest.raises(OSError, match="injected"):
        pipeline.map_file(str(FISH), str(keep), plots_prefix=str(tmp_path / "p"),
                          report_path=str(tmp_path / "r.json"), max_iterations=3, polish=False)
    assert keep.read_bytes() == b"an earlier result"
    assert sorted(os.listdir(tmp_path)) == ["keep.ply"]          # no report, no staging left


@pytest.mark.parametrize("flag,value", [("-o", "nodir/out.ply"), ("--report", "nodir/r.json"),
                                        ("--cleaned", "nodir/c.ply"), ("--uv", "nodir/uv.obj"),
                                        ("--plots", "nodir/p")])
def test_every_output_path_is_checked_before_any_work(tmp_path, flag, value):
    keep = tmp_path / "keep.ply"
    keep.write_bytes(b"an earlier result")
    args = ["run", FISH, "-o", keep] if flag != "-o" else ["run", FISH]
    proc = run_cli(*args, flag, tmp_path / value)
    assert proc.returncode == 1, proc.stderr
    assert proc.stderr.startswith("error: ") and "does not exist" in proc.stderr
    assert "nodir" in proc.stderr and len(proc.stderr.splitlines()) == 1
    assert keep.read_bytes() == b"an earlier result"


def test_cleaning_that_changes_the_vertices_is_said_without_verbose(tmp_path):
    V, F = icosphere(2)
    path = write_obj(tmp_path / "extra.obj", np.vstack([V, [[5.0, 5.0, 5.0]]]), F)  # unused vertex
    report = tmp_path / "r.json"
    proc = run_cli("run", path, "-o", tmp_path / "s.ply", "--report", report)
    assert proc.returncode == 0, proc.stderr
    warning = [line for line in proc.stderr.splitlines() if line.startswith("warning: ")]
    assert len(warning) == 1 and "163 -> 162 vertices" in warning[0] and "--cleaned" in warning[0]
    assert any("163 -> 162 vertices" in w for w in json.loads(report.read_text())["warnings"])
    # with --cleaned the user has the mesh OUTPUT matches: nothing to say
    proc = run_cli("run", path, "-o", tmp_path / "s.ply", "--cleaned", tmp_path / "c.ply")
    assert proc.returncode == 0 and "warning" not in proc.stderr


# --------------------------------------------------------------------------
# batch


def test_batch_script_maps_real_meshes_with_metrics(tmp_path):
    """--script with a bare preset name maps the fish; the summary row has its measures."""
    indir = tmp_path / "in"
    indir.mkdir()
    (indir / "fish.obj").write_bytes(FISH.read_bytes())
    proc = run_cli("batch", indir, "-o", tmp_path / "out", "--script", "sphere_full_chain.mlx")
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader(io.StringIO((tmp_path / "out" / "summary.csv").read_text())))
    assert [r["status"] for r in rows] == ["ok"]
    assert float(rows[0]["D_rigidity"]) < 0.6 and int(rows[0]["vertices"]) == 945
    assert int(rows[0]["flips"]) == 0
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["complete"] is True


def test_bare_preset_names_are_taken_everywhere(tmp_path):
    from meshlab_arap_sphere.meshlab.scriptfile import parse_filter_script

    assert [s.name for s in parse_filter_script("clean_only.mlx")][-1] == \
        "meshing_clean_for_spherical_parametrization"
    proc = run_cli("script", "clean_only.mlx", FISH, "-o", tmp_path / "c.ply")
    assert proc.returncode == 0, proc.stderr


def test_outdir_inside_indir_is_refused_and_outdirs_are_never_scanned(tmp_path):
    indir = tmp_path / "in"
    indir.mkdir()
    (indir / "fish.obj").write_bytes(FISH.read_bytes())
    proc = run_cli("batch", indir, "-o", indir / "sub")
    assert proc.returncode == 1 and "inside INDIR" in proc.stderr
    assert not (indir / "sub").exists()
    # an OUTDIR moved (or written by hand) into a scanned tree is skipped by its marker
    from meshlab_arap_sphere.apps.batch import files, scan

    old = indir / "old_outputs"
    old.mkdir()
    files.mark_outdir(str(old))
    (old / "fish.sphere.ply").write_bytes(b"ply")
    inputs, skipped = scan.scan_inputs(str(indir), str(tmp_path / "out"))
    assert [rel for rel, _, _ in inputs] == ["fish.obj"]
    assert skipped == [{"path": "old_outputs", "reason": "an arap-sphere batch OUTDIR (not scanned)"}]
    proc = run_cli("batch", old, "-o", tmp_path / "again")            # nor mapped as INDIR
    assert proc.returncode == 1 and "OUTDIR of an earlier batch" in proc.stderr


def test_progress_shows_one_time_left(capsys):
    pytest.importorskip("tqdm")
    from meshlab_arap_sphere.apps.batch.progress import Progress

    progress = Progress(total=4, total_bytes=400, enabled=True)
    progress.update("ok", 100)
    line = progress.bar.format_meter(**progress.bar.format_dict)
    progress.close()
    assert line.count("left") == 1 and "<" not in line, line


# --------------------------------------------------------------------------
# render


def test_render_refuses_a_sphere_that_is_not_on_a_sphere(tmp_path):
    pytest.importorskip("matplotlib")
    proc = run_cli("render", FISH, FISH, "-o", tmp_path / "x.png")
    assert proc.returncode == 1 and "not on a sphere" in proc.stderr
    assert not (tmp_path / "x.png").exists()


@pytest.fixture(scope="module")
def fish_map():
    from meshlab_arap_sphere import parametrize
    from meshlab_arap_sphere.mesh.io import load_mesh

    V, F = load_mesh(str(FISH))
    return V, parametrize(V, F, polish=False, max_iterations=30)


@pytest.mark.parametrize("size", [(400, 200), (1600, 800), (300, 300)])
def test_render_frames_wide_models_inside_the_picture(fish_map, tmp_path, size):
    """Nothing drawn touches the border; title, labels and colour-bar numbers do not overlap."""
    pytest.importorskip("matplotlib")
    import matplotlib.image

    from meshlab_arap_sphere.apps.render import panel_figure, render_map
    from meshlab_arap_sphere.core.metrics import per_face_rigidity

    V, sphere = fish_map
    for view in ((-30.0, 20.0), (90.0, 0.0), (0.0, 89.0)):      # the fish is wide seen from the side
        path = tmp_path / "fish.png"
        render_map(str(path), V, sphere.F, sphere.U, size=size, name="fish.obj", view=view)
        img = matplotlib.image.imread(str(path))[..., :3]
        border = np.concatenate([img[:2].reshape(-1, 3), img[-2:].reshape(-1, 3),
                                 img[:, :2].reshape(-1, 3), img[:, -2:].reshape(-1, 3)])
        assert border.min() > 0.97, f"something drawn at the picture's edge ({size}, view {view})"
    rigidity = per_face_rigidity(V, sphere.F, sphere.U)
    fig, canvas = panel_figure(
        [{"V": V, "F": sphere.F, "values": rigidity, "label": "model"},
         {"V": sphere.U, "F": sphere.F, "values": rigidity, "label": "sphere"}],
        size=size, title="fish.obj   D_rigidity 0.4325", colorbar={"vmin": 0, "vmax": 1.5,
                                                                   "label": "rigidity"})
    canvas.draw()
    renderer = canvas.get_renderer()
    picture = fig.bbox
    title = fig._suptitle.get_window_extent(renderer)
    texts = [title] + [ax.title.get_window_extent(renderer) for ax in fig.axes if ax.get_title()]
    ticks = [t.get_window_extent(renderer) for t in fig.axes[-1].get_yticklabels() if t.get_text()]
    for box in texts + ticks:
        assert picture.x0 <= box.x0 and box.x1 <= picture.x1 and picture.y0 <= box.y0 \
            and box.y1 <= picture.y1, f"text leaves the picture at {size}"
    for label in texts[1:]:
        assert not title.overlaps(label), f"the title overlaps a panel label at {size}"


def test_energy_plot_counts_iterations_like_the_log():
    from meshlab_arap_sphere.apps.render import energy_title

    # the history holds the start and one energy per iteration
    assert energy_title([5.0, 4.0, 3.5, 3.4]) == "energy per iteration (3 iterations)"


# --------------------------------------------------------------------------
# the command line


@pytest.mark.parametrize("argv,hint", [
    (["run", "in.obj", "-o", "out.ply", "--tolerance", "-1"], "arap-sphere run"),
    (["run"], "arap-sphere run"),
    (["batch", "in"], "arap-sphere batch"),
    (["frobnicate"], "arap-sphere"),
])
def test_usage_errors_are_one_line(argv, hint):
    proc = run_cli(*argv)
    assert proc.returncode == 2
    assert proc.stderr.startswith("error: ") and len(proc.stderr.splitlines()) == 1, proc.stderr
    assert proc.stderr.rstrip().endswith(f"try '{hint} --help'")


def test_first_run_says_the_kernels_are_compiling(tmp_path, monkeypatch, capsys):
    from meshlab_arap_sphere.cli.common import prepare_kernels
    from meshlab_arap_sphere.core import jit, kernels, warmup

    if not kernels.HAVE_NUMBA:
        pytest.skip("without numba there is nothing to compile")
    marker = tmp_path / "__pycache__" / "kernels.warm-test"
    marker.parent.mkdir()
    monkeypatch.setattr(warmup, "_marker", lambda: marker)
    monkeypatch.setattr(jit, "_prepared", False)
    # the warm-up runs, but from the cache that is there: clearing the installed kernels' cache
    # made every later test that maps with them wait for a recompilation (70-100 s a suite)
    monkeypatch.setattr(warmup, "_clear_cache_files", lambda folder=None: None)
    prepare_kernels(now=True)
    assert "compiling the numba kernels" in capsys.readouterr().err
    assert marker.exists()
    prepare_kernels(now=True)
    assert capsys.readouterr().err == ""


def test_a_new_install_clears_the_old_compiled_code(tmp_path):
    """numba does not notice when only a called module changed: the warm-up starts clean."""
    from meshlab_arap_sphere.core import kernels, warmup

    if not kernels.HAVE_NUMBA:
        pytest.skip("without numba there is no compiled code")
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    stale = [cache / "placement._place_kernel-1.py311.nbi", cache / "orient.orient_filtered-9.py311.1.nbc"]
    other = cache / "somethingelse.cpython-311.pyc"
    for path in stale + [other]:
        path.write_bytes(b"old")
    warmup._clear_cache_files(cache)
    assert not any(path.exists() for path in stale) and other.exists()


# --------------------------------------------------------------------------
# messages


def test_one_hole_is_one_hole():
    from meshlab_arap_sphere.core.validation import check_mesh
    from meshlab_arap_sphere.errors import OpenBoundaryError

    V, F = icosphere(1)
    with pytest.raises(OpenBoundaryError, match=r"3 boundary edges in 1 hole \("):
        check_mesh(V, F[1:])


def test_a_refused_hole_says_why_the_small_ones_were_not_filled():
    from meshlab_arap_sphere.errors import OpenBoundaryError
    from meshlab_arap_sphere.mesh.cleaning import clean_mesh

    V, F = icosphere(3)
    cap = V[F].mean(axis=1)[:, 2] < 0.3                       # a missing cap: too large
    F_open = F[cap]
    F_open = F_open[~np.isin(F_open, [7, 300, 500]).any(axis=1)]    # and two small holes
    with pytest.raises(OpenBoundaryError) as info:
        clean_mesh(V, F_open)
    message = str(info.value)
    assert "too large to fill" in message and "--max-hole-edges" in message
    assert "--max-hole-size" in message
    assert "nothing was filled: the other 2 holes are within the limits" in message


def test_large_triangles_warn_only_when_they_distort():
    import warnings

    import pymeshlab

    from meshlab_arap_sphere import parametrize
    from meshlab_arap_sphere.mesh.io import load_mesh

    cube = os.path.join(os.path.dirname(pymeshlab.__file__), "tests", "sample_meshes", "cube.obj")
    V, F = load_mesh(cube)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sphere = parametrize(V, F)
    assert sphere.metrics["D_rigidity"] < 1e-3 and not caught      # the cube maps undistorted
    # (any box is: its corners lie on a sphere)  A long icosahedron's big triangles
    # cannot lie flat on the sphere, and they do distort
    V, F = icosphere(0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sphere = parametrize(V * np.array([6.0, 1.0, 1.0]), F)
    assert sphere.metrics["D_rigidity"] > 0.5
    assert len(caught) == 1 and "rigidity distortion" in str(caught[0].message)
