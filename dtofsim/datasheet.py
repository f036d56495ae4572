"""A sensor profile from the figures of its datasheet (`dtofsim sensors new`, docs/PROFILES.md §2).

A multizone dToF datasheet gives the zone grid, the field of view, the minimum and maximum ranging
distance, the frame rate and, per card reflectance and light level, the distance to which the
card is still detected in a stated share of the frames (ST: 90 %). Those figures determine

- `zones.rows`, `zones.cols`, `zones.fov_deg` (from H×V or a diagonal, §2.1);
- `photons.signal_at_1m`, the photon budget: the dark figures that the photon budget limits
  (not the range window) fix it, since in the dark the floor is the dark count alone;
- `photons.ambient_per_bin`, the ambient counts: the figures under ambient light, given the
  budget, fix the counts per klux, which scale linearly to the light the profile simulates;
- `range.min_m`, `range.max_m` and `histogram.bins`: the range window spans the sensor's maximum
  ranging distance plus the reported ranges' spread there, the histogram spans the window plus
  a pulse.

Everything else (pulse width and bin width unless given, detection threshold, dark counts,
`[noise]`, `[firmware]`, `[realism]`, camera) stays the base profile's documented value: the
figures say nothing about it. Each figure's detection rate is predicted with the simulator's own
physics (`dtofsim.sim.detection`), and a profile that the physics cannot make agree with every
figure (within a tolerance on the distance) is refused with the figure that contradicts it.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .fields import ProfileError
from .fit.fit import _fmt as toml_scalar  # one way of writing TOML values for every profile writer
from .fit.provenance import write_provenance
from .profile import SensorProfile, profile_from_toml_text
from .sim.detection import predict_detection, simulated_detection_rate

__all__ = ["AMBIENT_LEVELS", "ContradictionError", "Datasheet", "DatasheetError", "DatasheetPoint", "DerivedProfile", "PointCheck",
           "derive_profile", "fov_from_diagonal", "parse_ambient", "predicted_max_range_m", "profile_toml"]

AMBIENT_LEVELS = {"dark": 0.0, "indoor": 0.0}
"""Named light levels of datasheet figures, as daylight-equivalent klux at the target. "indoor"
is ST's indoor condition, light without infrared (VL53L0X datasheet: "Indoor: no infrared"):
LED and fluorescent lighting put almost nothing at 940 nm. Daylight through a window is not
"indoor" in this sense: give its klux (ST states 5 klux as 2 W/m² at 940 nm for the VL53L8CX)."""


class DatasheetError(ValueError):
    """The datasheet figures are malformed or contradict each other under dtofsim's physics: the
    message names the figure (option and value)."""


@dataclass(frozen=True)
class DatasheetPoint:
    """One range figure: a card of `reflectance` filling the FoV is detected to `distance_m` in the
    datasheet's share of frames, under `ambient_klux` of light (`light` as the datasheet says it)."""

    distance_m: float
    reflectance: float
    ambient_klux: float = 0.0
    light: str = "dark"

    def describe(self) -> str:
        light = "in the dark" if self.light == "dark" else ("indoors (no infrared)" if self.light == "indoor"
                                                          else f"under {self.ambient_klux:g} klux")
        return f"ρ {self.reflectance:g} to {self.distance_m:g} m {light}"

    def option_text(self) -> str:
        """The figure as the command line gives it, for error messages."""
        return f"--max-range-m {self.distance_m:g} --at-reflectance {self.reflectance:g} --ambient {self.light}"


def parse_ambient(text: str) -> tuple[float, str]:
    """`dark`, `indoor` or a number of klux (`5`, `5klux`) → (klux, label); a DatasheetError names
    the value otherwise."""
    t = str(text).strip().lower()
    if t in AMBIENT_LEVELS:
        return AMBIENT_LEVELS[t], t
    m = re.fullmatch(r"([0-9]*\.?[0-9]+(?:e[+-]?[0-9]+)?)\s*(k?lux)?", t)
    if not m:
        raise DatasheetError(f"--ambient {text!r}: expected dark, indoor or a light level in klux (e.g. 5)")
    value = float(m.group(1)) / (1000.0 if m.group(2) == "lux" else 1.0)
    if not math.isfinite(value) or value < 0 or value > 200:
        raise DatasheetError(f"--ambient {text!r}: expected a light level in [0, 200] klux (full sunlight ≈ 100)")
    return value, f"{value:g}"


def fov_from_diagonal(diagonal_deg: float, rows: int, cols: int, convention: str = "angular") -> tuple[float, float]:
    """Horizontal and vertical FoV from a diagonal figure, for square zones (docs/PROFILES.md §2.1):
    `angular` d² = h² + v² (how zone sensors quote it), `rectilinear` tan²(d/2) = tan²(h/2) + tan²(v/2)."""
    if not 0.1 < diagonal_deg < 170.0:
        raise DatasheetError(f"--diagonal-fov-deg {diagonal_deg:g}: expected a diagonal in (0.1, 170) degrees")
    hyp = math.hypot(rows, cols)
    if convention == "angular":
        return diagonal_deg * cols / hyp, diagonal_deg * rows / hyp
    if convention == "rectilinear":
        t = math.tan(math.radians(diagonal_deg) / 2.0) / hyp
        return 2.0 * math.degrees(math.atan(t * cols)), 2.0 * math.degrees(math.atan(t * rows))
    raise DatasheetError(f"--diagonal-convention {convention!r}: expected angular or rectilinear")


@dataclass(frozen=True)
class Datasheet:
    """The figures of one datasheet (the `sensors new` options); None = not given."""

    name: str
    rows: int
    cols: int
    fov_deg: tuple[float, float]
    points: tuple[DatasheetPoint, ...]
    fov_note: str = ""
    detection_rate: float = 0.9
    range_limit_m: float | None = None
    min_range_m: float | None = None
    frame_rate_hz: float | None = None
    profile_frame_rate_hz: float | None = None
    max_targets: int | None = None
    bins: int | None = None
    bin_width_ps: float | None = None
    pulse_fwhm_ps: float | None = None
    scene_ambient: str | None = None
    tolerance: float = 0.1
    reference: str = ""
    description: str = ""


@dataclass(frozen=True)
class PointCheck:
    """What the derived profile predicts at one datasheet figure."""

    point: DatasheetPoint
    role: str  # "photon budget", "ambient", "range limit" or "check"
    rate: float  # predicted share of frames detected at the figure's distance
    max_range_m: float  # predicted distance where the rate falls to the datasheet's
    deviation: float  # max_range_m / distance − 1 (one-sided for a range-limited figure)
    ok: bool
    simulated: float | None = None  # the same share measured by simulating frames, if asked
    alone: str = ""  # what this figure alone would set ("signal_at_1m 1531"), for fitted figures


@dataclass
class DerivedProfile:
    """The result of `derive_profile`: the profile, its TOML, the checks and what came from where."""

    profile: SensorProfile
    toml_text: str
    checks: list[PointCheck]
    determined: dict[str, str]  # field → the figures it comes from
    base_name: str
    ambient_per_klux: float | None  # ambient_per_bin per klux of light (None: no figure in light)
    notes: list[str] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)  # base fields reset to their default (per zone of another grid)

    @property
    def kept(self) -> dict[str, list[str]]:
        """Section → the fields left at the base profile's value (what the figures do not determine)."""
        from .profile import field_table

        out: dict[str, list[str]] = {}
        for f, *_ in field_table(self.profile):
            if f in self.determined or f in self.dropped or "." not in f:
                continue
            section, name = f.rsplit(".", 1)
            out.setdefault(section, []).append(name)
        return out


def _rate(profile: SensorProfile, point: DatasheetPoint, ambient_per_klux: float) -> float:
    return predict_detection(profile, point.distance_m, point.reflectance,
                             ambient_per_bin=ambient_per_klux * point.ambient_klux).rate


def _bisect_log(f: Any, lo: float, hi: float, target: float, increasing: bool, iters: int = 40) -> float:
    """x in [lo, hi] (log-spaced bisection) where the monotone f crosses `target`."""
    for _ in range(iters):
        mid = math.sqrt(lo * hi)
        if (f(mid) >= target) == increasing:
            hi = mid
        else:
            lo = mid
        if hi / lo < 1.0 + 1e-4:
            break
    return math.sqrt(lo * hi)


def predicted_max_range_m(profile: SensorProfile, reflectance: float, rate: float, *, ambient_per_bin: float = 0.0,
                          start_m: float = 1.0) -> float:
    """The farthest perpendicular distance at which `profile` still detects a card of
    `reflectance` in `rate` of the frames (the datasheet's "maximum ranging distance"); 0 when
    not even the nearest reportable distance is."""
    def r(d: float) -> float:
        return predict_detection(profile, d, reflectance, ambient_per_bin=ambient_per_bin).rate

    lo_lim = max(profile.range.min_m, 0.01) * 1.5
    hi_lim = profile.range.max_m * 1.05
    d = min(max(start_m, lo_lim), hi_lim)
    if r(d) >= rate:
        lo, hi = d, d
        while hi < hi_lim and r(hi) >= rate:
            lo, hi = hi, min(hi * 1.25, hi_lim)
        if r(hi) >= rate:
            return hi
    else:
        lo, hi = d, d
        while lo > lo_lim and r(lo) < rate:
            lo, hi = max(lo / 1.25, lo_lim), lo
        if r(lo) < rate:
            return 0.0
    for _ in range(30):
        mid = math.sqrt(lo * hi)
        if r(mid) >= rate:
            lo = mid
        else:
            hi = mid
        if hi / lo < 1.0005:
            break
    return lo


def _fit_budget(profile: SensorProfile, points: Sequence[DatasheetPoint], rate: float) -> list[float]:
    """signal_at_1m at which each dark figure is detected at `rate` (their geometric mean is the
    least-squares fit on log distance: in the dark the maximum range grows as √signal)."""
    values = []
    for p in points:
        def f(s: float, p: DatasheetPoint = p) -> float:
            return _rate(profile.replace(photons__signal_at_1m=s), p, 0.0)

        guess = 40.0 * p.distance_m**2 / p.reflectance
        lo, hi = guess / 30.0, guess * 30.0
        if f(hi) < rate:
            raise DatasheetError(f"{p.option_text()}: no photon budget up to {hi:.3g} counts detects this card in "
                                 f"{rate:.0%} of the frames (is the figure beyond the range window?)")
        values.append(_bisect_log(f, lo, hi, rate, increasing=True))
    return values


def _fit_ambient(profile: SensorProfile, points: Sequence[DatasheetPoint], rate: float) -> list[float]:
    """Ambient counts per bin per klux (reflectance-0.5 scene) at which each figure in light is
    detected at `rate`, given the photon budget."""
    values = []
    for p in points:
        def f(k: float, p: DatasheetPoint = p) -> float:
            return _rate(profile, p, k)

        if f(1e-9) < rate:
            raise DatasheetError(
                f"{p.option_text()}: detected in only {f(0.0):.0%} of the frames even without ambient light, given the "
                f"photon budget from the dark figures; light cannot lengthen the range: this figure contradicts them")
        hi = 1.0
        while f(hi) >= rate and hi < 1e7:
            hi *= 10.0
        values.append(_bisect_log(f, 1e-9, hi, rate, increasing=False))
    return values


def _geomean(values: Sequence[float]) -> float:
    return math.exp(sum(math.log(v) for v in values) / len(values))


def _bins_for(profile: SensorProfile, max_m: float) -> int:
    """Bins whose span covers `max_m` plus 4 pulse σ after the histogram's zero (the time offset,
    the latest zone's), so the last reportable return's pulse fits."""
    hs = profile.histogram
    late = float(np.max(hs.zone_offsets_m))
    return int(math.ceil((max_m + late + 4.0 * hs.pulse_sigma_m) / hs.bin_m)) + 1


def _wide_window(profile: SensorProfile, limit_m: float) -> SensorProfile:
    """`profile` with a provisional range window well beyond `limit_m` (the cut then never bites)."""
    max_m = limit_m * 1.5 + 0.5
    return profile.replace(range__max_m=max_m, histogram__bins=_bins_for(profile, max_m))


def _window(profile: SensorProfile, limit_m: float, reflectance: float) -> tuple[float, int]:
    """(range.max_m, histogram.bins): the window ends beyond the reported ranges of a card of
    `reflectance` at the range limit (mean + 4σ, so the cut does not lower the datasheet's rate
    there); the histogram spans it plus 4 pulse σ (the last return's pulse fits)."""
    pred = predict_detection(_wide_window(profile, limit_m), limit_m, reflectance, ambient_per_bin=0.0)
    bin_m = profile.histogram.bin_m
    mean = float(np.nanmax(pred.range_mean_m)) if np.isfinite(pred.range_mean_m).any() else limit_m
    sd = float(np.nanmax(pred.range_sd_m)) if np.isfinite(pred.range_sd_m).any() else bin_m
    max_m = math.ceil((max(mean, limit_m) + 4.0 * max(sd, 0.25 * bin_m)) * 100.0) / 100.0
    return max_m, _bins_for(profile, max_m)


def _check_inputs(sheet: Datasheet) -> None:
    if not sheet.points:
        raise DatasheetError("no range figure: give --max-range-m with --at-reflectance (and --ambient) at least once")
    for what, n in (("--rows", sheet.rows), ("--cols", sheet.cols)):
        if not 1 <= n <= 512:
            raise DatasheetError(f"{what} {n}: expected a zone count in [1, 512]")
    for axis, deg in zip(("horizontal", "vertical"), sheet.fov_deg, strict=True):
        if not 0.1 <= deg <= 170.0:
            raise DatasheetError(f"--fov-deg: {axis} FoV {deg:g}° outside [0.1, 170]")
    if not 0.0 < sheet.detection_rate < 1.0:
        raise DatasheetError(f"--detection-rate {sheet.detection_rate:g}: expected a share in (0, 1), e.g. 0.9")
    for p in sheet.points:
        if not (math.isfinite(p.distance_m) and 0.0 < p.distance_m <= 500.0):
            raise DatasheetError(f"--max-range-m {p.distance_m:g}: expected a distance in (0, 500] m")
        if not 0.0 < p.reflectance <= 1.0:
            raise DatasheetError(f"--at-reflectance {p.reflectance:g}: expected a reflectance in (0, 1] (0.17 for 17 %)")
    far = max(p.distance_m for p in sheet.points)
    if sheet.range_limit_m is not None and far > sheet.range_limit_m * (1 + 1e-9):
        raise DatasheetError(f"--max-range-m {far:g} exceeds --range-limit-m {sheet.range_limit_m:g}: "
                             "no figure can lie beyond the sensor's maximum ranging distance")
    lo = sheet.min_range_m
    if lo is not None and not 0.0 <= lo < min(p.distance_m for p in sheet.points):
        raise DatasheetError(f"--min-range-m {lo:g}: expected a distance in [0, {min(p.distance_m for p in sheet.points):g}) m "
                             "(below every range figure)")
    for what, hz in (("--frame-rate-hz", sheet.frame_rate_hz), ("--profile-frame-rate-hz", sheet.profile_frame_rate_hz)):
        if hz is not None and not 0.0 < hz <= 10000.0:
            raise DatasheetError(f"{what} {hz:g}: expected a frame rate in (0, 10000] Hz")
    if sheet.profile_frame_rate_hz is not None and sheet.frame_rate_hz is None:
        raise DatasheetError("--profile-frame-rate-hz needs --frame-rate-hz (the rate the datasheet's figures hold for)")
    if not 0.0 < sheet.tolerance < 1.0:
        raise DatasheetError(f"--tolerance {sheet.tolerance:g}: expected a relative distance in (0, 1), e.g. 0.1")


@dataclass(frozen=True)
class _Roles:
    """The figures by what they determine."""

    limit_m: float  # the sensor's maximum ranging distance
    limited: tuple[DatasheetPoint, ...]  # at the range limit: lower bounds only
    dark: tuple[DatasheetPoint, ...]  # photon-limited, no light: the photon budget
    lit: tuple[DatasheetPoint, ...]  # photon-limited, under light: the ambient counts


def _roles(sheet: Datasheet) -> _Roles:
    limit = sheet.range_limit_m if sheet.range_limit_m is not None else max(p.distance_m for p in sheet.points)
    at_limit = sheet.range_limit_m is not None
    limited = tuple(p for p in sheet.points if at_limit and p.distance_m >= limit * (1 - 1e-9))
    free = [p for p in sheet.points if p not in limited]
    roles = _Roles(limit, limited, tuple(p for p in free if p.ambient_klux == 0.0), tuple(p for p in free if p.ambient_klux > 0.0))
    if not roles.dark:
        if limited and not roles.lit:
            raise DatasheetError(f"every figure lies at --range-limit-m {limit:g}: they bound the photon budget from below "
                                 "only; add one that the photons limit (a grey card's range, in the dark)")
        raise DatasheetError("no dark figure below the range limit: the figures under light alone cannot separate the photon "
                             "budget from the ambient counts; add the dark figure of a card (--ambient dark)")
    if any(p.ambient_klux > 0.0 for p in limited) and not roles.lit:
        raise DatasheetError("the only figures under ambient light lie at the range limit: they bound the ambient counts "
                             "from above only; add one the light limits (a grey card under the same light)")
    return roles


PER_ZONE = ("zones.zone_gain", "histogram.zone_time_offset_ps")
"""Base fields that hold one value per zone of the base's grid: they cannot carry over to another."""


def _given(sheet: Datasheet, base: SensorProfile) -> tuple[SensorProfile, dict[str, str], list[str]]:
    """`base` with the figures the datasheet states directly (grid, FoV, optional histogram and
    range figures), field → where each comes from, and notes on what of the base was dropped."""
    changes: dict[str, Any] = {"zones__rows": int(sheet.rows), "zones__cols": int(sheet.cols),
                               "zones__fov_deg": (float(sheet.fov_deg[0]), float(sheet.fov_deg[1]))}
    determined = {"zones.rows": f"{sheet.rows} zone rows", "zones.cols": f"{sheet.cols} zone columns",
                  "zones.fov_deg": sheet.fov_note or f"{sheet.fov_deg[0]:g}°×{sheet.fov_deg[1]:g}° FoV"}
    notes = []
    if (sheet.rows, sheet.cols) != (base.rows, base.cols):
        for key in PER_ZONE:
            sec, name = key.split(".")
            if getattr(getattr(base, sec), name, ()):
                changes[f"{sec}__{name}"] = ()
                notes.append(f"{key}: the base's values are per zone of its {base.rows}×{base.cols} grid; left empty "
                             f"for {sheet.rows}×{sheet.cols} (the field's default)")
    for key, value, what in (("histogram__bin_width_ps", sheet.bin_width_ps, "bin width {:g} ps"),
                             ("histogram__pulse_fwhm_ps", sheet.pulse_fwhm_ps, "pulse FWHM {:g} ps"),
                             ("photons__max_targets", sheet.max_targets, "up to {} targets per zone"),
                             ("range__min_m", sheet.min_range_m, "minimum ranging distance {:g} m")):
        if value is not None:
            changes[key] = value
            determined[key.replace("__", ".")] = what.format(value)
    return base.replace(**changes), determined, notes


def _scene(sheet: Datasheet, roles: _Roles, per_klux: float | None) -> tuple[float, str] | None:
    """(klux, label) of the light the profile simulates, None to keep the base's ambient."""
    if sheet.scene_ambient is not None:
        klux, label = parse_ambient(sheet.scene_ambient)
        if per_klux is None and klux > 0.0:
            raise DatasheetError(f"--scene-ambient {sheet.scene_ambient}: no figure under ambient light gives the counts "
                                 "per klux; add one (--ambient KLUX) or simulate --scene-ambient dark")
        return klux, label
    if roles.lit:
        brightest = max(roles.lit, key=lambda p: p.ambient_klux)
        return brightest.ambient_klux, brightest.light
    return None


def _check(prof: SensorProfile, p: DatasheetPoint, roles: _Roles, sheet: Datasheet, per_klux: float,
           alone: str, simulate_frames: int) -> PointCheck:
    """What `prof` predicts at figure `p` (and measures, with `simulate_frames`)."""
    rate = sheet.detection_rate
    amb = per_klux * p.ambient_klux
    d_max = predicted_max_range_m(prof, p.reflectance, rate, ambient_per_bin=amb, start_m=p.distance_m)
    dev = d_max / p.distance_m - 1.0
    if p in roles.limited:
        role, ok = "range limit", dev >= -sheet.tolerance
    else:
        group = roles.dark if p in roles.dark else roles.lit
        role = ("photon budget" if p in roles.dark else "ambient") + (" (mean)" if len(group) > 1 else "")
        ok = abs(dev) <= sheet.tolerance
    sim = None
    if simulate_frames > 0:
        sim = simulated_detection_rate(prof, p.distance_m, p.reflectance, frames=simulate_frames, ambient_per_bin=amb)
    return PointCheck(p, role, _rate(prof, p, per_klux), d_max, dev, ok, sim, alone)


def derive_profile(sheet: Datasheet, base: SensorProfile, *, simulate_frames: int = 0) -> DerivedProfile:
    """The profile that `sheet`'s figures determine on top of `base` (module docstring); raises a
    DatasheetError naming the figure when they contradict each other or the physics.

    `simulate_frames` > 0 also measures each figure's rate by simulating that many frames
    (`simulated_detection_rate`), the check of the prediction by sampling."""
    _check_inputs(sheet)
    roles = _roles(sheet)
    rate = sheet.detection_rate
    prof, determined, notes = _given(sheet, base)
    # The range window from a provisional budget (a wide window), then budget and ambient in it.
    budget = _geomean(_fit_budget(_wide_window(prof, roles.limit_m), roles.dark, rate))
    max_m, bins = _window(prof.replace(photons__signal_at_1m=budget), roles.limit_m, max(p.reflectance for p in sheet.points))
    if sheet.bins is not None:
        span = sheet.bins * prof.histogram.bin_m - float(np.max(prof.histogram.zone_offsets_m))
        if span < max_m:
            raise DatasheetError(f"--bins {sheet.bins}: {sheet.bins} bins of {prof.histogram.bin_width_ps:g} ps span "
                                 f"{span:.3f} m, short of the range window {max_m:g} m the range figures need")
        bins = int(sheet.bins)
    prof = prof.replace(range__max_m=max_m, histogram__bins=bins)
    budgets = _fit_budget(prof, roles.dark, rate)
    prof = prof.replace(photons__signal_at_1m=_geomean(budgets))
    ambients = _fit_ambient(prof, roles.lit, rate) if roles.lit else []
    per_klux = _geomean(ambients) if ambients else None
    determined["range.max_m"] = f"range limit {roles.limit_m:g} m + the reported ranges' spread there (mean + 4σ)"
    determined["histogram.bins"] = (f"{bins} bins (datasheet)" if sheet.bins is not None
                                    else f"spans range.max_m + 4 pulse σ at {prof.histogram.bin_width_ps:g} ps per bin")
    determined["photons.signal_at_1m"] = "; ".join(p.describe() for p in roles.dark) + f", in {rate:.0%} of the frames"
    scene = _scene(sheet, roles, per_klux)
    if scene is None:
        notes.append(f"photons.ambient_per_bin stays the base's {prof.photons.ambient_per_bin:g} counts/bin: no figure "
                     "under ambient light (add one with --ambient KLUX to derive it)")
    else:
        klux, label = scene
        prof = prof.replace(photons__ambient_per_bin=(per_klux or 0.0) * klux)
        determined["photons.ambient_per_bin"] = (
            f"{klux:g} klux × {per_klux:.4g} counts/bin per klux, from " + "; ".join(p.describe() for p in roles.lit)
            + f", in {rate:.0%} of the frames" if per_klux is not None and klux > 0.0 else f"{label}: no ambient light")
    alone = {p: f"signal_at_1m {v:.4g}" for p, v in zip(roles.dark, budgets, strict=True)}
    alone.update({p: f"{v:.4g} ambient counts/bin per klux" for p, v in zip(roles.lit, ambients, strict=True)})
    checks = [_check(prof, p, roles, sheet, per_klux or 0.0, alone.get(p, ""), simulate_frames) for p in sheet.points]
    if not all(c.ok for c in checks):
        raise ContradictionError(checks, sheet.tolerance, rate)
    if sheet.profile_frame_rate_hz is not None and sheet.frame_rate_hz is not None:
        # Counts scale with the integration time per frame (continuous ranging: ∝ 1/frame rate).
        scale = sheet.frame_rate_hz / sheet.profile_frame_rate_hz
        prof = prof.replace(photons__signal_at_1m=prof.photons.signal_at_1m * scale,
                     photons__ambient_per_bin=prof.photons.ambient_per_bin * scale)
        notes.append(f"counts scaled by {scale:.4g} from the figures' {sheet.frame_rate_hz:g} Hz to "
                     f"{sheet.profile_frame_rate_hz:g} Hz (integration time per frame ∝ 1/frame rate); the checks "
                     "above are at the figures' rate")
    dropped = [k for k in PER_ZONE if any(n.startswith(f"{k}:") for n in notes)]
    derived = DerivedProfile(profile=prof, toml_text="", checks=checks, determined=determined, base_name=base.name,
                             ambient_per_klux=per_klux, notes=notes, dropped=dropped)
    text = write_provenance(profile_toml(_named(prof, sheet), _field_notes(derived)), "sensors new",
                            [ln for h in _header(derived, sheet, base) for ln in _wrap(h)])
    try:
        derived.profile = profile_from_toml_text(text, f"<sensors new {sheet.name}>")
    except ProfileError as exc:  # the figures put a field outside its admissible range
        raise DatasheetError(f"the figures give an invalid profile: {exc}") from None
    derived.toml_text = text
    return derived


class ContradictionError(DatasheetError):
    """Some figures disagree with the profile the others determine; `checks` holds every figure's."""

    def __init__(self, checks: list[PointCheck], tolerance: float, rate: float) -> None:
        self.checks = checks
        lines = []
        for c in checks:
            if c.ok:
                continue
            if c.role == "range limit":
                lines.append(f"{c.point.option_text()}: the profile detects this card in {c.rate:.0%} of the frames at "
                             f"{c.point.distance_m:g} m, short of the datasheet's {rate:.0%} (reaches {c.max_range_m:.2f} m)")
            else:
                alone = f"; alone it would set {c.alone}" if c.alone else ""
                lines.append(f"{c.point.option_text()}: the profile's range there is {c.max_range_m:.2f} m "
                             f"({c.deviation:+.0%}, tolerance ±{tolerance:.0%}{alone}): it contradicts the other figures")
        super().__init__("the datasheet figures contradict each other under dtofsim's physics "
                         "(docs/PROFILES.md §2.6):\n  " + "\n  ".join(lines))


def _named(prof: SensorProfile, sheet: Datasheet) -> SensorProfile:
    h, v = prof.fov_deg
    desc = sheet.description or (f"{prof.rows}×{prof.cols} zones, {h:g}°×{v:g}° FoV, "
                                 f"{prof.range.min_m:g}–{prof.range.max_m:g} m, from its datasheet"
                                 + (f" ({sheet.frame_rate_hz:g} Hz)" if sheet.frame_rate_hz else ""))
    return dataclasses.replace(prof, name=sheet.name, description=desc, reference=sheet.reference)


def _field_notes(derived: DerivedProfile) -> dict[str, str]:
    return {k: f"from the datasheet: {v}" for k, v in derived.determined.items()}


def _header(derived: DerivedProfile, sheet: Datasheet, base: SensorProfile) -> list[str]:
    figs = ", ".join(p.describe() for p in sheet.points)
    lines = [f"Made by `dtofsim sensors new` for {sheet.name} from its datasheet"
             + (f" ({sheet.reference})" if sheet.reference else "") + ":",
             f"{sheet.rows}×{sheet.cols} zones, {sheet.fov_note or f'{sheet.fov_deg[0]:g}°×{sheet.fov_deg[1]:g}° FoV'}, range figures at "
             f"{sheet.detection_rate:.0%} detection: {figs}"
             + (f"; range limit {sheet.range_limit_m:g} m" if sheet.range_limit_m is not None else "")
             + (f"; {sheet.frame_rate_hz:g} Hz" if sheet.frame_rate_hz else "") + ".",
             "Predicted at each figure (dtofsim.sim.detection): " + "; ".join(
                 f"{c.point.describe()}: {c.rate:.0%} detected, range {c.max_range_m:.2f} m" for c in derived.checks) + ".",
             f"Fields with a 'from the datasheet' comment come from these figures; every other field is the base "
             f"profile's documented default ({base.name}, sha256 {base.sha256[:12]}): the figures do not determine it."]
    return lines + derived.notes


def _fmt(value: Any) -> str:
    """A TOML value as `sensors fit` writes one, lists included."""
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return toml_scalar(value)


def _wrap(text: str, width: int = 98) -> list[str]:
    """`text` as lines of at most `width` characters (words kept whole)."""
    lines: list[str] = []
    cur = ""
    for w in text.split():
        if cur and len(cur) + 1 + len(w) > width:
            lines.append(cur)
            cur = w
        else:
            cur = f"{cur} {w}" if cur else w
    return [*lines, cur] if cur else lines


def profile_toml(profile: SensorProfile, notes: Mapping[str, str] | None = None) -> str:
    """Every field of `profile` as TOML (a complete profile: nothing left to the loader's
    defaults), `notes[field]` as a comment after its value."""
    notes = notes or {}
    out: list[str] = []

    def is_table(value: Any) -> bool:
        return dataclasses.is_dataclass(value) and not isinstance(value, type)

    def table(path: str, obj: Any) -> None:
        scalars, subs = [], []
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if is_table(value):
                subs.append((f"{path}.{f.name}", value))
            else:
                key = f"{path}.{f.name}"
                scalars.append(f"{f.name} = {_fmt(value)}" + (f"  # {notes[key]}" if key in notes else ""))
        if scalars:
            out.extend(["", f"[{path}]", *scalars])
        for sub in subs:
            table(*sub)

    tables = []
    for f in dataclasses.fields(profile):
        if f.name in ("toml_text", "path"):
            continue
        value = getattr(profile, f.name)
        if is_table(value):
            tables.append((f.name, value))
        else:
            out.append(f"{f.name} = {_fmt(value)}")
    for t in tables:
        table(*t)
    return "\n".join(out) + "\n"
