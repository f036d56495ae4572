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


def test_old_import_paths_still_work() -> None:
    import dtofsim

    with pytest.warns(DeprecationWarning, match="dtofsim.shards.reader"):
        from dtofsim.shard_reader import open_shard
    from dtofsim.shards.reader import open_shard as new_open_shard

    assert open_shard is new_open_shard
    from dtofsim.detect import detect_anomalies
    from dtofsim.detect.method import detect_anomalies as direct

    assert detect_anomalies is direct
    with pytest.raises(ModuleNotFoundError, match="dtofsim.sim.simulate"):
        import dtofsim.simulate
    assert callable(dtofsim.simulate)
