"""Headless pictures (issue 6): PNG size, not blank, decimation, plots, CLI."""
import numpy as np
import pytest

from conftest import shared_mesh

pytest.importorskip("matplotlib")
mpl_image = pytest.importorskip("matplotlib.image")

from meshlab_arap_sphere.cli import main  # noqa: E402
from meshlab_arap_sphere.apps.render import decimate_for_display, render_map, write_plots  # noqa: E402


@pytest.fixture(scope="module")
def spot_map(tmp_path_factory):
    from meshlab_arap_sphere import parametrize
    from meshlab_arap_sphere.mesh.io import load_mesh, save_mesh

    V, F = load_mesh(str(shared_mesh("spot.obj")))
    sphere = parametrize(V, F)
    d = tmp_path_factory.mktemp("spot")
    save_mesh(str(d / "spot.sphere.ply"), sphere.U, sphere.F)
    return V, sphere.F, sphere.U, sphere.history["energy"], d


def _assert_not_blank(path, size):
    img = mpl_image.imread(str(path))[..., :3]
    assert img.shape[:2] == (size[1], size[0])
    assert img.std() > 0.1                                   # not a flat image
    colours = np.unique((img * 255).round().astype(np.uint8).reshape(-1, 3), axis=0)
    assert len(colours) > 50                                 # shaded, colour-mapped faces
    # both halves have drawn content (model left, sphere right)
    w = size[0]
    for part in (img[:, : w // 2], img[:, w // 2:]):
        assert (part.min(axis=2) < 0.9).mean() > 0.05


def test_render_map_size_and_content(spot_map, tmp_path):
    V, F, U, _, _ = spot_map
    out = render_map(str(tmp_path / "spot.png"), V, F, U, size=(640, 320), name="spot")
    _assert_not_blank(tmp_path / "spot.png", (640, 320))
    assert set(out["metrics"]) >= {"D_rigidity", "D_angle", "D_area"}


def test_render_decimates_large_meshes(spot_map, tmp_path):
    V, F, U, _, _ = spot_map
    values = np.arange(len(F), dtype=float)
    V2, F2, v2 = decimate_for_display(V, F, values, max_faces=1000)
    assert len(F2) <= 1100 and len(v2) == len(F2)
    assert set(np.unique(v2)) <= set(values)
    render_map(str(tmp_path / "d.png"), V, F, U, size=(400, 200), max_faces=1500)
    _assert_not_blank(tmp_path / "d.png", (400, 200))


def test_write_plots(spot_map, tmp_path):
    V, F, U, energy, _ = spot_map
    paths = write_plots(str(tmp_path / "spot"), V, F, U, energy, size=(500, 300))
    assert [p.rsplit(".", 2)[-2] for p in paths] == ["energy", "distortion"]
    for p in paths:
        img = mpl_image.imread(p)[..., :3]
        assert img.shape[:2] == (300, 500) and img.std() > 0.05


def test_cli_render(spot_map, tmp_path, capsys):
    *_, d = spot_map
    out = tmp_path / "fig.png"
    code = main(["render", str(shared_mesh("spot.obj")), str(d / "spot.sphere.ply"),
                 "-o", str(out), "--size", "500x250"])
    assert code == 0
    assert "D_rigidity" in capsys.readouterr().out
    _assert_not_blank(out, (500, 250))


def test_cli_render_errors(spot_map, tmp_path, capsys):
    *_, d = spot_map
    assert main(["render", str(shared_mesh("fish_low_resolution.obj")), str(d / "spot.sphere.ply"),
                 "-o", str(tmp_path / "x.png")]) == 1
    assert "vertices" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["render", "a.obj", "b.ply", "-o", "x.png", "--size", "big"])
    assert exc.value.code == 2
    assert main(["render", str(shared_mesh("spot.obj")), str(d / "spot.sphere.ply"),
                 "-o", str(tmp_path / "x.jpg")]) == 1


@pytest.mark.slow
def test_render_igea_from_a_decimated_copy(tmp_path):
    """The 134k igea renders (from a decimated copy) to a non-blank PNG of the
    requested size; its speed is measured by scripts/benchmark_remesh.py."""
    from meshlab_arap_sphere.core.initial import initial_map
    from meshlab_arap_sphere.mesh.io import load_mesh

    V, F = load_mesh(str(shared_mesh("igea.ply")))
    U, _ = initial_map(V, F, "tutte")        # any bijective map will do for drawing
    render_map(str(tmp_path / "igea.png"), V, F, U, size=(1600, 800))
    _assert_not_blank(tmp_path / "igea.png", (1600, 800))
