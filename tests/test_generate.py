"""`dtofsim generate`: worker/engine-independent content, resume after SIGKILL, refusals, the
CLI as a user meets it, progress without a TTY, and the frame sources."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner
from runkit import kill_when_listed
from sharedkit import needs_shared as needs_shared_data

from dtofsim.cli.main import main
from dtofsim.generate.job import GenerateSpec, ResumeError, run_generate
from dtofsim.progress import Progress
from dtofsim.seeds import source_seed
from dtofsim.shards.integrity import verify
from dtofsim.shards.manifest import Manifest
from dtofsim.shards.reader import open_shard
from dtofsim.sources import open_source, resize_frame
from dtofsim.sources.synthetic import synthetic_frame

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
SPEC = dict(sensor="vl53l5cx", source="synthetic", seed=11, resolution=(48, 36))


def contents(directory: Path) -> dict[str, str]:
    man = Manifest.load(directory)
    return {name: rec.content_sha256 for name, rec in man.shards.items()}


def assert_same_arrays(a: Path, b: Path) -> None:
    names = sorted(p.name for p in a.glob("shard-*.h5"))
    assert names == sorted(p.name for p in b.glob("shard-*.h5")) and names
    for name in names:
        with open_shard(a / name) as fa, open_shard(b / name) as fb:
            assert sorted(fa) == sorted(fb)
            for key in fa:
                x, y = fa[key][()], fb[key][()]
                if x.dtype.kind == "f":
                    np.testing.assert_array_equal(x, y, err_msg=f"{name}:{key}")  # NaNs in equal places
                else:
                    assert (x == y).all(), f"{name}:{key}"
            for key in fa.attrs:
                if key != "command":
                    assert fa.attrs[key] == fb.attrs[key], key


def test_workers_do_not_change_content(tmp_path):
    spec = GenerateSpec(frames=7, shard_size=2, **SPEC)
    run_generate(spec, tmp_path / "w1", workers=1, progress=False, command="w1")
    run_generate(spec, tmp_path / "w2", workers=2, progress=False, command="w2")
    assert contents(tmp_path / "w1") == contents(tmp_path / "w2")
    assert_same_arrays(tmp_path / "w1", tmp_path / "w2")
    with h5py.File(tmp_path / "w2" / "shard-00003.h5", "r") as f:
        assert list(f["frame_index"][:]) == [6] and f.attrs["command"] == "w2"
    # same command again: byte-identical files
    run_generate(spec, tmp_path / "w1b", workers=1, progress=False, command="w1")
    for name, rec in Manifest.load(tmp_path / "w1").shards.items():
        assert Manifest.load(tmp_path / "w1b").shards[name].sha256 == rec.sha256


def test_seed_changes_content(tmp_path):
    run_generate(GenerateSpec(frames=2, shard_size=2, **SPEC), tmp_path / "a", progress=False, command="")
    other = {**SPEC, "seed": 12}
    run_generate(GenerateSpec(frames=2, shard_size=2, **other), tmp_path / "b", progress=False, command="")
    assert contents(tmp_path / "a") != contents(tmp_path / "b")


@pytest.mark.slow
def test_ray_engine_matches_local(tmp_path):
    pytest.importorskip("ray")
    spec = GenerateSpec(frames=5, shard_size=2, **SPEC)
    run_generate(spec, tmp_path / "local", workers=1, progress=False, command="local")
    run_generate(spec, tmp_path / "ray", workers=2, engine="ray", progress=False, command="ray")
    assert contents(tmp_path / "local") == contents(tmp_path / "ray")
    assert_same_arrays(tmp_path / "local", tmp_path / "ray")
    assert verify(tmp_path / "ray").ok


def _cli(out: Path, frames: int, *extra: str) -> list[str]:
    return [sys.executable, "-m", "dtofsim.cli.main", "generate", "--sensor", "vl53l5cx", "--source", "synthetic",
            "--frames", str(frames), "--seed", "5", "--out", str(out), "--resolution", "32x24", "--shard-size", "2",
            "-q", *extra]


def test_sigkill_then_resume_equals_uninterrupted_run(tmp_path):
    frames = 60
    out = tmp_path / "killed"
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    proc = subprocess.Popen(_cli(out, frames), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    def listed() -> int:
        try:
            return len(json.loads((out / "manifest.json").read_text())["shards"])
        except (OSError, ValueError, KeyError):
            return 0

    kill_when_listed(proc, listed, at_least=3, timeout_s=120, poll_s=0.01)
    man = Manifest.load(out)
    assert 3 <= len(man.shards) < man.num_shards
    report = verify(out)
    assert not report.ok and {p.kind for p in report.problems} == {"unfinished"}
    for name in man.shards:  # what the manifest lists is complete and checks out
        assert (out / name).is_file()

    # without --resume the directory is refused; with it the job finishes
    assert subprocess.run(_cli(out, frames), env=env, capture_output=True).returncode != 0
    done = subprocess.run(_cli(out, frames, "--resume"), env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert not list(out.glob(".*.tmp"))
    assert verify(out).ok

    ref = tmp_path / "ref"
    spec = GenerateSpec(sensor="vl53l5cx", source="synthetic", frames=frames, seed=5, resolution=(32, 24), shard_size=2)
    run_generate(spec, ref, progress=False, command="ref")
    assert contents(out) == contents(ref)
    assert len(Manifest.load(out).commands) == 2  # the killed run and the resumed one (a refused run writes nothing)
    assert Manifest.load(out).commands[-1].endswith("--resume")


def test_resume_redoes_damaged_unlisted_and_temp_files(tmp_path):
    spec = GenerateSpec(frames=8, shard_size=2, **SPEC)
    out = tmp_path / "d"
    run_generate(spec, out, progress=False, command="first")
    want = contents(out)
    man = Manifest.load(out)
    before = {n: (out / n).stat().st_mtime_ns for n in man.shards}
    raw = bytearray((out / "shard-00001.h5").read_bytes())
    raw[len(raw) // 3] ^= 0x01
    (out / "shard-00001.h5").write_bytes(bytes(raw))  # corrupt
    (out / "shard-00002.h5").unlink()  # missing
    del man.shards["shard-00003.h5"]  # renamed but never listed (killed before the manifest write)
    man.save(out)
    (out / ".shard-00003.h5.tmp").write_bytes(b"half a shard")
    run_generate(spec, out, resume=True, progress=False, command="resume")
    assert contents(out) == want
    assert not (out / ".shard-00003.h5.tmp").exists()
    assert (out / "shard-00000.h5").stat().st_mtime_ns == before["shard-00000.h5"]  # kept, not rewritten
    assert verify(out).ok


def test_refusals_name_the_problem(tmp_path):
    spec = GenerateSpec(frames=2, shard_size=2, **SPEC)
    run_generate(spec, tmp_path / "d", progress=False, command="")
    with pytest.raises(ResumeError, match="resume=True"):
        run_generate(spec, tmp_path / "d", progress=False, command="")
    other = GenerateSpec(frames=2, shard_size=2, **{**SPEC, "seed": 99})
    with pytest.raises(ResumeError, match="seed: 11 there, 99 now"):
        run_generate(other, tmp_path / "d", resume=True, progress=False, command="")
    (tmp_path / "e").mkdir()
    (tmp_path / "e" / "shard-00000.h5").write_bytes(b"x")
    with pytest.raises(ResumeError, match="no manifest.json"):
        run_generate(spec, tmp_path / "e", progress=False, command="")
    with pytest.raises(ValueError, match="^frames: expected a positive integer"):
        GenerateSpec(frames=0, **SPEC)
    with pytest.raises(ValueError, match="^seed: expected an integer"):
        GenerateSpec(frames=1, **{**SPEC, "seed": -1})
    with pytest.raises(ValueError, match="compression"):
        GenerateSpec(frames=1, compression="zip", **SPEC)


def test_cli_generate_and_option_errors(tmp_path):
    runner = CliRunner()
    out = tmp_path / "c"
    args = ["generate", "--sensor", "vl53l5cx", "--source", "synthetic", "--frames", "3", "--seed", "0",
            "--out", str(out), "--resolution", "32x24", "--shard-size", "2", "--components", "od,ra", "-q"]
    result = runner.invoke(main, args)
    assert result.exit_code == 0, result.output
    assert json.loads(result.output.strip().splitlines()[-1])["frames"] == 3
    with h5py.File(out / "shard-00000.h5", "r") as f:
        assert f.attrs["components"] == "od,ra"
        assert "--components od,ra" in f.attrs["command"]
    bad = runner.invoke(main, [*args[:-1], "--preset", "ideal"])
    assert bad.exit_code != 0 and "exclusive" in bad.output
    bad = runner.invoke(main, ["generate", "--sensor", "vl53l5cx", "--source", "synthetic", "--frames", "1",
                               "--seed", "0", "--out", str(tmp_path / "x"), "--resolution", "32by24"])
    assert bad.exit_code != 0 and "WxH" in bad.output
    bad = runner.invoke(main, ["generate", "--sensor", "no-such-sensor", "--source", "synthetic", "--frames", "1",
                               "--seed", "0", "--out", str(tmp_path / "y")])
    assert bad.exit_code != 0 and "no-such-sensor" in bad.output


@pytest.mark.parametrize("command", [["generate"], ["shards", "verify"], ["shards", "info"], ["preview"]])
def test_every_option_has_help(command):
    from dtofsim.cli.main import COMMANDS  # noqa: F401  (the lazy group resolves the command)

    cmd = main
    ctx = None
    for name in command:
        cmd = cmd.get_command(ctx, name)
    for param in cmd.params:
        if param.param_type_name == "option":
            assert param.help, f"{' '.join(command)} {param.opts} has no help"
    result = CliRunner().invoke(main, [*command, "--help"])
    assert result.exit_code == 0
    for param in cmd.params:
        if param.param_type_name == "option":
            assert param.opts[0] in result.output


def test_progress_without_tty_prints_plain_lines():
    stream = io.StringIO()
    bar = Progress(10, enabled=True, interval_s=0.0, stream=stream)
    for _ in range(10):
        bar.update(1)
    bar.close()
    lines = stream.getvalue().splitlines()
    assert "\r" not in stream.getvalue() and len(lines) == 10
    assert "10/10" in lines[-1] and "frame/s" in lines[-1]


def test_synthetic_source_is_deterministic_per_index():
    src = open_source("synthetic", root_seed=3, resolution=(40, 30))
    a, seed_a = src.frame(5)
    b, seed_b = open_source("synthetic", root_seed=3, resolution=(40, 30)).frame(5)
    c, _ = src.frame(6)
    assert seed_a == seed_b == source_seed(3, 5) != source_seed(3, 6)
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    assert not np.array_equal(a.depth, c.depth)
    assert a.shape == (30, 40) and (a.depth > 0).all() and a.scene["surfaces"]
    assert source_seed(0, 0) != source_seed(1, 0)  # seed 0 is a seed


def test_synthetic_depth_is_planar():
    """A fronto-parallel back wall at z = D has the same planar depth at every pixel it covers."""
    f = synthetic_frame(1, 64, 48)
    back = [s for s in f.scene["surfaces"] if s["kind"] == "wall" and s["axis"] == "z"][0]
    on_back = np.isclose(f.depth, back["at_m"], atol=1e-4)
    assert on_back.any()
    assert np.allclose(f.normals[on_back], [0, 0, -1])


def test_resize_frame_keeps_the_pinhole_consistent():
    f = synthetic_frame(2, 64, 48)
    g = resize_frame(f, (32, 24))
    assert g.shape == (24, 32)
    assert g.intrinsics[0, 0] == pytest.approx(f.intrinsics[0, 0] / 2)
    # the principal point maps to the same normalised image position
    assert (g.intrinsics[0, 2] + 0.5) / 32 == pytest.approx((f.intrinsics[0, 2] + 0.5) / 64)
    assert set(np.unique(g.material)) <= set(np.unique(f.material))


def test_source_errors():
    with pytest.raises(FileNotFoundError, match="nowhere.xml"):
        open_source("scene:/nowhere.xml", root_seed=0)
    with pytest.raises(ValueError, match="source: empty"):
        open_source("", root_seed=0)


@pytest.mark.shared_data
@needs_shared_data("rgbd", "open3d-testdata")
def test_dataset_source_generates_and_refuses_too_many_frames(tmp_path):
    spec = GenerateSpec(sensor="vl53l5cx", source="redwood-sample", frames=3, seed=0, shard_size=2,
                        resolution=(160, 120), keep_histogram=False)
    run_generate(spec, tmp_path / "r", progress=False, command="")
    with h5py.File(tmp_path / "r" / "shard-00000.h5", "r") as f:
        assert f["rgb"].shape == (2, 120, 160, 3) and "zone_hist" not in f
        assert "redwood" in f["source"].asstr()[0]
    with pytest.raises(ValueError, match="has only 5 frames"):
        run_generate(GenerateSpec(sensor="vl53l5cx", source="redwood-sample", frames=6, seed=0), tmp_path / "s",
                     progress=False, command="")


def _has_procedural() -> bool:
    try:
        from dtofsim import renderers

        return hasattr(renderers, "procedural_frame")
    except Exception:
        return False


def _datasets(directory: Path) -> dict[str, bytes]:
    """Every dataset of every shard as raw bytes (strings joined), keyed shard:dataset."""
    out = {}
    for name in sorted(Manifest.load(directory).shards):
        with h5py.File(directory / name, "r") as f:
            for key, ds in f.items():
                value = ds[()]
                out[f"{name}:{key}"] = b"\0".join(v for v in value) if value.dtype.kind == "O" else value.tobytes()
    return out


@pytest.mark.slow
@pytest.mark.skipif(not _has_procedural(), reason="dtofsim.renderers.procedural_frame not available")
def test_procedural_source_same_bytes_twice_and_with_two_workers(tmp_path):
    """Issue 14 item 7: the same command twice (in-process, two Dr.Jit threads) and 1 vs 2 workers
    write identical bytes in every dataset, path-traced RGB included."""
    import drjit as dr

    spec = GenerateSpec(sensor="vl53l5cx", source="procedural", frames=2, seed=0, shard_size=1,
                        resolution=(128, 96), spp=4)
    run_generate(spec, tmp_path / "p", workers=2, progress=False, command="c")
    assert verify(tmp_path / "p").ok
    before = dr.thread_count()
    dr.set_thread_count(2)  # the main process renders with several threads, as on a 2-core machine
    try:
        for name in ("p1", "p1b"):
            run_generate(spec, tmp_path / name, workers=1, progress=False, command="c")
    finally:
        dr.set_thread_count(before)
    p, p1, p1b = (_datasets(tmp_path / n) for n in ("p", "p1", "p1b"))
    assert p.keys() == p1.keys() == p1b.keys() and "shard-00000.h5:rgb" in p
    for key in p:
        assert p1[key] == p1b[key], f"{key} differs between two runs of the same command"
        assert p1[key] == p[key], f"{key} differs between 1 and 2 workers"
    for name in ("shard-00000.h5", "shard-00001.h5"):  # whole files (same command line)
        assert (tmp_path / "p" / name).read_bytes() == (tmp_path / "p1" / name).read_bytes() \
            == (tmp_path / "p1b" / name).read_bytes()
    with h5py.File(tmp_path / "p" / "shard-00001.h5", "r") as f:
        assert f["rgb"].shape == (1, 96, 128, 3) and int(f["frame_seed"][0]) == source_seed(0, 1)
