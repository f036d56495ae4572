"""Zones read in sub-frames and the reference's timing error (dtofsim.fit.readout, `zones.subframes`,
docs/PHYSICS.md §16.4): the profile field, the simulator's shift for a moving sensor, and the
fits recovering known moments from synthetic captures and the same order on the real flights."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import dtofsim
from dtofsim.fit.fit import _with
from dtofsim.fit.logs import ZoneLog, concat_logs, read_eth_matrix_tof
from dtofsim.fit.readout import readout_offsets, reference_timing_sd_ms
from dtofsim.fit.replay import plane_frame
from dtofsim.profile import ProfileError, profile_from_toml_text
from dtofsim.sim.conditions import Conditions
from dtofsim.sim.simulate import simulate

APPROACH = Path("dtof/vl53l5cx-eth-matrix-tof/Approach")
CENTRE = np.array([27, 28, 35, 36])


def _with_subframes(value: str) -> str:
    text = dtofsim.load_profile("vl53l5cx").toml_text
    text = "\n".join(line for line in text.splitlines() if not line.startswith("subframes ="))
    return text.replace("edge_gain = 0.8", f"edge_gain = 0.8\nsubframes = {value}")


def test_subframes_tile_the_grid_and_bad_tables_are_refused() -> None:
    prof = profile_from_toml_text(_with_subframes("[2, 1, 0, 3]"))
    off = prof.zones.subframe_offsets()
    assert off.shape == (64,)
    # zone (r, c) takes tile[(r % 2)·2 + c % 2]; sub-frame j of 4 sits (j + ½)/4 − ½ frames from the middle
    np.testing.assert_allclose(off[CENTRE], [0.375, -0.375, -0.125, 0.125])
    np.testing.assert_allclose(off[[0, 1, 8, 9]], [0.125, -0.125, -0.375, 0.375])
    assert np.all(dtofsim.load_profile("l515-30x40").zones.subframe_offsets() == 0.0)
    for bad, says in (("[0, 1, 2]", "'zones.subframes'.*k² values"), ("[0, 2, 2, 3]", "'zones.subframes'.*without gaps"),
                      ("[0, 1, 2, 3.5]", r"'zones.subframes\[3\]'.*an integer")):
        with pytest.raises(ProfileError, match=says):
            profile_from_toml_text(_with_subframes(bad))


def test_a_moving_sensor_reads_each_subframe_where_it_stood_then() -> None:
    """Approaching at motion m per frame, a zone read s frames after the middle reads m·s·cos nearer."""
    base = dtofsim.load_profile("vl53l5cx")
    base = dataclasses.replace(base, noise=dataclasses.replace(base.noise, enabled=False),
                               firmware=dataclasses.replace(base.firmware, enabled=False))
    base = _with(base, zones__subframes=())
    sub = _with(base, zones__subframes=(2, 1, 0, 3))
    frame = plane_frame(1.2, 0.45, base)
    motion = Conditions(motion_m=0.2)
    still = simulate(frame, sub, seed=3, preset="physical", sample_id=0, conditions=Conditions(motion_m=0.0))
    plain = simulate(frame, base, seed=3, preset="physical", sample_id=0, conditions=motion)
    moving = simulate(frame, sub, seed=3, preset="physical", sample_id=0, conditions=motion)
    np.testing.assert_array_equal(plain.range, still.range)  # no sub-frames or no motion: the same counts
    shift = (moving.range - still.range).reshape(-1)[CENTRE]
    expected = -0.2 * sub.zones.subframe_offsets()[CENTRE]  # ±75 and ±25 mm; shot noise ≈ 3 mm
    np.testing.assert_allclose(shift, expected, atol=0.008)
    assert shift[0] < shift[3] < 0 < shift[2] < shift[1]  # order of the moments, beyond the noise


def _synthetic_log(offset_ms: np.ndarray, timing_sd_ms: float, seed: int = 0, frames: int = 400) -> ZoneLog:
    """Frames of the centre zones of a sensor flying to and fro at up to 1 m/s, each zone read
    `offset_ms` after its frame's moment, the reference taken `timing_sd_ms` (σ) off it."""
    rng = np.random.default_rng(seed)
    v = rng.uniform(-1.0, 1.0, frames)
    ref = rng.uniform(0.6, 2.4, frames)
    delta = rng.normal(0.0, timing_sd_ms / 1000.0, frames)
    rng_m = (ref[:, None] - v[:, None] * (delta[:, None] + offset_ms[None, :] / 1000.0)
             + rng.normal(0.0, 0.004, (frames, 4)))
    axis = np.zeros((frames, 3, 3))
    axis[:, 0, 2] = 1.0  # the sensor looks along world x, the way it flies
    scene = SimpleNamespace(rotation=axis, velocity_m_s=np.c_[v, np.zeros(frames), np.zeros(frames)], frame_period_s=1 / 15)
    n = frames * 4
    return ZoneLog(source="synthetic", rows=8, cols=8, frame=np.repeat(np.arange(frames), 4), zone=np.tile(CENTRE, frames),
                   range_m=rng_m.reshape(-1), valid=np.ones(n, bool), status=np.full(n, 5),
                   reference_m=np.repeat(ref, 4), reflectance=np.full(n, np.nan), scene=scene)  # type: ignore[arg-type]


def test_readout_fit_recovers_known_moments_and_their_order() -> None:
    truth = np.array([-25.0, 8.0, 25.0, -8.0])  # zones 27, 28, 35, 36
    found = readout_offsets(_synthetic_log(truth, 10.0), cols=8, frame_period_s=1 / 15)
    assert found is not None
    np.testing.assert_allclose(found.offset_ms, truth, atol=2.0)
    # tile position r%2·2 + c%2: 36 → 0, 35 → 1, 28 → 2, 27 → 3; ranks of their moments: 1, 3, 2, 0
    assert found.tile == (1, 3, 2, 0)
    flat = readout_offsets(_synthetic_log(np.zeros(4), 10.0), cols=8, frame_period_s=1 / 15)
    assert flat is not None and flat.tile == ()  # moments that do not differ write no order
    assert readout_offsets(dataclasses.replace(_synthetic_log(truth, 10.0), scene=None), 8, 1 / 15) is None


@pytest.mark.parametrize("sd_ms", [6.0, 15.0])
def test_reference_timing_fit_recovers_its_sigma(sd_ms: float) -> None:
    logs = [_synthetic_log(np.array([-25.0, 8.0, 25.0, -8.0]), sd_ms, seed=s) for s in range(3)]
    assert reference_timing_sd_ms(logs) == pytest.approx(sd_ms, abs=2.0)


@pytest.mark.shared_data
def test_real_flights_show_the_same_subframe_order_whichever_four_are_fitted(shared_data: Path) -> None:
    """A0, A2 and A6 fly to the panel and back; each four of the five flights give the one order
    the shipped profile writes, with the moments a quarter frame apart."""
    logs = {n: read_eth_matrix_tof(shared_data / APPROACH / n) for n in ("A0", "A1", "A2", "A4", "A6")}
    shipped = dtofsim.load_profile("vl53l5cx").zones.subframes
    for out in logs:
        train = concat_logs([lg for n, lg in logs.items() if n != out])
        found = readout_offsets(train, 8, train.scene.frame_period_s)
        assert found is not None and found.tile == shipped, out
        spread = np.ptp(found.offset_ms)
        assert 35.0 < spread < 65.0, (out, found.offset_ms)  # 3/4 of a 66.7 ms frame is 50 ms
        timing = reference_timing_sd_ms(list(logs.values()))
        assert timing is not None and 8.0 < timing < 20.0
