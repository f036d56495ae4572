"""The real data beside the checkout (`../shared/data`) and the one way tests skip without it."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def skip_reason(path: Path) -> str:
    """One wording for every test that needs real data a user's clone does not have."""
    try:
        shown = f"../shared/data/{path.relative_to(SHARED_DATA)}" if path != SHARED_DATA else "../shared/data"
    except ValueError:
        shown = str(path)
    return f"needs {shown} (real data beside the project's checkout; absent in a user's clone)"


def needs_shared(*parts: str) -> pytest.MarkDecorator:
    """Mark a test that reads ../shared/data/PARTS: skipped with `skip_reason` where it is absent."""
    path = SHARED_DATA.joinpath(*parts)
    return pytest.mark.skipif(not path.exists(), reason=skip_reason(path))
