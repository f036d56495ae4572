"""Conditions of a sequence (issue 21 §2–3): drawn once per sequence from the profile's
`[conditions]`, deterministic whatever the worker count, recorded in the shard, nominal (today's
output, byte for byte) when the distributions have no width; the previous frame of firmware
status 10 seen through the sensor's motion."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import h5py
import numpy as np
import pytest

import dtofsim
from dtofsim import labels as L
from dtofsim.fit.replay import plane_frame
from dtofsim.generate.job import GenerateSpec, run_generate
from dtofsim.profile import ProfileError, profile_from_toml_text
from dtofsim.sim.conditions import Conditions, draw_conditions, sequence_of
from dtofsim.sim.simulate import describe

BASE = dtofsim.load_profile("vl53l5cx")
FIELDS = ("depth", "range", "valid", "label", "uv", "sigma", "signal", "ambient", "targets", "histogram")


def _nominal(p: dtofsim.SensorProfile) -> dtofsim.SensorProfile:
    return dataclasses.replace(p, conditions=type(p.conditions)())


def _spread(p: dtofsim.SensorProfile, **values) -> dtofsim.SensorProfile:
    return dataclasses.replace(p, conditions=dataclasses.replace(type(p.conditions)(), **values))


def _same(a, b) -> bool:
    return all((getattr(a, k) is None and getattr(b, k) is None)
               or np.array_equal(getattr(a, k), getattr(b, k), equal_nan=getattr(a, k).dtype.kind == "f")
               for k in FIELDS)


def test_no_width_is_nominal_and_changes_nothing() -> None:
    prof = _nominal(BASE)
    frame = plane_frame(2.6, 0.45, prof)
    assert draw_conditions(prof, 5, 40) == Conditions(sequence=sequence_of(40, prof))
    for preset in ("physical", "depthor++"):
        a = dtofsim.simulate(frame, prof, seed=5, sample_id=40, preset=preset)
        b = dtofsim.simulate(frame, prof, seed=5, sample_id=40, preset=preset, conditions=Conditions())
        assert _same(a, b)
        assert a.conditions.signal_scale == 1.0 and a.conditions.noise_floor_m == prof.noise.floor_m
    # a spread profile with every width zero again: the same arrays
    zero = _spread(prof, signal_log_sigma=0.0, sequence_length=3)
    assert _same(dtofsim.simulate(frame, zero, seed=5, sample_id=40), dtofsim.simulate(frame, prof, seed=5, sample_id=40))


def test_one_draw_per_sequence_seed_zero_included() -> None:
    prof = _spread(_nominal(BASE), sequence_length=4, signal_log_sigma=0.3, ambient_log_sigma=0.2, floor_sigma_m=0.004,
                   bias_sigma_m=0.01, motion_m=(-0.05, 0.05))
    for seed in (0, 7):
        draws = [draw_conditions(prof, seed, i) for i in range(12)]
        assert [d.sequence for d in draws] == [i // 4 for i in range(12)]
        for s in range(3):  # frames of a sequence share one draw; sequences differ
            group = draws[4 * s:4 * s + 4]
            assert all(d == group[0] for d in group)
        assert len({d.signal_scale for d in draws}) == 3
        assert draws == [draw_conditions(prof, seed, i) for i in range(12)]
    assert draw_conditions(prof, 0, 0) != draw_conditions(prof, 1, 0)
    d = draw_conditions(prof, 0, 0)
    lo, hi = prof.conditions.signal_range
    assert lo <= d.signal_scale <= hi and -0.05 <= d.motion_m <= 0.05 and d.noise_floor_m is not None
    # widening one distribution leaves the other draws alone (fixed draw order)
    wider = _spread(_nominal(BASE), sequence_length=4, signal_log_sigma=0.9, ambient_log_sigma=0.2, floor_sigma_m=0.004,
                    bias_sigma_m=0.01, motion_m=(-0.05, 0.05))
    d2 = draw_conditions(wider, 0, 0)
    assert (d2.ambient_scale, d2.bias_m, d2.motion_m) == (d.ambient_scale, d.bias_m, d.motion_m)
    assert d2.signal_scale != d.signal_scale


def test_conditions_act_on_budget_ambient_bias_and_floor() -> None:
    # 3.2 m near the detection threshold; a noise floor of its own, so that a condition can take it away
    prof = _nominal(BASE).replace(photons__signal_at_1m=2158.0, noise__floor_m=0.02)
    frame = plane_frame(3.2, 0.45, prof)

    def run(cond: Conditions | None, n: int = 30):
        ms = [dtofsim.simulate(frame, prof, seed=2, sample_id=i, preset="physical", conditions=cond, keep_histogram=False)
              for i in range(n)]
        centre = (slice(3, 5), slice(3, 5))
        valid = np.mean([m.valid[centre].mean() for m in ms])
        rng = np.concatenate([m.range[centre].ravel() for m in ms])
        rng = rng[np.isfinite(rng)]
        return valid, float(np.median(rng)) if rng.size else np.nan, float(np.std(rng)) if rng.size > 1 else np.nan

    v0, r0, s0 = run(None)
    v_bright, _, _ = run(Conditions(signal_scale=3.0))
    v_sun, _, _ = run(Conditions(ambient_scale=6.0))
    assert v_bright > v0 + 0.2 and v_sun < v0 - 0.2
    _, r_bias, _ = run(Conditions(signal_scale=3.0, bias_m=0.08))
    _, r_ref, s_ref = run(Conditions(signal_scale=3.0))
    assert r_bias - r_ref == pytest.approx(0.08, abs=0.02)
    _, _, s_quiet = run(Conditions(signal_scale=3.0, noise_floor_m=0.0))
    assert s_quiet < s_ref


def test_previous_frame_sees_the_motion() -> None:
    """Status 10: approaching a far plane fast, the previous frame was farther and weaker, so more
    returns lose their previous detection; a range step limit rejects the rest."""
    prof = _nominal(BASE)
    frame = plane_frame(3.3, 0.45, prof)

    def inconsistent(p, motion: float) -> float:
        labels = [dtofsim.simulate(frame, p, seed=4, sample_id=i, preset="physical", keep_histogram=False,
                                   conditions=Conditions(motion_m=motion)).label for i in range(40)]
        return float(np.mean([(lab == L.INCONSISTENT).mean() for lab in labels]))

    still, fast = inconsistent(prof, 0.0), inconsistent(prof, 0.4)
    assert fast > still
    strict = prof.replace(firmware__max_step_m=0.05)
    assert inconsistent(strict, 0.4) > fast
    assert "max_step_m=0.05" in describe(strict, "physical")


def test_profile_conditions_errors_name_the_field() -> None:
    with pytest.raises(ProfileError, match="conditions.signal_range"):
        profile_from_toml_text(_set_conditions(BASE.toml_text, "signal_range = [2.0, 1.0]"), "bad.toml")
    with pytest.raises(ProfileError, match="conditions.sequence_length"):
        profile_from_toml_text(_set_conditions(BASE.toml_text, "sequence_length = 0"), "bad.toml")
    with pytest.raises(ProfileError, match="unknown field 'conditions.speed'"):
        profile_from_toml_text(_set_conditions(BASE.toml_text, "speed = 1.0"), "bad.toml")


def _set_conditions(text: str, line: str) -> str:
    """`text` with `[conditions]` holding only `line` (the shipped profile's own section dropped)."""
    out, skip = [], False
    for row in text.splitlines():
        if row.strip().startswith("["):
            skip = row.strip() == "[conditions]"
        if not skip:
            out.append(row)
    return "\n".join(out) + f"\n\n[conditions]\n{line}\n"


def test_shards_record_conditions_whatever_the_workers(tmp_path: Path) -> None:
    """Sequences of 3 frames across shards of 2: each shard's frames carry their sequence's draw,
    identical with 1 and 2 workers."""
    path = tmp_path / "spread.toml"
    path.write_text(_set_conditions(BASE.toml_text, "sequence_length = 3\nsignal_log_sigma = 0.3\nbias_sigma_m = 0.01\n"
                                    "motion_m = [0.0, 0.05]"))
    spec = GenerateSpec(sensor=str(path), source="synthetic", frames=7, seed=0, shard_size=2, resolution=(48, 36))
    run_generate(spec, tmp_path / "w1", workers=1, progress=False, command="a")
    run_generate(spec, tmp_path / "w2", workers=2, progress=False, command="b")
    rows = {}
    for d in ("w1", "w2"):
        seq, scale = [], []
        for shard in sorted((tmp_path / d).glob("shard-*.h5")):
            with h5py.File(shard, "r") as f:
                assert f.attrs["schema_version"] == "1.3"
                seq += list(f["sequence_id"][:])
                scale += list(f["cond_signal_scale"][:])
                assert {"cond_ambient_scale", "cond_noise_floor_m", "cond_bias_m", "cond_motion_m"} <= set(f)
        rows[d] = (seq, scale)
    assert rows["w1"] == rows["w2"]
    seq, scale = rows["w1"]
    assert seq == [0, 0, 0, 1, 1, 1, 2]
    assert scale[0] == scale[1] == scale[2] != scale[3] and scale[3] == scale[4] == scale[5]
    prof = dtofsim.load_profile(str(path))
    assert scale[6] == pytest.approx(draw_conditions(prof, 0, 6).signal_scale)
