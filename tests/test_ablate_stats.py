"""The ablation's intervals mean what they say: coverage checked by simulation (dtofsim.ablation.stats)."""

from __future__ import annotations

import numpy as np
import pytest

from dtofsim.ablation.stats import crossed_interval, crossed_intervals, holm

TRUE = 0.03
CASES = {  # (seed sd, frame sd, residual sd, skewed frame effects)
    "seed-dominated": (0.03, 0.003, 0.003, False),
    "frame-dominated": (0.003, 0.03, 0.015, False),
    "equal seed and frame": (0.015, 0.015, 0.015, False),
    "skewed frames": (0.01, 0.03, 0.01, True),
    "residual only": (0.0, 0.0, 0.03, False),
}


def simulate(rng: np.random.Generator, reps: int, seeds: int, frames: int, case: tuple) -> np.ndarray:
    sd_s, sd_f, sd_e, skew = case
    a = rng.normal(0.0, sd_s, (reps, seeds, 1))
    b = rng.exponential(sd_f, (reps, 1, frames)) - sd_f if skew else rng.normal(0.0, sd_f, (reps, 1, frames))
    return TRUE + a + b + rng.normal(0.0, sd_e, (reps, seeds, frames))


@pytest.mark.parametrize("seeds", [4, 6])
@pytest.mark.parametrize("case", list(CASES))
def test_coverage_is_nominal_by_simulation(seeds: int, case: str) -> None:
    rng = np.random.default_rng(np.random.SeedSequence([20, seeds, list(CASES).index(case)]))
    d = simulate(rng, 3000, seeds, 48, CASES[case])
    out = crossed_intervals(d)
    cover = np.mean((out["lo"] <= TRUE) & (out["hi"] >= TRUE))
    assert 0.925 <= cover <= 0.995, f"{case}, {seeds} seeds: coverage {cover:.3f}"
    # pooling all S·F values as if independent (what ignores the seed) undercovers when seeds differ
    if case == "seed-dominated":
        flat = d.reshape(len(d), -1)
        half = 1.96 * flat.std(1, ddof=1) / np.sqrt(flat.shape[1])
        naive = np.mean(np.abs(flat.mean(1) - TRUE) <= half)
        assert naive < 0.6


def test_interval_of_one_array_and_edge_cases() -> None:
    rng = np.random.default_rng(1)
    d = simulate(rng, 1, 4, 20, CASES["equal seed and frame"])[0]
    one = crossed_interval(d)
    many = crossed_intervals(d[None])
    assert one.mean == pytest.approx(d.mean()) and one.lo == pytest.approx(float(many["lo"][0]))
    assert one.lo < one.mean < one.hi and 0 < one.p <= 1 and one.seeds == 4 and one.frames == 20
    const = np.full((3, 10), 0.02)  # every seed and frame the same difference: no doubt about it
    c = crossed_interval(const)
    assert c.lo == pytest.approx(0.02, abs=1e-12) and c.hi == pytest.approx(0.02, abs=1e-12) and c.p < 1e-12
    assert crossed_interval(np.zeros((3, 10))).p == 1.0
    single = crossed_interval(d[:1])  # one seed: seed variance unknown, no interval
    assert single.lo is None and single.p is None and single.mean == pytest.approx(d[0].mean())
    assert crossed_interval(d[:, :1]).df == pytest.approx(3.0)  # one frame: seeds only
    with pytest.raises(ValueError, match="finite"):
        crossed_interval(np.array([[np.nan, 1.0]]))
    with pytest.raises(ValueError, match="seeds, frames"):
        crossed_interval(np.zeros(4))


def test_holm_step_down() -> None:
    adj = holm([0.01, 0.04, 0.03, None])  # k = 3: 3·0.01, then max(2·0.03, ·), then max(1·0.04, ·)
    assert adj[:3] == pytest.approx([0.03, 0.06, 0.06]) and adj[3] is None
    assert holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])
    assert holm([]) == []
