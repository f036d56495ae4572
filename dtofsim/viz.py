"""Outputs people look at: colourised depth with its colour bar, `predict --preview`'s panel,
`render`'s labelled panels, and what they say in words (`zone_counts` for `predict`,
`capture_name` for `sensors fit`'s figure titles).

A uint16-millimetre depth PNG is exact but looks black in a viewer (1–5 m is 1000–5000 of 65535);
`depth_colour_image` maps depth to the turbo colour map between two stated limits and draws a
labelled colour bar beside it (`dtofsim.draw.colour_bar`, shared with `dtofsim.preview`), with
OpenCV only (no matplotlib: it is written on every `predict`). Pixels without depth (0, NaN) are
black. The `predict` and `render` panels use matplotlib with a fixed layout (drawn once) and one
colour scale per quantity, each with its bar: both commands spend seconds to minutes before them
(torch, Mitsuba), unlike `dtofsim preview`, which `dtofsim.preview` draws with OpenCV.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .atomic import atomic_output
from .draw import NO_DEPTH_BGR, colour_bar, turbo_bgr

__all__ = ["NO_DEPTH_BGR", "capture_name", "colour_path", "depth_colour_image", "depth_limits", "prediction_panel", "render_panel",
           "write_depth_colour", "write_png", "zone_counts"]

MIN_SPAN_M = 0.05
"""Narrowest colour scale: depth that varies by less (a flat wall's noise, an untrained model's
near-constant output) is not stretched over the whole colour map."""


def depth_limits(*depths_m: np.ndarray) -> tuple[float, float]:
    """(vmin, vmax) in metres for a shared colour scale: the 1st and 99th percentile of the
    positive, finite values of all arrays (robust to a few stray pixels); (0, 1) when none."""
    vals = [np.asarray(d, np.float64).ravel() for d in depths_m]
    finite = np.concatenate([v[np.isfinite(v) & (v > 0)] for v in vals]) if vals else np.empty(0)
    if not finite.size:
        return 0.0, 1.0
    lo, hi = float(np.percentile(finite, 1)), float(np.percentile(finite, 99))
    if hi - lo < MIN_SPAN_M:
        mid = 0.5 * (lo + hi)
        lo, hi = max(mid - 0.5 * MIN_SPAN_M, 0.0), max(mid - 0.5 * MIN_SPAN_M, 0.0) + MIN_SPAN_M
    return lo, hi


def depth_colour_image(depth_m: np.ndarray, vmin: float | None = None, vmax: float | None = None,
                       label: str = "depth (m)") -> np.ndarray:
    """(H, W + bar, 3) uint8 BGR image: `depth_m` in turbo colours between `vmin` and `vmax`
    (default `depth_limits`), black where there is no depth, and a vertical colour bar on the
    right with tick values in metres and `label` written along it."""
    if vmin is None or vmax is None:
        lo, hi = depth_limits(depth_m)
        vmin = lo if vmin is None else vmin
        vmax = hi if vmax is None else vmax
    if not vmax > vmin:
        vmax = vmin + MIN_SPAN_M
    img = turbo_bgr(depth_m, vmin, vmax)
    side = colour_bar(img.shape[0], vmin, vmax, label, scale=max(img.shape[0] / 480.0, 0.35))  # text follows the height
    return np.concatenate([img, side], axis=1)


def zone_counts(reported: np.ndarray, used: np.ndarray, uv: np.ndarray, sparse: np.ndarray,
                max_range_m: float) -> str:
    """`predict`'s count of its inputs, with the reason for each zone that did not become an
    input point: valid zones beyond the profile's range, outside the image, or on a pixel that a
    nearer zone took (`measurement.sparse_map` keeps the nearer of two)."""
    from .frame import nearest_pixel

    reported = np.asarray(reported, bool).reshape(-1)
    used = np.asarray(used, bool).reshape(-1)
    _, _, inside = nearest_pixel(np.asarray(uv, np.float64).reshape(-1, 2), sparse.shape)
    points = int((sparse > 0).sum())
    beyond = int((reported & ~used).sum())
    outside = int((used & ~inside).sum())
    shared = int((used & inside).sum()) - points
    h, w = sparse.shape
    why = [f"{outside} outside the {w}x{h} image"] if outside else []
    why += [f"{shared} on a pixel a nearer zone took"] if shared else []
    why += [f"{beyond} beyond the {max_range_m:g} m range"] if beyond else []
    return (f"{int(reported.sum())}/{reported.size} zones valid, {points} input points"
            + (f" (of the valid zones: {', '.join(why)})" if why else ""))


def capture_name(source: str, keep: int = 3) -> str:
    """A capture's name for a figure title: the last two components of each path (`Approach/A0`,
    `tmf8820/sweep.json`) instead of the machine's absolute path; captures joined with " + ",
    more than `keep` shortened to the first ones and a count."""
    parts = [p for p in (s.strip() for s in str(source).split(" + ")) if p]
    names = ["/".join(Path(p).parts[-2:]) if ("/" in p or "\\" in p) else p for p in parts]
    if len(names) > keep:
        names = [*names[:keep], f"{len(names) - keep} more"]
    return " + ".join(names)


def write_png(path: str | Path, bgr: np.ndarray) -> Path:
    """Encode in memory, then write atomically (temp file + rename): nothing half-written remains."""
    import cv2

    path = Path(path)
    ok, png = cv2.imencode(".png", bgr)
    if not ok:
        raise OSError(f"path {path}: could not encode the PNG")
    with atomic_output(path, suffix=".png") as tmp:
        tmp.write_bytes(png.tobytes())
    return path


def colour_path(depth_path: str | Path) -> Path:
    """Where `predict` puts the colourised image of `depth_path`: STEM-colour.png beside it."""
    p = Path(depth_path)
    return p.with_name(f"{p.stem}-colour.png")


def write_depth_colour(path: str | Path, depth_m: np.ndarray, vmin: float | None = None,
                       vmax: float | None = None, label: str = "planar depth (m)") -> Path:
    """`depth_colour_image` written as a PNG (atomically)."""
    return write_png(path, depth_colour_image(depth_m, vmin, vmax, label))


def _figure_writer(fig: Any, out_path: str | Path, dpi: int = 100) -> Path:
    import matplotlib.pyplot as plt

    out = Path(out_path)
    try:
        with atomic_output(out, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=dpi, format="png")
    finally:
        plt.close(fig)
    return out


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def prediction_panel(rgb: np.ndarray, zone_depth_m: np.ndarray, zone_valid: np.ndarray, zone_uv: np.ndarray,
                     pred_m: np.ndarray, out_path: str | Path, title: str = "") -> Path:
    """RGB | zones | prediction, one PNG: the input image, the valid zones as points on it coloured
    by depth, and the completed depth, zones and prediction on one colour scale with its bar."""
    plt = _pyplot()
    h, w = pred_m.shape
    d = np.asarray(zone_depth_m, np.float64).reshape(-1)
    uv = np.asarray(zone_uv, np.float64).reshape(-1, 2)
    ok = np.asarray(zone_valid, bool).reshape(-1) & np.isfinite(d) & (d > 0)
    vmin, vmax = depth_limits(pred_m, d[ok])
    col_in = 4.2
    img_in = col_in * min(max(h / w, 0.4), 1.4)
    title_in = 0.35 if title else 0.0
    fig_w, fig_h = 3 * col_in + 1.6, img_in + 0.45 + title_in + 0.1
    fig = plt.figure(figsize=(fig_w, fig_h))

    def place(x_in: float, w_in: float):
        return fig.add_axes((x_in / fig_w, 0.1 / fig_h, w_in / fig_w, img_in / fig_h))

    axes = [place(0.15 + i * (col_in + 0.15), col_in) for i in range(3)]
    cax = place(0.15 + 3 * (col_in + 0.15), 0.15)
    axes[0].imshow(rgb)
    axes[0].set_title("RGB", fontsize=10)
    axes[1].imshow(np.asarray(rgb).mean(-1), cmap="gray", vmin=0, vmax=255, alpha=0.4)
    marker = float(np.clip((0.45 * col_in * 72 / max(np.sqrt(d.size), 1)) ** 2, 4.0, 120.0))
    axes[1].scatter(uv[ok, 0], uv[ok, 1], c=d[ok], cmap="turbo", vmin=vmin, vmax=vmax, s=marker,
                    edgecolors="k", linewidths=0.3)
    axes[1].set(xlim=(-0.5, w - 0.5), ylim=(h - 0.5, -0.5))
    axes[1].set_title(f"zones ({int(ok.sum())}/{d.size} valid)", fontsize=10)
    im = axes[2].imshow(np.where(pred_m > 0, pred_m, np.nan), cmap="turbo", vmin=vmin, vmax=vmax)
    axes[2].set_title("prediction (planar depth)", fontsize=10)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.colorbar(im, cax=cax, label="planar depth (m)")
    if title:
        fig.suptitle(title, fontsize=11, y=1 - 0.05 / fig_h, va="top")
    return _figure_writer(fig, out_path)


def render_panel(frame: Any, out_path: str | Path, title: str = "") -> Path:
    """`dtofsim render`'s PNG: RGB | depth / normals | material, each panel titled, depth with a
    colour bar in metres, normals with a colour key of their camera-frame axes and the material
    with a discrete bar naming every class (`dtofsim.MATERIALS`)."""
    from matplotlib.colors import BoundaryNorm, ListedColormap

    from .materials import MATERIAL_NAMES

    plt = _pyplot()
    h, w = frame.depth.shape
    col_in = 4.6
    img_in = col_in * min(max(h / w, 0.4), 1.4)
    title_in = 0.35 if title else 0.0
    bar_in = 1.4
    fig_w = 2 * (col_in + bar_in) + 0.3
    fig_h = title_in + 2 * (img_in + 0.4) + 0.1
    fig = plt.figure(figsize=(fig_w, fig_h))

    def place(col: int, row: int, w_in: float = col_in, dx_in: float = 0.0):
        x = 0.15 + col * (col_in + bar_in) + dx_in
        y = title_in + 0.35 + row * (img_in + 0.4)
        return fig.add_axes((x / fig_w, 1 - (y + img_in) / fig_h, w_in / fig_w, img_in / fig_h))

    def bar_axis(col: int, row: int):
        return place(col, row, 0.15, col_in + 0.1)

    panels = [place(c, r) for r in (0, 1) for c in (0, 1)]  # RGB, depth / normals, material
    ax = panels[0]
    ax.imshow(frame.rgb)
    ax.set_title(f"RGB ({w}×{h})", fontsize=10)

    depth = np.where(frame.depth > 0, frame.depth, np.nan)
    vmin, vmax = depth_limits(frame.depth)
    ax = panels[1]
    im = ax.imshow(depth, cmap="turbo", vmin=vmin, vmax=vmax)
    ax.set_title("planar depth (black: no surface)", fontsize=10)
    ax.set_facecolor("k")
    fig.colorbar(im, cax=bar_axis(1, 0), label="planar depth (m)")

    ax = panels[2]
    if frame.normals is not None:
        ax.imshow(np.clip(np.asarray(frame.normals) * 0.5 + 0.5, 0, 1))
        key = fig.add_axes((ax.get_position().x1 + 0.1 / fig_w, ax.get_position().y0 + 0.25 * img_in / fig_h,
                            1.0 / fig_w, 1.0 / fig_h))
        u, v = np.meshgrid(np.linspace(-1, 1, 64), np.linspace(-1, 1, 64))
        inside = u**2 + v**2 <= 1
        n = np.stack([u, v, -np.sqrt(np.clip(1 - u**2 - v**2, 0, 1))], -1)  # facing the camera
        disk = np.where(inside[..., None], n * 0.5 + 0.5, 1.0)
        key.imshow(disk)
        key.set_xticks([])
        key.set_yticks([])
        key.set_title("key: RGB = ½n + ½\nx right, y down", fontsize=7)
        ax.set_title("normals (camera frame)", fontsize=10)
    else:
        ax.text(0.5, 0.5, "no normals", ha="center", va="center", transform=ax.transAxes)
        ax.set_title("normals", fontsize=10)

    ax = panels[3]
    if frame.material is not None:
        codes = sorted(MATERIAL_NAMES)
        cmap = ListedColormap([plt.get_cmap("tab10")(i) for i in range(len(codes))])
        norm = BoundaryNorm(np.arange(len(codes) + 1) - 0.5, len(codes))
        im = ax.imshow(np.asarray(frame.material), cmap=cmap, norm=norm, interpolation="nearest")
        cb = fig.colorbar(im, cax=bar_axis(1, 1), ticks=codes)
        cb.ax.set_yticklabels([f"{c} {MATERIAL_NAMES[c]}" for c in codes], fontsize=8)
        ax.set_title("material (dtofsim.MATERIALS)", fontsize=10)
    else:
        ax.text(0.5, 0.5, "no material", ha="center", va="center", transform=ax.transAxes)
        ax.set_title("material", fontsize=10)
    for a in panels:
        a.set_xticks([])
        a.set_yticks([])
    if title:
        fig.suptitle(title, fontsize=11, y=1 - 0.05 / fig_h, va="top")
    return _figure_writer(fig, out_path)
