"""`dtofsim.fit.provenance`: a fit replaces its own provenance block (never stacks one per fit) and
keeps everything else; `sensors fit` warns when the captures are of another device."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import dtofsim
from dtofsim.cli.main import main
from dtofsim.fit.fit import fit_profile
from dtofsim.fit.logs import read_log
from dtofsim.fit.provenance import device_mismatch, read_provenance, write_provenance
from dtofsim.fit.replay import simulate_log
from dtofsim.fit.stats import bin_edges
from dtofsim.profile import profile_from_toml_text

SHIPPED = Path(__file__).resolve().parents[1] / "sensors" / "vl53l5cx.toml"


def _runner() -> CliRunner:
    """A runner that keeps stderr apart (click 8.1 needs asking; from 8.2 it always does)."""
    try:
        return CliRunner(mix_stderr=False)  # type: ignore[call-arg]
    except TypeError:
        return CliRunner()


def test_a_fit_block_replaces_the_last_one_and_keeps_the_rest() -> None:
    text = SHIPPED.read_text(encoding="utf-8")  # begins with a fit block
    assert text.startswith("# Fitted by `dtofsim sensors fit`")
    block = read_provenance(text, "sensors fit")
    marker = "# end of `dtofsim sensors fit` provenance" in text
    body = text.splitlines()[len(block) + marker:]
    assert block and body and not any("dtofsim sensors fit` from" in ln for ln in body)
    once = write_provenance(text, "sensors fit", ["Fitted by `dtofsim sensors fit` from A", "second line"])
    twice = write_provenance(once, "sensors fit", ["# Fitted by `dtofsim sensors fit` from B", "# other"])
    for out in (once, twice):
        assert out.count("Fitted by `dtofsim sensors fit`") == 1
        assert out.count("# end of `dtofsim sensors fit` provenance") == 1
        assert out.splitlines()[-len(body):] == body  # the profile's own comments and fields, intact
        profile_from_toml_text(out)
    assert "from B" in twice and "from A" not in twice and "second line" not in twice
    # A line that only mentions the tool is a comment, not a block.
    assert "with `dtofsim sensors fit`; see README" in twice
    assert read_provenance(twice, "sensors fit") == ["Fitted by `dtofsim sensors fit` from B", "other"]


def test_other_tools_blocks_are_kept() -> None:
    text = write_provenance('name = "x"\n', "sensors new", ["Made by `dtofsim sensors new` for x", "figures"])
    fitted = write_provenance(text, "sensors fit", ["Fitted by `dtofsim sensors fit` from A"])
    refit = write_provenance(fitted, "sensors fit", ["Fitted by `dtofsim sensors fit` from B"])
    assert read_provenance(refit, "sensors new") == ["Made by `dtofsim sensors new` for x", "figures"]
    assert read_provenance(refit, "sensors fit") == ["Fitted by `dtofsim sensors fit` from B"]
    assert refit.index("Fitted by") < refit.index("Made by") and refit.rstrip().endswith('name = "x"')
    assert read_provenance('name = "x"\n', "sensors fit") == []
    with pytest.raises(ValueError, match="must begin"):
        write_provenance(text, "sensors fit", ["Some text"])


@pytest.mark.slow
def test_fitting_a_copy_of_a_fitted_profile_keeps_one_header(tmp_path: Path) -> None:
    base = dtofsim.load_profile("vl53l5cx")
    log = simulate_log(base, np.repeat(np.linspace(0.8, 2.8, 6), 5), np.array([27, 28, 35, 36]), 0.45, seed=3)
    kw = {"edges": bin_edges(0.5, 3.0, 0.5), "frames_per_bin": 4, "report_repeats": 1}
    first = fit_profile(log, base, **kw)
    again = fit_profile(log, profile_from_toml_text(first.toml_text, "copy.toml"), **kw)
    assert again.toml_text.count("Fitted by `dtofsim sensors fit`") == 1
    assert "# ST VL53L5CX multizone dToF ranging sensor" in again.toml_text


def test_device_mismatch_names_both_devices() -> None:
    l5 = dtofsim.load_profile("vl53l5cx")
    assert device_mismatch("ST VL53L5CX", l5) is None
    assert device_mismatch("", l5) is None  # a plain table says nothing about its device
    other = l5.replace(name="tof8", description="ST VL53L8CX, 8×8 zones", reference="DS14161")
    warning = device_mismatch("ST VL53L5CX", other)
    assert warning and "ST VL53L5CX" in warning and "'tof8'" in warning and "VL53L8CX" in warning


def _zju_capture(folder: Path) -> Path:
    from fixtures_datasets import rand_rgb, write_zju_h5, zju_zones

    rng = np.random.default_rng(0)
    fr = zju_zones()
    depth = np.full((480, 640), 1.2, np.float32)
    hist = np.stack([np.full(64, 1.21), np.full(64, 0.02)], axis=1)
    write_zju_h5(folder / "0.h5", rand_rgb(rng, 480, 640), depth, hist, fr, np.ones(64, bool))
    return folder


def test_fit_warns_about_captures_of_another_device(tmp_path: Path) -> None:
    cap = _zju_capture(tmp_path / "scene")
    assert read_log([cap], None, 8, 8).device == "ST VL53L5CX"
    other = tmp_path / "l8.toml"
    other.write_text(SHIPPED.read_text(encoding="utf-8").replace('name = "vl53l5cx"', 'name = "l8"').replace(
        'description = "ST VL53L5CX', 'description = "ST VL53L8CX'), encoding="utf-8")
    res = _runner().invoke(main, ["sensors", "fit", str(cap), "--base", str(other), "--out", str(tmp_path / "o.toml")])
    assert "warning: the captures are of an ST VL53L5CX" in res.stderr and "'l8'" in res.stderr
    assert "VL53L8CX" in res.stderr
    # One frame is too few to fit (an error naming the capture), but the warning came first.
    assert res.exit_code != 0 and "too few frames" in res.stderr
    same = _runner().invoke(main, ["sensors", "fit", str(cap), "--base", "vl53l5cx", "--out", str(tmp_path / "o.toml")])
    assert "warning" not in same.stderr
