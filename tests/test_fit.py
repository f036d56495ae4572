"""`dtofsim.fit` and `dtofsim sensors fit`: readers, statistics, the fit recovering known noise,
the joint fit of several captures and its conditions, leave-one-capture-out validation, clear
errors on bad input, and the real ETH flights."""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import dtofsim
from dtofsim.cli.main import main
from dtofsim.fit.crossval import judge
from dtofsim.fit.fit import fit_profile, predicted_stats, set_toml_value, status10_table
from dtofsim.fit.logs import LogError, concat_logs, read_csv_log, read_eth_matrix_tof, read_log
from dtofsim.fit.replay import simulate_capture, simulate_log
from dtofsim.fit.stats import bin_edges, bin_stats, robust_sigma
from dtofsim.profile import profile_from_toml_text

A0 = Path("dtof/vl53l5cx-eth-matrix-tof/Approach/A0")
CENTRE = np.array([27, 28, 35, 36])


def _write_csv(path: Path, log) -> None:
    rows = ["frame,zone,range_m,valid,reference_m"]
    for f, z, r, v, ref in zip(log.frame, log.zone, log.range_m, log.valid, log.reference_m, strict=True):
        rows.append(f"{f},{z},{'' if not np.isfinite(r) else f'{r:.6f}'},{int(v)},{ref:.6f}")
    path.write_text("\n".join(rows) + "\n")


def test_robust_sigma_ignores_outliers() -> None:
    x = np.random.default_rng(0).normal(0, 0.02, 2000)
    x[:50] = 3.0
    assert robust_sigma(x) == pytest.approx(0.02, rel=0.1)


def test_bin_stats_separates_wrong_returns() -> None:
    rng = np.random.default_rng(1)
    ref = np.repeat(np.linspace(0.6, 2.9, 100), 4)
    rng_m = ref + rng.normal(0.01, 0.02, ref.size)
    rng_m[::10] = 0.05  # the floor: valid but wrong
    valid = np.ones(ref.size, bool)
    valid[1::7] = False
    from dtofsim.fit.logs import ZoneLog

    log = ZoneLog("t", 8, 8, np.repeat(np.arange(100), 4), np.tile(CENTRE, 100), np.where(valid, rng_m, np.nan),
                  valid, np.full(ref.size, -1), ref, np.full(ref.size, np.nan))
    stats = [b for b in bin_stats(log, bin_edges(0.5, 3.0)) if b.records]
    for b in stats:
        assert b.valid_fraction == pytest.approx(6 / 7, abs=0.06)
        assert b.wrong_fraction == pytest.approx(0.1, abs=0.07)
        assert b.sigma_m == pytest.approx(0.02, rel=0.35)
        assert b.bias_m == pytest.approx(0.01, abs=0.008)


def test_set_toml_value_keeps_comments_and_adds_sections() -> None:
    text = "# head\n[photons]\n# why\nsignal_at_1m = 6000.0  # counts\nambient_per_bin = 1\n\n[camera]\nwidth = 1\n"
    out = set_toml_value(text, "photons", "signal_at_1m", 2000.5)
    out = set_toml_value(out, "noise", "floor_m", 0.017)
    out = set_toml_value(out, "camera", "height", 2)
    assert "# head" in out and "# why" in out and "signal_at_1m = 2000.5  # counts" in out
    import tomllib

    data = tomllib.loads(out)
    assert data["photons"]["signal_at_1m"] == 2000.5 and data["noise"]["floor_m"] == 0.017
    assert data["camera"] == {"width": 1, "height": 2}


def test_fit_recovers_a_known_sensor(tmp_path: Path) -> None:
    """A log simulated from a profile with known budget and noise floor: the fit, started from a
    base with other values, lands near them and its simulation matches the log."""
    base = dtofsim.load_profile("vl53l5cx")
    truth = base.replace(conditions=type(base.conditions)(), photons__signal_at_1m=1500.0, noise__floor_m=0.03,
                         noise__growth=0.0, noise__frame_drift_m=0.0, noise__bias_m=0.0, noise__gain=0.0)
    ranges = np.repeat(np.linspace(0.6, 3.9, 12), 5)
    log = simulate_log(truth, ranges, CENTRE, 0.45, seed=7)
    _write_csv(tmp_path / "log.csv", log)
    real = read_csv_log(tmp_path / "log.csv", 8, 8)
    res = fit_profile(real, base, target_reflectance=0.45, edges=bin_edges(0.5, 4.0, 0.5), frames_per_bin=12,
                      report_repeats=4)
    assert res.fitted["photons.signal_at_1m"] == pytest.approx(1500.0, rel=0.35)
    assert np.hypot(res.fitted["noise.floor_m"], res.fitted["noise.frame_drift_m"]) == pytest.approx(0.03, rel=0.3)
    for r, s in zip(res.real, res.sim, strict=True):
        if r.enough and r.frames >= 10:  # the cross-validation's rule: a 5-frame bin's valid fraction spreads by ±0.2
            assert abs(r.valid_fraction - s.valid_fraction) <= 0.15 + 1e-9  # 0.55 − 0.4 is 0.15000000000000002
    prof = profile_from_toml_text(res.toml_text)
    assert prof.noise.enabled and prof.toml_text.startswith("# Fitted by `dtofsim sensors fit`")


def _capture(tmp_path: Path, name: str, budget: float, seed: int, bias_m: float = 0.0):
    """A synthetic capture of a plane approach, written in the csv format and read back."""
    base = dtofsim.load_profile("vl53l5cx")
    truth = base.replace(conditions=type(base.conditions)(), photons__signal_at_1m=budget, noise__floor_m=0.02,
                         noise__frame_drift_m=0.0, noise__bias_m=bias_m, noise__gain=0.0)
    log = simulate_log(truth, np.repeat(np.linspace(0.8, 3.8, 7), 8), CENTRE, 0.45, seed=seed)
    _write_csv(tmp_path / f"{name}.csv", log)
    return read_csv_log(tmp_path / f"{name}.csv", 8, 8)


def test_joint_fit_reports_per_capture_and_estimates_conditions(tmp_path: Path) -> None:
    """Two captures of one device in two conditions (photon budgets 1200 and 2600): fitted jointly,
    each capture's own budget follows its truth, their spread becomes the signal distribution of
    `[conditions]`, the tables come per capture and pooled, and the written TOML loads; with one
    capture the conditions' widths are left alone and the floor's bounds move with the floor."""
    dim, bright = _capture(tmp_path, "dim", 1200.0, 1), _capture(tmp_path, "bright", 2600.0, 2)
    log = concat_logs([dim, bright])
    assert list(log.capture_names) == [dim.source, bright.source] and set(log.captures) == {0, 1}
    base = dtofsim.load_profile("vl53l5cx")
    res = fit_profile(log, base, edges=bin_edges(0.5, 4.0, 0.5), frames_per_bin=8, report_repeats=1)
    own = [c.own["photons.signal_at_1m"] for c in res.captures]
    assert own[0] == pytest.approx(1200.0, rel=0.35) and own[1] == pytest.approx(2600.0, rel=0.35)
    assert res.conditions["signal_log_sigma"] > 0.2
    prof = profile_from_toml_text(res.toml_text)
    assert prof.conditions.signal_log_sigma == pytest.approx(res.conditions["signal_log_sigma"], rel=1e-3)
    assert "2 captures (dim.csv, bright.csv) jointly" in res.toml_text.splitlines()[0]
    assert len(res.captures) == 2 and len(res.sim) == len(res.real)
    single = fit_profile(dim, base, edges=bin_edges(0.5, 4.0, 0.5), frames_per_bin=8, report_repeats=1)
    assert single.conditions == {}
    kept = profile_from_toml_text(single.toml_text)
    shift = kept.noise.floor_m - base.noise.floor_m
    assert dataclasses.replace(kept.conditions, floor_range_m=base.conditions.floor_range_m) == base.conditions
    assert kept.conditions.floor_range_m == pytest.approx([max(b + shift, 0.0) for b in base.conditions.floor_range_m],
                                                          abs=1e-6)


def test_cross_validation_cli_and_verdicts(tmp_path: Path) -> None:
    """Leave-one-capture-out through the CLI (`--cv`): fit on the other capture, predict the one
    left out, the same table per capture with a verdict column and the share of bins within the
    tolerances; `judge` applies the issue's tolerances and skips thin bins."""
    logs = [_capture(tmp_path, f"c{i}", 1800.0, 10 + i) for i in range(2)]
    out = tmp_path / "cv.toml"
    res = CliRunner().invoke(main, ["sensors", "fit", *[lg.source for lg in logs], "--base", "vl53l5cx",
                                    "--out", str(out), "--format", "csv", "--cv", "--repeats", "1", "--cv-min-frames", "6",
                                    "--json", str(tmp_path / "cv.json")])
    assert res.exit_code == 0, res.output
    assert "leave-one-capture-out" in res.output and "capture-bins" in res.output and "pooled over all" in res.output
    assert "verdict" in res.output and ("ok" in res.output or "MISSED" in res.output)
    cv = json.loads((tmp_path / "cv.json").read_text())["cross_validation"]
    assert cv["judged"] >= 4 and len(cv["held_out"]) == 2
    real = bin_stats(logs[0], bin_edges(0.5, 4.0, 0.5))
    thin = next(b for b in real if b.frames)
    assert judge(thin, thin, min_frames=thin.frames + 1) is None
    v = judge(thin, dataclasses.replace(thin, valid_fraction=thin.valid_fraction - 0.2), min_frames=1)
    assert v is not None and not v["valid_ok"] and v["sigma_ok"] and not v["ok"]
    v = judge(thin, dataclasses.replace(thin, sigma_m=thin.sigma_m * 1.6), min_frames=1)
    assert v is not None and v["valid_ok"] and not v["sigma_ok"]


def test_replay_keeps_the_records(tmp_path: Path) -> None:
    log = _capture(tmp_path, "r", 1800.0, 3)
    sim = simulate_capture(dtofsim.load_profile("vl53l5cx"), log, seed=0, repeats=2)
    assert len(sim) == 2 * len(log)
    np.testing.assert_array_equal(sim.zone[: len(log)], log.zone)
    np.testing.assert_array_equal(sim.reference_m[len(log):], log.reference_m)
    assert set(np.unique(sim.status)) <= {3, 5, 10, 255}
    again = simulate_capture(dtofsim.load_profile("vl53l5cx"), log, seed=0, repeats=2)
    np.testing.assert_array_equal(sim.range_m, again.range_m)


def test_bad_input_names_the_file(tmp_path: Path) -> None:
    noref = tmp_path / "noref.csv"
    noref.write_text("frame,zone,range_m,valid\n0,27,1.0,1\n")
    with pytest.raises(LogError, match="noref.csv: no reference"):
        read_log([noref], "csv", 8, 8)
    with pytest.raises(LogError, match="unknown capture format"):
        read_log([noref], "lidar", 8, 8)
    few = tmp_path / "few.csv"
    few.write_text("frame,zone,range_m,valid,reference_m\n0,27,1.0,1,1.0\n1,27,2.0,1,2.0\n")
    with pytest.raises(LogError, match="few.csv: too few frames per bin"):
        fit_profile(read_log([few], "csv", 8, 8), dtofsim.load_profile("vl53l5cx"))
    flight = tmp_path / "flight"
    flight.mkdir()
    (flight / "state_ToF.csv").write_text("1000,0,0\n" + "1000,1,5\n" * 64)
    with pytest.raises(LogError, match="flight: no reference"):
        read_eth_matrix_tof(flight)
    (flight / "state_Vicon.csv").write_text("name,timeStamp,posx,posy,posz,qw,qx,qy,qz\n"
                                            + "".join(f"{b},{t},0,0,0.4,1,0,0,0\n" for t in (900000, 900100)
                                                      for b in ("Drone", "Surface")))
    with pytest.raises(LogError, match="flight: the clocks do not match"):
        read_eth_matrix_tof(flight)
    res = CliRunner().invoke(main, ["sensors", "fit", str(noref), "--base", "vl53l5cx", "--out",
                                    str(tmp_path / "x.toml"), "--format", "csv"])
    assert res.exit_code != 0 and "noref.csv: no reference" in res.output
    assert not (tmp_path / "x.toml").exists()


@pytest.mark.shared_data
def test_a0_flight_statistics(shared_data: Path) -> None:
    """The real VL53L5CX: the lag the reader estimates, and σ of 1–3 cm where shot noise alone
    gives a few mm (issue 11)."""
    log = read_eth_matrix_tof(shared_data / A0)
    assert 60 <= log.lag_ms <= 130
    stats = [b for b in bin_stats(log, bin_edges()) if b.enough]
    assert len(stats) >= 5
    assert all(0.012 <= b.sigma_m <= 0.035 for b in stats)
    assert stats[-1].valid_fraction < 0.7 and stats[0].valid_fraction > 0.9


@pytest.mark.shared_data
def test_shipped_vl53l5cx_reads_like_a0(shared_data: Path) -> None:
    """The shipped profile replayed on A0 (one of the flights it was fitted to): valid fraction
    within ±0.15 and σ within ×1.5 in the bins with ≥ 10 frames, on fewer replays than the bench."""
    log = read_eth_matrix_tof(shared_data / A0)
    real = bin_stats(log, bin_edges())
    pred = predicted_stats(dtofsim.load_profile("vl53l5cx"), log, bin_edges(), repeats=3, seed=1)[0]
    verdicts = [v for r, s in zip(real, pred, strict=True) if (v := judge(r, s)) is not None]
    assert len(verdicts) >= 4 and sum(v["ok"] for v in verdicts) >= len(verdicts) - 1, verdicts


@pytest.mark.shared_data
def test_eth_reader_rebuilds_the_scene(shared_data: Path) -> None:
    """With the Vicon attitude the reader rebuilds what the sensor saw: the sensor pitched a few
    degrees down (from the floor), the panel covering the centre zones near it and not far away,
    the drone's own motion per frame; ST status 10 only ever follows a frame without a target."""
    log = read_eth_matrix_tof(shared_data / A0)
    sc = log.scene
    assert sc is not None and "from the floor" in log.note and len(sc) == 339
    axis = sc.rotation[:, :, 2]
    pitch_down = np.degrees(np.arcsin(-axis[:, 2]))
    airborne = sc.position_m[:, 2] > 0.2
    assert 2.0 < np.median(pitch_down[airborne]) < 9.0
    frames = np.unique(log.frame)
    cover = sc.coverage(frames, CENTRE).mean(axis=1)
    ref = np.array([log.reference_m[log.frame == f][0] for f in frames])
    assert cover[ref < 1.5].mean() > 0.8 > 0.6 > cover[ref > 3.0].mean()
    assert np.max(np.abs([sc.motion_m(int(f)) for f in frames])) < 0.15
    frame = sc.frame(int(frames[ref.argmin()]))
    h, w = frame.depth.shape
    assert frame.depth[h // 2, w // 2] == pytest.approx(ref.min(), rel=0.15)
    table = status10_table(log)
    after = [r for r in table if r["previous"] == "target" and r["records"]]
    assert after and all(r["status10_fraction"] == 0.0 for r in after)
    largest = max(r["largest_motion_m"] for r in after)  # what the provenance says, not a bin edge
    assert largest <= after[-1]["motion_m"][1] and largest == pytest.approx(
        np.max(np.abs([sc.motion_m(int(f)) for f in np.unique(log.frame[np.isin(log.status, (5, 9, 10))
                                                                      & (log.prev_status >= 0) & (log.prev_status != 255)])])))


@pytest.mark.shared_data
def test_cli_fit_on_a0(shared_data: Path, tmp_path: Path, monkeypatch) -> None:
    import dtofsim.fit.report as report

    titles: list[str] = []
    drawn = report.write_figure
    monkeypatch.setattr(report, "write_figure", lambda *a, title="", **k: (titles.append(title), drawn(*a, title=title, **k)))
    out, js, png = tmp_path / "a0.toml", tmp_path / "a0.json", tmp_path / "a0.png"
    res = CliRunner().invoke(main, ["sensors", "fit", str(shared_data / A0), "--base", "vl53l5cx", "--out", str(out),
                                    "--json", str(js), "--report", str(png)])
    assert res.exit_code == 0, res.output
    assert len(re.findall(r"lag -?\d+ ms", res.output)) == 1 and "valid real" in res.output  # the lag once
    prof = dtofsim.load_profile(out)
    # the zones' own jitter at 1 m (floor and growth trade off on one flight; the replay holds shot noise and sub-frames)
    assert 0.002 <= math.hypot(prof.noise.floor_m, prof.noise.growth) <= 0.03
    summary = json.loads(js.read_text())
    assert summary["lag_ms"] == pytest.approx(90, abs=40) and png.stat().st_size > 10_000
    assert titles == ["vl53l5cx fitted to Approach/A0"]  # the capture's name, not its absolute path


def test_zju_l5_frames_give_zone_records(tmp_path: Path) -> None:
    """ZJU-L5 `.h5` frames: the reference is the median GT depth inside each zone rectangle
    (clipped to the image), the range is `hist_data`'s mean, validity is `mask`."""
    from fixtures_datasets import rand_rgb, write_zju_h5, zju_zones

    rng = np.random.default_rng(0)
    fr = zju_zones()
    for i in range(2):
        depth = np.full((480, 640), 1.0 + i, np.float32)
        depth[:, 320:] = 2.5
        hist = np.zeros((64, 2))
        centre_x = (fr[:, 1] + fr[:, 3]) / 2
        truth = np.where(centre_x < 320, 1.0 + i, 2.5)
        hist[:, 0] = truth + 0.01
        hist[:, 1] = 0.02
        mask = np.ones(64, bool)
        mask[[5, 9]] = False
        write_zju_h5(tmp_path / "scene" / f"{i}.h5", rand_rgb(rng, 480, 640), depth, hist, fr, mask)
    log = read_log([tmp_path / "scene"], None, 8, 8)
    assert len(log) == 128 and log.n_frames == 2
    straddles = (fr[:, 1] < 320) & (fr[:, 3] > 320)
    clean = np.tile(~straddles, 2) & log.valid
    np.testing.assert_allclose(log.range_m[clean] - log.reference_m[clean], 0.01, atol=1e-6)
    assert not log.valid[[5, 9, 64 + 5, 64 + 9]].any() and np.isnan(log.range_m[[5, 9]]).all()
    with pytest.raises(LogError, match="not a ZJU-L5 frame"):
        (tmp_path / "bad.h5").write_bytes(b"not hdf5")
        read_log([tmp_path / "bad.h5"], "zju-l5", 8, 8)
