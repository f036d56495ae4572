"""`dtofsim.sim.detection`: the predicted detection rate of a facing card agrees with simulating
frames, across profiles, light levels, firmware rules and the range window; and the helpers for
the detection test's window W and required counts N_req (docs/PROFILES.md §2.2)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import dtofsim
from dtofsim import labels as L
from dtofsim.datasheet import predicted_max_range_m
from dtofsim.sim.detection import (
    facing_card_frame,
    floor_window_bins,
    inner_zones,
    predict_detection,
    required_counts,
    simulated_detection_rate,
)


def test_required_counts_solve_the_detection_test() -> None:
    """N_req is where N/√(N + A·W) = T (docs/PHYSICS.md §7), never below min_signal."""
    for t, a, w in ((5.0, 0.5, 15.4), (6.3, 12.0, 15.4), (3.0, 100.0, 3.0), (5.0, 0.0, 5.0)):
        n = required_counts(t, a, w)
        assert n / math.sqrt(n + a * w) == pytest.approx(t, rel=1e-9)
    assert required_counts(5.0, 0.0, 15.4, min_signal=40.0) == 40.0
    np.testing.assert_allclose(required_counts(5.0, np.array([0.0, 1.0]), 4.0), [25.0, (25 + math.sqrt(625 + 400)) / 2])


def test_floor_window_is_four_effective_pulse_widths() -> None:
    prof = dtofsim.load_profile("vl53l5cx")
    hs = prof.histogram
    assert floor_window_bins(hs) == pytest.approx(4 * math.sqrt(2) * hs.pulse_sigma_m / hs.bin_m)
    narrow = dataclasses.replace(hs, pulse_fwhm_ps=100.0)  # narrower than a bin: the filter's ½ bin floor
    assert floor_window_bins(narrow) == pytest.approx(4 * math.sqrt(2) * 0.5)


def test_inner_zones_and_the_card_frame() -> None:
    prof = dtofsim.load_profile("vl53l5cx")
    assert inner_zones(prof).tolist() == [27, 28, 35, 36]
    odd = prof.replace(zones=dataclasses.replace(prof.zones, rows=3, cols=5))
    assert inner_zones(odd).tolist() == [7]
    for name in dtofsim.list_profiles():  # the card's camera sees every zone of every shipped sensor
        p = dtofsim.load_profile(name)
        m = dtofsim.simulate(facing_card_frame(2.0, 0.3, p), p, seed=0, preset="ideal")
        assert not (m.label == L.OUTSIDE_FOV).any(), name


def test_prediction_reads_ambient_dark_counts_and_the_two_frame_rule() -> None:
    prof = dtofsim.load_profile("vl53l5cx")
    # 3.5 m: near the detection threshold under the profile's ambient (the joint fit's budget)
    dark = predict_detection(prof, 3.5, 0.17, ambient_per_bin=0.0)
    lit = predict_detection(prof, 3.5, 0.17)
    # The floor is ambient·ρ/0.5 + dark counts (docs/PHYSICS.md §6), the same in both calls' signal.
    np.testing.assert_allclose(dark.floor_per_bin, prof.photons.dark_per_bin)
    np.testing.assert_allclose(lit.floor_per_bin, prof.photons.ambient_per_bin * 0.17 / 0.5 + prof.photons.dark_per_bin)
    np.testing.assert_allclose(dark.expected_counts, lit.expected_counts, rtol=0.02)
    assert lit.rate < dark.rate and (lit.required > dark.required).all()
    one = prof.replace(firmware=dataclasses.replace(prof.firmware, consecutive=False))
    single = predict_detection(one, 3.5, 0.17)
    assert lit.rate == pytest.approx(single.rate**2, rel=1e-6)  # ST status 10: detected in two frames running
    with pytest.raises(ValueError, match="distance_m"):
        predict_detection(prof, -1.0, 0.2)
    with pytest.raises(ValueError, match="reflectance"):
        predict_detection(prof, 1.0, 1.5)


CASES = [  # profile, reflectance, light (None: the profile's own), rate at which to compare, budget scale
    ("vl53l5cx", 0.17, None, 0.5, 1.0),     # two-frame rule, [noise], ambient 12
    ("vl53l5cx", 0.17, 0.0, 0.9, 1.0),      # dark
    ("vl53l5cx", 0.88, 0.0, 0.9, 1.0),      # at the range window's end (4 m)
    ("tmf8829-16x16", 0.5, None, 0.5, 1.0),  # bright ambient (116 counts/bin), 55 bins
    ("tmf8829-16x16", 0.5, 0.0, 0.9, 1.0),  # the histogram's last bins
    ("phone-40x30", 0.17, None, 0.9, 1.0),  # few counts per bin, a pulse of < 1 bin
    ("l515-30x40", 0.17, None, 0.9, 1.0),   # spot zones, the range limit at 9 m
    # 3×3, tabulated pulse, time offset, reference delay, pile-up, dead time; its own budget
    # detects any card to the 1 m window, so a thousandth of it puts the 50 % and 90 % points inside
    ("tmf8820", 0.5, None, 0.5, 1e-3),
    ("tmf8820", 0.5, None, 0.9, 1e-3),
]


@pytest.mark.slow
@pytest.mark.parametrize(("name", "reflectance", "ambient", "rate", "scale"), CASES)
def test_prediction_agrees_with_simulated_frames(name: str, reflectance: float, ambient: float | None, rate: float,
                                                 scale: float) -> None:
    """At the distance where the prediction says `rate`, simulating the card (640 zone-frames:
    160 frames of 4 inner zones, or 640 of one) measures the same share within 6 percentage points
    (sampling error ≈ 2)."""
    prof = dtofsim.load_profile(name)
    prof = prof.replace(photons__signal_at_1m=prof.photons.signal_at_1m * scale)
    amb = prof.photons.ambient_per_bin if ambient is None else ambient
    d = predicted_max_range_m(prof, reflectance, rate, ambient_per_bin=amb, start_m=1.0)
    pred = predict_detection(prof, d, reflectance, ambient_per_bin=amb).rate
    frames = 640 // inner_zones(prof).size
    sim = simulated_detection_rate(prof, d, reflectance, frames=frames, ambient_per_bin=amb)
    assert abs(pred - sim) <= 0.06, (name, d, pred, sim)


def test_prediction_sees_the_range_window() -> None:
    """A card beyond range.max_m is never valid; one well inside it is, with enough signal."""
    prof = dtofsim.load_profile("vl53l5cx")
    assert predict_detection(prof, prof.range.max_m + 0.2, 0.88, ambient_per_bin=0.0).rate < 1e-3
    assert predict_detection(prof, 1.0, 0.88, ambient_per_bin=0.0).rate > 0.999
    assert predicted_max_range_m(prof, 0.88, 0.9, ambient_per_bin=0.0) <= prof.range.max_m


@pytest.mark.slow
def test_the_documented_check_runs_and_prints_what_the_doc_shows(capsys: pytest.CaptureFixture[str]) -> None:
    """docs/PROFILES.md §2.5: its snippet runs and prints its documented output (percentages
    within 3 points, other figures within 5 %)."""
    import re
    from pathlib import Path

    from test_datasheet import _same_report

    text = (Path(__file__).resolve().parents[1] / "docs" / "PROFILES.md").read_text(encoding="utf-8")
    section = text.split("### 2.5", 1)[1].split("### 2.6", 1)[0]
    code, documented = re.findall(r"```(?:python)?\n(.*?)```", section, re.S)[:2]
    exec(compile(code, "PROFILES.md §2.5", "exec"), {})
    _same_report(capsys.readouterr().out, documented)
