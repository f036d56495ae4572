"""One-image previews of a simulated frame: what the sensor saw, where, and why zones failed.

Panels: RGB with the zone grid and the projected points; GT planar depth; the sparse depth points
colour-coded on the same scale; the per-zone labels with a legend (`dtofsim.LABELS`); one zone's
histogram; a short text summary. Works on a (Frame, Measurement) pair or a shard directory.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .atomic import atomic_output
from .frame import Frame, nearest_pixel
from .labels import ACCURATE, LABELS, MISSING_CODES
from .measurement import Measurement

__all__ = ["default_zone", "locate_frame", "plot_histogram", "preview_index", "preview_panel", "zone_corners"]

_MISSING_COLOURS = ["#9e9e9e", "#5c6bc0", "#26a69a", "#8d6e63", "#b0bec5", "#4dd0e1", "#37474f", "#ba68c8"]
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
                  title: str | None = None, bin_width_m: float | None = None, profile: Any = None) -> Path:
    """Write a six-panel PNG of one frame and its measurement; returns the path.

    `zone` = (row, col) of the histogram to plot (default `default_zone`). `bin_width_m` (the
    profile's `histogram.bin_m`) puts the histogram on a range axis in metres, bin b centred at
    (b + ½)·bin_m as the simulator bins it, with bin numbers on a secondary axis; `simulate
    --preview` and shard previews both pass it. The figure is sized from the image's aspect
    ratio, so panels fill it at any zone grid. `profile` (the measurement's `SensorProfile`)
    supplies the bin width when `bin_width_m` is not given and, for a device that reports
    perpendicular distance, puts the reported value on the histogram's radial axis (÷ cos of the
    zone's centre-ray angle).
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch
    from matplotlib.ticker import MaxNLocator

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
    # Marker area in points²: about a third of a zone cell's width on the 4.4-inch-wide image panel.
    cell_pt = 4.4 * 72 / max(cols, 1)
    marker = float(np.clip((0.45 * cell_pt) ** 2, 4.0, 120.0))

    # A fixed layout (inches, placed by hand): matplotlib's constrained layout draws the figure
    # twice and took about a third of a preview's time; this panel's geometry is known up front.
    col_in = 4.4  # one panel column, inches
    img_in = col_in * min(max(h / w, 0.4), 1.4)
    title_in = 0.3 if title else 0.0
    fig_w, fig_h = 3 * col_in + 2.2, img_in + 5.2 + title_in
    fig = plt.figure(figsize=(fig_w, fig_h))

    def place(x_in: float, y_in: float, w_in: float, h_in: float):  # y from the top of the figure
        return fig.add_axes((x_in / fig_w, 1 - (y_in + h_in) / fig_h, w_in / fig_w, h_in / fig_h))

    top = title_in + 0.3
    gap = 0.35
    ax_rgb, ax_gt, ax_sparse = (place(0.3 + i * (col_in + gap), top, col_in, img_in) for i in range(3))
    ax_bar = place(0.3 + 3 * col_in + 2 * gap + 0.15, top, 0.15, img_in)
    low = top + img_in + 0.5
    n_present = len(np.unique(m.label))
    leg_in = 0.2 + 0.19 * n_present  # legend: one line a label
    lab_in = max(3.9 - leg_in, 1.6)
    ax_lab = place(0.75, low, col_in - 0.6, lab_in)
    ax_leg = place(0.3, low + lab_in + 0.5, col_in, leg_in)
    ax_hist = place(0.85 + col_in + gap, low + 0.3, col_in - 0.5, 3.55)
    ax_txt = place(0.3 + 2 * (col_in + gap), low, col_in + 1.0, 4.5)

    ax = ax_rgb
    ax.imshow(frame.rgb)
    corners = zone_corners(m.uv)
    if corners is not None:
        from matplotlib.collections import LineCollection

        lw = 0.8 if rows * cols <= 256 else 0.3
        lines = [*corners, *corners.transpose(1, 0, 2)]  # rows of corners, then columns
        ax.add_collection(LineCollection(lines, colors="w", linewidths=lw, alpha=0.6))
    pc = [colours.get(int(c), "k") for c in labels]
    ax.scatter(uv[valid, 0], uv[valid, 1], s=marker, c=[pc[i] for i in np.flatnonzero(valid)], edgecolors="k",
               linewidths=0.3)
    ax.scatter(uv[~valid, 0], uv[~valid, 1], s=marker, marker="x", c="w", linewidths=0.8)
    zu, zv = m.uv[zone]
    ax.scatter([zu], [zv], s=max(marker * 4, 40.0), facecolors="none", edgecolors="yellow", linewidths=1.5)
    ax.set(xlim=(-0.5, w - 0.5), ylim=(h - 0.5, -0.5))
    ax.set_title(f"RGB, {rows}×{cols} zones (×: no return)", fontsize=10)
    for image_ax in (ax_rgb, ax_gt, ax_sparse):  # pixel ticks say nothing here and cost a third of the drawing
        image_ax.set_xticks([])
        image_ax.set_yticks([])

    ax = ax_gt
    ax.imshow(gt, cmap="turbo", vmin=vmin, vmax=vmax)
    ax.set_title("ground-truth planar depth", fontsize=10)

    ax = ax_sparse
    ax.imshow(frame.rgb.mean(-1), cmap="gray", alpha=0.35, vmin=0, vmax=255)
    ok = valid & np.isfinite(m.depth.reshape(-1))
    sc = ax.scatter(uv[ok, 0], uv[ok, 1], c=m.depth.reshape(-1)[ok], cmap="turbo", vmin=vmin, vmax=vmax,
                    s=marker * 1.5, edgecolors="k", linewidths=0.3)
    ax.set(xlim=(-0.5, w - 0.5), ylim=(h - 0.5, -0.5))
    ax.set_title(f"zone depth ({int(ok.sum())}/{rows * cols} valid)", fontsize=10)
    fig.colorbar(sc, cax=ax_bar, label="planar depth (m), both panels")

    ax = ax_lab
    codes = sorted(LABELS)
    cmap = ListedColormap([colours[c] for c in codes])
    norm = BoundaryNorm(np.arange(len(codes) + 1) - 0.5, len(codes))
    index_of = {c: i for i, c in enumerate(codes)}
    lookup = np.zeros(256, np.int64)
    lookup[list(index_of)] = list(index_of.values())
    grid = lookup[np.asarray(m.label, np.uint8)]
    ax.imshow(grid, cmap=cmap, norm=norm, interpolation="nearest")
    ax.add_patch(matplotlib.patches.Rectangle((zone[1] - 0.5, zone[0] - 0.5), 1, 1, fill=False, ec="yellow", lw=2))
    ax.set_title("zone labels (dtofsim.LABELS)", fontsize=10)
    ax.set_xlabel("zone column", fontsize=8)
    ax.set_ylabel("zone row", fontsize=8)
    ax.tick_params(labelsize=8)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    present = [c for c in codes if (m.label == c).any()]
    handles = [Patch(color=colours[c], label=f"{c}: {LABELS[c]} ({int((m.label == c).sum())})") for c in present]
    ax_leg.axis("off")
    ax_leg.legend(handles=handles, loc="upper left", fontsize=7, frameon=False, borderaxespad=0.0,
                  handlelength=1.2, labelspacing=0.3)

    label_text = LABELS.get(int(m.label[zone]), "?")
    if m.histogram is not None:
        if bin_width_m is None and profile is not None:
            bin_width_m = float(profile.histogram.bin_m)
        along = None
        if profile is not None and profile.range.reports == "perpendicular":
            from .sim.geometry import zone_rays

            cos = float(zone_rays(profile, samples=1).centre.reshape(rows, cols, 3)[zone][2])
            along = float(m.range[zone]) / cos
        plot_histogram(ax_hist, m.histogram[zone], float(m.range[zone]), bin_width_m, along_ray_m=along,
                       offset_m=0.0 if profile is None else profile.histogram.offset_m)
    else:
        ax_hist.text(0.5, 0.5, "no histogram stored", ha="center", va="center", transform=ax_hist.transAxes)
    ax_hist.set_title(_wrap(f"zone ({zone[0]}, {zone[1]}) histogram: {int(m.label[zone])} {label_text}", 64),
                      fontsize=9)

    ax = ax_txt
    ax.axis("off")
    gt_at = _gt_at(frame, m)
    err = np.abs(m.depth - gt_at)[m.valid & np.isfinite(gt_at)]
    lines = [
        f"source: {frame.source or '-'}",
        f"image {w}×{h}, zones {rows}×{cols}",
        f"valid {int(m.valid.sum())}, wrong {int(m.wrong.sum())}, missing {int((~m.valid).sum())}",
        f"|zone − GT at its pixel|: median {np.median(err):.3f} m" if err.size else "no valid zone on GT",
    ]
    text = "\n".join(_wrap(line, 60) for line in lines) + ("\n\n" + _wrap(m.config, 60) if m.config else "")
    ax.text(0.0, 1.0, text, va="top", ha="left", fontsize=7.5, family="monospace", transform=ax.transAxes)
    if title:
        fig.suptitle(title, fontsize=12, y=1 - 0.06 / fig_h, va="top")
    out = Path(out_path)
    try:
        with atomic_output(out, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=100)
    finally:
        plt.close(fig)
    return out


def plot_histogram(ax, hist: np.ndarray, range_m: float, bin_width_m: float | None, *,
                   along_ray_m: float | None = None, offset_m: float = 0.0) -> None:
    """One zone's histogram on `ax`: against radial distance in metres (bin b centred at
    (b + ½)·bin_m − offset_m, as `sim.histogram.splat_returns` bins it; `offset_m` the profile's
    time offset `histogram.offset_m`) with bin numbers on a secondary top
    axis, and the reported range as a dashed line (at `along_ray_m` when the device reports
    perpendicular distance, so the line meets the peak); against bin numbers only when no bin
    width is known."""
    hist = np.asarray(hist, np.float64)
    if bin_width_m:
        bm = float(bin_width_m)
        off = float(offset_m)
        ax.step((np.arange(hist.size) + 0.5) * bm - off, hist, where="mid", color="C0")
        if np.isfinite(range_m):
            at = range_m if along_ray_m is None else along_ray_m
            label = f"reported {range_m:.3f} m" + ("" if along_ray_m is None else
                                                    f" (perpendicular; {along_ray_m:.3f} m along the ray)")
            ax.axvline(at, color="C3", ls="--", label=label)
            ax.legend(fontsize=8, loc="upper right")
        ax.set_xlabel("radial distance (m)")
        sec = ax.secondary_xaxis("top", functions=(lambda r: (r + off) / bm - 0.5, lambda b: (b + 0.5) * bm - off))
        sec.set_xlabel("bin", fontsize=8)
        sec.tick_params(labelsize=8)
    else:  # no profile to convert with: bins only, said on the axis
        ax.step(np.arange(hist.size), hist, where="mid", color="C0")
        ax.set_xlabel("bin (bin width unknown)")
    ax.set_ylabel("photon counts")


def _gt_at(frame: Frame, m: Measurement) -> np.ndarray:
    """GT depth at each zone's pixel (NaN outside the image or where GT is unknown)."""
    xi, yi, inside = nearest_pixel(m.uv, frame.shape)
    d = frame.depth[yi, xi]
    return np.where(inside & (d > 0), d, np.nan)


def _wrap(text: str, width: int) -> str:
    import textwrap

    return "\n".join(textwrap.wrap(text, width))


def preview_index(directory: str | Path, index: int, out_path: str | Path, zone: tuple[int, int] | None = None) -> Path:
    """Preview frame `index` (position in `ShardDataset` order) of a shard directory.

    Draws what the shard stores (its zones, labels and histograms; nothing is re-simulated) and
    reads only that frame, without torch: `dtofsim preview` is meant to take about a second
    (`bench/preview.py`)."""
    from .shards.reader import attrs_dict, open_shard, read_frame, to_frame, to_measurement
    from .shards.schema import SchemaError

    name, i = locate_frame(directory, index)
    path = Path(directory) / name
    try:
        with open_shard(path) as f:
            attrs = attrs_dict(f)
            rec = read_frame(f, i)
        frame = to_frame(rec)  # scene_json that is not JSON is a SchemaError too
    except SchemaError as err:  # name the shard the frame is in
        if str(path) in str(err):
            raise
        raise SchemaError(f"{path}: {err}") from None
    prof = _stored_profile(attrs.get("profile_toml", ""))
    title = f"{Path(directory).name} frame {rec['frame_index']} ({attrs['sensor']}, preset {attrs['preset']})"
    bin_m = None if prof is None else float(prof.histogram.bin_m)
    return preview_panel(frame, to_measurement(rec), out_path, zone=zone, title=title, bin_width_m=bin_m,
                         profile=prof)


def locate_frame(directory: str | Path, index: int) -> tuple[str, int]:
    """(shard file name, frame within it) of position `index` in `ShardDataset(directory)`'s order
    (shards sorted by name; negative counts from the end), from the manifest alone."""
    from .shards.manifest import Manifest

    root = Path(directory)
    man = Manifest.load(root)
    names = sorted(man.shards)
    if not names:
        raise ValueError(f"{root}: the manifest lists no finished shards")
    counts = [man.shards[n].frames for n in names]
    total = sum(counts)
    if not -total <= index < total:
        raise IndexError(f"index {index} out of range for {total} frames in {root}")
    index %= total
    for name, count in zip(names, counts, strict=True):
        if index < count:
            return name, index
        index -= count
    raise AssertionError("unreachable: index was checked against the total")


def _stored_profile(toml_text: str) -> Any:
    """The profile stored with a shard, when it parses (None: the histogram falls back to bins)."""
    if not toml_text:
        return None
    try:
        from .profile import profile_from_toml_text

        return profile_from_toml_text(toml_text)
    except Exception:  # an older or foreign profile
        return None
