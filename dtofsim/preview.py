"""One-image previews of a simulated frame: what the sensor saw, where, and why zones failed.

Panels: RGB with the zone grid and the projected points; GT planar depth; the sparse depth points
colour-coded on the same scale; the per-zone labels with a legend (`dtofsim.LABELS`); one zone's
histogram; a short text summary. Works on a (Frame, Measurement) pair or a shard directory.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .draw import (
    BLACK,
    WHITE,
    Canvas,
    PlotArea,
    colour_bar,
    hex_bgr,
    line_step,
    stamp,
    text_size,
    ticks,
    turbo_bgr,
    wrap_to_width,
)
from .frame import Frame, nearest_pixel
from .labels import ACCURATE, LABELS, MISSING_CODES
from .measurement import Measurement
from .viz import depth_limits

__all__ = ["HistogramAxis", "default_zone", "histogram_axis", "label_colours", "locate_frame", "plot_histogram",
           "preview_image", "preview_index", "preview_panel", "zone_corners"]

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


PANEL_COLUMN_PX = 440
"""Width of one image tile of the preview panel, pixels (the old 4.4-inch column at 100 dpi)."""


def preview_panel(frame: Frame, measurement: Measurement, out_path: str | Path, zone: tuple[int, int] | None = None,
                  title: str | None = None, bin_width_m: float | None = None, profile: Any = None) -> Path:
    """Write the six-panel PNG of one frame and its measurement (`preview_image`); returns the path.

    `zone` = (row, col) of the histogram to plot (default `default_zone`). `bin_width_m` (the
    profile's `histogram.bin_m`) puts the histogram on a range axis in metres, bin b centred at
    (b + ½)·bin_m as the simulator bins it, with bin numbers on a top axis; `simulate --preview`
    and shard previews both pass it. `profile` (the measurement's `SensorProfile`) supplies the
    bin width when `bin_width_m` is not given and, for a device that reports perpendicular
    distance, puts the reported value on the histogram's radial axis (÷ cos of the zone's
    centre-ray angle). Written atomically (temp file + rename).
    """
    from .viz import write_png

    canvas = preview_image(frame, measurement, zone=zone, title=title, bin_width_m=bin_width_m, profile=profile)
    return write_png(out_path, canvas.img)


def preview_image(frame: Frame, measurement: Measurement, zone: tuple[int, int] | None = None,
                  title: str | None = None, bin_width_m: float | None = None, profile: Any = None) -> Canvas:
    """The preview panel as a `Canvas` (BGR image, every text's box, the named regions `rgb`, `gt`,
    `zones`, `colour bar`, `labels`, `legend`, `histogram`, `summary`), drawn once with numpy and
    OpenCV (`dtofsim.draw`): RGB with the zone grid and the zones (coloured by label, × without a
    return, the histogram's zone ringed); GT planar depth and the zones' depth on one turbo scale
    with its bar in metres; the zone labels with a legend naming every `dtofsim.LABELS` code and
    its count; the zone's histogram; a summary and the simulation settings. Arguments as
    `preview_panel`. The tiles follow the image's aspect (clipped to 0.4–1.4)."""
    import cv2

    m = measurement
    rows, cols = m.shape
    zone = default_zone(m) if zone is None else (int(zone[0]), int(zone[1]))
    if not (0 <= zone[0] < rows and 0 <= zone[1] < cols):
        raise ValueError(f"zone={zone}: outside the {rows}×{cols} zone grid")
    h, w = frame.shape
    depth = np.asarray(m.depth, np.float64).reshape(-1)
    valid = np.asarray(m.valid, bool).reshape(-1)
    labels = np.asarray(m.label).reshape(-1).astype(np.int64)
    ok = valid & np.isfinite(depth)
    vmin, vmax = depth_limits(frame.depth, depth[ok])
    colours = {c: hex_bgr(v) for c, v in label_colours().items()}
    lut = np.zeros((256, 3), np.uint8)  # label code → BGR; unknown codes black
    for code, bgr in colours.items():
        lut[code] = bgr

    margin, gap, col_w = 8, 34, PANEL_COLUMN_PX
    img_h = int(round(col_w * min(max(h / w, 0.4), 1.4)))
    bar = colour_bar(img_h, vmin, vmax, "planar depth (m), both panels", scale=0.85)
    width = margin + 3 * col_w + 2 * gap + 10 + bar.shape[1] + margin
    canvas = Canvas.blank(width, 3000)  # cropped to what is drawn at the end
    y = margin
    if title:
        y = canvas.text(title, width / 2, y, 0.65, align="centre").y1 + 8
    xs = [margin + i * (col_w + gap) for i in range(3)]
    title_h = text_size("Ag", 0.5)[1] + text_size("Ag", 0.5)[2]
    y_img = y + title_h + 5

    # fit the image in its tile, keeping its aspect; zone centres follow the same scale
    s = min(col_w / w, img_h / h)
    tw, th = max(int(round(w * s)), 1), max(int(round(h * s)), 1)
    ox, oy = (col_w - tw) // 2, (img_h - th) // 2
    interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR

    def tile(image: np.ndarray, background: int = 255) -> np.ndarray:
        out = np.full((img_h, col_w, 3), background, np.uint8)
        out[oy:oy + th, ox:ox + tw] = cv2.resize(image, (tw, th), interpolation=interp)
        return out

    uv_px = np.asarray(m.uv, np.float64).reshape(-1, 2)
    pts = np.stack([ox + (uv_px[:, 0] + 0.5) * s - 0.5, oy + (uv_px[:, 1] + 0.5) * s - 0.5], -1)
    radius = float(np.clip(0.225 * tw / max(cols, 1), 1.0, 7.5))  # about a third of a zone cell

    rgb_bgr = np.ascontiguousarray(np.asarray(frame.rgb, np.uint8)[..., ::-1])
    rgb_tile = tile(rgb_bgr)
    corners = zone_corners(m.uv)
    if corners is not None:
        grid = np.stack([ox + (corners[..., 0] + 0.5) * s - 0.5, oy + (corners[..., 1] + 0.5) * s - 0.5], -1)
        lines = [np.round(line).astype(np.int32) for line in (*grid, *grid.transpose(1, 0, 2))]
        over = rgb_tile.copy()
        cv2.polylines(over, lines, False, WHITE, 1, cv2.LINE_AA)
        alpha = 0.6 if rows * cols <= 256 else 0.35
        rgb_tile = cv2.addWeighted(over, alpha, rgb_tile, 1 - alpha, 0)
    stamp(rgb_tile, pts[valid], radius, lut[labels[valid]])
    stamp(rgb_tile, pts[~valid], radius, WHITE, shape="cross")
    zr = int(round(max(2 * radius, 6.0)))
    zc = (int(round(pts[zone[0] * cols + zone[1], 0])), int(round(pts[zone[0] * cols + zone[1], 1])))
    cv2.circle(rgb_tile, zc, zr, (0, 255, 255), 2, cv2.LINE_AA)
    canvas.paste(rgb_tile, xs[0], y_img, name="rgb")
    canvas.text(f"RGB, {rows}×{cols} zones (×: no return)", xs[0] + col_w / 2, y, 0.5, align="centre")

    canvas.paste(tile(turbo_bgr(frame.depth, vmin, vmax)), xs[1], y_img, name="gt")
    canvas.text("ground-truth planar depth (black: none)", xs[1] + col_w / 2, y, 0.5, align="centre")

    grey = np.asarray(frame.rgb, np.float64).mean(-1)
    faded = np.round(255 * 0.65 + 0.35 * grey).astype(np.uint8)
    zones_tile = tile(np.repeat(faded[..., None], 3, -1))
    stamp(zones_tile, pts[ok], radius * 1.22, turbo_bgr(depth[ok], vmin, vmax))
    canvas.paste(zones_tile, xs[2], y_img, name="zones")
    canvas.text(f"zone depth ({int(ok.sum())}/{rows * cols} valid)", xs[2] + col_w / 2, y, 0.5, align="centre")
    canvas.paste(bar, xs[2] + col_w + 10, y_img, name="colour bar")

    y_low = y_img + img_h + 22
    bottoms = [_draw_labels(canvas, m, zone, lut, xs[0], y_low, col_w),
               _draw_zone_histogram(canvas, m, zone, xs[1], y_low, col_w, bin_width_m, profile),
               _draw_summary(canvas, frame, m, xs[2], y_low, width - margin - xs[2])]
    canvas.img = canvas.img[:max(bottoms) + margin]
    return canvas


def _draw_labels(canvas: Canvas, m: Measurement, zone: tuple[int, int], lut: np.ndarray, x: int, y: int,
                 col_w: int) -> int:
    """The zone-label grid with zone row/column axes, the histogram's zone outlined, and beneath
    it a legend of every label code (colour, name, count; codes absent from the frame in grey).
    Returns the y below it."""
    import cv2

    rows, cols = m.shape
    y = canvas.text("zone labels (dtofsim.LABELS)", x + col_w / 2, y, 0.5, align="centre").y1 + 10
    left = 58
    cell = max(1, min((col_w - left - 10) // cols, 230 // rows))
    gw, gh = cols * cell, rows * cell
    gx = x + left + (col_w - left - gw) // 2
    grid = cv2.resize(lut[np.asarray(m.label, np.uint8)], (gw, gh), interpolation=cv2.INTER_NEAREST)
    cv2.rectangle(grid, (zone[1] * cell, zone[0] * cell), ((zone[1] + 1) * cell - 1, (zone[0] + 1) * cell - 1),
                  (0, 255, 255), 2)
    canvas.paste(grid, gx, y, name="labels")
    area = PlotArea(gx, y, gx + gw, y + gh, (-0.5, cols - 0.5), (rows - 0.5, -0.5))
    area.frame(canvas)
    cticks = _integer_ticks(cols)
    bottom = area.xticks(canvas, cticks, [str(int(c)) for c in cticks], size=0.38)
    rticks = _integer_ticks(rows)
    tick_left = area.yticks(canvas, rticks, [str(int(r)) for r in rticks], size=0.38)
    bottom = canvas.text("zone column", gx + gw / 2, bottom + 4, 0.4, align="centre").y1
    canvas.vertical_text("zone row", tick_left - 12, y + gh / 2, 0.4)
    top = bottom + 12
    size = 0.4
    step = text_size("Ag", size)[1] + text_size("Ag", size)[2] + 5
    yy = top
    for code in sorted(LABELS):  # a discrete colour key: swatches touch, one entry a code
        count = int((m.label == code).sum())
        lines = wrap_to_width(f"{code}: {LABELS[code]} ({count})", col_w - 24, size)
        cv2.rectangle(canvas.img, (x, yy), (x + 16, yy + len(lines) * step - 1), tuple(int(v) for v in lut[code]), -1)
        cv2.rectangle(canvas.img, (x, yy), (x + 16, yy + len(lines) * step - 1), (90, 90, 90), 1)
        for i, line in enumerate(lines):
            canvas.text(("" if i == 0 else "   ") + line, x + 22, yy + 2 + i * step, size,
                        BLACK if count else (140, 140, 140))
        yy += len(lines) * step
    canvas.regions["legend"] = (x, top, x + col_w, yy)
    return yy


def _integer_ticks(n: int) -> np.ndarray:
    values, _ = ticks(0, n - 1, n=min(n, 8)) if n > 1 else (np.array([0.0]), 0)
    return np.round(values[(values >= 0) & (values <= n - 1)]).astype(int)  # steps of ≥ 1: no repeats


def _draw_zone_histogram(canvas: Canvas, m: Measurement, zone: tuple[int, int], x: int, y: int, col_w: int,
                         bin_width_m: float | None, profile: Any) -> int:
    """Title and plot of the chosen zone's histogram (`plot_histogram`); returns the y below it."""
    rows, cols = m.shape
    label_text = LABELS.get(int(m.label[zone]), "?")
    for line in wrap_to_width(f"zone ({zone[0]}, {zone[1]}) histogram: {int(m.label[zone])} {label_text}", col_w, 0.45):
        y = canvas.text(line, x + col_w / 2, y, 0.45, align="centre").y1 + 3
    box = (x + 64, y + 44, x + col_w - 6, y + 44 + 300)
    if m.histogram is None:
        canvas.text("no histogram stored", (box[0] + box[2]) / 2, (box[1] + box[3]) / 2, 0.5, align="centre",
                    valign="middle")
        canvas.regions["histogram"] = box
        return box[3]
    if bin_width_m is None and profile is not None:
        bin_width_m = float(profile.histogram.bin_m)
    along = None
    if profile is not None and profile.range.reports == "perpendicular":
        from .sim.geometry import zone_rays

        cos = float(zone_rays(profile, samples=1).centre.reshape(rows, cols, 3)[zone][2])
        along = float(m.range[zone]) / cos
    plot_histogram(canvas, box, m.histogram[zone], float(m.range[zone]), bin_width_m, along_ray_m=along,
                   offset_m=0.0 if profile is None else float(profile.histogram.offset_m))
    return max(t.y1 for t in canvas.texts)


@dataclass(frozen=True)
class HistogramAxis:
    """What `plot_histogram` put on its axes: each bin's x (radial distance in metres, or the bin
    number when no bin width is known), the axis labels, and where the reported range is marked."""

    x: np.ndarray
    xlabel: str
    top_label: str | None
    marker_x: float | None
    marker_label: str | None


def histogram_axis(n_bins: int, range_m: float, bin_width_m: float | None, *, along_ray_m: float | None = None,
                   offset_m: float = 0.0) -> HistogramAxis:
    """The axis of a zone's histogram: bin b centred at (b + ½)·bin_m − offset_m metres of radial
    distance, as `sim.histogram.splat_returns` bins it (`offset_m` the profile's
    `histogram.offset_m`), with bin numbers on a top axis; the reported range marked at
    `along_ray_m` when the device reports perpendicular distance (so the mark meets the peak).
    Bin numbers only, said on the axis, when no bin width is known."""
    b = np.arange(int(n_bins), dtype=np.float64)
    if not bin_width_m:
        return HistogramAxis(b, "bin (bin width unknown)", None, None, None)
    x = (b + 0.5) * float(bin_width_m) - float(offset_m)
    if not np.isfinite(range_m):
        return HistogramAxis(x, "radial distance (m)", "bin", None, None)
    label = f"reported {range_m:.3f} m" + ("" if along_ray_m is None else
                                           f" (perpendicular; {along_ray_m:.3f} m along the ray)")
    return HistogramAxis(x, "radial distance (m)", "bin", float(range_m if along_ray_m is None else along_ray_m),
                         label)


def plot_histogram(canvas: Canvas, box: tuple[int, int, int, int], hist: np.ndarray, range_m: float,
                   bin_width_m: float | None, *, along_ray_m: float | None = None,
                   offset_m: float = 0.0) -> HistogramAxis:
    """Draw one zone's histogram as steps inside `box` (x0, y0, x1, y1 pixels of the plot area;
    tick labels and axis titles go around it) on `histogram_axis`'s axis, the reported range as a
    dashed red line with its legend; returns the axis."""
    import cv2

    hist = np.asarray(hist, np.float64)
    axis = histogram_axis(hist.size, range_m, bin_width_m, along_ray_m=along_ray_m, offset_m=offset_m)
    dx = float(axis.x[1] - axis.x[0]) if hist.size > 1 else 1.0
    lo, hi = float(axis.x[0] - dx / 2), float(axis.x[-1] + dx / 2) if hist.size else 1.0
    top = float(np.nanmax(hist)) * 1.05 if hist.size and np.nanmax(hist) > 0 else 1.0
    area = PlotArea(*box, (lo, hi), (0.0, top))
    edges = np.repeat(axis.x - dx / 2, 2)[1:]
    edges = np.append(edges, axis.x[-1] + dx / 2)
    area.polyline(canvas, edges, np.repeat(np.nan_to_num(hist), 2), (180, 119, 31), 1)  # matplotlib's C0 blue
    area.frame(canvas)
    xt, dec = ticks(lo, hi, n=6)
    below = area.xticks(canvas, xt, [f"{v:.{dec}f}" for v in xt])
    canvas.text(axis.xlabel, (box[0] + box[2]) / 2, below + 4, 0.45, align="centre")
    yt, ydec = ticks(0.0, top, n=6)
    left = area.yticks(canvas, yt, [f"{v:.{ydec}f}" for v in yt])
    canvas.vertical_text("photon counts", left - 12, (box[1] + box[3]) / 2, 0.45)
    if axis.top_label is not None and bin_width_m:
        bt, bdec = ticks(0.0, float(hist.size), n=7)
        above = area.xticks(canvas, bt, [f"{v:.{bdec}f}" for v in bt], side="top", size=0.38,
                            data=(bt + 0.5) * float(bin_width_m) - float(offset_m))
        canvas.text(axis.top_label, (box[0] + box[2]) / 2, above - 4, 0.4, align="centre", valign="baseline")
    if axis.marker_x is not None and axis.marker_label is not None:
        red = (40, 39, 214)  # matplotlib's C3
        area.vline(canvas, axis.marker_x, red, thickness=2)
        lines = wrap_to_width(axis.marker_label, box[2] - box[0] - 56, 0.4)
        ly = box[1] + 10
        lx = box[2] - 12 - max(text_size(line, 0.4)[0] for line in lines)
        below = ly + len(lines) * line_step(0.4)
        cv2.rectangle(canvas.img, (lx - 38, ly - 5), (box[2] - 5, below + 2), WHITE, -1)  # a legend box over the plot
        cv2.rectangle(canvas.img, (lx - 38, ly - 5), (box[2] - 5, below + 2), (200, 200, 200), 1)
        cv2.line(canvas.img, (lx - 32, ly + 6), (lx - 23, ly + 6), red, 2)
        cv2.line(canvas.img, (lx - 17, ly + 6), (lx - 8, ly + 6), red, 2)
        canvas.lines(lines, lx, ly, 0.4)
    canvas.regions["histogram"] = box
    return axis


def _draw_summary(canvas: Canvas, frame: Frame, m: Measurement, x: int, y: int, width: int) -> int:
    """The frame in numbers (source, sizes, counts, median zone − GT error) and the simulation
    settings, wrapped to `width` pixels; returns the y below them."""
    rows, cols = m.shape
    h, w = frame.shape
    gt_at = _gt_at(frame, m)
    err = np.abs(m.depth - gt_at)[m.valid & np.isfinite(gt_at)]
    facts = [
        f"source: {frame.source or '-'}",
        f"image {w}×{h}, zones {rows}×{cols}",
        f"valid {int(m.valid.sum())}, wrong {int(m.wrong.sum())}, missing {int((~m.valid).sum())}",
        f"|zone − GT at its pixel|: median {np.median(err):.3f} m" if err.size else "no valid zone on GT",
    ]
    lines = [part for fact in facts for part in wrap_to_width(fact, width, 0.4)]
    if m.config:
        lines += ["", *wrap_to_width(m.config, width, 0.4)]
    bottom = canvas.lines(lines, x, y, 0.4)
    canvas.regions["summary"] = (x, y, x + width, bottom)
    return bottom


def _gt_at(frame: Frame, m: Measurement) -> np.ndarray:
    """GT depth at each zone's pixel (NaN outside the image or where GT is unknown)."""
    xi, yi, inside = nearest_pixel(m.uv, frame.shape)
    d = frame.depth[yi, xi]
    return np.where(inside & (d > 0), d, np.nan)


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
