"""Say when a frame's ground truth cannot be what the user meant: a scene in millimetres read as
metres (the mitsuba-data Cornell box: 800–1,359 "m"), a camera looking into the void.

A frame is implausible for a profile when the median of its known depth lies beyond the profile's
maximum range, or when no zone reports a target and the device's rules took none (a dropped
frame, status 10 after one, is the device, not the scene). `generate` warns once per job and process (not
per frame: pool workers pass it to the main process), `simulate` once for its frame; a median
beyond ten times the range, or no zone at all, suggests `--units-to-m`.
"""

from __future__ import annotations

import logging

import numpy as np

from .. import labels as L
from ..frame import Frame
from ..measurement import Measurement
from ..profile import SensorProfile

__all__ = ["implausible", "warn_once", "warned", "warned_set"]

log = logging.getLogger("dtofsim.generate")
_WARNED: set[str] = set()


def implausible(frame: Frame, m: Measurement, profile: SensorProfile) -> str | None:
    """Why the frame is implausible for the profile (see the module docstring), or None."""
    d = np.asarray(frame.depth)[::4, ::4]  # every 16th pixel: the median to < 1 %, at 1/16 of the cost
    known = d[np.isfinite(d) & (d > 0)].astype(np.float64)
    max_m = float(profile.range.max_m)
    if known.size == 0:
        return f"{frame.source}: no pixel has a known depth"
    median = float(np.median(known))
    if median > max_m:
        hint = ("scene units not metres? pass --units-to-m, e.g. 0.001 for millimetres" if median > 10 * max_m
                else "zones beyond it report nothing")
        return f"{frame.source}: median depth {median:.4g} m is beyond the {profile.name} maximum range {max_m:g} m ({hint})"
    firmware = np.isin(np.asarray(m.label), (L.DROPPED_FRAME, L.INCONSISTENT))  # returns the device's rules took
    if not np.asarray(m.valid).any() and not firmware.any():
        return (f"{frame.source}: no zone of {profile.name} reports a target (depth {known.min():.3g}–"
                f"{known.max():.3g} m, median {median:.3g} m: dark, glossy or out-of-range surfaces, or a "
                f"scene file in other units than metres, see units_to_m / --units-to-m)")
    return None


def warned(key: str) -> bool:
    """Whether `key` was warned about in this process (callers skip the check then)."""
    return key in _WARNED


def warned_set(key: str) -> None:
    """Mark `key` as warned about without logging (a worker that passes its warning on)."""
    _WARNED.add(key)


def warn_once(key: str, message: str) -> bool:
    """Log `message` as a warning the first time `key` is seen in this process; True if logged."""
    if key in _WARNED:
        return False
    _WARNED.add(key)
    log.warning("%s", message)
    return True
