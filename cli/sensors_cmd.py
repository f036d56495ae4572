"""`dtofsim sensors list|show|check|new|fit`: the shipped profiles, every field's unit and meaning, a
new profile from a datasheet's figures, and fitting a profile to real captures."""

from __future__ import annotations

import functools
import re
from collections.abc import Sequence

import click

from dtofsim.profile import ProfileError, field_table, list_profiles, load_profile

from .options import FiniteFloat, RegistryChoice, capture_formats, library_error


def _table(rows: Sequence[tuple[str, ...]], header: tuple[str, ...]) -> str:
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    widths[-1] = 0  # last column runs free
    line = lambda r: "  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()  # noqa: E731
    return "\n".join([line(header), line(tuple("-" * max(w, 4) for w in widths)), *(line(r) for r in rows)])


def _one_line(param: click.Parameter, value: str) -> str:
    """Free text recorded in a profile: one line of printable characters (no NUL, no newline)."""
    if not value.isprintable():
        bad = next(ch for ch in value if not ch.isprintable())
        raise click.BadParameter(f"expected one line of printable text, got {value[:60]!r} (character {bad!r})",
                                 param=param)
    return value


def _load(name: str):
    try:
        return load_profile(name)
    except ProfileError as exc:
        raise click.ClickException(str(exc)) from None


@click.group()
def sensors() -> None:
    """Sensor profiles (sensors/*.toml): list them, show one, check one, make one from a datasheet, fit one."""


@sensors.command("list")
def list_() -> None:
    """One line per shipped profile: zone grid, FoV, range, histogram."""
    rows = []
    for name in list_profiles():
        p = load_profile(name)
        rows.append((name, f"{p.rows}×{p.cols}", f"{p.fov_deg[0]:g}°×{p.fov_deg[1]:g}°",
                     f"{p.range.min_m:g}–{p.range.max_m:g} m", f"{p.histogram.bins}×{p.histogram.bin_width_ps:g} ps",
                     p.description))
    click.echo(_table(rows, ("name", "zones", "fov", "range", "histogram", "description")))


@sensors.command("show")
@click.argument("name")
def show(name: str) -> None:
    """Every field of profile NAME (a shipped name or a .toml path) with its unit and meaning."""
    p = _load(name)
    click.echo(f"{p.name}: {p.description}\nsource: {p.path}   sha256: {p.sha256[:16]}\n")
    rows = [(f, v if len(v) <= 28 else v[:25] + "…", u, doc) for f, v, u, doc in field_table(p)
            if f not in ("name", "description")]
    click.echo(_table(rows, ("field", "value", "unit", "meaning")))


@sensors.command("check")
@click.argument("path", type=click.Path(dir_okay=False))
def check(path: str) -> None:
    """Validate a profile file; exit non-zero with the file, field and expectation if malformed,
    or when one frame at the profile's own camera size cannot be simulated on this machine (the
    limits `simulate` and `generate` apply)."""
    from dtofsim.generate.resources import (
        ResourceError,
        available_memory,
        check_frame,
        frame_memory_bytes,
    )

    p = _load(path)
    w, h = p.camera.width, p.camera.height
    try:
        check_frame(p, w, h)
    except ResourceError as exc:
        raise click.ClickException(f"{path}: at its camera size (camera.width × camera.height = {w}x{h}): "
                                   f"{exc}") from None
    avail = available_memory()
    need = frame_memory_bytes(p, w, h)
    room = f" of {avail / 1e6:,.0f} MB available" if avail is not None else ""
    click.echo(f"ok: {p.name} ({p.rows}×{p.cols} zones, {p.range.max_m:g} m); one {w}x{h} frame needs about "
               f"{need / 1e6:,.0f} MB{room}")


def _fov_option(fov: str | None, diagonal: float | None, rows: int, cols: int, convention: str) -> tuple[tuple[float, float], str]:
    """(h, v) degrees and how they were read, from --fov-deg H[,V] or --diagonal-fov-deg D (exactly one)."""
    from dtofsim.datasheet import fov_from_diagonal

    if (fov is None) == (diagonal is None):
        raise click.UsageError("give the field of view once: --fov-deg H[,V] or --diagonal-fov-deg D")
    if fov is None:
        assert diagonal is not None
        h, v = fov_from_diagonal(diagonal, rows, cols, convention)
        return (round(h, 3), round(v, 3)), f"{diagonal:g}° diagonal ({convention}) → {h:.2f}°×{v:.2f}°"
    try:
        parts = [float(x) for x in fov.split(",")]
    except ValueError:
        raise click.BadParameter(f"expected H or H,V in degrees, got {fov!r}", param_hint="--fov-deg") from None
    if len(parts) not in (1, 2):
        raise click.BadParameter(f"expected H or H,V in degrees, got {fov!r}", param_hint="--fov-deg")
    h = parts[0]
    v = parts[1] if len(parts) == 2 else h * rows / cols  # square zones when only H is given
    how = f"{h:g}°×{v:g}° as given" if len(parts) == 2 else f"{h:g}° horizontal as given, {v:g}° vertical for square zones"
    return (h, v), how


@sensors.command("new")
@click.argument("name")
@click.option("--rows", type=click.IntRange(1, 512), required=True, help="Zone rows (the resolution mode, e.g. 8 of 8×8).")
@click.option("--cols", type=click.IntRange(1, 512), required=True, help="Zone columns.")
@click.option("--fov-deg", "fov", default=None, metavar="H[,V]",
              help="Full horizontal (and vertical) field of view in degrees; V defaults to square zones.")
@click.option("--diagonal-fov-deg", type=FiniteFloat(), default=None, metavar="D",
              help="A diagonal FoV figure instead of --fov-deg (docs/PROFILES.md §2.1).")
@click.option("--diagonal-convention", type=click.Choice(["angular", "rectilinear"]), default="angular", show_default=True,
              help="How the diagonal relates to H and V: angular d² = h² + v² (zone sensors), rectilinear (camera lenses).")
@click.option("--max-range-m", "max_range", type=FiniteFloat(), multiple=True, required=True, metavar="M",
              help="Maximum ranging distance of a card filling the FoV (repeat for each figure; pairs with "
              "--at-reflectance and --ambient in order).")
@click.option("--at-reflectance", "reflectance", type=FiniteFloat(), multiple=True, required=True, metavar="ρ",
              help="The card's reflectance for each --max-range-m (0.17 for ST's 17 % grey).")
@click.option("--ambient", multiple=True, metavar="dark|indoor|KLUX",
              help="The light of each figure: dark, indoor (no infrared, ST's convention) or klux of daylight; "
              "omitted: every figure is in the dark.")
@click.option("--detection-rate", type=FiniteFloat(), default=0.9, show_default=True,
              help="Share of frames detected at the maximum ranging distance (ST: 90 %).")
@click.option("--range-limit-m", type=FiniteFloat(), default=None,
              help="The sensor's maximum ranging distance regardless of target (ST: 'ranging up to 400 cm'); figures "
              "at it bound the photon budget from below only. Default: the farthest figure.")
@click.option("--min-range-m", type=FiniteFloat(), default=None, help="Minimum ranging distance (default: the base profile's).")
@click.option("--frame-rate-hz", type=FiniteFloat(), default=None, help="The frame rate the range figures hold for (recorded).")
@click.option("--profile-frame-rate-hz", type=FiniteFloat(), default=None,
              help="Simulate this frame rate instead: counts scale with the integration time, ∝ 1/frame rate.")
@click.option("--max-targets", type=click.IntRange(1, 16), default=None, help="Targets reported per zone.")
@click.option("--bins", type=click.IntRange(4, 4096), default=None, help="Histogram bins, if the datasheet gives them.")
@click.option("--bin-width-ps", type=FiniteFloat(1.0, 1e6), default=None, help="Histogram bin width, if given.")
@click.option("--pulse-fwhm-ps", type=FiniteFloat(1.0, 1e6), default=None, help="Pulse FWHM ⊛ jitter, if given.")
@click.option("--scene-ambient", default=None, metavar="dark|indoor|KLUX",
              help="The light the profile simulates (default: the brightest figure's).")
@click.option("--base", "base_name", default="vl53l5cx", show_default=True,
              help="Profile whose documented defaults fill what the figures do not determine.")
@click.option("--tolerance", type=FiniteFloat(), default=0.1, show_default=True,
              help="Refuse the profile when a figure's predicted range misses the datasheet's by more than this share.")
@click.option("--reference", default="", callback=lambda c, p, v: _one_line(p, v), help="The datasheet cited in the profile (e.g. 'ST DS14161 Rev 2').")
@click.option("--description", default="", callback=lambda c, p, v: _one_line(p, v), help="One line describing the sensor (default: made from the figures).")
@click.option("--simulate", "simulate_frames", type=click.IntRange(0, 100000), default=0, show_default=True,
              help="Also simulate this many frames at each figure and print the measured rate beside the prediction.")
@click.option("--out", "out_path", type=click.Path(dir_okay=False), default=None,
              help="Write the profile here (atomically); without it the TOML goes to standard output, the report to "
              "standard error.")
def new(name: str, rows: int, cols: int, fov: str | None, diagonal_fov_deg: float | None, diagonal_convention: str,
        max_range: tuple[float, ...], reflectance: tuple[float, ...], ambient: tuple[str, ...], detection_rate: float,
        range_limit_m: float | None, min_range_m: float | None, frame_rate_hz: float | None,
        profile_frame_rate_hz: float | None, max_targets: int | None, bins: int | None, bin_width_ps: float | None,
        pulse_fwhm_ps: float | None, scene_ambient: str | None, base_name: str, tolerance: float, reference: str,
        description: str, simulate_frames: int, out_path: str | None) -> None:
    """A complete profile NAME from the figures of a datasheet (docs/PROFILES.md §2).

    The figures determine the zone grid and FoV, the photon budget (from the dark figures), the
    ambient counts (from the figures under light), the range window and the histogram length;
    everything else is the --base profile's documented default. Prints the detection rate the
    profile predicts at each figure and refuses a profile that contradicts one.
    """
    from dtofsim import datasheet as ds
    from dtofsim.atomic import atomic_write_text

    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", name):
        raise click.BadParameter(f"expected letters, digits, '-', '_' or '.', got {name!r}", param_hint="NAME")
    if len(reflectance) != len(max_range):
        raise click.UsageError(f"{len(max_range)} --max-range-m but {len(reflectance)} --at-reflectance: give one "
                               "reflectance per range figure, in the same order")
    if ambient and len(ambient) != len(max_range):
        raise click.UsageError(f"{len(max_range)} --max-range-m but {len(ambient)} --ambient: give the light of every "
                               "figure in the same order, or none (all dark)")
    fov_deg, fov_note = _fov_option(fov, diagonal_fov_deg, rows, cols, diagonal_convention)
    base = _load(base_name)
    try:
        lights = [ds.parse_ambient(a) for a in (ambient or ("dark",) * len(max_range))]
        points = tuple(ds.DatasheetPoint(float(d), float(r), k, label)
                       for d, r, (k, label) in zip(max_range, reflectance, lights, strict=True))
        sheet = ds.Datasheet(name=name, rows=rows, cols=cols, fov_deg=fov_deg, points=points, fov_note=fov_note,
                          detection_rate=detection_rate, range_limit_m=range_limit_m, min_range_m=min_range_m,
                          frame_rate_hz=frame_rate_hz, profile_frame_rate_hz=profile_frame_rate_hz,
                          max_targets=max_targets, bins=bins, bin_width_ps=bin_width_ps, pulse_fwhm_ps=pulse_fwhm_ps,
                          scene_ambient=scene_ambient, tolerance=tolerance, reference=reference, description=description)
        derived = ds.derive_profile(sheet, base, simulate_frames=simulate_frames)
    except ds.ContradictionError as exc:
        click.echo(_checks_table(exc.checks, detection_rate, tolerance), err=True)
        raise click.ClickException(str(exc)) from None
    except ds.DatasheetError as exc:
        raise click.ClickException(str(exc)) from None
    # Without --out the TOML goes to standard output and the report to standard error.
    report = functools.partial(click.echo, err=out_path is None)
    p = derived.profile
    report(f"{p.name}: {p.description}")
    report(_checks_table(derived.checks, detection_rate, tolerance))
    report("\nfrom the figures:")
    values = {f: v for f, v, *_ in field_table(p)}
    for f, why in derived.determined.items():
        report(f"  {f} = {values[f]}  ({why})")
    kept = derived.kept
    realism = sorted(sec for sec in kept if sec.startswith("realism."))
    report(f"kept from the base profile {derived.base_name} (the figures do not determine them):")
    for sec, names in kept.items():
        if not sec.startswith("realism."):
            report(f"  [{sec}] {', '.join(names)}")
    report(f"  {', '.join(f'[{sec}]' for sec in realism)}: every field")
    for note in derived.notes:
        report(f"note: {note}")
    if out_path is None:
        click.echo(derived.toml_text, nl=False)
        return
    atomic_write_text(out_path, derived.toml_text)
    click.echo(f"wrote {out_path}")


def _checks_table(checks, rate: float, tolerance: float) -> str:
    """One row per datasheet figure: what the profile predicts there (and measured, if simulated)."""
    sim = any(c.simulated is not None for c in checks)
    rows = []
    for c in checks:
        verdict = "ok" if c.ok else f"CONTRADICTS (±{tolerance:.0%})"
        limit = "≥ " if c.role == "range limit" else ""
        rows.append((c.point.describe(), c.role, f"{c.rate:.1%}", *((f"{c.simulated:.1%}",) if sim else ()),
                     f"{limit}{c.max_range_m:.2f} m ({c.deviation:+.1%})", verdict))
    header = ("figure", "role", "predicted rate", *(("simulated",) if sim else ()),
              f"range at {rate:.0%}", "")
    return _table(rows, header)


@sensors.command("fit")
@click.argument("captures", nargs=-1, required=True, type=click.Path(exists=True))
@click.option("--base", "base_name", required=True, help="Profile to start from (shipped name or .toml path); its "
              "geometry, histogram and firmware rules are kept, its photon budget, [noise] and [conditions] are fitted.")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False),
              help="Write the fitted profile here (TOML, with a provenance comment); written atomically.")
@click.option("--format", "fmt", type=RegistryChoice(capture_formats), default=None,
              help="Capture format: an ETH Matrix-ToF flight folder, ZJU-L5 .h5 frames, a plain .csv/.npz "
              "table (README, 'A new sensor'), or per-zone histograms of a plane at known distances, ams TMF882x "
              "JSON (fits the histogram physics, docs/PROFILES.md §4); guessed from the first capture when omitted.")
@click.option("--target-reflectance", type=FiniteFloat(0.0, 1.0, min_open=True), default=0.45, show_default=True,
              help="Reflectance of the target in the captures (ETH wooden panel ≈ 0.45); sets the photon budget.")
@click.option("--report", "report_path", type=click.Path(dir_okay=False), default=None,
              help="Also write a PNG of valid fraction, σ and bias against range, real and simulated (histogram "
              "captures: real against simulated histograms at several distances, with the residuals).")
@click.option("--pulse", type=click.Choice(["auto", "reference", "sweep", "gaussian"]), default="auto", show_default=True,
              help="Histogram captures: the pulse shape to fit with: the reference histogram, the shape the sweep "
              "samples itself, a Gaussian, or whichever fits best (auto).")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), default=None,
              help="Also write the fitted values, conditions and per-bin statistics (real and simulated) as JSON.")
@click.option("--min-frames", type=click.IntRange(1), default=5, show_default=True,
              help="A range bin of a capture is fitted only with at least this many real frames (and 20 records).")
@click.option("--zone-offsets/--no-zone-offsets", default=False, show_default=True,
              help="Write the spread of per-zone offsets as the fixed noise.zone_offset_m (else it stays in the "
              "random floor); the offsets themselves go to --json either way.")
@click.option("--zone-gains", type=click.Choice(["scene", "profile", "off"]), default="scene", show_default=True,
              help="Fit each captured zone's own photon budget: 'scene' takes their ratios as the target's (a "
              "non-uniform target; used in the replays and reported, not written), 'profile' as the device's "
              "(written as zones.zone_gain), 'off' fits none.")
@click.option("--cv", is_flag=True, default=False,
              help="Also validate leave-one-capture-out: fit on the other captures, predict the one left out, print "
              "the same table per capture and the share of bins (≥ 10 real frames) within ±0.15 valid and σ ×1.5.")
@click.option("--cv-min-frames", type=click.IntRange(1), default=10, show_default=True,
              help="With --cv: a bin of a held-out capture is judged when it has at least this many real frames.")
@click.option("--repeats", type=click.IntRange(1, 64), default=8, show_default=True,
              help="Simulated replays of each capture for the tables (each one sequence with its own conditions).")
def fit(captures: tuple[str, ...], base_name: str, out_path: str, fmt: str | None, target_reflectance: float,
        report_path: str | None, pulse: str, json_path: str | None, min_frames: int, zone_offsets: bool,
        zone_gains: str, cv: bool, cv_min_frames: int, repeats: int) -> None:
    """Fit a profile to real CAPTURES with a reference range jointly, then compare real and simulated.

    Every capture is replayed in the simulator as its sensor saw it (the ETH panel on its floor with
    the drone's pose; a plane at the reference otherwise). Per capture and 0.5 m bin of reference
    range: valid fraction, robust σ, bias, the share of valid but wrong returns (reported apart:
    anomalies, not noise) and of ST status 10. The photon budget and [noise] are fitted to all
    captures at once, the spread between captures becomes [conditions] (drawn once per sequence);
    the tables show the fitted profile's predictions per capture and pooled. --cv adds the
    leave-one-capture-out tables, the figure that says whether the profile generalises.

    Histogram captures (--format tmf882x-json: per-zone histograms of a plane at known distances)
    fit the histogram physics instead: time axis, pulse shape, pile-up, dead time, photon budget,
    zone gains and delays, ambient, crosstalk (docs/PROFILES.md §4).
    """
    from dtofsim.fit.logs import LogError, read_log
    from dtofsim.fit.provenance import device_mismatch
    from dtofsim.fit.tmf882x import HISTOGRAM_FORMATS, is_tmf882x_json

    base = _load(base_name)

    if fmt in HISTOGRAM_FORMATS or (fmt is None and is_tmf882x_json(captures[0])):
        _fit_histograms(captures, base, out_path, target_reflectance, pulse, report_path, json_path)
        return
    try:
        log = read_log(list(captures), fmt, base.rows, base.cols)
        mismatch = device_mismatch(log.device, base)
        if mismatch:
            click.echo(f"warning: {mismatch}", err=True)
        _fit_zone_log(log, base, out_path, target_reflectance, report_path, json_path, min_frames,
                      {"fit_zone_offsets": zone_offsets, "zone_gains": zone_gains}, cv, cv_min_frames, repeats)
    except LogError as exc:
        raise library_error(exc, {"fmt": "--format"}) from None


def _fit_zone_log(log, base, out_path: str, target_reflectance: float, report_path: str | None,
                  json_path: str | None, min_frames: int, options: dict, cv: bool, cv_min_frames: int,
                  repeats: int) -> None:
    """`sensors fit` for captures read as zone logs with a reference (`dtofsim.fit.logs`)."""
    import json

    from dtofsim.atomic import atomic_write_text
    from dtofsim.fit.crossval import cross_validate, judge
    from dtofsim.fit.fit import fit_profile
    from dtofsim.fit.report import comparison_table, write_figure

    res = fit_profile(log, base, target_reflectance=target_reflectance, min_frames=min_frames,
                      report_repeats=repeats, **options)
    atomic_write_text(out_path, res.toml_text)
    for note, name in zip(log.note.split(" | ") if len(log.capture_names) > 1 else [log.note], log.capture_names,
                          strict=False):
        click.echo(f"read {name}: {note}")
    click.echo("fitted (all captures jointly): " + ", ".join(f"{k} = {v:.4g}" for k, v in res.fitted.items()))
    if res.conditions:
        click.echo("conditions (between captures, drawn per sequence): "
                   + ", ".join(f"{k} = {v}" for k, v in res.conditions.items()))
    for row in res.status10:
        click.echo(f"status 10 with a {row['previous']} in the previous frame, motion {row['motion_m'][0]:g}–"
                   f"{row['motion_m'][1]:g} m/frame: {row['status10_fraction']:.3f} of {row['records']} records")
    click.echo(f"valid-but-wrong returns: {res.wrong_fraction:.3f} of valid (anomalies; they calibrate realism.ra)")
    if res.scene_gains:
        zs = sorted(set(int(z) for z in log.zone))
        click.echo("per-zone gains of the target as each zone sees it (replays only): "
                   + ", ".join(f"{z}: {res.scene_gains[z]:.3g}" for z in zs))
    fd = res.frame_dropout
    near = (f" ({fd.frames} frames, all nearer than {fd.within_m:g} m: {fd.share_within:.3f} there"
            + (", written as firmware.frame_dropout)" if fd.writes else ")")) if fd is not None and fd.frames else ""
    click.echo(f"frames dropped whole where the replay surely sees the target: {res.dropped_frames:.3f}{near}")
    if res.readout is not None:
        click.echo(res.readout.describe())
    if len(res.captures) > 1:
        for c in res.captures:
            own = ", ".join(f"{k} = {v:.4g}" for k, v in c.own.items())
            click.echo(f"\n{c.name}" + (f" (own fit: {own})" if own else ""))
            click.echo(comparison_table(c.real, c.sim), nl=False)
        click.echo("\npooled over all captures")
    click.echo(comparison_table(res.real, res.sim), nl=False)
    click.echo(f"wrote {out_path}")
    out = res.as_dict()
    if cv:
        val = cross_validate(log, base, repeats=repeats, min_frames_judged=cv_min_frames,
                             target_reflectance=target_reflectance, min_frames=min_frames, **options)
        click.echo("\nleave-one-capture-out: fit on the others, predict the one left out")
        for h in val.held_out:
            marks = []
            for r, p in zip(h.real, h.pred, strict=True):
                v = judge(r, p, **val.criteria)
                marks.append("" if v is None else ("ok" if v["ok"] else "MISSED"))
            click.echo(f"\n{h.name}")
            click.echo(comparison_table(h.real, h.pred, marks), nl=False)
        ok, n = val.score()
        crit = val.criteria
        click.echo(f"\n{ok} of {n} capture-bins (≥ {crit['min_frames']:g} real frames) within ±{crit['valid_tol']:g} "
                   f"valid fraction and σ ×{crit['sigma_ratio']:g}" + (f" ({100 * ok / n:.0f} %)" if n else ""))
        out["cross_validation"] = val.as_dict()
    if report_path:
        write_figure(res.real, res.sim, report_path, title=f"{base.name} fitted to {_capture_name(log.source)}")
        click.echo(f"wrote {report_path}")
    if json_path:
        atomic_write_text(json_path, json.dumps(out, indent=1, default=float) + "\n")
        click.echo(f"wrote {json_path}")


def _capture_name(source: str) -> str:
    """The capture named in a figure's title (`dtofsim.viz.capture_name`), not its absolute path."""
    from dtofsim.viz import capture_name

    return capture_name(source)


def _fit_histograms(captures: tuple[str, ...], base, out_path: str, target_reflectance: float, pulse: str,
                    report_path: str | None, json_path: str | None) -> None:
    """`sensors fit` on per-zone histogram captures (`dtofsim.fit.histfit`)."""
    import json

    from dtofsim.atomic import atomic_write_text
    from dtofsim.fit.histfit import fit_histograms, simulate_histograms
    from dtofsim.fit.histreport import goal_rows, goal_table, write_histogram_figure
    from dtofsim.fit.logs import LogError
    from dtofsim.fit.tmf882x import concat_captures, read_tmf882x_json

    try:
        cap = concat_captures([read_tmf882x_json(c) for c in captures])
        res = fit_histograms(cap, base, target_reflectance=target_reflectance, pulse=pulse)
    except LogError as exc:
        raise library_error(exc, {"fmt": "--format"}) from None
    atomic_write_text(out_path, res.toml_text)
    click.echo(f"read {cap.source}: {cap.n_records} records, {cap.rows}×{cap.cols} zones of {cap.bins} bins, "
               f"{cap.distance_m.min():.3f}–{cap.distance_m.max():.3f} m")
    click.echo(f"pulse: {res.pulse} (training rms residual per pulse: "
               + ", ".join(f"{k} {v:.4f}" for k, v in res.pulse_loss.items()) + ")")
    click.echo("fitted: " + ", ".join(f"{k} = {v:.4g}" for k, v in res.fitted.items()))
    for note in res.notes:
        click.echo(f"note: {note}")
    keep = cap.distance_m > 0.05
    sim, _ = simulate_histograms(res.profile, cap.distance_m[keep], target_reflectance, tilt_deg=res.tilt_deg)
    click.echo("fitted records beyond 5 cm, real against simulated (in-sample; bench/histograms.py cross-validates):")
    click.echo(goal_table(goal_rows(cap.hists[keep].astype(float), sim), cap.cols), nl=False)
    click.echo(f"wrote {out_path}")
    if report_path:
        write_histogram_figure(cap.distance_m[keep], cap.hists[keep], sim, report_path, cap.cols,
                               title=f"{base.name} fitted to {_capture_name(cap.source)}")
        click.echo(f"wrote {report_path}")
    if json_path:
        atomic_write_text(json_path, json.dumps(res.as_dict(), indent=1, default=float) + "\n")
        click.echo(f"wrote {json_path}")
