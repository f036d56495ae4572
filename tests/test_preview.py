"""Previews: a panel PNG from a (Frame, Measurement) pair and from a shard directory."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner
from matplotlib.image import imread

from dtofsim import load_profile, simulate
from dtofsim.cli.main import main
from dtofsim.generate.job import GenerateSpec, run_generate
from dtofsim.generate.sources import synthetic_frame
from dtofsim.preview import default_zone, label_colours, preview_panel, zone_corners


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
