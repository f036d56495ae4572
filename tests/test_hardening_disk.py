"""Issue 19 §2: every writer handles a full disk as `generate` does (issue 14): one line
"no space left on DEVICE while writing FILE (...)", exit 1, no traceback, nothing half-written,
no temp file and no lock left behind. On a real, full tmpfs where this user may mount one (root
on Linux: `test_generate_guards._mount_tmpfs`), and with ENOSPC injected everywhere else."""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from dtofsim import atomic
from dtofsim.atomic import WriteError, append_line, atomic_output, atomic_write_text
from dtofsim.cli.main import main
from dtofsim.diskspace import DiskFullError
from dtofsim.model import build
from dtofsim.model.checkpoint import save_checkpoint
from dtofsim.shards.lock import LOCK_NAME, directory_lock

FULL = "no space left on "


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("in")
    r = CliRunner().invoke(main, ["generate", "--sensor", "vl53l5cx", "--source", "synthetic", "--frames", "2",
                                  "--seed", "0", "--resolution", "64x48", "--out", str(d / "shards"), "-q"])
    assert r.exit_code == 0, r.output
    m = build("tiny")
    save_checkpoint(d / "c.pt", {"model_config": m.cfg.to_dict(), "model": m.state_dict()})
    (d / "cap.csv").write_text("frame,zone,range_m,valid,reference_m\n" + "".join(
        f"{f},{z},{0.3 + f / 20:.3f},1,{0.3 + f / 20:.3f}\n" for f in range(60) for z in range(64)))
    return {"shards": d / "shards", "ckpt": d / "c.pt", "capture": d / "cap.csv"}


def _fill(folder: Path) -> None:
    """Write zeros until the file system holding `folder` is full."""
    fd = os.open(folder / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        while True:
            os.write(fd, b"\0" * 65536)
    except OSError as err:
        assert err.errno == errno.ENOSPC
    try:
        while True:
            os.write(fd, b"\0")
    except OSError:
        pass
    finally:
        os.close(fd)


WRITERS = {
    "shards-convert": lambda i, o: ["shards", "convert", str(i["shards"]), "--compression", "gzip", "--out", f"{o}/c"],
    "export": lambda i, o: ["export", str(i["shards"]), "--format", "zju-l5", "--out", f"{o}/z", "-q"],
    "preview": lambda i, o: ["preview", str(i["shards"]), "--out", f"{o}/p.png"],
    "simulate-out": lambda i, o: ["simulate", "--sensor", "vl53l5cx", "--resolution", "64x48", "--out", f"{o}/s.npz"],
    "simulate-preview": lambda i, o: ["simulate", "--sensor", "vl53l5cx", "--resolution", "64x48", "--preview",
                                      f"{o}/s.png"],
    "train-out": lambda i, o: ["train", "--shards", str(i["shards"]), "--prior", "synthetic", "--steps", "1", "--out",
                               f"{o}/run"],
    "eval-json": lambda i, o: ["eval", "--checkpoint", str(i["ckpt"]), "--shards", str(i["shards"]), "--prior",
                               "synthetic", "--no-baselines", "--json", f"{o}/e.json"],
    "sensors-fit-out": lambda i, o: ["sensors", "fit", str(i["capture"]), "--base", "vl53l5cx", "--out",
                                     f"{o}/fit.toml"],
    "render": lambda i, o: ["render", "--seed", "0", "--width", "32", "--height", "24", "--spp", "1", "--out",
                            f"{o}/r"],
    "detect": lambda i, o: ["detect", f"{o}/sh", "--prior", "synthetic"],
    "predict": lambda i, o: ["predict", "--checkpoint", str(i["ckpt"]), "--zones", str(i["shards"]), "--mde-inv",
                             f"{o}/../mde.npy", "--out", f"{o}/d.npy"],
}


@pytest.mark.slow
@pytest.mark.parametrize("writer", sorted(WRITERS))
def test_full_disk_writers_stop_cleanly(writer, inputs, tmp_path):
    from test_generate_guards import _mount_tmpfs

    if writer == "render":
        pytest.importorskip("mitsuba")
    mnt = tmp_path / "mnt"
    if not _mount_tmpfs(mnt, "4m"):
        pytest.skip("cannot mount a tmpfs here (needs root on Linux); test_injected_* cover the logic")
    try:
        if writer == "detect":
            shutil.copytree(inputs["shards"], mnt / "sh")
        np.save(tmp_path / "mde.npy", np.ones((48, 64), np.float32))
        _fill(mnt)
        before = {p: p.stat().st_size for p in mnt.rglob("*") if p.is_file()}
        r = CliRunner().invoke(main, WRITERS[writer](inputs, mnt))
        assert r.exit_code == 1, r.output
        assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
        line = r.output.strip().splitlines()[-1]
        assert line.startswith("Error: ") and FULL in line and f"{mnt}" in line and "MB free" in line, r.output
        after = {p: p.stat().st_size for p in mnt.rglob("*") if p.is_file()}
        assert after == before, f"files changed or appeared on the full disk: {sorted(set(after) ^ set(before))}"
        assert not list(mnt.rglob(LOCK_NAME)) and not [p for p in mnt.rglob("*") if p.name.endswith(".tmp")]
    finally:
        subprocess.run(["umount", "-l", str(mnt)])


# --- injected ENOSPC: the same rules without a mount --------------------------------------------


def _enospc(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


def test_injected_enospc_in_atomic_output_names_the_target_and_leaves_nothing(tmp_path):
    target = tmp_path / "out.bin"
    with pytest.raises(DiskFullError) as err, atomic_output(target, size=1234) as tmp:
        tmp.write_bytes(b"partial")
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp))
    assert str(target) in str(err.value) and "0.00 MB needed" in str(err.value), str(err.value)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(DiskFullError), atomic_output(tmp_path / "h.h5") as tmp:  # h5py says it in the text only
        raise RuntimeError("Can't write data (file write failed: ... errno = 28, error message = 'No space left')")
    assert list(tmp_path.iterdir()) == []


def test_injected_refusals_name_the_target_not_the_temp_file(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(WriteError, match=rf"cannot write {blocker / 'out.json'} \("):
        atomic_write_text(blocker / "out.json", "{}")
    monkeypatch.setattr(atomic.tempfile, "mkstemp", lambda **kw: _raise(errno.EROFS, "Read-only file system",
                                                                          str(tmp_path / ".x.tmp")))
    with pytest.raises(WriteError, match=rf"cannot write {tmp_path / 'a.txt'} \(Read-only file system\)"):
        atomic_write_text(tmp_path / "a.txt", "text")


def _raise(code: int, text: str, filename: str):
    raise OSError(code, text, filename)


def test_injected_enospc_in_a_log_append_keeps_whole_lines(tmp_path, monkeypatch):
    log = tmp_path / "metrics.jsonl"
    append_line(log, '{"step": 1}')
    real = os.write
    calls = []

    def half(fd, data):
        calls.append(1)
        real(fd, bytes(data)[:5])
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(atomic.os, "write", half)
    with pytest.raises(DiskFullError, match="metrics.jsonl"):
        append_line(log, '{"step": 2, "loss": 0.5}')
    monkeypatch.setattr(atomic.os, "write", real)
    assert calls and log.read_text() == '{"step": 1}\n'


def test_injected_enospc_while_taking_a_lock_leaves_no_lock(tmp_path, monkeypatch):
    import dtofsim.shards.lock as lock

    monkeypatch.setattr(lock.os, "write", _enospc)
    with pytest.raises(DiskFullError, match=LOCK_NAME.replace(".", r"\.")), directory_lock(tmp_path, "c"):
        pass
    assert not (tmp_path / LOCK_NAME).exists()
