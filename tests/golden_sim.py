"""Reference simulator outputs saved before the issue-10 regrouping, and the script that makes them.

`python tests/golden_sim.py` rewrites `tests/data/golden_sim.npz`; do that only when a change is
*meant* to alter the simulator's output, and say so in the commit. `test_golden.py` compares.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

GOLDEN = Path(__file__).with_name("data") / "golden_sim.npz"
CASES = [  # (sensor, preset, seed): every preset, every shipped sensor, seed 0 included
    ("vl53l5cx", "ideal", 0), ("vl53l5cx", "physical", 0), ("vl53l5cx", "depthor++", 0),
    ("vl53l5cx", "deltar", 3), ("vl53l5cx", "deltar-train", 3), ("phone-40x30", "depthor++", 5),
    ("phone-40x30", "mipi", 1), ("l515-30x40", "depthor++", 2), ("l515-30x40", "dvsr", 2),
    ("tmf8829-16x16", "depthor++", 4), ("tmf8829-16x16", "depthor", 4),
]
FIELDS = ("depth", "range", "valid", "label", "uv", "sigma", "signal", "ambient", "targets", "histogram")


def simulate_cases() -> dict[str, np.ndarray]:
    import dtofsim
    from dtofsim.sources.synthetic import synthetic_frame

    out: dict[str, np.ndarray] = {}
    for sensor, preset, seed in CASES:
        frame = synthetic_frame(seed=11 + seed, width=160, height=120)
        m = dtofsim.simulate(frame, dtofsim.load_profile(sensor), seed=seed, preset=preset)
        for name in FIELDS:
            value = getattr(m, name)
            if value is not None:
                out[f"{sensor}/{preset}/{seed}/{name}"] = np.asarray(value)
    return out


if __name__ == "__main__":
    arrays = simulate_cases()
    GOLDEN.parent.mkdir(exist_ok=True)
    np.savez_compressed(GOLDEN, **arrays)
    print(f"wrote {len(arrays)} arrays to {GOLDEN} ({GOLDEN.stat().st_size} bytes)", file=sys.stderr)
