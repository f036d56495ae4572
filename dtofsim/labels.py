"""Per-zone outcome labels: why a zone is missing, or why its value is wrong.

`valid & (label != 0)` marks a wrong value; these labels are the ground truth against which the
anomaly detector is scored (DEPTHOR++ §III-C). Codes are stored in shards (`zone_label`), so
they never change meaning; new causes get new codes.
"""

from __future__ import annotations

import numpy as np

ACCURATE = 0
# Missing values (valid == False)
OUTSIDE_FOV = 1  # zone cone leaves the RGB image or the GT has no depth there
OUT_OF_RANGE = 2  # return beyond the maximum range (or nearer than the minimum)
LOW_SIGNAL = 3  # no histogram peak above the detection threshold
REGION_ABSENCE = 4  # `sr`: irregular region whose returns are lost (dark, glass, absorber)
RANDOM_BLANK = 5  # `ra`: randomly blanked point
SIGMA_TOO_HIGH = 6  # firmware: σ above the device's limit (ST VL53L5CX status 3)
INCONSISTENT = 7  # firmware: no target at the previous range (ST VL53L5CX status 10)
DROPPED_FRAME = 8  # firmware: the device reported no target in the whole frame (a dropped frame)
# Wrong values (valid == True)
REGION_ERROR = 16  # `sr`: irregular region with a wrong value
CALIBRATION_SHIFT = 17  # `ce`: background point displaced by a calibration error
RANDOM_NOISE = 18  # `ra`: uniform random depth in the detection range
MULTIPATH = 19  # mirror / specular: the reflected path's distance
TRANSPARENT = 20  # glass: the surface behind the glass
MIXED_EDGE = 21  # peak lies between two surfaces (flying pixel), > 3 sigma from both

LABELS: dict[int, str] = {
    ACCURATE: "accurate",
    OUTSIDE_FOV: "missing: outside the RGB field of view / no ground truth",
    OUT_OF_RANGE: "missing: out of range",
    LOW_SIGNAL: "missing: signal below detection threshold",
    REGION_ABSENCE: "missing: specific-region absence",
    RANDOM_BLANK: "missing: random blank",
    SIGMA_TOO_HIGH: "missing: rejected by the firmware, sigma too high",
    INCONSISTENT: "missing: rejected by the firmware, no target in the previous frame",
    DROPPED_FRAME: "missing: dropped frame, the device reported no target in it",
    REGION_ERROR: "wrong: specific-region error",
    CALIBRATION_SHIFT: "wrong: calibration shift",
    RANDOM_NOISE: "wrong: random noise",
    MULTIPATH: "wrong: multipath (mirror)",
    TRANSPARENT: "wrong: transparent surface (value from behind)",
    MIXED_EDGE: "wrong: mixed return at a depth edge",
}
"""Code → meaning for every label a `Measurement` can carry."""

MISSING_CODES = frozenset({OUTSIDE_FOV, OUT_OF_RANGE, LOW_SIGNAL, REGION_ABSENCE, RANDOM_BLANK, SIGMA_TOO_HIGH,
                           INCONSISTENT, DROPPED_FRAME})
WRONG_CODES = frozenset({REGION_ERROR, CALIBRATION_SHIFT, RANDOM_NOISE, MULTIPATH, TRANSPARENT, MIXED_EDGE})


def wrong_value_mask(valid: np.ndarray, label: np.ndarray) -> np.ndarray:
    """Points that carry a value but the wrong one: the detector's positives."""
    return np.asarray(valid, bool) & (np.asarray(label) != ACCURATE)
