"""OpenCV drawing pieces for the images people look at (`dtofsim.preview`, `dtofsim.viz`).

Why not matplotlib: importing it and drawing one panel took about 1.4 s of a 1.7 s `dtofsim
preview` (issue 24 §3); these pieces draw the same panels with numpy and OpenCV in tens of
milliseconds. A `Canvas` is a white BGR image that records the box of every text it writes, so a
test can check that no two labels overlap. OpenCV's Hershey fonts have ASCII only: `ascii_text`
spells the few other characters the panels use (×, −, ½, …).
"""

from __future__ import annotations

import unicodedata
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Canvas", "PlotArea", "TextBox", "ascii_text", "colour_bar", "hex_bgr", "stamp", "ticks", "turbo_bgr"]

NO_DEPTH_BGR = (0, 0, 0)
"""Colour of pixels without depth in the colourised images."""

BLACK = (0, 0, 0)
WHITE = (255, 255, 255)

_SPELLED = {"×": "x", "−": "-", "–": "-", "—": "-", "½": "1/2", "·": "*", "≥": ">=", "≤": "<=", "°": " deg",
            "μ": "u", "µ": "u", "²": "^2", "³": "^3", "θ": "theta", "ρ": "rho", "σ": "sigma", "±": "+/-",
            "→": "->", "…": "...", "’": "'", "“": '"', "”": '"'}


def ascii_text(text: str) -> str:
    """`text` in the ASCII that OpenCV's Hershey fonts draw (other characters come out as '?')."""
    text = "".join(_SPELLED.get(ch, ch) for ch in str(text))
    return unicodedata.normalize("NFKD", text).encode("ascii", "replace").decode("ascii")


def hex_bgr(colour: str) -> tuple[int, int, int]:
    """'#rrggbb' → (b, g, r) for OpenCV."""
    c = colour.lstrip("#")
    return int(c[4:6], 16), int(c[2:4], 16), int(c[0:2], 16)


@dataclass(frozen=True)
class TextBox:
    """Where a text was written, in image pixels (x0, y0 top left; x1, y1 exclusive)."""

    text: str
    x0: int
    y0: int
    x1: int
    y1: int

    def overlaps(self, other: TextBox) -> bool:
        return self.x0 < other.x1 and other.x0 < self.x1 and self.y0 < other.y1 and other.y0 < self.y1


def _font() -> int:
    import cv2

    return cv2.FONT_HERSHEY_SIMPLEX


def text_size(text: str, size: float, thickness: int = 1) -> tuple[int, int, int]:
    """(width, height above the baseline, depth below it) of `text` in pixels."""
    import cv2

    (w, h), base = cv2.getTextSize(ascii_text(text), _font(), size, thickness)
    return w, h, base


def line_step(size: float, spacing: float = 1.45) -> int:
    """Pixels from one line's top to the next's in `Canvas.lines`."""
    return int(round(text_size("Ag", size)[1] * spacing)) + 2


@dataclass
class Canvas:
    """A white BGR image plus the box of every text drawn on it (`texts`) and named regions
    (`regions`: name → (x0, y0, x1, y1)) that callers and tests can look up."""

    img: np.ndarray
    texts: list[TextBox] = field(default_factory=list)
    regions: dict[str, tuple[int, int, int, int]] = field(default_factory=dict)

    @classmethod
    def blank(cls, width: int, height: int) -> Canvas:
        return cls(np.full((int(height), int(width), 3), 255, np.uint8))

    def text(self, text: str, x: float, y: float, size: float = 0.45, colour: tuple[int, int, int] = BLACK,
             thickness: int = 1, align: str = "left", valign: str = "top") -> TextBox:
        """Write one line with its top (`valign="top"`), middle or baseline at `y` and its left,
        centre or right at `x`; returns (and records) its box."""
        import cv2

        s = ascii_text(text)
        w, h, base = text_size(s, size, thickness)
        x0 = int(round(x - {"left": 0.0, "centre": w / 2, "right": float(w)}[align]))
        top = int(round(y - {"top": 0.0, "middle": h / 2, "baseline": float(h)}[valign]))
        cv2.putText(self.img, s, (x0, top + h), _font(), size, colour, thickness, cv2.LINE_AA)
        box = TextBox(s, x0, top, x0 + w, top + h + base)
        self.texts.append(box)
        return box

    def lines(self, lines: list[str], x: float, y: float, size: float = 0.4, colour: tuple[int, int, int] = BLACK,
              spacing: float = 1.45) -> int:
        """Several lines from the top at `y`; returns the y below the last one."""
        step = line_step(size, spacing)
        for i, line in enumerate(lines):
            if line:
                self.text(line, x, y + i * step, size, colour)
        return int(y + len(lines) * step)

    def vertical_text(self, text: str, x: float, y: float, size: float = 0.45, colour: tuple[int, int, int] = BLACK,
                      thickness: int = 1) -> TextBox:
        """Write `text` bottom to top, centred on (x, y) (an axis label beside a vertical axis)."""
        import cv2

        s = ascii_text(text)
        w, h, base = text_size(s, size, thickness)
        flat = np.full((h + base + 2, w + 2, 3), 255, np.uint8)
        cv2.putText(flat, s, (1, h + 1), _font(), size, colour, thickness, cv2.LINE_AA)
        strip = np.rot90(flat)  # the text now reads bottom to top
        x0, y0 = int(round(x - strip.shape[1] / 2)), int(round(y - strip.shape[0] / 2))
        self.paste(strip, x0, y0, darken=True)
        box = TextBox(s, x0, y0, x0 + strip.shape[1], y0 + strip.shape[0])
        self.texts.append(box)
        return box

    def paste(self, tile: np.ndarray, x: int, y: int, darken: bool = False, name: str | None = None) -> None:
        """Put `tile` with its top left at (x, y) (clipped to the canvas); `darken` keeps what is
        darker of the two (text on a white strip over lines already drawn)."""
        h, w = tile.shape[:2]
        x0, y0 = max(x, 0), max(y, 0)
        x1, y1 = min(x + w, self.img.shape[1]), min(y + h, self.img.shape[0])
        if x1 <= x0 or y1 <= y0:
            return
        src = tile[y0 - y:y1 - y, x0 - x:x1 - x]
        dst = self.img[y0:y1, x0:x1]
        dst[:] = np.minimum(dst, src) if darken else src
        if name:
            self.regions[name] = (x, y, x + w, y + h)


def wrap_to_width(text: str, width_px: int, size: float) -> list[str]:
    """`text` wrapped at spaces into lines no wider than `width_px` at font `size` (a word wider
    than that gets a line of its own)."""
    words = ascii_text(text).split()
    space = text_size(" ", size)[0]
    lines: list[str] = []
    line, used = "", 0
    for word in words:
        w = text_size(word, size)[0]
        if line and used + space + w > width_px:
            lines.append(line)
            line, used = "", 0
        line, used = (f"{line} {word}", used + space + w) if line else (word, w)
    return [*lines, line] if line else lines


def stamp(img: np.ndarray, xy: np.ndarray, radius: float, colours: np.ndarray | tuple[int, int, int],
          shape: str = "disk", edge: tuple[int, int, int] | None = BLACK) -> None:
    """Mark every point of `xy` ((N, 2) pixel x, y) at once: filled disks of `radius` in their
    `colours` ((N, 3) BGR or one colour), with a one-pixel `edge`, or diagonal crosses
    (`shape="cross"`). Later points cover earlier ones, as a scatter plot draws them."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    if not len(xy):
        return
    cols = np.broadcast_to(np.asarray(colours, np.uint8).reshape(-1, 3), (len(xy), 3))
    r = max(float(radius), 0.5)
    k = int(np.ceil(r)) + 1
    dy, dx = np.mgrid[-k:k + 1, -k:k + 1]
    if shape == "cross":
        layers = [((np.abs(dx) == np.abs(dy)) & (np.abs(dx) <= r), cols)]
    else:
        dist = np.hypot(dx, dy)
        fill = (dist <= r, cols)
        layers = [fill] if edge is None else [(dist <= r + 1.0, np.broadcast_to(np.asarray(edge, np.uint8), cols.shape)),
                                              fill]
    cx, cy = np.round(xy[:, 0]).astype(np.int64), np.round(xy[:, 1]).astype(np.int64)
    h, w = img.shape[:2]
    for mask, colour in layers:  # edge first, then the fill on top
        px = (cx[:, None] + dx[mask][None, :]).ravel()
        py = (cy[:, None] + dy[mask][None, :]).ravel()
        c = np.repeat(colour, int(mask.sum()), axis=0)
        inside = (px >= 0) & (px < w) & (py >= 0) & (py < h)
        img[py[inside], px[inside]] = c[inside]


def turbo_bgr(depth_m: np.ndarray, vmin: float, vmax: float) -> np.ndarray:
    """(…, 3) uint8 BGR: `depth_m` on OpenCV's turbo map from `vmin` to `vmax`; no depth
    (0, NaN) is `NO_DEPTH_BGR`."""
    import cv2

    d = np.asarray(depth_m, np.float64)
    known = np.isfinite(d) & (d > 0)
    t = np.clip((np.where(known, d, vmin) - vmin) / (vmax - vmin), 0.0, 1.0)
    bgr = cv2.applyColorMap(np.round(t * 255).astype(np.uint8).reshape(-1, 1), cv2.COLORMAP_TURBO)
    bgr = bgr.reshape(*d.shape, 3)
    bgr[~known] = NO_DEPTH_BGR
    return bgr


def ticks(vmin: float, vmax: float, n: int = 5) -> tuple[np.ndarray, int]:
    """Round tick values inside [vmin, vmax] (steps of 1, 2 or 5 × 10^k) and the decimals they need."""
    raw = (vmax - vmin) / max(n - 1, 1)
    if not raw > 0:
        return np.array([vmin]), 0
    mag = 10 ** np.floor(np.log10(raw))
    step = float(min((s * mag for s in (1, 2, 5, 10)), key=lambda s: abs(s - raw)))
    start = np.ceil(vmin / step - 1e-9) * step
    values = np.arange(start, vmax + step * 1e-6, step)
    values[np.abs(values) < step * 1e-6] = 0.0  # no "-0"
    return values, max(0, int(-np.floor(np.log10(step) + 1e-9)))


def colour_bar(height: int, vmin: float, vmax: float, label: str, scale: float) -> np.ndarray:
    """(height, W, 3) uint8 BGR strip: a vertical turbo bar from `vmax` (top) to `vmin`, round tick
    values beside it and `label` written bottom to top; `scale` sizes the text and the bar."""
    import cv2

    font, size = _font(), 0.5 * scale
    thick = max(int(round(scale * 1.5)), 1)
    pad = max(int(8 * scale), 3)
    bar_w = max(int(22 * scale), 8)
    values, decimals = ticks(vmin, vmax)
    text_w = max(cv2.getTextSize(f"{v:.{decimals}f}", font, size, thick)[0][0] for v in (vmin, vmax, *values))
    lw, lh = cv2.getTextSize(label, font, size, thick)[0]
    width = pad + bar_w + pad + text_w + pad + lh + 2 * pad
    side = np.full((height, width, 3), 255, np.uint8)
    top, bottom = pad, height - pad
    ramp = np.linspace(vmax, vmin, max(bottom - top, 2))[:, None] * np.ones((1, bar_w))
    side[top:bottom, pad:pad + bar_w] = turbo_bgr(ramp, vmin, vmax)
    cv2.rectangle(side, (pad, top), (pad + bar_w - 1, bottom - 1), BLACK, 1)
    for v in values:
        y = int(round(bottom - 1 - (v - vmin) / (vmax - vmin) * (bottom - top - 1)))
        cv2.line(side, (pad + bar_w, y), (pad + bar_w + pad // 2, y), BLACK, 1)
        text = f"{v:.{decimals}f}"
        th = cv2.getTextSize(text, font, size, thick)[0][1]
        cv2.putText(side, text, (pad + bar_w + pad, min(max(y + th // 2, th), height - 1)), font, size, BLACK, thick,
                    cv2.LINE_AA)
    flat = np.full((lh + 2 * pad, max(lw + 2, 1), 3), 255, np.uint8)
    cv2.putText(flat, label, (1, lh + pad // 2), font, size, BLACK, thick, cv2.LINE_AA)
    strip = np.ascontiguousarray(np.rot90(flat))  # written bottom to top
    x0 = width - strip.shape[1] - pad // 2
    sh = min(strip.shape[0], height)
    y0 = (height - sh) // 2
    side[y0:y0 + sh, x0:x0 + strip.shape[1]] = strip[:sh]
    return side


@dataclass(frozen=True)
class PlotArea:
    """A rectangle of a canvas (x0, y0, x1, y1 pixels) with data limits on both axes: the axes of
    a line plot, drawn with OpenCV."""

    x0: int
    y0: int
    x1: int
    y1: int
    xlim: tuple[float, float]
    ylim: tuple[float, float]

    def px(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """(N, 2) pixel coordinates of data points (x, y)."""
        (a, b), (c, d) = self.xlim, self.ylim
        u = self.x0 + (np.asarray(x, np.float64) - a) / (b - a) * (self.x1 - 1 - self.x0)
        v = self.y1 - 1 - (np.asarray(y, np.float64) - c) / (d - c) * (self.y1 - 1 - self.y0)
        return np.stack(np.broadcast_arrays(u, v), -1)

    def frame(self, canvas: Canvas) -> None:
        import cv2

        cv2.rectangle(canvas.img, (self.x0, self.y0), (self.x1 - 1, self.y1 - 1), BLACK, 1)

    def polyline(self, canvas: Canvas, x: np.ndarray, y: np.ndarray, colour: tuple[int, int, int],
                 thickness: int = 1) -> None:
        import cv2

        pts = np.round(self.px(x, y)).astype(np.int32)
        cv2.polylines(canvas.img, [pts], False, colour, thickness, cv2.LINE_AA)

    def vline(self, canvas: Canvas, x: float, colour: tuple[int, int, int], dash_px: int = 6,
              thickness: int = 1) -> None:
        """A dashed vertical line at data x (all dashes in one OpenCV call)."""
        import cv2

        u = int(round(float(self.px(x, self.ylim[0])[0])))
        starts = np.arange(self.y0, self.y1 - 1, 2 * dash_px)
        dashes = [np.array([[u, s], [u, min(s + dash_px, self.y1 - 1)]], np.int32) for s in starts]
        cv2.polylines(canvas.img, dashes, False, colour, thickness)

    def xticks(self, canvas: Canvas, values: np.ndarray, labels: list[str], side: str = "bottom",
               size: float = 0.4, data: np.ndarray | None = None) -> int:
        """Ticks and their labels below (or above) the axes at data x `data` (default `values`);
        returns the y just past the labels. Labels that would run into the previous one are left out."""
        import cv2

        at = np.asarray(values if data is None else data, np.float64)
        last = -10**9
        edge = self.y1 - 1 if side == "bottom" else self.y0
        sign = 1 if side == "bottom" else -1
        end = edge
        for x, text in zip(at, labels, strict=True):
            u = int(round(float(self.px(x, self.ylim[0])[0])))
            if not self.x0 - 1 <= u <= self.x1:
                continue
            cv2.line(canvas.img, (u, edge), (u, edge + sign * 4), BLACK, 1)
            w = text_size(text, size)[0]
            if u - w / 2 < last + 6:
                continue
            box = canvas.text(text, u, edge + sign * 6, size, align="centre",
                              valign="top" if side == "bottom" else "baseline")
            last = box.x1
            end = box.y1 if side == "bottom" else box.y0
        return end

    def yticks(self, canvas: Canvas, values: np.ndarray, labels: list[str], size: float = 0.4) -> int:
        """Ticks and labels left of the axes; returns the x left of the widest label."""
        import cv2

        left = self.x0
        for y, text in zip(values, labels, strict=True):
            v = int(round(float(self.px(self.xlim[0], y)[1])))
            if not self.y0 - 1 <= v <= self.y1:
                continue
            cv2.line(canvas.img, (self.x0 - 4, v), (self.x0, v), BLACK, 1)
            box = canvas.text(text, self.x0 - 6, v, size, align="right", valign="middle")
            left = min(left, box.x0)
        return left
