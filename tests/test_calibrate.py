"""Reading histogram figures off the real TMF8829 log, and the shipped profile that uses them."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import pytest

import dtofsim
from dtofsim.calibrate import tmf8829_histogram_stats

LOG = "dtof/tmf8829-ams-log/tmf8829_log_1770799073.json.gz"


@pytest.mark.shared_data
def test_tmf8829_figures_from_the_real_log(shared_data: Path) -> None:
    s = tmf8829_histogram_stats(shared_data / LOG)
    assert s.zones > 500 and s.bins == 55
    # ≈138 mm per logged bin = 4 raw bins (bin_shift 2) of ≈230 ps
    assert 120 < s.bin_m * 1000 < 155
    assert 1.5 <= s.pulse_fwhm_bins <= 3.0
    assert 80 < s.ambient_per_bin < 160  # the log's median ambient floor is ≈100 counts per bin
    prof = dtofsim.load_profile("tmf8829-16x16")
    assert (prof.rows, prof.cols, prof.histogram.bins) == (16, 16, s.bins)
    assert prof.histogram.bin_width_ps == pytest.approx(s.bin_width_ps, rel=0.02)
    assert prof.photons.ambient_per_bin == pytest.approx(s.ambient_per_bin, rel=0.05)
    fwhm_bins = prof.histogram.pulse_fwhm_ps / prof.histogram.bin_width_ps
    assert 1.5 <= fwhm_bins <= 3.0


def test_a_foreign_file_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "x.json.gz"
    with gzip.open(bad, "wt") as fh:
        json.dump({"something": 1}, fh)
    with pytest.raises(ValueError, match="not a TMF8829 JSON log"):
        tmf8829_histogram_stats(bad)
