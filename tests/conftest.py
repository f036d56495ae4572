"""Shared fixtures: synthetic frames and the real data folder beside the checkout."""

from __future__ import annotations

from pathlib import Path

import pytest
from sharedkit import SHARED_DATA, skip_reason

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def shared_data() -> Path:
    """../shared/data beside the checkout; tests using it skip in a user's clone without it."""
    if not SHARED_DATA.is_dir():
        pytest.skip(skip_reason(SHARED_DATA))
    return SHARED_DATA




@pytest.fixture(scope="module")
def one_torch_thread():
    """One torch thread: the suite runs beside other jobs on 2 cores, where 2 threads contend."""
    torch = pytest.importorskip("torch")
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
