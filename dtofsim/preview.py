"""One-image previews of a simulated frame: what the sensor saw, where, and why zones failed.

Panels: RGB with the zone grid and the projected points; GT planar depth; the sparse depth points
colour-coded on the same scale; the per-zone labels with a legend (`dtofsim.LABELS`); one zone's
histogram; a short text summary. Works on a (Frame, Measurement) pair or a shard directory.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .atomic import atomic_output
from .frame import Frame
from .labels import ACCURATE, LABELS, MISSING_CODES
from .measurement import Measurement
from .sim.geometry import nearest_pixel

__all__ = ["default_zone", "preview_index", "preview_panel", "zone_corners"]

_MISSING_COLOURS = ["#9e9e9e", "#5c6bc0", "#26a69a", "#8d6e63", "#b0bec5"]
_WRONG_COLOURS = ["#e53935", "#fb8c00", "#d81b60", "#8e24aa", "#fdd835", "#6d4c41"]


def label_colours() -> dict[int, str]:
    """A fixed colour per label code: green accurate, cool greys/blues missing, warm colours wrong."""
    colours = {ACCURATE: "#43a047"}
    missing = sorted(c for c in LABELS if c in MISSING_CODES)
    wrong = sorted(c for c in LABELS if c != ACCURATE and c not in MISSING_CODES)
    colours.update({c: _MISSING_COLOURS[i % len(_MISSING_COLOURS)] for i, c in enumerate(missing)})
    colours.update({c: _WRONG_COLOURS[i % len(_WRONG_COLOURS)] for i, c in enumerate(wrong)})
    return colours


def zone_corners(uv: np.ndarray) -> np.ndarray | None:
    """(R+1, C+1, 2) zone-cell corners from the (R, C, 2) zone centres: midpoints between
    neighbouring centres, extrapolated linearly at the border. None when it cannot be drawn."""
    uv = np.asarray(uv, np.float64)
    r, c = uv.shape[:2]
    if r < 2 or c < 2 or not np.isfinite(uv).all():
        return None
    ext = np.empty((r + 2, c + 2, 2))
    ext[1:-1, 1:-1] = uv
    ext[0, 1:-1] = 2 * uv[0] - uv[1]
    ext[-1, 1:-1] = 2 * uv[-1] - uv[-2]
    ext[:, 0] = 2 * ext[:, 1] - ext[:, 2]
    ext[:, -1] = 2 * ext[:, -2] - ext[:, -3]
    return 0.25 * (ext[:-1, :-1] + ext[1:, :-1] + ext[:-1, 1:] + ext[1:, 1:])


def default_zone(m: Measurement) -> tuple[int, int]:
    """The zone a preview's histogram shows by default: the first wrong zone, else the centre."""
    wrong = np.argwhere(m.wrong)
    if len(wrong):
        return int(wrong[0][0]), int(wrong[0][1])
    r, c = m.shape
    return r // 2, c // 2


def preview_panel(frame: Frame, measurement: Measurement, out_path: str | Path, zone: tuple[int, int] | None = None,
                  title: str | None = None, bin_width_m: float | None = None) -> Path:
    """Write a six-panel PNG of one frame and its measurement; returns the path.

    `zone` = (row, col) of the histogram to plot (default `default_zone`); `bin_width_m` labels
    the histogram axis in metres when given.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch

    m = measurement
    rows, cols = m.shape
    zone = default_zone(m) if zone is None else (int(zone[0]), int(zone[1]))
    if not (0 <= zone[0] < rows and 0 <= zone[1] < cols):
        raise ValueError(f"zone={zone}: outside the {rows}×{cols} zone grid")
    h, w = frame.shape
    gt = np.where(frame.depth > 0, frame.depth, np.nan)
    finite = np.concatenate([gt[np.isfinite(gt)], m.depth[m.valid & np.isfinite(m.depth)]])
    vmin, vmax = (float(np.percentile(finite, 1)), float(np.percentile(finite, 99))) if finite.size else (0.0, 1.0)
    if vmax <= vmin:
        vmax = vmin + 1e-3
    colours = label_colours()
    uv = m.uv.reshape(-1, 2)
    valid = m.valid.reshape(-1)
    labels = m.label.reshape(-1)
    marker = max(2.0, 2400.0 / (rows * cols) ** 0.9)

    fig, axes = plt.subplots(2, 3, figsize=(15, 8.5), constrained_layout=True)
    ax = axes[0, 0]
    ax.imshow(frame.rgb)
    corners = zone_corners(m.uv)
    if corners is not None:
        from matplotlib.collections import LineCollection

        lw = 0.8 if rows * cols <= 256 else 0.3
        lines = [*corners, *corners.transpose(1, 0, 2)]  # rows of corners, then columns
        ax.add_collection(LineCollection(lines, colors="w", linewidths=lw, alpha=0.6))
    pc = [colours.get(int(c), "k") for c in labels]
    ax.scatter(uv[valid, 0], uv[valid, 1], s=marker, c=[pc[i] for i in np.flatnonzero(valid)], edgecolors="k", linewidths=0.3)
    ax.scatter(uv[~valid, 0], uv[~valid, 1], s=marker, marker="x", c="w", linewidths=0.8)
    zu, zv = m.uv[zone]
    ax.scatter([zu], [zv], s=marker * 4, facecolors="none", edgecolors="yellow", linewidths=1.5)
    ax.set(xlim=(-0.5, w - 0.5), ylim=(h - 0.5, -0.5), title="RGB, zone grid, points (x: no return)")

    ax = axes[0, 1]
    im = ax.imshow(gt, cmap="turbo", vmin=vmin, vmax=vmax)
    fig.colorbar(im, ax=ax, label="planar depth (m)", shrink=0.8)
    ax.set_title("ground-truth depth")

    ax = axes[0, 2]
    ax.imshow(frame.rgb.mean(-1), cmap="gray", alpha=0.35, vmin=0, vmax=255)
    ok = valid & np.isfinite(m.depth.reshape(-1))
    sc = ax.scatter(uv[ok, 0], uv[ok, 1], c=m.depth.reshape(-1)[ok], cmap="turbo", vmin=vmin, vmax=vmax, s=marker * 1.5,
                    edgecolors="k", linewidths=0.3)
    fig.colorbar(sc, ax=ax, label="zone depth (m)", shrink=0.8)
    ax.set(xlim=(-0.5, w - 0.5), ylim=(h - 0.5, -0.5), title=f"sparse depth ({int(ok.sum())}/{rows * cols} zones)")

    ax = axes[1, 0]
    codes = sorted(LABELS)
    cmap = ListedColormap([colours[c] for c in codes])
    norm = BoundaryNorm(np.arange(len(codes) + 1) - 0.5, len(codes))
    index_of = {c: i for i, c in enumerate(codes)}
    grid = np.vectorize(lambda c: index_of.get(int(c), 0))(m.label)
    ax.imshow(grid, cmap=cmap, norm=norm, interpolation="nearest")
    ax.add_patch(matplotlib.patches.Rectangle((zone[1] - 0.5, zone[0] - 0.5), 1, 1, fill=False, ec="yellow", lw=2))
    present = [c for c in codes if (m.label == c).any()]
    handles = [Patch(color=colours[c], label=f"{c}: {LABELS[c]} ({int((m.label == c).sum())})") for c in present]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=7, frameon=False)
    ax.set_title("zone labels (dtofsim.LABELS)")
    ax.set_xlabel("zone column")
    ax.set_ylabel("zone row")

    ax = axes[1, 1]
    if m.histogram is not None:
        hist = np.asarray(m.histogram[zone], np.float64)
        x = np.arange(hist.size) * (bin_width_m or 1.0)
        ax.step(x, hist, where="mid", color="C0")
        if np.isfinite(m.range[zone]) and bin_width_m:
            ax.axvline(float(m.range[zone]), color="C3", ls="--", label=f"reported range {float(m.range[zone]):.3f} m")
            ax.legend(fontsize=8)
        ax.set_xlabel("range (m)" if bin_width_m else "bin")
        ax.set_ylabel("photon counts")
    else:
        ax.text(0.5, 0.5, "no histogram stored", ha="center", va="center", transform=ax.transAxes)
    ax.set_title(f"zone ({zone[0]}, {zone[1]}) histogram, label {int(m.label[zone])}: {LABELS.get(int(m.label[zone]), '?')}",
                 fontsize=9)

    ax = axes[1, 2]
    ax.axis("off")
    gt_at = _gt_at(frame, m)
    err = np.abs(m.depth - gt_at)[m.valid & np.isfinite(gt_at)]
    lines = [
        f"source: {frame.source or '-'}",
        f"image {w}×{h}, zones {rows}×{cols}",
        f"valid {int(m.valid.sum())}, wrong {int(m.wrong.sum())}, missing {int((~m.valid).sum())}",
        f"|zone − GT at its pixel|: median {np.median(err):.3f} m" if err.size else "no valid zone on GT",
    ]
    text = "\n".join(lines) + ("\n\n" + _wrap(m.config, 70) if m.config else "")
    ax.text(0.0, 1.0, text, va="top", ha="left", fontsize=8, family="monospace", transform=ax.transAxes)
    if title:
        fig.suptitle(title)
    out = Path(out_path)
    try:
        with atomic_output(out, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=100)
    finally:
        plt.close(fig)
    return out


def _gt_at(frame: Frame, m: Measurement) -> np.ndarray:
    """GT depth at each zone's pixel (NaN outside the image or where GT is unknown)."""
    xi, yi, inside = nearest_pixel(m.uv, frame.shape)
    d = frame.depth[yi, xi]
    return np.where(inside & (d > 0), d, np.nan)


def _wrap(text: str, width: int) -> str:
    import textwrap

    return "\n".join(textwrap.wrap(text, width))


def preview_index(directory: str | Path, index: int, out_path: str | Path, zone: tuple[int, int] | None = None) -> Path:
    """Preview frame `index` (position in `ShardDataset` order) of a shard directory."""
    from .data import ShardDataset
    from .shards.reader import to_frame, to_measurement

    ds = ShardDataset(directory)
    try:
        rec = ds.record(index)
        bin_m = _bin_width_m(ds.attrs.get("profile_toml", ""))
    finally:
        ds.close()
    title = f"{Path(directory).name} frame {rec['frame_index']} ({ds.attrs['sensor']}, preset {ds.attrs['preset']})"
    return preview_panel(to_frame(rec), to_measurement(rec), out_path, zone=zone, title=title, bin_width_m=bin_m)


def _bin_width_m(toml_text: str) -> float | None:
    """The histogram bin width in metres from a stored profile, when it parses."""
    if not toml_text:
        return None
    try:
        from .profile import profile_from_toml_text

        return float(profile_from_toml_text(toml_text).histogram.bin_m)
    except Exception:  # an older or foreign profile: fall back to bin numbers
        return None
