"""`dtofsim sensors new` and `dtofsim.datasheet`: a complete profile from a datasheet's figures,
the documented VL53L8CX example as docs/PROFILES.md §2.6 shows it, the profile meeting its
figures when simulated as written, and every refusal naming its figure."""

from __future__ import annotations

import math
import re
import shlex
import tomllib
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

import dtofsim
from dtofsim.cli.main import main
from dtofsim.datasheet import DatasheetError, fov_from_diagonal, parse_ambient, profile_toml
from dtofsim.fit.provenance import read_provenance
from dtofsim.profile import field_table, profile_from_toml_text
from dtofsim.sim.detection import simulated_detection_rate

ROOT = Path(__file__).resolve().parents[1]
GREY_DARK = ["--max-range-m", "2.45", "--at-reflectance", "0.17", "--ambient", "dark"]
GREY_LIT = ["--max-range-m", "1.15", "--at-reflectance", "0.17", "--ambient", "5"]
GRID = ["--rows", "8", "--cols", "8", "--fov-deg", "45,45"]


def _run(args: list[str], cwd: Path, apart: bool = False) -> Any:
    """`dtofsim ARGS` in `cwd`; `apart`: keep stderr out of `output` (click 8.1 needs asking)."""
    import os

    old = os.getcwd()
    os.chdir(cwd)
    try:
        try:
            runner = CliRunner(mix_stderr=False) if apart else CliRunner()  # type: ignore[call-arg]
        except TypeError:  # click ≥ 8.2 always keeps them apart
            runner = CliRunner()
        return runner.invoke(main, args)
    finally:
        os.chdir(old)


def _doc_example(section: str, doc: Path) -> tuple[list[str], str | None]:
    """(the documented `dtofsim sensors new` command's arguments, its documented output or None)."""
    text = doc.read_text(encoding="utf-8")
    if section:
        text = text.split(section, 1)[1]
    cmd = re.search(r"```(?:bash)?\n(dtofsim sensors new .*?)```", text, re.S)
    assert cmd, f"{doc.name}: no `dtofsim sensors new` example"
    args = shlex.split(cmd.group(1).replace("\\\n", " "))
    out = re.search(r"```\n(\w[\w.-]*: \d+×\d+ zones.*?)```", text[cmd.end():], re.S)
    return args[1:], (out.group(1) if out else None)


NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?(%?)")


def _same_report(actual: str, documented: str) -> None:
    """The same text with the same numbers, up to 3 points for a percentage and 5 % otherwise (so a
    small change to the base profile's fitted values needs no new paste; a real change does)."""
    skeleton = lambda t: NUMBER.sub(lambda m: "#" + m.group(1), t).strip()  # noqa: E731
    assert skeleton(actual) == skeleton(documented), f"the command prints, now:\n{actual}"
    for a, d in zip(NUMBER.finditer(actual), NUMBER.finditer(documented), strict=True):
        x, y = float(a.group(0).rstrip("%")), float(d.group(0).rstrip("%"))
        tol = 3.0 if d.group(1) else max(0.05 * abs(y), 0.011)
        assert abs(x - y) <= tol, f"{d.group(0)} documented, {a.group(0)} printed; the command prints, now:\n{actual}"


@pytest.mark.slow
def test_the_documented_vl53l8cx_example_runs_as_shown(tmp_path: Path) -> None:
    args, documented = _doc_example("### 2.6", ROOT / "docs" / "PROFILES.md")
    assert documented is not None and "--simulate" in args
    res = _run(args, tmp_path)
    assert res.exit_code == 0, res.output
    lines = [ln for ln in res.output.splitlines() if not ln.startswith("wrote ")]
    _same_report("\n".join(lines), "\n".join(ln for ln in documented.splitlines() if not ln.startswith("wrote ")))
    out = tmp_path / args[args.index("--out") + 1]
    prof = dtofsim.load_profile(out)
    # A complete profile: every field written, nothing left to the loader's defaults.
    data = tomllib.loads(out.read_text(encoding="utf-8"))
    written = set()
    stack = [("", data)]
    while stack:
        prefix, table = stack.pop()
        for k, v in table.items():
            if isinstance(v, dict):
                stack.append((f"{prefix}{k}.", v))
            else:
                written.add(prefix + k)
    assert written == {f for f, *_ in field_table(prof)}
    assert (prof.rows, prof.cols, prof.fov_deg, prof.histogram.bins) == (8, 8, (45.0, 45.0), 128)
    assert prof.range.max_m > 4.0 and prof.photons.max_targets == 4 and prof.photons.ambient_per_bin > 0
    block = read_provenance(out.read_text(encoding="utf-8"), "sensors new")
    assert block and "ρ 0.17 to 2.45 m in the dark" in " ".join(block) and "vl53l5cx" in " ".join(block)
    assert "# from the datasheet:" in out.read_text(encoding="utf-8")
    check = _run(["sensors", "check", str(out)], tmp_path)
    assert check.exit_code == 0 and "ok: vl53l8cx" in check.output


@pytest.mark.slow
def test_the_readme_example_runs(tmp_path: Path) -> None:
    args, _ = _doc_example("### From a datasheet", ROOT / "README.md")
    res = _run(args, tmp_path)
    assert res.exit_code == 0, res.output
    assert "photon budget" in res.output and "range limit" in res.output
    dtofsim.load_profile(tmp_path / args[args.index("--out") + 1])


@pytest.mark.slow
def test_a_derived_profile_meets_its_figures_when_simulated_as_written(tmp_path: Path) -> None:
    """The issue's disagreement, fixed: the profile derived from a dark and a lit figure, simulated
    with its own ambient (the lit figure's light) and in the dark, detects each card at its figure's
    distance in ≈90 % of the frames."""
    res = _run(["sensors", "new", "l8", *GRID, *GREY_DARK, *GREY_LIT, "--out", "l8.toml"], tmp_path)
    assert res.exit_code == 0, res.output
    prof = dtofsim.load_profile(tmp_path / "l8.toml")
    lit = simulated_detection_rate(prof, 1.15, 0.17, frames=150)  # the profile's own ambient: 5 klux
    dark = simulated_detection_rate(prof, 2.45, 0.17, frames=150, ambient_per_bin=0.0)
    assert abs(lit - 0.9) <= 0.06 and abs(dark - 0.9) <= 0.06, (lit, dark)
    # Without --out the same TOML goes to standard output, the report to standard error.
    res2 = _run(["sensors", "new", "l8", *GRID, *GREY_DARK, *GREY_LIT], tmp_path, apart=True)
    assert res2.exit_code == 0 and res2.stdout == (tmp_path / "l8.toml").read_text(encoding="utf-8")
    assert "photon budget" in res2.stderr


@pytest.mark.slow
def test_frame_rate_scales_the_counts(tmp_path: Path) -> None:
    base = ["sensors", "new", "x", *GRID, *GREY_DARK, "--frame-rate-hz", "15"]
    a = _run([*base, "--out", "a.toml"], tmp_path)
    b = _run([*base, "--profile-frame-rate-hz", "10", "--out", "b.toml"], tmp_path)
    assert a.exit_code == 0 and b.exit_code == 0, a.output + b.output
    pa, pb = (dtofsim.load_profile(tmp_path / n) for n in ("a.toml", "b.toml"))
    assert pb.photons.signal_at_1m == pytest.approx(1.5 * pa.photons.signal_at_1m, rel=1e-5)
    assert "photons.ambient_per_bin stays the base's" in a.output  # no figure under light


REFUSALS = [  # extra arguments, what the error must say
    (["--max-range-m", "3.3", "--at-reflectance", "0.54", "--ambient", "dark", "--range-limit-m", "4"],
     "--max-range-m 3.3 --at-reflectance 0.54 --ambient dark: the profile's range there"),
    (["--max-range-m", "2.9", "--at-reflectance", "0.17", "--ambient", "5"], "light cannot lengthen the range"),
    (["--max-range-m", "4.5", "--at-reflectance", "0.88", "--ambient", "dark", "--range-limit-m", "4"],
     "--max-range-m 4.5 exceeds --range-limit-m 4"),
    (["--bins", "64"], "--bins 64"),
    (["--min-range-m", "3"], "--min-range-m 3"),
    (["--scene-ambient", "5"], "--scene-ambient 5"),
    (["--max-range-m", "1.0", "--at-reflectance", "17", "--ambient", "dark"], "--at-reflectance 17"),
    (["--max-range-m", "1.0", "--at-reflectance", "0.5", "--ambient", "bright"], "--ambient 'bright'"),
    (["--max-range-m", "1.0"], "--at-reflectance"),
    (["--diagonal-fov-deg", "65"], "give the field of view once"),
    (["--base", "nosuch"], "unknown sensor profile 'nosuch'"),
    (["--detection-rate", "90"], "--detection-rate 90"),
]


@pytest.mark.parametrize(("extra", "message"), REFUSALS, ids=[r[1][:30] for r in REFUSALS])
def test_refusals_name_the_figure_and_write_nothing(tmp_path: Path, extra: list[str], message: str) -> None:
    keep = tmp_path / "mine.toml"
    keep.write_text("# my work\n", encoding="utf-8")
    res = _run(["sensors", "new", "x", *GRID, *GREY_DARK, *extra, "--out", "mine.toml"], tmp_path)
    assert res.exit_code != 0
    assert message in res.output, res.output
    assert "Traceback" not in res.output
    assert keep.read_text(encoding="utf-8") == "# my work\n"  # nothing already written is lost
    assert [p.name for p in tmp_path.iterdir()] == ["mine.toml"]  # no temporary left behind


@pytest.mark.slow
def test_a_base_of_another_grid_drops_its_per_zone_tables(tmp_path: Path) -> None:
    """The TMF8820 (3×3, tabulated pulse, time offset, pile-up) as the base of an 8×8 sensor: its
    per-zone gains and delays cannot carry over; the rest does, and the figure is met."""
    res = _run(["sensors", "new", "t8", *GRID, *GREY_DARK, "--base", "tmf8820", "--simulate", "60", "--out", "t8.toml"],
               tmp_path)
    assert res.exit_code == 0, res.output
    assert "zones.zone_gain: the base's values are per zone of its 3×3 grid" in res.output
    prof = dtofsim.load_profile(tmp_path / "t8.toml")
    base = dtofsim.load_profile("tmf8820")
    assert prof.zones.zone_gain == () and prof.histogram.pulse_shape == base.histogram.pulse_shape
    assert prof.histogram.span_m >= prof.range.max_m > 2.45
    row = next(ln for ln in res.output.splitlines() if ln.startswith("ρ 0.17 to 2.45 m"))
    predicted, simulated = (float(x) for x in re.findall(r"([\d.]+)%", row)[:2])
    assert predicted == pytest.approx(90.0, abs=0.5) and abs(simulated - predicted) <= 8.0, row


def test_figures_that_bound_or_mix_only_are_refused(tmp_path: Path) -> None:
    only_limit = ["--max-range-m", "4.0", "--at-reflectance", "0.88", "--range-limit-m", "4"]
    res = _run(["sensors", "new", "x", *GRID, *only_limit], tmp_path)
    assert res.exit_code != 0 and "bound the photon budget from below only" in res.output
    res = _run(["sensors", "new", "x", *GRID, *GREY_LIT], tmp_path)
    assert res.exit_code != 0 and "add the dark figure of a card" in res.output
    res = _run(["sensors", "new", "bad name", *GRID, *GREY_DARK], tmp_path)
    assert res.exit_code != 0 and "NAME" in res.output


def test_fov_from_a_diagonal() -> None:
    h, v = fov_from_diagonal(63.0, 8, 8, "angular")
    assert h == v == pytest.approx(44.55, abs=0.01)  # ST VL53L5CX: the datasheet's 45°×45°
    h, v = fov_from_diagonal(60.7, 8, 8, "rectilinear")
    assert h == v == pytest.approx(45.0, abs=0.05)
    h, v = fov_from_diagonal(50.0, 30, 40, "angular")
    assert (h, v) == pytest.approx((40.0, 30.0))
    h, v = fov_from_diagonal(70.0, 3, 4, "rectilinear")
    assert math.tan(math.radians(h) / 2) / math.tan(math.radians(v) / 2) == pytest.approx(4 / 3)
    assert math.tan(math.radians(h) / 2) ** 2 + math.tan(math.radians(v) / 2) ** 2 == pytest.approx(math.tan(math.radians(35.0)) ** 2)
    with pytest.raises(DatasheetError, match="--diagonal-convention"):
        fov_from_diagonal(60.0, 8, 8, "fisheye")


def test_parse_ambient() -> None:
    assert parse_ambient("dark") == (0.0, "dark") and parse_ambient("indoor") == (0.0, "indoor")
    assert parse_ambient("5") == (5.0, "5") and parse_ambient("5klux") == (5.0, "5")
    assert parse_ambient("500 lux") == (0.5, "0.5")
    for bad in ("sunny", "-1", "1e9"):
        with pytest.raises(DatasheetError, match="--ambient"):
            parse_ambient(bad)


@pytest.mark.parametrize("name", dtofsim.list_profiles())
def test_profile_toml_writes_every_field_and_reads_back_equal(name: str) -> None:
    prof = dtofsim.load_profile(name)
    back = profile_from_toml_text(profile_toml(prof), f"<{name}>")
    assert back == prof
    assert field_table(back) == field_table(prof)
