"""`dtofsim sensors fit --format tmf882x-json`: the TMF882x JSON reader, the histogram fit on a
small capture written in the exact real format (simulated from a known sensor), clear errors on
bad input, and the real TMF8820 plane sweep."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import dtofsim
from dtofsim.cli.main import main
from dtofsim.fit.histfit import (
    estimate_cycles,
    expected_histograms,
    fit_histograms,
    histogram_scores,
    plane_samples,
    refined_peaks,
    simulate_histograms,
)
from dtofsim.fit.logs import LogError
from dtofsim.fit.tmf882x import is_tmf882x_json, read_tmf882x_json
from dtofsim.sim.histogram import pulse_histogram

SWEEP = Path("dtof/tmf8820-plane-sweep/distance_data.json")
DISTANCES = np.array([0.012, 0.03, 0.06, 0.085, 0.11, 0.14, 0.17, 0.2, 0.23, 0.26, 0.29, 0.32, 0.35, 0.38])


def _truth() -> dtofsim.SensorProfile:
    """A TMF8820-like sensor with known physics (Gaussian pulse: the fast fit path)."""
    base = dtofsim.load_profile("tmf8820")
    return base.replace(histogram__bin_width_ps=93.0, histogram__time_offset_ps=1200.0, histogram__pulse_fwhm_ps=240.0,
                        histogram__pulse_shape=(), histogram__zone_time_offset_ps=(20, 0, -20, 0, 0, 0, 40, 0, 0),
                        histogram__reference_delay_ps=150.0, zones__zone_gain=(0.3, 0.5, 0.5, 0.5, 1, 1.1, 0.35, 0.65, 0.7),
                        photons__signal_at_1m=1e5, photons__ambient_per_bin=200.0, photons__dark_per_bin=0.0,
                        photons__pileup_cycles=4e6, photons__dead_time_counts=1e7)


def _write_capture(path: Path, profile: dtofsim.SensorProfile, distances: np.ndarray, seed: int = 3) -> None:
    """A capture in the exact format of the ICCP summer-school sweep (every key of a real record)."""
    hists, ranges = simulate_histograms(profile, distances, 0.45, seed=seed)
    hs = profile.histogram
    ref = pulse_histogram(np.array([hs.offset_m + hs.reference_delay_m]), np.array([2.3e5]), hs)[0]
    rng = np.random.default_rng(seed)
    records = []
    for i, d in enumerate(distances):
        depth = np.nan_to_num(ranges[i] * 1000, nan=0.0).round().astype(int)
        conf = np.where(np.isfinite(ranges[i]), 255, 0)
        records.append({
            "distances": [{"temperature": 24, "num_valid_results": int((conf > 0).sum()), "I2C_address": 65,
                           "tick": 2517952103 + i, "measurement_num": 76 + i, "depths_1": depth.tolist(),
                           "depths_2": [0] * 9, "confs_1": conf.tolist(), "confs_2": [0] * 9}],
            "reference_hist": rng.poisson(ref + 3.0).tolist(),
            "hists": hists[i].astype(int).tolist(),
            "pose": np.eye(4).tolist(), "time_captured": 0, "joint_angles": [0.0] * 6,
            "dist_to_plane": float(d)})
    path.write_text(json.dumps(records))


@pytest.fixture(scope="module")
def capture_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("tmf") / "sweep.json"
    _write_capture(path, _truth(), DISTANCES)
    return path


@pytest.fixture(scope="module")
def fitted(capture_file: Path):
    cap = read_tmf882x_json(capture_file)
    return cap, fit_histograms(cap, dtofsim.load_profile("tmf8820"), pulse="gaussian", max_nfev=40)


def test_reader_reads_the_real_format(capture_file: Path) -> None:
    cap = read_tmf882x_json(capture_file)
    assert is_tmf882x_json(capture_file)
    assert (cap.rows, cap.cols, cap.bins, cap.n_records) == (3, 3, 128, DISTANCES.size)
    assert cap.hists.shape == (DISTANCES.size, 9, 128) and cap.reference.shape == (DISTANCES.size, 128)
    np.testing.assert_allclose(cap.distance_m, DISTANCES)
    assert cap.centre_zone == 4
    assert np.isfinite(cap.device_range_m[-1]).all()
    sub = cap.subset(np.arange(0, DISTANCES.size, 2))
    assert sub.n_records == 7 and sub.hists.shape[0] == 7


@pytest.mark.parametrize("edit, message", [
    (lambda r: r.pop("hists"), "record 1: field 'hists' is missing"),
    (lambda r: r.update(hists=[[1, 2, 3]] * 9), "record 1: field 'hists': expected shape"),
    (lambda r: r.update(dist_to_plane=-0.1), "record 1: field 'dist_to_plane'"),
    (lambda r: r.update(reference_hist=[1.0] * 5), "record 1: field 'reference_hist'"),
    (lambda r: r["hists"][0].__setitem__(3, -4), "photons counts must not be negative|must not be negative"),
    (lambda r: r["distances"][0].update(depths_1=[1, 2]), "record 1: field 'distances\\[0\\].depths_1'"),
])
def test_reader_names_the_file_record_and_field(capture_file: Path, tmp_path: Path, edit, message: str) -> None:
    records = json.loads(capture_file.read_text())
    edit(records[1])
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(records))
    with pytest.raises(LogError, match=message) as err:
        read_tmf882x_json(bad)
    assert str(bad) in str(err.value)


def test_reader_refuses_what_is_not_a_capture(tmp_path: Path) -> None:
    for text, message in (("{not json", "not JSON"), ("{}", "non-empty list"), ("[]", "non-empty list"),
                          ("[1]", "record 0: expected an object")):
        p = tmp_path / "x.json"
        p.write_text(text)
        with pytest.raises(LogError, match=message):
            read_tmf882x_json(p)
    with pytest.raises(LogError, match="cannot read"):
        read_tmf882x_json(tmp_path / "absent.json")


def test_fit_recovers_the_known_sensor(fitted) -> None:
    """From histograms alone (a base with other values): time axis, pile-up cycles, dead time,
    photon budget, zone gains and delays come back near the truth, and the device's zero from its
    distances."""
    cap, res = fitted
    truth = _truth()
    f = res.profile
    assert f.histogram.bin_width_ps == pytest.approx(93.0, rel=0.005)
    assert f.histogram.time_offset_ps == pytest.approx(1200.0, abs=0.1 * 93.0)
    assert f.histogram.pulse_fwhm_ps == pytest.approx(240.0, rel=0.05)
    assert f.photons.pileup_cycles == pytest.approx(4e6, rel=0.05)
    assert f.photons.dead_time_counts == pytest.approx(1e7, rel=0.1)
    assert f.photons.signal_at_1m == pytest.approx(1e5, rel=0.1)
    np.testing.assert_allclose(f.zones.zone_gain, truth.zones.zone_gain, rtol=0.05)
    np.testing.assert_allclose(f.histogram.zone_time_offset_ps, truth.histogram.zone_time_offset_ps, atol=5.0)
    assert f.histogram.reference_delay_ps == pytest.approx(150.0, abs=10.0)
    assert f.range.reports == "radial"
    assert abs(res.tilt_deg[0]) < 1.0 and abs(res.tilt_deg[1]) < 1.0
    assert res.toml_text.startswith("# Fitted by `dtofsim sensors fit --format tmf882x-json`")
    assert "ASSUMED" in res.toml_text
    # Held-in sanity: the fitted model's histograms meet the goals on the capture beyond 5 cm.
    keep = cap.distance_m > 0.05
    sim = expected_histograms(f, plane_samples(f, cap.distance_m[keep], 0.45, res.tilt_deg))
    sc = histogram_scores(cap.hists[keep].astype(float), sim)
    assert np.abs(sc["peak_offset_bins"]).max() <= 1
    assert np.nanmin(sc["corr"]) >= 0.95
    assert np.all(np.abs(sc["height_ratio"] - 1) <= 0.2)


def test_refit_from_the_fitted_profile_keeps_one_provenance_block(fitted, tmp_path: Path) -> None:
    cap, res = fitted
    p = tmp_path / "fitted.toml"
    p.write_text(res.toml_text)
    again = fit_histograms(cap, dtofsim.load_profile(p), pulse="gaussian", max_nfev=5)
    assert again.toml_text.count("(end of histogram-fit provenance)") == 1


def test_pile_up_estimate_and_peaks_on_known_histograms() -> None:
    truth = _truth()
    d = np.array([0.08, 0.12, 0.2, 0.3])
    mean = expected_histograms(truth, plane_samples(truth, d, 0.45))
    c, n = estimate_cycles(mean)
    assert n >= 3 and c == pytest.approx(4e6, rel=0.1)
    pk = refined_peaks(mean[:, 4])
    slope = np.polyfit(d, pk, 1)[0]
    # Pile-up pulls near peaks early, so the raw slope reads the bin ≈2 % short (the fit models it).
    assert 2.0 / (slope * 299_792_458.0) * 1e12 == pytest.approx(93.0, rel=0.04)


def test_fit_refuses_a_capture_of_another_grid(capture_file: Path) -> None:
    cap = read_tmf882x_json(capture_file)
    with pytest.raises(LogError, match="3×3 zones, the base profile 'vl53l5cx' 8×8"):
        fit_histograms(cap, dtofsim.load_profile("vl53l5cx"))
    with pytest.raises(LogError, match="records beyond"):
        fit_histograms(cap.subset(np.array([0, 1, 2])), dtofsim.load_profile("tmf8820"))
    with pytest.raises(ValueError, match="pulse"):
        fit_histograms(cap, dtofsim.load_profile("tmf8820"), pulse="square")


def test_cli_fit_writes_profile_report_and_json(capture_file: Path, tmp_path: Path, monkeypatch) -> None:
    import dtofsim.fit.histreport as histreport

    titles: list[str] = []
    drawn = histreport.write_histogram_figure
    monkeypatch.setattr(histreport, "write_histogram_figure",
                        lambda *a, title="", **k: (titles.append(title), drawn(*a, title=title, **k)))
    out, png, js = tmp_path / "fit.toml", tmp_path / "fit.png", tmp_path / "fit.json"
    res = CliRunner().invoke(main, ["sensors", "fit", str(capture_file), "--base", "tmf8820", "--out", str(out),
                                    "--report", str(png), "--json", str(js), "--pulse", "gaussian"])
    assert res.exit_code == 0, res.output
    assert "pulse: gaussian" in res.output and "all three met" in res.output
    prof = dtofsim.load_profile(out)
    assert prof.photons.pileup_cycles > 0 and len(prof.zones.zone_gain) == 9
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert titles == [f"tmf8820 fitted to {capture_file.parent.name}/{capture_file.name}"]  # not its absolute path
    data = json.loads(js.read_text())
    assert data["pulse"] == "gaussian" and "photons.dead_time_counts" in data["fitted"]
    bad = tmp_path / "bad.json"
    bad.write_text("[{}]")
    res = CliRunner().invoke(main, ["sensors", "fit", str(bad), "--format", "tmf882x-json", "--base", "tmf8820",
                                    "--out", str(tmp_path / "x.toml")])
    assert res.exit_code != 0 and "record 0: field 'hists' is missing" in res.output and "Traceback" not in res.output


@pytest.mark.shared_data
def test_real_sweep_reads_and_shows_pile_up(shared_data: Path) -> None:
    cap = read_tmf882x_json(shared_data / SWEEP)
    assert (cap.n_records, cap.rows, cap.cols, cap.bins) == (159, 3, 3, 128)
    assert cap.distance_m.min() == pytest.approx(0.005) and cap.distance_m.max() == pytest.approx(0.40)
    c, n = estimate_cycles(cap.hists[cap.distance_m > 0.05])
    # The device was configured for 4000 kilo-iterations; the floors behind the returns say ≈ 3.6e6.
    assert 3.0e6 < c < 4.5e6 and n > 100
    peaks = refined_peaks(cap.hists[:, 4].astype(float))
    far = cap.distance_m > 0.05
    fit = np.polyfit(cap.distance_m[far], peaks[far], 1)
    assert np.abs(peaks[far] - (72.2 * cap.distance_m[far] + 12.5)).max() <= 1.0  # the data README's line
    assert 70 < fit[0] < 74


@pytest.mark.shared_data
def test_shipped_tmf8820_reads_like_the_real_sweep(shared_data: Path) -> None:
    """The shipped profile (fitted on this sweep: in-sample, bench/histograms.py cross-validates):
    its noise-free histograms meet the goals from 8 cm on, in every zone."""
    cap = read_tmf882x_json(shared_data / SWEEP)
    prof = dtofsim.load_profile("tmf8820")
    keep = np.nonzero(cap.distance_m >= 0.08)[0][::6]
    sim = expected_histograms(prof, plane_samples(prof, cap.distance_m[keep], 0.45))
    sc = histogram_scores(cap.hists[keep].astype(float), sim)
    assert np.abs(sc["peak_offset_bins"]).max() <= 1
    assert np.nanmin(sc["corr"]) >= 0.95
    assert np.all(np.abs(sc["height_ratio"] - 1) <= 0.2)
