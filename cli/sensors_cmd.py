"""`dtofsim sensors list|show|check|fit`: the shipped profiles, every field's unit and meaning, and
fitting a profile to real captures."""

from __future__ import annotations

from collections.abc import Sequence

import click

from dtofsim.fit.logs import FORMATS as LOG_FORMATS
from dtofsim.fit.logs import LogError, read_log
from dtofsim.profile import ProfileError, field_table, list_profiles, load_profile

from .options import library_error


def _table(rows: Sequence[tuple[str, ...]], header: tuple[str, ...]) -> str:
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    widths[-1] = 0  # last column runs free
    line = lambda r: "  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()  # noqa: E731
    return "\n".join([line(header), line(tuple("-" * max(w, 4) for w in widths)), *(line(r) for r in rows)])


def _load(name: str):
    try:
        return load_profile(name)
    except ProfileError as exc:
        raise click.ClickException(str(exc)) from None


@click.group()
def sensors() -> None:
    """Sensor profiles (sensors/*.toml): list them, show one, check a new one."""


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
    """Validate a profile file; exit non-zero with the file, field and expectation if malformed."""
    p = _load(path)
    click.echo(f"ok: {p.name} ({p.rows}×{p.cols} zones, {p.range.max_m:g} m)")


@sensors.command("fit")
@click.argument("captures", nargs=-1, required=True, type=click.Path(exists=True))
@click.option("--base", "base_name", required=True, help="Profile to start from (shipped name or .toml path); its "
              "geometry, histogram and firmware rules are kept, its photon budget, [noise] and [conditions] are fitted.")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False),
              help="Write the fitted profile here (TOML, with a provenance comment); written atomically.")
@click.option("--format", "fmt", type=click.Choice(list(LOG_FORMATS)), default=None,
              help="Capture format: an ETH Matrix-ToF flight folder, ZJU-L5 .h5 frames, or a plain .csv/.npz "
              "table (README, 'A new sensor'); guessed from the first capture when omitted.")
@click.option("--target-reflectance", type=click.FloatRange(0.0, 1.0, min_open=True), default=0.45, show_default=True,
              help="Reflectance of the target in the captures (ETH wooden panel ≈ 0.45); sets the photon budget.")
@click.option("--report", "report_path", type=click.Path(dir_okay=False), default=None,
              help="Also write a PNG of valid fraction, σ and bias against range, real and simulated (pooled).")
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
              "(written as zones.gain), 'off' fits none.")
@click.option("--cv", is_flag=True, default=False,
              help="Also validate leave-one-capture-out: fit on the other captures, predict the one left out, print "
              "the same table per capture and the share of bins (≥ 10 real frames) within ±0.15 valid and σ ×1.5.")
@click.option("--cv-min-frames", type=click.IntRange(1), default=10, show_default=True,
              help="With --cv: a bin of a held-out capture is judged when it has at least this many real frames.")
@click.option("--repeats", type=click.IntRange(1, 64), default=8, show_default=True,
              help="Simulated replays of each capture for the tables (each one sequence with its own conditions).")
def fit(captures: tuple[str, ...], base_name: str, out_path: str, fmt: str | None, target_reflectance: float,
        report_path: str | None, json_path: str | None, min_frames: int, zone_offsets: bool, zone_gains: str,
        cv: bool, cv_min_frames: int, repeats: int) -> None:
    """Fit a profile to real CAPTURES with a reference range jointly, then compare real and simulated.

    Every capture is replayed in the simulator as its sensor saw it (the ETH panel on its floor with
    the drone's pose; a plane at the reference otherwise). Per capture and 0.5 m bin of reference
    range: valid fraction, robust σ, bias, the share of valid but wrong returns (reported apart:
    anomalies, not noise) and of ST status 10. The photon budget and [noise] are fitted to all
    captures at once, the spread between captures becomes [conditions] (drawn once per sequence);
    the tables show the fitted profile's predictions per capture and pooled. --cv adds the
    leave-one-capture-out tables, the figure that says whether the profile generalises.
    """
    base = _load(base_name)
    try:
        log = read_log(list(captures), fmt, base.rows, base.cols)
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
    click.echo(f"frames dropped whole where the replay surely sees the target: {res.dropped_frames:.3f}")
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
        write_figure(res.real, res.sim, report_path, title=f"{base.name} fitted to {log.source}")
        click.echo(f"wrote {report_path}")
    if json_path:
        atomic_write_text(json_path, json.dumps(out, indent=1, default=float) + "\n")
        click.echo(f"wrote {json_path}")
