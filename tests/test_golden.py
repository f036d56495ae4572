"""The simulator's outputs are bit-identical to arrays saved before the library was regrouped.

`tests/golden_sim.py` made `tests/data/golden_sim.npz` from the flat layout; a change that is
meant to alter outputs regenerates it in a commit of its own that says why.
"""

from __future__ import annotations

import numpy as np
import pytest

from golden_sim import GOLDEN, simulate_cases


@pytest.fixture(scope="module")
def now() -> dict[str, np.ndarray]:
    return simulate_cases()


def test_same_arrays_as_before(now: dict[str, np.ndarray]) -> None:
    with np.load(GOLDEN) as saved:
        assert sorted(saved.files) == sorted(now)
        for key in saved.files:
            a, b = saved[key], now[key]
            assert a.dtype == b.dtype and a.shape == b.shape, key
            assert a.tobytes() == b.tobytes(), f"{key} differs from the saved reference"
