"""Previews: a panel PNG from a (Frame, Measurement) pair and from a shard directory."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from dtofsim import load_profile, simulate
from dtofsim.cli.main import main
from dtofsim.generate.job import GenerateSpec, run_generate
from dtofsim.preview import default_zone, label_colours, preview_panel, zone_corners
from dtofsim.sources.synthetic import synthetic_frame


def imread(path):
    """The PNG as an (H, W, 3) BGR uint8 array (fails on a missing or unreadable file)."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None, path
    return img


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
    assert img.shape[0] > 400 and img.shape[1] > 800 and img.std() / 255 > 0.05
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
    simulator bins returns; the reported range is drawn where the axis puts it."""
    from dtofsim.draw import Canvas
    from dtofsim.preview import plot_histogram

    box = (60, 50, 460, 350)
    canvas = Canvas.blank(500, 420)
    axis = plot_histogram(canvas, box, np.arange(10.0), 0.8, bin_width_m=0.1)
    np.testing.assert_allclose(axis.x, (np.arange(10) + 0.5) * 0.1)
    assert axis.xlabel == "radial distance (m)" and axis.marker_x == pytest.approx(0.8)
    texts = [t.text for t in canvas.texts]
    assert "radial distance (m)" in texts and "bin" in texts and "photon counts" in texts
    assert any(t.startswith("reported 0.800 m") for t in texts)
    # the dashed red line is the column of 0.8 m on the 0–1 m axis (bins 0.05 ± 0.05 … 0.95 ± 0.05)
    red = (canvas.img[box[1]:box[3], box[0]:box[2], 2] > 150) & (canvas.img[box[1]:box[3], box[0]:box[2], 0] < 100)
    col = box[0] + np.flatnonzero(red.sum(0) > 50)
    assert col.size and abs(col.mean() - (box[0] + 0.8 * (box[2] - 1 - box[0]))) <= 2
    canvas = Canvas.blank(500, 420)  # a perpendicular-reporting device: the line sits at the radial distance
    axis = plot_histogram(canvas, box, np.arange(10.0), 0.8, bin_width_m=0.1, along_ray_m=0.85)
    assert axis.marker_x == pytest.approx(0.85) and "perpendicular" in axis.marker_label
    assert axis.top_label == "bin"
    canvas = Canvas.blank(500, 420)
    axis = plot_histogram(canvas, box, np.arange(10.0), 0.8, bin_width_m=None)
    assert axis.xlabel == "bin (bin width unknown)" and axis.top_label is None and axis.marker_x is None
    assert "bin (bin width unknown)" in [t.text for t in canvas.texts]
    np.testing.assert_allclose(axis.x, np.arange(10))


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
    """The figure follows the image's aspect (no band of white), and no two texts (titles, axis
    labels, tick labels, legend, summary) overlap or run off the image at 8×8, 16×16 or 30×40 zones."""
    from dtofsim.preview import preview_image

    frame = synthetic_frame(7, 160, 120)
    profile = load_profile(sensor)
    m = simulate(frame, profile, seed=0, sample_id=0)
    canvas = preview_image(frame, m, title=f"a title for {sensor}", bin_width_m=profile.histogram.bin_m)
    texts = [t.text for t in canvas.texts]
    for title in (f"a title for {sensor}", "ground-truth planar depth (black: none)", "zone labels (dtofsim.LABELS)",
                  "bin", "radial distance (m)", "photon counts", "zone row", "zone column"):
        assert title in texts, (title, texts)
    assert any(t.startswith("RGB, ") for t in texts) and any(t.startswith("zone depth (") for t in texts)
    assert any(t.startswith(f"zone {default_zone(m)} histogram") for t in texts)
    boxes = canvas.texts
    for i, a in enumerate(boxes):
        for b in boxes[i + 1:]:
            assert not a.overlaps(b), (a, b)
    fh, fw = canvas.img.shape[:2]
    for a in boxes:  # nothing cut at the image's edges
        assert a.x0 >= 0 and a.y0 >= 0 and a.x1 <= fw and a.y1 <= fh, a
    preview_panel(frame, m, tmp_path / "p.png", title=f"a title for {sensor}", bin_width_m=profile.histogram.bin_m)
    img = imread(tmp_path / "p.png")
    np.testing.assert_array_equal(img, canvas.img)  # the file is the canvas, drawn once
    blank_rows = (img.min(axis=(1, 2)) > 252).mean()  # rows that are white from edge to edge
    assert blank_rows < 0.09, blank_rows  # the matplotlib layout before issue 15: 0.135


def test_panel_has_its_tiles_at_the_image_aspect_and_a_colour_for_every_label(tmp_path):
    """Issue 24 §3 (preview without matplotlib): the three image tiles are PANEL_COLUMN_PX wide at
    the image's aspect, side by side with the colour bar beside the last; the GT tile is the depth
    in the bar's colours; the legend names every `LABELS` code (8 'dropped frame' included) beside
    a swatch of its own colour, and the label grid shows each zone in its label's colour."""
    from dtofsim.draw import hex_bgr, turbo_bgr
    from dtofsim.labels import LABELS
    from dtofsim.preview import PANEL_COLUMN_PX, preview_image
    from dtofsim.viz import depth_limits

    frame = synthetic_frame(3, 160, 100)
    m = simulate(frame, load_profile("vl53l5cx"), seed=0, sample_id=0)
    m.label[0, 0] = 8  # a dropped frame's code, so the grid shows it too
    canvas = preview_image(frame, m, title="t")
    img_h = round(PANEL_COLUMN_PX * 100 / 160)
    (rx0, ry0, rx1, ry1), (gx0, gy0, gx1, gy1), (zx0, zy0, zx1, zy1) = (canvas.regions[k] for k in ("rgb", "gt", "zones"))
    assert (rx1 - rx0, ry1 - ry0) == (gx1 - gx0, gy1 - gy0) == (zx1 - zx0, zy1 - zy0) == (PANEL_COLUMN_PX, img_h)
    assert ry0 == gy0 == zy0 and rx1 < gx0 and gx1 < zx0 and zx1 < canvas.regions["colour bar"][0]
    assert canvas.regions["colour bar"][3] - canvas.regions["colour bar"][1] == img_h
    for low in ("labels", "histogram", "summary"):
        assert canvas.regions[low][1] > ry1  # the second row is below the images
    # the GT tile: the frame's depth in the shared scale's turbo colours (nearest pixel; edges blur)
    vmin, vmax = depth_limits(frame.depth, m.depth[m.valid])
    tile = canvas.img[gy0:gy1, gx0:gx1].astype(int)
    ys, xs = np.mgrid[5:img_h - 5:17, 5:PANEL_COLUMN_PX - 5:17]
    expect = turbo_bgr(frame.depth[(ys * 100 // img_h), (xs * 160 // PANEL_COLUMN_PX)], vmin, vmax).astype(int)
    assert np.median(np.abs(tile[ys, xs] - expect).max(-1)) <= 3
    # every label has a legend entry with a swatch of its colour; absent codes are listed too
    colours = label_colours()
    lx0, ly0, lx1, ly1 = canvas.regions["legend"]
    for code, name in LABELS.items():
        entry = next(t for t in canvas.texts if t.text.startswith(f"{code}: "))
        assert ly0 <= entry.y0 < ly1 and name.split(",")[0] in entry.text
        swatch = canvas.img[(entry.y0 + entry.y1) // 2, lx0 + 8].astype(int)
        assert np.abs(swatch - hex_bgr(colours[code])).max() <= 2, (code, swatch)
    assert "(1)" in next(t.text for t in canvas.texts if t.text.startswith("8: "))
    # the label grid: zone (0, 0) in label 8's colour, zone (r, c) in its own label's colour
    x0, y0, x1, y1 = canvas.regions["labels"]
    cell = (x1 - x0) // 8
    for r, c in ((0, 0), (4, 4), (7, 2), default_zone(m)):  # the histogram's zone is outlined, its centre filled
        px = canvas.img[y0 + r * cell + cell // 2, x0 + c * cell + cell // 2].astype(int)
        assert np.abs(px - hex_bgr(colours[int(m.label[r, c])])).max() <= 2, (r, c, px)


def test_preview_command_draws_without_matplotlib_scipy_or_torch(tmp_path):
    """Issue 24 §3: a fresh `dtofsim preview` process imports none of matplotlib, scipy or torch
    (they were most of its start-up); the PNG it writes is the panel."""
    import subprocess
    import sys

    from dtofsim.preview import PANEL_COLUMN_PX

    spec = GenerateSpec(sensor="l515-30x40", source="synthetic", frames=1, seed=2, resolution=(80, 60))
    run_generate(spec, tmp_path / "d", progress=False, command="")
    out = tmp_path / "f.png"
    code = ("import sys; from dtofsim.cli.main import main\n"
            f"main(['preview', {str(tmp_path / 'd')!r}, '--index', '0', '--out', {str(out)!r}], standalone_mode=False)\n"
            "print(sorted(m for m in ('matplotlib', 'scipy', 'torch', 'dtofsim.sim.simulate') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip().splitlines() == [str(out), "[]"]
    img = imread(out)
    assert img.shape[1] > 3 * PANEL_COLUMN_PX and img.shape[0] > 2 * round(PANEL_COLUMN_PX * 0.75)
