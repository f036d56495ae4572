"""Atomic writes: a failed writer leaves the old file and no temporary behind."""

from __future__ import annotations

from pathlib import Path

import pytest

from dtofsim.atomic import atomic_output, atomic_write_text


def test_replace_on_success_and_keep_old_on_failure(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "run.json"
    atomic_write_text(target, "old")
    assert target.read_text() == "old"
    with pytest.raises(RuntimeError), atomic_output(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed mid-write")
    assert target.read_text() == "old"
    assert sorted(p.name for p in target.parent.iterdir()) == ["run.json"]
    with atomic_output(target, suffix=".png") as tmp:
        assert tmp.suffix == ".png" and tmp.parent == target.parent and tmp.name.startswith(".")
        tmp.write_text("new")
    assert target.read_text() == "new"


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_mode_follows_the_umask(tmp_path: Path, umask: int) -> None:
    """Issue 14 item 8: mkstemp's 0600 must not leak into manifests, previews, checkpoints."""
    import os

    from dtofsim.atomic import current_umask

    old = os.umask(umask)
    try:
        assert current_umask() == umask
        atomic_write_text(tmp_path / "manifest.json", "{}")
        with atomic_output(tmp_path / "preview.png") as tmp:
            tmp.write_bytes(b"png")
    finally:
        os.umask(old)
    for name in ("manifest.json", "preview.png"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o666 & ~umask, name
