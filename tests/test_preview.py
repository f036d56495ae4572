"""Previews: a panel PNG from a (Frame, Measurement) pair and from a shard directory."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner
from matplotlib.image import imread

from dtofsim import load_profile, simulate
from dtofsim.cli.main import main
from dtofsim.generate.job import GenerateSpec, run_generate
from dtofsim.preview import default_zone, label_colours, preview_panel, zone_corners
from dtofsim.sources.synthetic import synthetic_frame


def test_zone_corners_of_a_regular_grid():
    xs, ys = np.meshgrid(np.arange(3) * 10.0 + 5, np.arange(2) * 10.0 + 5)
    corners = zone_corners(np.stack([xs, ys], -1))
    assert corners.shape == (3, 4, 2)
    np.testing.assert_allclose(corners[..., 0], np.tile([0, 10, 20, 30], (3, 1)))
    np.testing.assert_allclose(corners[..., 1], np.tile([[0], [10], [20]], (1, 4)))
    bad = np.stack([xs, ys], -1)
    bad[0, 0] = np.nan
    assert zone_corners(bad) is None


def test_every_label_has_its_own_colour():
    from dtofsim.labels import LABELS

    colours = label_colours()
    assert set(colours) == set(LABELS) and len(set(colours.values())) == len(colours)


def test_preview_panel_from_python(tmp_path):
    frame = synthetic_frame(4, 96, 72)
    m = simulate(frame, load_profile("vl53l5cx"), seed=0, sample_id=0)
    out = preview_panel(frame, m, tmp_path / "p.png")
    img = imread(out)
    assert img.shape[0] > 400 and img.shape[1] > 800 and img.std() > 0.05
    assert default_zone(m) == (tuple(np.argwhere(m.wrong)[0]) if m.wrong.any() else (4, 4))
    with pytest.raises(ValueError, match="outside the 8×8"):
        preview_panel(frame, m, tmp_path / "q.png", zone=(8, 0))
    m.histogram = None
    preview_panel(frame, m, tmp_path / "nohist.png", zone=(0, 0))
    assert (tmp_path / "nohist.png").stat().st_size > 0


def test_preview_cli_from_shards(tmp_path):
    spec = GenerateSpec(sensor="phone-40x30", source="synthetic", frames=2, seed=1, shard_size=2, resolution=(80, 60))
    run_generate(spec, tmp_path / "d", progress=False, command="")
    runner = CliRunner()
    result = runner.invoke(main, ["preview", str(tmp_path / "d"), "--index", "1", "--out", str(tmp_path / "a.png"),
                                  "--zone", "3,4"])
    assert result.exit_code == 0, result.output
    assert imread(tmp_path / "a.png").shape[2] in (3, 4)
    bad = runner.invoke(main, ["preview", str(tmp_path / "d"), "--index", "9", "--out", str(tmp_path / "b.png")])
    assert bad.exit_code != 0 and "out of range" in bad.output
    assert not (tmp_path / "b.png").exists()


def test_shard_preview_draws_what_is_stored_without_torch_or_the_simulator(tmp_path):
    """Issue 24 §3: a shard frame's preview reads that frame (no re-simulation), in a process
    that imports neither torch (ShardDataset) nor the simulator (scipy.signal): the start-up the
    old path paid on every preview (bench/preview.py times it)."""
    import subprocess
    import sys

    from dtofsim.preview import locate_frame

    spec = GenerateSpec(sensor="vl53l5cx", source="synthetic", frames=3, seed=1, shard_size=2, resolution=(80, 60))
    run_generate(spec, tmp_path / "d", progress=False, command="")
    assert locate_frame(tmp_path / "d", 2) == ("shard-00001.h5", 0)
    assert locate_frame(tmp_path / "d", -2) == ("shard-00000.h5", 1)
    code = ("import sys; from dtofsim.preview import preview_index; "
            f"preview_index({str(tmp_path / 'd')!r}, 2, {str(tmp_path / 'p.png')!r}); "
            "print(sorted(m for m in ('torch', 'dtofsim.sim.simulate', 'dtofsim.data') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "[]"
    assert imread(tmp_path / "p.png").shape[2] in (3, 4)


def test_histogram_axis_is_range_in_metres_with_bins_on_top():
    """Issue 15 item 8: one axis for both preview paths; bin b is centred at (b + ½)·bin_m, as the
    simulator bins returns."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from dtofsim.preview import plot_histogram

    fig, ax = plt.subplots()
    try:
        plot_histogram(ax, np.arange(10.0), 0.8, bin_width_m=0.1)
        x = ax.lines[0].get_xdata()
        np.testing.assert_allclose(x, (np.arange(10) + 0.5) * 0.1)
        assert ax.get_xlabel() == "radial distance (m)" and ax.lines[1].get_xdata()[0] == pytest.approx(0.8)
        fig.clf()
        ax = fig.add_subplot()  # a perpendicular-reporting device: the line sits at the radial distance
        plot_histogram(ax, np.arange(10.0), 0.8, bin_width_m=0.1, along_ray_m=0.85)
        assert ax.lines[1].get_xdata()[0] == pytest.approx(0.85) and "perpendicular" in ax.lines[1].get_label()
        assert [c.get_xlabel() for c in ax.child_axes] == ["bin"]
        fig.clf()
        ax = fig.add_subplot()
        plot_histogram(ax, np.arange(10.0), 0.8, bin_width_m=None)
        assert ax.get_xlabel() == "bin (bin width unknown)"
    finally:
        plt.close(fig)


def test_simulate_preview_and_shard_preview_share_the_metre_axis(tmp_path, monkeypatch):
    import dtofsim.preview as pv

    seen: list = []
    real = pv.preview_panel

    def spy(frame, m, out, zone=None, title=None, bin_width_m=None, profile=None):
        seen.append(bin_width_m)
        assert profile is not None and profile.name == "tmf8829-16x16"
        return real(frame, m, out, zone=zone, title=title, bin_width_m=bin_width_m, profile=profile)

    monkeypatch.setattr(pv, "preview_panel", spy)
    runner = CliRunner()
    res = runner.invoke(main, ["simulate", "--sensor", "tmf8829-16x16", "--source", "synthetic", "--resolution", "80x60",
                               "--preview", str(tmp_path / "s.png")])
    assert res.exit_code == 0, res.output
    spec = GenerateSpec(sensor="tmf8829-16x16", source="synthetic", frames=1, seed=0, resolution=(80, 60))
    run_generate(spec, tmp_path / "d", progress=False, command="")
    res = runner.invoke(main, ["preview", str(tmp_path / "d"), "--index", "0", "--out", str(tmp_path / "p.png")])
    assert res.exit_code == 0, res.output
    bin_m = load_profile("tmf8829-16x16").histogram.bin_m
    assert seen == [pytest.approx(bin_m), pytest.approx(bin_m)]


@pytest.mark.parametrize("sensor", ["vl53l5cx", "tmf8829-16x16", "l515-30x40"])
def test_panel_fills_the_figure_without_overlapping_titles(tmp_path, sensor):
    """The figure follows the image's aspect (no band of white), and no two titles or axis
    labels overlap at 8×8, 16×16 or 30×40 zones."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    frame = synthetic_frame(7, 160, 120)
    profile = load_profile(sensor)
    m = simulate(frame, profile, seed=0, sample_id=0)
    figs: list = []
    real_close = plt.close
    monkey = pytest.MonkeyPatch()
    monkey.setattr(plt, "close", lambda fig=None: figs.append(fig))
    try:
        preview_panel(frame, m, tmp_path / "p.png", title=f"a title for {sensor}", bin_width_m=profile.histogram.bin_m)
    finally:
        monkey.undo()
    fig = figs[0]
    try:
        renderer = fig.canvas.get_renderer()
        titled = [a for a in fig.axes if a.get_title()]
        assert len(titled) == 5  # RGB, GT, zone depth, labels, histogram (the sixth is the summary text)
        texts = [a.title for a in titled] + [fig.get_suptitle() and fig._suptitle]
        texts += [c.xaxis.label for a in titled for c in a.child_axes]  # the histogram's "bin" axis
        boxes = [t.get_window_extent(renderer) for t in texts if t]
        assert len(boxes) == 7
        for i, a in enumerate(boxes):
            for b in boxes[i + 1:]:
                assert not a.overlaps(b), (a, b)
        fw, fh = fig.bbox.width, fig.bbox.height
        for a in boxes:  # nothing cut at the figure's edges
            assert a.x0 >= 0 and a.x1 <= fw and a.y1 <= fh
        img = imread(tmp_path / "p.png")[..., :3]
        blank_rows = (img.min(axis=(1, 2)) > 0.99).mean()  # rows that are white from edge to edge
        assert blank_rows < 0.09, blank_rows  # the earlier layout: 0.135
    finally:
        real_close(fig)
