"""`dtofsim generate` at the door and under stress (issue 14): one process per output folder
(lock, stale-lock takeover, unique temp names), a full disk (injected ENOSPC; a real small tmpfs
where this user may mount one), and bounds and types checked before anything is written."""

from __future__ import annotations

import errno
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from dtofsim import diskspace
from dtofsim.cli.main import main
from dtofsim.diskspace import DiskFullError
from dtofsim.generate import resources
from dtofsim.generate.job import GenerateSpec, OutputError, run_generate
from dtofsim.generate.resources import ResourceError
from dtofsim.profile import ProfileError, load_profile
from dtofsim.shards import writer
from dtofsim.shards.integrity import verify
from dtofsim.shards.lock import LOCK_NAME, DirectoryLocked, directory_lock
from dtofsim.shards.manifest import Manifest

SPEC = dict(sensor="vl53l5cx", source="synthetic", seed=5, resolution=(32, 24), components=())
FULL_MSG = re.compile(r"no space left on .+ while writing .+shard-0000\d\.h5 \(\d+\.\d\d? MB needed, \d+\.\d\d? MB free\)")
REPO = Path(__file__).resolve().parents[1]


def contents(d: Path) -> dict[str, str]:
    return {n: r.content_sha256 for n, r in Manifest.load(d).shards.items()}


def leftovers(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir() if p.name.endswith(".tmp"))


# --- one process owns an output folder ------------------------------------------------------------


def test_live_lock_refuses_and_a_dead_owners_lock_is_taken_over(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom dtofsim.shards.lock import directory_lock\n"
         f"with directory_lock({str(out)!r}, 'holder'):\n    print('locked', flush=True)\n    time.sleep(60)"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
        spec = GenerateSpec(frames=2, shard_size=1, **SPEC)
        with pytest.raises(DirectoryLocked, match=rf"another process is writing this directory: pid {holder.pid} on"):
            run_generate(spec, out, progress=False, command="second")
        assert not (out / "manifest.json").exists()  # refused before writing anything
    finally:
        holder.kill()
        holder.wait()
    info = json.loads((out / LOCK_NAME).read_text())  # a killed owner leaves its lock file behind
    assert info["pid"] == holder.pid
    capsys.readouterr()
    man = run_generate(GenerateSpec(frames=2, shard_size=1, **SPEC), out, progress=False, command="after")
    err = capsys.readouterr().err
    assert "taking over the stale lock" in err and f"pid {holder.pid}" in err, err
    assert man.complete and verify(out).ok and not (out / LOCK_NAME).exists()


def test_stale_takeover_message_names_the_dead_owner(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (out / LOCK_NAME).write_text(json.dumps({"pid": dead.pid, "host": "here", "command": "old run"}))
    with directory_lock(out, "new"):
        mine = json.loads((out / LOCK_NAME).read_text())
        assert mine["pid"] == os.getpid() and mine["command"] == "new"
        with directory_lock(out, "nested"):  # re-entrant in one process (detect → update_shard)
            pass
        assert (out / LOCK_NAME).exists()
    err = capsys.readouterr().err
    assert f"taking over the stale lock {out / LOCK_NAME} of pid {dead.pid}" in err
    assert not (out / LOCK_NAME).exists()


def test_temp_names_are_unique_per_process_and_call(tmp_path):
    a, b = writer.unique_temp(tmp_path / "shard-00000.h5"), writer.unique_temp(tmp_path / "shard-00000.h5")
    assert a != b and f".{os.getpid()}-" in a.name and a.name.startswith(".shard-00000.h5.") and a.suffix == ".tmp"


def test_concurrent_runs_on_one_folder_end_complete_and_verified(tmp_path):
    """Two `generate` processes on the same --out at once: one writes, the other is refused
    (lock) or, if it starts after the first finished, told the job exists; the result verifies."""
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "dtofsim.cli.main", "generate", "--sensor", "vl53l5cx", "--source", "synthetic",
           "--frames", "24", "--seed", "5", "--resolution", "48x36", "--shard-size", "2", "--components", "none",
           "--out", str(out), "-q"]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = [(p.wait(timeout=300), p.stderr.read() if p.stderr else "") for p in procs]
    codes = sorted(rc for rc, _ in results)
    assert codes == [0, 1], results
    loser = next(err for rc, err in results if rc == 1)
    assert "another process is writing this directory" in loser or "already holds a dtofsim job" in loser, loser
    assert "Traceback" not in loser
    report = verify(out)
    assert report.ok and Manifest.load(out).complete and not leftovers(out), report.problems


# --- a full disk ----------------------------------------------------------------------------------


def test_injected_enospc_gives_the_message_leaves_nothing_finished_and_resume_completes(tmp_path, monkeypatch):
    spec = GenerateSpec(frames=6, shard_size=2, **SPEC)
    real = writer._write_all
    calls = []

    def full_disk(fd: int, data: bytes) -> None:
        calls.append(len(data))
        if len(calls) == 2:  # the second shard: half of it fits, then the disk is full
            os.write(fd, data[: len(data) // 2])
            raise OSError(errno.ENOSPC, "No space left on device")
        real(fd, data)

    monkeypatch.setattr(writer, "_write_all", full_disk)
    out = tmp_path / "o"
    with pytest.raises(DiskFullError) as err:
        run_generate(spec, out, progress=False, command="c")
    assert FULL_MSG.fullmatch(str(err.value)) and "shard-00001.h5" in str(err.value), str(err.value)
    man = Manifest.load(out)
    assert sorted(man.shards) == ["shard-00000.h5"] and not man.complete
    assert not leftovers(out) and not (out / "shard-00001.h5").exists() and not (out / LOCK_NAME).exists()
    assert {p.kind for p in verify(out).problems} == {"unfinished"}
    monkeypatch.setattr(writer, "_write_all", real)  # space freed
    man = run_generate(spec, out, progress=False, command="c", resume=True)
    assert man.complete and verify(out).ok
    run_generate(spec, tmp_path / "ref", progress=False, command="c")
    assert contents(out) == contents(tmp_path / "ref")


def test_free_space_is_checked_before_writing(tmp_path, monkeypatch):
    monkeypatch.setattr(diskspace, "free_bytes", lambda path: 100_000)
    out = tmp_path / "o"
    result = CliRunner().invoke(main, ["generate", "--sensor", "vl53l5cx", "--source", "synthetic", "--frames", "2",
                                       "--seed", "1", "--resolution", "32x24", "--components", "none", "--out", str(out),
                                       "-q"])
    assert result.exit_code == 1, result.output
    text = result.output.strip().removeprefix("Error: ")
    assert FULL_MSG.fullmatch(text), text
    assert not list(out.glob("*.h5")) and not leftovers(out)


def test_the_job_estimate_refuses_what_cannot_fit(tmp_path, monkeypatch):
    out = tmp_path / "o"
    with pytest.raises(ResourceError, match=r"no space left on .* while writing .*needed for 100,000,000,000 frames"):
        run_generate(GenerateSpec(frames=10**11, shard_size=10**6, **SPEC), out, progress=False, command="c")
    assert not out.exists()
    with pytest.raises(ValueError, match=r"frames 100000000000 .* shards"):
        GenerateSpec(frames=10**11, **SPEC)  # more shards than a directory holds: refused at once


def _mount_tmpfs(path: Path, size: str, *options: str) -> bool:
    if os.geteuid() != 0 or sys.platform != "linux":
        return False
    path.mkdir(parents=True, exist_ok=True)
    opts = ",".join((f"size={size}", *options))
    return subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(path)], capture_output=True).returncode == 0


@pytest.mark.slow
def test_real_small_tmpfs_two_workers_then_resume(tmp_path):
    mnt = tmp_path / "mnt"
    if not _mount_tmpfs(mnt, "1m"):
        pytest.skip("cannot mount a tmpfs here (needs root on Linux); the injected-ENOSPC test covers the logic")
    try:
        out = mnt / "o"
        cmd = ["dtofsim", "generate", "--sensor", "vl53l5cx", "--source", "synthetic", "--frames", "24", "--seed", "5",
               "--resolution", "96x72", "--shard-size", "2", "--components", "none", "--workers", "2", "--out", str(out),
               "-q"]
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert res.returncode == 1, (res.returncode, res.stderr[-2000:])
        assert FULL_MSG.search(res.stderr) and "Traceback" not in res.stderr, res.stderr[-2000:]
        man = Manifest.load(out)
        assert not man.complete and not leftovers(out)
        assert subprocess.run(["mount", "-o", "remount,size=16m", str(mnt)]).returncode == 0
        res = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stderr[-2000:]
        assert verify(out).ok and Manifest.load(out).complete
    finally:
        subprocess.run(["umount", "-l", str(mnt)])


# --- bounds and types at the door -----------------------------------------------------------------


def test_memory_estimate_refuses_huge_frames_and_zone_grids(tmp_path, monkeypatch):
    out = tmp_path / "o"
    with pytest.raises(ResourceError, match=r"resolution 100000x100000 .* needs about .* of memory is available"):
        run_generate(GenerateSpec(frames=1, sensor="vl53l5cx", source="synthetic", seed=0, resolution=(100000, 100000)),
                     out, progress=False, command="c")
    assert not out.exists()
    text = (REPO / "sensors" / "vl53l5cx.toml").read_text()
    big = re.sub(r"(?m)^rows\s*=.*$", "rows = 512", re.sub(r"(?m)^cols\s*=.*$", "cols = 512", text))
    (tmp_path / "big.toml").write_text(big)
    assert load_profile(tmp_path / "big.toml").zones.rows == 512  # `sensors check` accepts it
    monkeypatch.setattr(resources, "available_memory", lambda: 2 << 30)  # a 2 GiB machine
    with pytest.raises(ResourceError, match=r"512×512 zones"):
        run_generate(GenerateSpec(frames=1, sensor=str(tmp_path / "big.toml"), source="synthetic", seed=0,
                                  resolution=(512, 512)), out, progress=False, command="c")
    assert not out.exists()
    run_generate(GenerateSpec(frames=1, **SPEC), out, progress=False, command="c")  # 8×8 zones fit in 2 GiB


def _cli(args: list[str]) -> tuple[int, str]:
    result = CliRunner().invoke(main, ["generate", *args])
    return result.exit_code, result.output + ("" if result.exception is None or isinstance(result.exception, SystemExit)
                                              else f"Traceback: {result.exception!r}")


BASE = ["--sensor", "vl53l5cx", "--source", "synthetic", "--frames", "1", "--resolution", "16x12", "-q"]


@pytest.mark.parametrize("seed", [2**63, 2**64, -1])
def test_seed_out_of_range_is_refused_before_anything_is_written(tmp_path, seed):
    result = CliRunner().invoke(main, ["generate", *BASE, "--seed", str(seed), "--out", str(tmp_path / "o")])
    assert result.exit_code != 0 and "0 ≤ seed < 2^63" in result.output, result.output
    assert not (tmp_path / "o").exists()


def test_seed_just_below_the_limit_works(tmp_path):
    man = run_generate(GenerateSpec(frames=1, **{**SPEC, "seed": 2**63 - 1}), tmp_path / "o", progress=False, command="c")
    assert man.complete and verify(tmp_path / "o").ok


def test_empty_out_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, text = _cli([*BASE, "--seed", "0", "--out", ""])
    assert rc != 0 and "--out: empty path" in text and "Traceback" not in text, text
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("content", [b"\x00\x01\x02\xff\xfe binary \x89PNG", "name = 'x'\n".encode("utf-16")])
def test_binary_or_utf16_profile_names_the_file(tmp_path, content):
    path = tmp_path / "bad.toml"
    path.write_bytes(content)
    with pytest.raises(ProfileError, match=re.escape(str(path))):
        load_profile(path)
    result = CliRunner().invoke(main, ["generate", "--sensor", str(path), "--source", "synthetic", "--frames", "1",
                                       "--seed", "0", "--out", str(tmp_path / "o")])
    assert result.exit_code != 0 and str(path) in result.output and "UnicodeDecodeError" not in result.output
    assert "UTF-16" in result.output or "UTF-8" in result.output


def test_unwritable_out_says_what_could_not_be_written(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    with pytest.raises(OutputError, match=r"out_dir .*file/o: cannot create the directory"):
        run_generate(GenerateSpec(frames=1, **SPEC), blocker / "o", progress=False, command="c")
    ro = tmp_path / "ro"
    if _mount_tmpfs(ro, "1m", "ro"):
        try:
            rc, text = _cli([*BASE, "--seed", "0", "--out", str(ro / "o")])
        finally:
            subprocess.run(["umount", "-l", str(ro)])
    elif os.geteuid() != 0:
        ro.mkdir()
        ro.chmod(0o555)
        rc, text = _cli([*BASE, "--seed", "0", "--out", str(ro / "o")])
        ro.chmod(0o755)
    else:
        pytest.skip("root without mount: a read-only directory cannot be made here")
    assert rc == 1 and f"--out {ro / 'o'}: cannot" in text and "Traceback" not in text, text

