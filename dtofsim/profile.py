"""Sensor profiles: one TOML file per dToF sensor, loaded into a frozen, validated `SensorProfile`.

Every field is declared once, below, with its unit and meaning (`spec(...)` metadata); the loader,
the error messages and `dtofsim sensors show` all read that one declaration. Adapting dtofsim to a
new sensor is copying a TOML from `sensors/` and editing values (README, "A new sensor").
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, get_type_hints

import numpy as np

from .fields import ProfileError, check_ordered_pairs, spec
from .registry import Registry
from .tomlfile import parse_toml
from .tomlfile import read_toml_text as _read_toml_text

__all__ = [
    "REALISM_TABLES",
    "SPEED_OF_LIGHT_M_S",
    "ProfileError",
    "RealismTable",
    "SensorProfile",
    "SequenceConditions",
    "field_table",
    "list_profiles",
    "load_profile",
    "profile_from_toml_text",
    "realism_section",
]

SPEED_OF_LIGHT_M_S = 299_792_458.0
MAX_TEXT_CHARS = 65536
"""Longest text field of a profile (description, reference); `name` is one line of ≤ 128."""


# --------------------------------------------------------------------------------------------
# Sections. Each is a frozen dataclass; TOML tables map 1:1 onto them.
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class Zones:
    """The zone grid and its optics (DEPTHOR++ §III-B "overall distribution")."""

    rows: int = spec("zones", "zone rows (vertical)", lo=1, hi=512)
    cols: int = spec("zones", "zone columns (horizontal)", lo=1, hi=512)
    fov_deg: tuple[float, float] = spec("deg", "full field of view (horizontal, vertical), zone centres span it", length=2, lo=0.1, hi=170)
    fill_factor: float = spec("1", "fraction of the zone pitch covered by one zone's iFoV, per axis (1 = zones touch)", default=1.0, lo=0.01, hi=2.0)
    samples: int = spec("rays/axis", "sub-rays per zone and axis that sample the iFoV cone (samples² rays per zone)", default=8, lo=1, hi=64)
    edge_gain: float = spec("1", "relative optical gain of edge zones (corner zones get its square)", default=1.0, lo=0.0, hi=1.0)
    zone_gain: tuple[float, ...] = spec("1", "relative optical gain of every zone, row-major (illumination × vignetting map, "
                                        "e.g. from `sensors fit --format tmf882x-json`); replaces edge_gain; empty = edge_gain",
                                        default=(), lo=0.0, hi=100.0, length=-1)
    subframes: tuple[int, ...] = spec("-", "sub-frame in which each zone is measured, for a sensor that reads its grid in turn "
                                      "(e.g. an 8×8 frame as four 4×4 sub-frames): rows·cols values row-major, or k² values "
                                      "read as a k×k tile repeated over the grid; sub-frame j of K is measured (j + ½)/K − ½ "
                                      "frame periods from the frame's middle, so a moving sensor's zones see the scene at "
                                      "different moments (docs/PHYSICS.md §16.4); empty = all zones at once",
                                      default=(), lo=0, hi=4096, length=-1)

    def subframe_offsets(self) -> np.ndarray:
        """(rows·cols,) moment each zone is measured, in frame periods from the frame's middle
        (zeros when the grid is read at once)."""
        n = self.rows * self.cols
        if not self.subframes:
            return np.zeros(n)
        sub = np.asarray(self.subframes, np.int64)
        if sub.size != n:
            k = math.isqrt(sub.size)
            r, c = np.divmod(np.arange(n), self.cols)
            sub = sub[(r % k) * k + c % k]
        count = int(np.asarray(self.subframes).max()) + 1
        return (sub + 0.5) / count - 0.5


@dataclass(frozen=True, kw_only=True)
class Extrinsics:
    """Pose of the dToF sensor in the RGB camera frame (x right, y down, z forward)."""

    translation_m: tuple[float, float, float] = spec("m", "sensor origin in the RGB camera frame", default=(0.0, 0.0, 0.0), length=3, lo=-1.0, hi=1.0)
    rotation_deg: tuple[float, float, float] = spec("deg", "sensor rotation about the camera's x, y, z axes (applied z·y·x)", default=(0.0, 0.0, 0.0), length=3, lo=-45, hi=45)


@dataclass(frozen=True, kw_only=True)
class RangeLimits:
    """Detection range of the sensor (radial distance)."""

    min_m: float = spec("m", "nearest reportable return", default=0.02, lo=0.0, hi=100)
    max_m: float = spec("m", "farthest reportable return (maximum reception time)", lo=0.05, hi=500)
    reports: str = spec("-", "what the device reports per zone: 'radial' distance along the zone's centre ray, or "
                        "'perpendicular' distance along the sensor axis (radial·cos of the zone angle); state the source in the TOML",
                        default="radial", choices=("radial", "perpendicular"))


@dataclass(frozen=True, kw_only=True)
class Histogram:
    """Time histogram of a SPAD zone (bins of the time-to-digital converter)."""

    bins: int = spec("bins", "histogram bins per zone", lo=4, hi=4096)
    bin_width_ps: float = spec("ps", "width of one time bin (round trip)", lo=1.0, hi=1e6)
    pulse_fwhm_ps: float = spec("ps", "full width at half maximum of the laser pulse ⊛ timing jitter (Gaussian)", lo=1.0, hi=1e6)
    crosstalk: float = spec("1", "fraction of each zone's return that leaks into its 4 neighbours", default=0.0, lo=0.0, hi=0.5)
    time_offset_ps: float = spec("ps", "round-trip time from the histogram's start to the arrival of light from zero distance (the "
                                 "TDC starts before the laser fires); 0 = zero distance at the first bin's edge", default=0.0, lo=0.0, hi=1e7)
    pulse_shape: tuple[float, ...] = spec("1", "measured single-return histogram (e.g. the reference histogram less its floor): "
                                          "relative counts one bin records from a return at each time offset, one sample per "
                                          "pulse_shape_step_ps, peak = the return's time; empty = a Gaussian of pulse_fwhm_ps",
                                          default=(), lo=0.0, hi=1e12, length=-1)
    pulse_shape_step_ps: float = spec("ps", "time step between pulse_shape samples; 0 = one bin", default=0.0, lo=0.0, hi=1e6)
    zone_time_offset_ps: tuple[float, ...] = spec("ps", "extra time offset of each zone, row-major (delay between a zone's "
                                                  "SPADs and its TDC); moves the zone's histogram and its reported range; "
                                                  "empty = none", default=(), lo=-1e6, hi=1e6, length=-1)
    reference_delay_ps: float = spec("ps", "delay of the device's distance zero (its reference histogram's peak) after zero-distance "
                                     "light; reported ranges are c·delay/2 short, the histogram is not moved", default=0.0,
                                     lo=-1e6, hi=1e6)

    @property
    def offset_m(self) -> float:
        """Radial metres before the histogram's zero distance: c·time_offset/2."""
        return SPEED_OF_LIGHT_M_S * self.time_offset_ps * 1e-12 / 2.0

    @property
    def zone_offsets_m(self) -> np.ndarray | float:
        """Radial metres each zone's returns arrive late: (offset_m + c·zone_time_offset/2) per zone
        (Z,), or the scalar offset_m when no zone has its own."""
        if not self.zone_time_offset_ps:
            return self.offset_m
        return self.offset_m + SPEED_OF_LIGHT_M_S * np.asarray(self.zone_time_offset_ps, np.float64) * 1e-12 / 2.0

    @property
    def reference_delay_m(self) -> float:
        """Radial metres by which reported ranges fall short: c·reference_delay/2."""
        return SPEED_OF_LIGHT_M_S * self.reference_delay_ps * 1e-12 / 2.0

    @property
    def span_m(self) -> float:
        """Radial distance the histogram covers after its zero: bins·bin_m − offset_m."""
        return self.bins * self.bin_m - self.offset_m

    @property
    def bin_m(self) -> float:
        """Radial metres per bin: c·Δt/2."""
        return SPEED_OF_LIGHT_M_S * self.bin_width_ps * 1e-12 / 2.0

    @property
    def pulse_sigma_m(self) -> float:
        """Gaussian σ of the pulse, as radial metres."""
        return SPEED_OF_LIGHT_M_S * self.pulse_fwhm_ps * 1e-12 / 2.0 / (2.0 * math.sqrt(2.0 * math.log(2.0)))


@dataclass(frozen=True, kw_only=True)
class Photons:
    """Photon budget and detection (Poisson counting, single_spad_depth / Lindell et al. 2018)."""

    signal_at_1m: float = spec("counts", "expected signal counts of a zone filled by a reflectance-1 Lambertian plane facing it at 1 m", lo=0.0, hi=1e9)
    ambient_per_bin: float = spec("counts/bin", "ambient counts per bin from a reflectance-0.5 scene", lo=0.0, hi=1e7)
    dark_per_bin: float = spec("counts/bin", "dark counts per bin (independent of the scene)", default=0.0, lo=0.0, hi=1e7)
    threshold_snr: float = spec("1", "detection threshold: (peak − ambient)/√peak above which a peak is reported", lo=0.0, hi=1e4)
    min_signal: float = spec("counts", "minimum net peak counts to report a return", default=5.0, lo=0.0, hi=1e9)
    max_targets: int = spec("targets", "returns reported per zone (the strongest is primary)", default=1, lo=1, hi=16)
    target_order: str = spec("-", "which return is primary", default="strongest", choices=("strongest", "closest"))
    gaussian_above: float = spec("counts", "bins whose mean exceeds this draw a moment-matched normal instead of Poisson (speed; Poisson otherwise)", default=1e9, lo=0.0, hi=1e12)
    pileup_cycles: float = spec("cycles", "laser cycles per histogram, each recording at most the first photon of a zone (first-photon "
                                "pile-up, Coates 1968); 0 = every photon counted", default=0.0, lo=0.0, hi=1e12)
    dead_time_counts: float = spec("counts", "paralyzable SPAD dead time: a zone's sensitivity falls as exp(−N/dead_time_counts), N its "
                                   "expected incident counts per frame (signal + ambient, all bins); 0 = no dead-time loss",
                                   default=0.0, lo=0.0, hi=1e12)


@dataclass(frozen=True, kw_only=True)
class RangeNoise:
    """Range errors beyond shot noise (timing jitter, TDC quantisation, drift, calibration residuals).

    Applied as a per-zone shift of the zone's time axis before peak detection, so the histogram
    carries the same error as the reported range; the reported σ adds the random part in
    quadrature. All zero by default: a profile without `[noise]` simulates shot noise only.
    """

    enabled: bool = spec("-", "switch the whole section off without editing its values", default=True)
    floor_m: float = spec("m", "σ of a random range error present at every range (timing jitter, quantisation)", default=0.0, lo=0.0, hi=10.0)
    growth: float = spec("m/m", "σ of a random range error proportional to range (clock jitter ∝ time of flight); adds in quadrature to floor_m", default=0.0, lo=0.0, hi=1.0)
    frame_drift_m: float = spec("m", "σ of a random offset shared by all zones of one frame (per-frame drift)", default=0.0, lo=0.0, hi=10.0)
    bias_m: float = spec("m", "constant range offset of every zone (calibration residual)", default=0.0, lo=-10.0, hi=10.0)
    gain: float = spec("1", "relative range scale error of every zone: range·(1 + gain)", default=0.0, lo=-0.5, hi=0.5)
    zone_offset_m: float = spec("m", "σ of a fixed per-zone offset (calibration residual), drawn once per device from device_seed", default=0.0, lo=0.0, hi=10.0)
    zone_gain: float = spec("1", "σ of a fixed per-zone relative scale error, drawn once per device from device_seed", default=0.0, lo=0.0, hi=0.5)
    device_seed: int = spec("-", "seed of the fixed per-zone offsets and gains (one physical device)", default=0, lo=0, hi=2**31 - 1)
    walk_m: float = spec("m", "reflectance-dependent range walk: + walk_m·log2(0.5/ρ) for a zone of mean reflectance ρ (darker reads farther when > 0)", default=0.0, lo=-1.0, hi=1.0)


@dataclass(frozen=True, kw_only=True)
class Firmware:
    """The device's own validity rules, which turn weak or noisy returns into "missing".

    Modelled on ST's VL53L5CX target status (UM2884): 5 and 9 valid, 3 sigma too high, 10 range
    valid but no target at the previous range (a temporal-consistency rule), 255 no target.
    Permissive by default.
    """

    enabled: bool = spec("-", "switch the whole section off without editing its values", default=True)
    max_sigma_m: float = spec("m", "returns whose reported σ exceeds this are rejected (ST status 3)", default=1000.0, lo=0.0, hi=1000.0)
    consecutive: bool = spec("-", "a return must also have been detected in the previous frame (ST status 10); the previous "
                             "frame is an independent count of the same scene seen before the sensor moved by conditions.motion_m", default=False)
    max_step_m: float = spec("m", "with consecutive: the previous frame's detection counts only within this distance of the current "
                             "range (a range step per frame beyond it is status 10 too); 1000 = any detection counts", default=1000.0, lo=0.0, hi=1000.0)
    frame_dropout: float = spec("1", "probability that the device reports no target in a whole frame (a dropped frame, ST status 255 "
                                "in every zone); with consecutive the frame after it loses its returns too", default=0.0, lo=0.0, hi=1.0)
    frame_dropout_within_m: float = spec("m", "frame_dropout applies only to frames whose nearest zone (the mean range of its "
                                         "sub-rays) is nearer than this (the VL53L5CX flights drop frames only within "
                                         "0.75 m of the panel, PHYSICS.md §16.3); 1000 = any frame", default=1000.0, lo=0.0,
                                         hi=1000.0)


@dataclass(frozen=True, kw_only=True)
class SequenceConditions:
    """What varies between captures of one device, as distributions drawn once per sequence.

    One real capture is one sample of the sensor's conditions: the photon budget (target
    reflectance, cover glass, temperature), the ambient light, the noise floor and the bias
    change from capture to capture (docs/PHYSICS.md §16). A *sequence* is a job's run of
    `sequence_length` consecutive frames: frame i belongs to sequence i // sequence_length and
    all its frames share one draw from `SeedSequence([seed, sequence])` (`dtofsim.sim.conditions`).
    Every width is 0 by default: each sequence is the profile's nominal condition, as before.
    `dtofsim sensors fit` estimates the widths from the spread between captures.
    """

    sequence_length: int = spec("frames", "consecutive frames sharing one draw of the conditions (sequence = frame index // sequence_length)", default=32, lo=1, hi=10**9)
    signal_log_sigma: float = spec("1", "σ of ln(m): the photon budget of a sequence is signal_at_1m·m, m log-normal with median 1 (target reflectance, optics, temperature)", default=0.0, lo=0.0, hi=3.0)
    signal_range: tuple[float, float] = spec("1", "bounds of the photon-budget multiplier m (draws are clipped to them)", default=(0.25, 4.0), length=2, lo=0.0, hi=100.0)
    ambient_log_sigma: float = spec("1", "σ of ln(a): the ambient of a sequence is ambient_per_bin·a, a log-normal with median 1 (room light, sunlight)", default=0.0, lo=0.0, hi=3.0)
    ambient_range: tuple[float, float] = spec("1", "bounds of the ambient multiplier a (draws are clipped to them)", default=(0.1, 10.0), length=2, lo=0.0, hi=1000.0)
    floor_sigma_m: float = spec("m", "σ of a sequence's noise floor around noise.floor_m (normal, clipped to floor_range_m)", default=0.0, lo=0.0, hi=1.0)
    floor_range_m: tuple[float, float] = spec("m", "bounds of a sequence's noise floor", default=(0.0, 0.1), length=2, lo=0.0, hi=10.0)
    bias_sigma_m: float = spec("m", "σ of a sequence's range offset added to noise.bias_m (normal, clipped to bias_range_m)", default=0.0, lo=0.0, hi=1.0)
    bias_range_m: tuple[float, float] = spec("m", "bounds of that offset", default=(-0.2, 0.2), length=2, lo=-10.0, hi=10.0)
    motion_m: tuple[float, float] = spec("m/frame", "[low, high] of the sensor's displacement along its axis between consecutive frames (> 0 towards the scene), uniform per sequence: what the previous frame saw for firmware.consecutive", default=(0.0, 0.0), length=2, lo=-10.0, hi=10.0)
    source: str = spec("-", "where these distributions come from (e.g. the captures of a `sensors fit`)", default="")


@dataclass(frozen=True)
class RealismTable:
    """One `[realism.<name>]` table: its parameter dataclass (fields declared with `spec`) and the
    cross-field check of its values (raises `ProfileError` naming the file)."""

    params: type
    check: Callable[[Any, str], None]


REALISM_TABLES: Registry[RealismTable] = Registry("realism component", package="dtofsim.sim.components")
"""Component name → its `[realism.<name>]` table, in the paper's order (od, sr, ce, ra). Each
realism component registers its table beside its behaviour (`dtofsim.sim.components.register`);
the profile asks this registry, which loads the components on first use, so the profile layer
imports nothing of the simulator and a new component needs no edit here."""


@functools.cache
def realism_section() -> type:
    """The `[realism]` section: one field per registered table, built on first use."""
    fields = [(name, t.params, field(default_factory=t.params)) for name, t in REALISM_TABLES.items()]
    realism = dataclasses.make_dataclass("Realism", fields, frozen=True, kw_only=True)
    realism.__module__ = __name__
    realism.__doc__ = "Parameters of the realism components (each switchable per preset / `components=`)."
    return realism


def __getattr__(name: str) -> Any:
    if name == "Realism":  # `from dtofsim.profile import Realism` (and pickle) get the built section
        return realism_section()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


if TYPE_CHECKING:
    class Realism:
        """What `realism_section()` builds from the registered tables at run time (a frozen
        dataclass with one table per component); the type checker cannot follow a registry."""

        def __getattr__(self, name: str) -> Any: ...


def _default_realism() -> Any:
    return realism_section()()


def _type_hints(cls: type) -> dict[str, Any]:
    """`get_type_hints`, with the `Realism` annotation resolved to the built section."""
    return get_type_hints(cls, localns={"Realism": realism_section()})


@dataclass(frozen=True, kw_only=True)
class Camera:
    """The RGB camera the sensor is paired with (its native resolution)."""

    width: int = spec("px", "native RGB width", default=640, lo=1, hi=20000)
    height: int = spec("px", "native RGB height", default=480, lo=1, hi=20000)
    hfov_deg: float = spec("deg", "horizontal field of view of the RGB camera (procedural intrinsics)", default=60.0, lo=1.0, hi=170.0)


@dataclass(frozen=True, kw_only=True)
class SensorProfile:
    """A validated dToF sensor description (see `sensors/*.toml`)."""

    name: str = spec("-", "profile name, as used by `load_profile` (one line, at most 128 characters)", lo=1, hi=128)
    description: str = spec("-", "one line: what the sensor is")
    zones: Zones = field(default_factory=Zones)
    extrinsics: Extrinsics = field(default_factory=Extrinsics)
    range: RangeLimits = field(default_factory=RangeLimits)
    histogram: Histogram = field(default_factory=Histogram)
    photons: Photons = field(default_factory=Photons)
    noise: RangeNoise = field(default_factory=RangeNoise)
    firmware: Firmware = field(default_factory=Firmware)
    conditions: SequenceConditions = field(default_factory=SequenceConditions)
    realism: Realism = field(default_factory=_default_realism)
    camera: Camera = field(default_factory=Camera)
    reference: str = spec("-", "datasheet, paper or log the values come from", default="")
    toml_text: str = field(default="", repr=False, compare=False)
    path: str = field(default="", repr=False, compare=False)

    @property
    def rows(self) -> int:
        return self.zones.rows

    @property
    def cols(self) -> int:
        return self.zones.cols

    @property
    def fov_deg(self) -> tuple[float, float]:
        return self.zones.fov_deg

    @property
    def sha256(self) -> str:
        """Hash of the TOML text the profile was read from (stored in shards)."""
        return hashlib.sha256(self.toml_text.encode()).hexdigest()

    def replace(self, **sections: Any) -> SensorProfile:
        """A copy with some sections or fields replaced; `realism__ra__noise_fraction=0.15`
        (double underscores) reaches nested fields. Each override is appended to the TOML text as
        a comment, so the hash and the shard provenance say the profile was overridden."""
        prof = self
        notes = []
        for key, value in sections.items():
            prof = _replace_path(prof, key.split("__") if "__" in key else [key], value)
            notes.append(f"# override: {key} = {value!r}")
        text = self.toml_text + ("\n" + "\n".join(notes) + "\n" if notes else "")
        return dataclasses.replace(prof, toml_text=text)


def _replace_path(obj: Any, parts: list[str], value: Any) -> Any:
    if len(parts) == 1:
        return dataclasses.replace(obj, **{parts[0]: value})
    child = getattr(obj, parts[0])
    return dataclasses.replace(obj, **{parts[0]: _replace_path(child, parts[1:], value)})


# --------------------------------------------------------------------------------------------
# Loading and validation
# --------------------------------------------------------------------------------------------


def _check_scalar(where: str, name: str, value: Any, typ: Any, meta: Mapping[str, Any]) -> Any:
    expected = {int: "an integer", float: "a number", str: "a string", bool: "true or false"}[typ]
    if typ is bool:
        if not isinstance(value, bool):
            raise ProfileError(f"{where}: field '{name}': expected {expected}, got {value!r}")
        return value
    if typ is str:
        if not isinstance(value, str):
            raise ProfileError(f"{where}: field '{name}': expected {expected}, got {value!r}")
        limit = int(meta.get("hi") or MAX_TEXT_CHARS)
        if len(value) > limit:
            raise ProfileError(f"{where}: field '{name}': expected at most {limit} characters, got {len(value):,} "
                               f"({value[:40]!r}…)")
        if meta.get("lo") == 1 and (not value.strip() or not value.isprintable()):
            raise ProfileError(f"{where}: field '{name}': expected one line of printable text, got {value[:80]!r}")
        if meta.get("choices") and value not in meta["choices"]:
            raise ProfileError(f"{where}: field '{name}': expected one of {list(meta['choices'])}, got {value!r}")
        return value
    ok = isinstance(value, int) if typ is int else isinstance(value, int | float)
    if isinstance(value, bool) or not ok:
        raise ProfileError(f"{where}: field '{name}': expected {expected}, got {value!r}")
    value = typ(value)
    if not math.isfinite(value):
        raise ProfileError(f"{where}: field '{name}': expected a finite number, got {value!r}")
    lo, hi = meta.get("lo"), meta.get("hi")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        unit = meta.get("unit", "")
        raise ProfileError(f"{where}: field '{name}': expected a value in [{lo}, {hi}] {unit}, got {value!r}")
    return value


def _build(cls: type, data: Any, where: str, prefix: str) -> Any:
    if not isinstance(data, dict):
        raise ProfileError(f"{where}: field '{prefix.rstrip('.') or '<root>'}': expected a table, got {data!r}")
    hints = _type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name not in ("toml_text", "path")}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ProfileError(f"{where}: unknown field '{prefix}{unknown[0]}' (known in this table: {', '.join(sorted(fields))})")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        full = prefix + name
        typ = hints[name]
        section = _section(typ)
        if name not in data:
            has_default = f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
            if not has_default or (section is not None and _required_fields(section)):
                if section is not None:
                    raise ProfileError(f"{where}: missing table '[{full}]' (fields: {', '.join(_required_fields(section))})")
                raise ProfileError(f"{where}: missing field '{full}' ({f.metadata.get('unit', '')}: {f.metadata.get('doc', '')})")
            continue
        value = data[name]
        if section is not None:
            kwargs[name] = _build(section, value, where, full + ".")
        elif getattr(typ, "__origin__", None) is tuple:
            n = f.metadata.get("length")
            if n == -1:  # a list of any length (a tabulated shape)
                if not isinstance(value, list) or len(value) > 65536:
                    raise ProfileError(f"{where}: field '{full}': expected a list of numbers (at most 65536), got {value!r:.80}")
            elif not isinstance(value, list) or len(value) != n:
                raise ProfileError(f"{where}: field '{full}': expected a list of {n} numbers, got {value!r}")
            item = int if typ.__args__[0] is int else float
            kwargs[name] = tuple(_check_scalar(where, f"{full}[{i}]", v, item, f.metadata) for i, v in enumerate(value))
        else:
            kwargs[name] = _check_scalar(where, full, value, typ, f.metadata)
    return cls(**kwargs)


def _section(typ: Any) -> type | None:
    """`typ` if it is a nested table (a section dataclass), else None."""
    return typ if isinstance(typ, type) and dataclasses.is_dataclass(typ) else None


def _required_fields(cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]


def _cross_check(p: SensorProfile, where: str) -> None:
    span_m = p.histogram.span_m
    if p.range.max_m > span_m:
        offset = " − time_offset" if p.histogram.time_offset_ps else ""
        raise ProfileError(
            f"{where}: field 'range.max_m': {p.range.max_m} m exceeds the histogram span "
            f"bins·bin_width{offset} = {span_m:.3f} m; raise histogram.bins or histogram.bin_width_ps")
    for name, values in (("zones.zone_gain", p.zones.zone_gain), ("histogram.zone_time_offset_ps", p.histogram.zone_time_offset_ps)):
        if values and len(values) != p.rows * p.cols:
            raise ProfileError(f"{where}: field '{name}': expected {p.rows * p.cols} values (rows·cols, row-major) "
                               f"or an empty list, got {len(values)}")
    sub = p.zones.subframes
    if sub and len(sub) != p.rows * p.cols and (math.isqrt(len(sub)) ** 2 != len(sub) or p.rows % math.isqrt(len(sub))
                                                or p.cols % math.isqrt(len(sub))):
        raise ProfileError(f"{where}: field 'zones.subframes': expected {p.rows * p.cols} values (rows·cols, row-major) or "
                           f"k² values of a k×k tile with k dividing rows and cols, got {len(sub)}")
    if sub and sorted(set(sub)) != list(range(max(sub) + 1)):
        raise ProfileError(f"{where}: field 'zones.subframes': the sub-frames must be numbered 0, 1, …, K−1 without gaps, "
                           f"got {sorted(set(sub))}")
    shape = p.histogram.pulse_shape
    if shape and (len(shape) < 3 or max(shape) <= 0):
        raise ProfileError(f"{where}: field 'histogram.pulse_shape': expected at least 3 samples with a positive maximum "
                           f"(or an empty list for a Gaussian pulse), got {len(shape)} samples, maximum {max(shape):g}")
    if p.range.min_m >= p.range.max_m:
        raise ProfileError(f"{where}: field 'range.min_m': {p.range.min_m} must be below range.max_m = {p.range.max_m}")
    check_ordered_pairs(where, "conditions.", p.conditions,
                        ("signal_range", "ambient_range", "floor_range_m", "bias_range_m", "motion_m"))
    lo, hi = p.conditions.floor_range_m
    if p.conditions.floor_sigma_m > 0 and not lo <= p.noise.floor_m <= hi:
        raise ProfileError(f"{where}: field 'noise.floor_m': {p.noise.floor_m} m lies outside conditions.floor_range_m "
                           f"= [{lo}, {hi}], which would clip every sequence's floor; move the bounds with the floor")
    for name, table in REALISM_TABLES.items():
        table.check(getattr(p.realism, name), where)


def profile_from_toml_text(text: str, where: str = "<text>") -> SensorProfile:
    """Parse and validate a profile from TOML text; `where` names the source in errors."""
    data = parse_toml(text, where, ProfileError)
    prof = _build(SensorProfile, data, where, "")
    _cross_check(prof, where)
    return dataclasses.replace(prof, toml_text=text, path=where)


def _shipped() -> dict[str, Any]:
    pkg = resources.files("dtofsim.sensors")
    return {p.name[:-5]: p for p in pkg.iterdir() if p.name.endswith(".toml")}


def list_profiles() -> list[str]:
    """Names of the shipped profiles (`sensors/*.toml`)."""
    return sorted(_shipped())


def read_toml_text(path: Path) -> str:
    """A profile file's text: UTF-8 (a UTF-8 BOM is dropped); anything else is a ProfileError
    naming the file, never a UnicodeDecodeError (TOML files are UTF-8, toml.io §Spec)."""
    return _read_toml_text(path, "a sensor profile", ProfileError)


def load_profile(name_or_path: str | Path) -> SensorProfile:
    """Load a shipped profile by name (`"vl53l5cx"`) or any profile by path (`"my.toml"`)."""
    s = str(name_or_path)
    shipped = _shipped()
    if not s.strip():  # Path("") is ".", an existing folder: say what was given instead
        raise ProfileError(f"sensor profile {s!r}: empty; give a shipped name ({', '.join(sorted(shipped))}) "
                           "or a .toml path")
    if s in shipped:
        return profile_from_toml_text(shipped[s].read_text(encoding="utf-8"), f"sensors/{s}.toml")
    path = Path(s).expanduser()
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise ProfileError(f"{path}: no such profile file")
        return profile_from_toml_text(read_toml_text(path), str(path))
    raise ProfileError(f"unknown sensor profile {s!r}: shipped profiles are {', '.join(sorted(shipped))}, or give a .toml path")


def field_table(profile: SensorProfile | None = None) -> list[tuple[str, str, str, str]]:
    """(field, value, unit, meaning) for every profile field; values from `profile` if given."""
    rows: list[tuple[str, str, str, str]] = []

    def walk(cls: type, obj: Any, prefix: str) -> None:
        hints = _type_hints(cls)
        for f in dataclasses.fields(cls):
            if f.name in ("toml_text", "path"):
                continue
            typ = hints[f.name]
            val = getattr(obj, f.name) if obj is not None else None
            section = _section(typ)
            if section is not None:
                walk(section, val, prefix + f.name + ".")
                continue
            if val is None:
                shown = "" if f.default is dataclasses.MISSING else repr(f.default)
            else:
                shown = ", ".join(f"{v:g}" for v in val) if isinstance(val, tuple) else (f"{val:g}" if isinstance(val, float) else str(val))
            rows.append((prefix + f.name, shown, f.metadata.get("unit", ""), f.metadata.get("doc", "")))

    walk(SensorProfile, profile, "")
    return rows
