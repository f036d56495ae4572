"""Images people look at (issue 24 §3): `render`'s labelled panels with a colour bar each, and
`dtofsim.viz`'s colour scale."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from dtofsim.sources.synthetic import synthetic_frame


def _captured_figure(monkeypatch, draw):
    """Run `draw()` with pyplot's close held back; returns the figure it drew."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    figs: list = []
    monkeypatch.setattr(plt, "close", lambda fig=None: figs.append(fig))
    draw()
    monkeypatch.undo()
    return figs[0]


def test_render_panel_titles_every_panel_and_gives_each_a_colour_key(tmp_path, monkeypatch) -> None:
    from dtofsim.materials import MATERIAL_NAMES
    from dtofsim.viz import render_panel

    frame = synthetic_frame(2, 160, 120)
    fig = _captured_figure(monkeypatch, lambda: render_panel(frame, tmp_path / "r.png", title="synthetic 2"))
    try:
        titles = [a.get_title() for a in fig.axes if a.get_title()]
        for word in ("RGB", "planar depth", "normals", "material"):
            assert any(word in t for t in titles), (word, titles)
        bars = [a for a in fig.axes if hasattr(a, "_colorbar")]
        assert len(bars) == 2  # depth (m) and material (named classes)
        labels = {b.get_ylabel() for b in bars}
        assert "planar depth (m)" in labels
        names = [t.get_text() for b in bars for t in b.get_yticklabels()]
        assert all(any(n in t for t in names) for n in MATERIAL_NAMES.values())
        assert any("key" in a.get_title() for a in fig.axes)  # the normals' colour key
        depth_bar = next(b for b in bars if b.get_ylabel() == "planar depth (m)")
        lo, hi = depth_bar.get_ylim()
        d = frame.depth[frame.depth > 0]
        assert d.min() <= lo + 0.05 and hi - 0.05 <= d.max()  # the bar spans the frame's depth
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)
    assert (tmp_path / "r.png").stat().st_size > 10_000


@pytest.mark.slow
def test_cli_render_writes_the_labelled_panel(tmp_path) -> None:
    import cv2

    from dtofsim.cli.main import main

    r = CliRunner().invoke(main, ["render", "--seed", "1", "--width", "64", "--height", "48", "--spp", "1",
                                  "--out", str(tmp_path / "room")])
    assert r.exit_code == 0, r.output
    img = cv2.imread(str(tmp_path / "room.png"))
    assert img is not None and img.shape[0] > 300  # the matplotlib panel, not four raw 64×48 tiles
    assert np.load(tmp_path / "room.npz")["depth"].shape == (48, 64)
