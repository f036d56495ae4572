"""Issue 19 §2: every case the hostile-user trial listed, as a test: the 16 tracebacks, the silent
acceptances and the messages that named nothing. Each must end with exit status ≠ 0, one
`Error:` line naming the file, flag or field and the value, no traceback, and nothing written
(the full-disk writers and §3 are in test_hardening_disk.py and test_hardening_runs.py)."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from dtofsim.cli.main import main
from dtofsim.generate import resources
from dtofsim.model import build
from dtofsim.model.checkpoint import save_checkpoint

REPO = Path(__file__).resolve().parents[1]
VL53 = (REPO / "sensors" / "vl53l5cx.toml").read_text()


def invoke(*args: str) -> tuple[int, str]:
    """Run `dtofsim ARGS` in-process; (exit code, output), a traceback marked in the output."""
    r = CliRunner().invoke(main, list(args))
    text = r.output
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        text += f"\nTraceback: {type(r.exception).__name__}: {r.exception}"
    return r.exit_code, text


def error_line(text: str) -> str:
    """The one `Error: ...` line click prints last; fails unless it is exactly one line."""
    assert "Traceback" not in text, text
    tail = text.rstrip("\n").split("\n")
    errors = [i for i, line in enumerate(tail) if line.startswith("Error: ")]
    assert errors and errors[-1] == len(tail) - 1, f"no one-line error at the end:\n{text}"
    return tail[-1]


def refused(args: list[str], *expected: str) -> str:
    """Assert `dtofsim ARGS` fails cleanly with a one-line error containing every `expected`."""
    rc, text = invoke(*args)
    assert rc != 0, f"exit 0 for {args}:\n{text}"
    line = error_line(text)
    for part in expected:
        assert part in line, f"{part!r} not in {line!r}"
    return line


def profile_with(tmp_path: Path, stem: str, **fields: object) -> Path:
    """vl53l5cx.toml with top-level or section fields replaced (`rows=512`)."""
    text = VL53
    for key, value in fields.items():
        text, n = re.subn(rf"(?m)^{key}\s*=.*$", lambda _, k=key, v=value: f"{k} = {v}", text)
        assert n == 1, key
    path = tmp_path / f"{stem}.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def shard_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("h") / "shards"
    rc, text = invoke("generate", "--sensor", "vl53l5cx", "--source", "synthetic", "--frames", "2", "--seed", "0",
                      "--resolution", "64x48", "--out", str(out), "-q")
    assert rc == 0, text
    return out


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory) -> dict[str, Path]:
    """Untrained checkpoints: a prior model, a no-prior one, all-NaN weights, weights of a
    different model under the first one's config."""
    d = tmp_path_factory.mktemp("ckpt")
    prior, plain = build("tiny"), build("tiny", use_prior=False)
    out = {}
    for name, model in (("prior", prior), ("plain", plain)):
        out[name] = save_checkpoint(d / f"{name}.pt", {"model_config": model.cfg.to_dict(), "model": model.state_dict()})
    nan = {k: (v.clone().fill_(float("nan")) if v.is_floating_point() else v) for k, v in prior.state_dict().items()}
    out["nan"] = save_checkpoint(d / "nan.pt", {"model_config": prior.cfg.to_dict(), "model": nan})
    out["shapes"] = save_checkpoint(d / "shapes.pt", {"model_config": prior.cfg.to_dict(),
                                                      "model": build("small").state_dict()})
    return out


@pytest.fixture()
def readonly_dir(tmp_path) -> Path:
    """A folder nothing may be written to: a read-only tmpfs as root (root ignores modes), else
    mode 0555."""
    from test_generate_guards import _mount_tmpfs

    ro = tmp_path / "ro"
    if _mount_tmpfs(ro, "1m", "ro"):
        yield ro
        subprocess.run(["umount", "-l", str(ro)])
        return
    if os.geteuid() == 0:
        pytest.skip("root without mount: a read-only folder cannot be made here")
    ro.mkdir()
    ro.chmod(0o555)
    yield ro
    ro.chmod(0o755)


# --- the 16 tracebacks ------------------------------------------------------------------------


def test_deeply_nested_profile_names_the_file(tmp_path):
    path = tmp_path / "deep.toml"
    path.write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")
    refused(["sensors", "check", str(path)], str(path), "nested too deeply")
    refused(["simulate", "--sensor", str(path)], str(path), "nested too deeply")
    job = tmp_path / "job.toml"
    job.write_text("frames = " + "[" * 5000 + "]" * 5000 + "\n")
    refused(["generate", "--config", str(job)], str(job), "nested too deeply")


def test_a_profile_simulate_cannot_allocate_is_refused_by_sensors_check_too(tmp_path, monkeypatch):
    """`sensors check` applies simulate's limits: the zone grid must fit the profile's camera, and
    one frame must fit in memory (a 2 GiB machine here)."""
    big = profile_with(tmp_path, "big", rows=512, cols=512)
    refused(["sensors", "check", str(big)], str(big), "512×512 zone grid", "camera.width")
    refused(["simulate", "--sensor", str(big), "--resolution", "64x48"], "--resolution 64x48", "512×512")
    monkeypatch.setattr(resources, "available_memory", lambda: 2 << 30)
    wide = profile_with(tmp_path, "wide", rows=256, cols=256, bins=4096)
    line = refused(["sensors", "check", str(wide)], str(wide), "256×256 zones", "4096 bins", "of memory is available")
    assert "needs about" in line
    refused(["simulate", "--sensor", str(wide), "--resolution", "640x480"], "256×256 zones", "of memory is available")
    rc, text = invoke("sensors", "check", str(REPO / "sensors" / "vl53l5cx.toml"))
    assert rc == 0 and "one 640x480 frame needs about" in text, text


def test_huge_resolution_and_spp_are_refused_at_the_door(tmp_path):
    refused(["simulate", "--sensor", "vl53l5cx", "--resolution", "100000x100000"], "--resolution 100000x100000",
            "of memory is available")
    out = tmp_path / "o"
    refused(["generate", "--sensor", "vl53l5cx", "--source", "procedural", "--frames", "1", "--seed", "0",
             "--resolution", "32x24", "--spp", "1000000000", "--out", str(out)],
            "--spp 1000000000", "path-tracing samples", "2^32")
    assert not out.exists()
    pytest.importorskip("mitsuba")
    refused(["render", "--seed", "0", "--spp", "1000000000", "--width", "32", "--height", "24", "--out",
             str(tmp_path / "r")], "--spp 1000000000", "path-tracing samples")
    refused(["render", "--seed", "0", "--width", "100000", "--height", "100000", "--out", str(tmp_path / "r")],
            "100000x100000", "path-tracing samples")
    refused(["render", "--seed", str(2**64), "--out", str(tmp_path / "r")], "--seed", str(2**64))
    assert list(tmp_path.iterdir()) == []


def test_job_file_list_for_an_integer(tmp_path):
    job = tmp_path / "job.toml"
    job.write_text('sensor = "vl53l5cx"\nsource = "synthetic"\nframes = 1\nseed = 0\nworkers = [1]\n')
    refused(["generate", "--config", str(job), "--out", str(tmp_path / "o")], str(job), "'workers'", "[1]")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("command", ["preview", "convert", "eval-json", "simulate-out", "simulate-preview",
                                     "export", "train", "sensors-fit", "render"])
def test_read_only_outputs_name_the_file(command, readonly_dir, shard_dir, checkpoints, tmp_path):
    ro = readonly_dir
    capture = tmp_path / "cap.csv"
    capture.write_text("frame,zone,range_m,valid,reference_m\n" + "".join(
        f"{f},{z},{1 + f / 50:.3f},1,{1 + f / 50:.3f}\n" for f in range(60) for z in range(64)))
    args, target = {
        "preview": (["preview", str(shard_dir), "--out", str(ro / "p.png")], ro / "p.png"),
        "convert": (["shards", "convert", str(shard_dir), "--compression", "gzip", "--out", str(ro / "c")], ro / "c"),
        "eval-json": (["eval", "--checkpoint", str(checkpoints["prior"]), "--shards", str(shard_dir), "--prior",
                       "synthetic", "--no-baselines", "--json", str(ro / "e.json")], ro / "e.json"),
        "simulate-out": (["simulate", "--sensor", "vl53l5cx", "--resolution", "32x24", "--out", str(ro / "s.npz")],
                         ro / "s.npz"),
        "simulate-preview": (["simulate", "--sensor", "vl53l5cx", "--resolution", "32x24", "--preview",
                              str(ro / "s.png")], ro / "s.png"),
        "export": (["export", str(shard_dir), "--format", "zju-l5", "--out", str(ro / "z"), "-q"], ro / "z"),
        "train": (["train", "--shards", str(shard_dir), "--prior", "synthetic", "--steps", "1", "--out",
                   str(ro / "run")], ro / "run"),
        "sensors-fit": (["sensors", "fit", str(capture), "--base", "vl53l5cx", "--out", str(ro / "f.toml")],
                        ro / "f.toml"),
        "render": (["render", "--seed", "0", "--width", "16", "--height", "12", "--spp", "1", "--out",
                    str(ro / "r")], ro / "r.npz"),
    }[command]
    if command == "render":
        pytest.importorskip("mitsuba")
    line = refused(args, str(target))
    assert "Read-only" in line or "Permission denied" in line, line
    assert list(ro.iterdir()) == []


def test_predict_with_weights_of_another_model(shard_dir, checkpoints, tmp_path):
    refused(["predict", "--checkpoint", str(checkpoints["shapes"]), "--zones", str(shard_dir), "--out",
             str(tmp_path / "d.npy")], str(checkpoints["shapes"]), "do not fit its model_config")
    refused(["eval", "--checkpoint", str(checkpoints["shapes"]), "--shards", str(shard_dir), "--prior", "synthetic"],
            str(checkpoints["shapes"]))
    assert not (tmp_path / "d.npy").exists()


def test_empty_vicon_log_and_pickled_npz_name_the_file(tmp_path):
    flight = tmp_path / "flight"
    flight.mkdir()
    (flight / "state_ToF.csv").write_text("1,0,0\n" + "1000,1,5\n" * 64)
    (flight / "state_Vicon.csv").write_text("")
    refused(["sensors", "fit", str(flight), "--base", "vl53l5cx", "--out", str(tmp_path / "f.toml")],
            str(flight / "state_Vicon.csv"), "empty")
    pickled = tmp_path / "table.npz"
    np.savez(pickled, frame=np.array([{"a": 1}], dtype=object))
    refused(["sensors", "fit", str(pickled), "--format", "csv", "--base", "vl53l5cx", "--out",
             str(tmp_path / "f.toml")], str(pickled), "allow_pickle")
    binary = tmp_path / "binary.csv"
    binary.write_bytes(os.urandom(512))
    refused(["sensors", "fit", str(binary), "--format", "csv", "--base", "vl53l5cx", "--out",
             str(tmp_path / "f.toml")], str(binary))
    assert not (tmp_path / "f.toml").exists()


# --- the silent acceptances -------------------------------------------------------------------


@pytest.mark.parametrize("damage", ["truncated", "empty", "random", "missing", "foreign"])
def test_shards_info_checks_existence_size_and_schema(damage, shard_dir, tmp_path):
    d = tmp_path / "d"
    shutil.copytree(shard_dir, d)
    victim = d / "shard-00000.h5"
    if damage == "truncated":
        victim.write_bytes(victim.read_bytes()[:1000])
    elif damage == "empty":
        victim.write_bytes(b"")
    elif damage == "random":
        victim.write_bytes(np.random.default_rng(0).bytes(victim.stat().st_size))
    elif damage == "missing":
        victim.unlink()
    else:  # a valid shard of the right size but another job
        man = json.loads((d / "manifest.json").read_text())
        other = tmp_path / "other"
        rc, _ = invoke("generate", "--sensor", "vl53l5cx", "--source", "synthetic", "--frames", "2", "--seed", "7",
                       "--resolution", "64x48", "--out", str(other), "-q")
        assert rc == 0
        shutil.copy(other / "shard-00000.h5", victim)
        man["shards"]["shard-00000.h5"]["bytes"] = victim.stat().st_size
        (d / "manifest.json").write_text(json.dumps(man))
    line = refused(["shards", "info", str(d)], "shard-00000.h5", "not counted")
    rc, text = invoke("shards", "info", str(d))
    assert "0/2 frames" in text and "checked: existence, size and schema" in text, text
    kind = {"empty": "truncated", "random": "corrupt"}.get(damage, damage)
    assert f"{kind}: shard-00000.h5" in line, line
    rc, text = invoke("shards", "info", str(d), "--json")
    summary = json.loads(text)
    assert rc == 1 and summary["frames_done"] == 0 and len(summary["problems"]) == 1
    rc, text = invoke("shards", "info", str(shard_dir))
    assert rc == 0 and "2/2 frames" in text, text


def test_predict_refuses_inputs_with_nothing_to_complete(shard_dir, checkpoints, tmp_path):
    ck = str(checkpoints["prior"])
    out = tmp_path / "d.npy"
    rgb = np.zeros((48, 64, 3), np.uint8)
    nan_zones = tmp_path / "nan.npz"
    np.savez(nan_zones, zone_depth=np.full((8, 8), np.nan, np.float32), zone_valid=np.ones((8, 8), bool),
             zone_uv=np.full((8, 8, 2), 10.0, np.float32), rgb=rgb)
    refused(["predict", "--checkpoint", ck, "--zones", str(nan_zones), "--sensor", "vl53l5cx", "--out", str(out)],
            str(nan_zones), "no valid zone", "0 of 64")
    nan_uv = tmp_path / "nanuv.npz"
    np.savez(nan_uv, zone_depth=np.ones((8, 8), np.float32), zone_valid=np.ones((8, 8), bool),
             zone_uv=np.full((8, 8, 2), np.nan, np.float32), rgb=rgb)
    refused(["predict", "--checkpoint", ck, "--zones", str(nan_uv), "--sensor", "vl53l5cx", "--out", str(out)],
            str(nan_uv), "no valid zone lands in the 64x48 image")
    eth = tmp_path / "state_ToF.csv"
    eth.write_text("1,0,0\n" + "1000,1,5\n" * 64)
    png = tmp_path / "rgb.png"
    import cv2

    cv2.imwrite(str(png), rgb)
    for k in ("nan,nan,32,24", "0,0,32,24", "-5,50,32,24", "inf,50,32,24"):
        refused(["predict", "--checkpoint", ck, "--zones", str(eth), "--rgb", str(png), "--sensor", "vl53l5cx",
                 "--intrinsics", k, "--out", str(out)], "--intrinsics", k)
    for shape in ((10, 10), (48, 64, 1)):
        mde = tmp_path / "mde.npy"
        np.save(mde, np.ones(shape, np.float32))
        refused(["predict", "--checkpoint", ck, "--zones", str(shard_dir), "--mde-inv", str(mde), "--out", str(out)],
                "--mde-inv", str(mde), f"shape {shape}")
    np.save(mde, np.full((48, 64), np.nan, np.float32))
    refused(["predict", "--checkpoint", ck, "--zones", str(shard_dir), "--mde-inv", str(mde), "--out", str(out)],
            "--mde-inv", "NaN")
    np.save(mde, np.ones((48, 64), np.float32))
    refused(["predict", "--checkpoint", str(checkpoints["plain"]), "--zones", str(shard_dir), "--mde-inv", str(mde),
             "--out", str(out)], "--mde-inv", "without a prior")
    assert not out.exists()
    rc, text = invoke("predict", "--checkpoint", ck, "--zones", str(shard_dir), "--mde-inv", str(mde), "--out",
                      str(out))
    assert rc == 0 and out.is_file(), text


def test_all_nan_weights_are_refused(shard_dir, checkpoints, tmp_path):
    ck = checkpoints["nan"]
    refused(["eval", "--checkpoint", str(ck), "--shards", str(shard_dir), "--prior", "synthetic"], str(ck), "NaN")
    refused(["predict", "--checkpoint", str(ck), "--zones", str(shard_dir), "--out", str(tmp_path / "d.npy")],
            str(ck), "NaN")
    assert not (tmp_path / "d.npy").exists()


@pytest.mark.parametrize(("args", "expected"), [
    (["detect", "{shards}", "--prior", "synthetic", "--strength", "nan"], ("--strength", "nan")),
    (["detect", "{shards}", "--prior", "synthetic", "--strength", "-1"], ("--strength", "-1")),
    (["detect", "{shards}", "--detect-method", "depthor++", "--tol", "-1"], ("--tol", "-1")),
    (["detect", "{shards}", "--prior", "synthetic", "--seed", "-1"], ("--seed", "-1")),
    (["render", "--seed", "0", "--units-to-m", "nan"], ("--units-to-m", "nan")),
    (["render", "--seed", "0", "--width", "0"], ("--width", "0")),
    (["simulate", "--sensor", "vl53l5cx", "--index", str(2**64)], ("--index", str(2**64))),
    (["simulate", "--sensor", "vl53l5cx", "--units-to-m", "inf"], ("--units-to-m", "inf")),
    (["simulate", "--sensor", "vl53l5cx", "--resolution", "4x4"], ("--resolution 4x4", "8×8 zone grid")),
    (["generate", "--sensor", "vl53l5cx", "--source", "synthetic", "--frames", "1", "--seed", "0", "--resolution",
      "1x1", "--out", "{tmp}/o"], ("--resolution 1x1", "8×8 zone grid")),
    (["generate", "--sensor", "vl53l5cx", "--source", "synthetic", "--frames", "0", "--seed", "0", "--out",
      "{tmp}/o"], ("--frames", "0")),
    (["generate", "--sensor", "vl53l5cx", "--source", "synthetic", "--frames", "1", "--seed", "0", "--workers", "0",
      "--out", "{tmp}/o"], ("--workers", "0")),
    (["simulate", "--sensor", "vl53l5cx", "--datasets-file", "{tmp}/none.toml"], ("--datasets-file", "none.toml")),
    (["generate", "--sensor", "vl53l5cx", "--source", "synthetic", "--frames", "1", "--seed", "0", "--datasets-file",
      "{tmp}/none.toml", "--out", "{tmp}/o"], ("--datasets-file", "none.toml")),
    (["train", "--shards", "{shards}", "--lr", "nan", "--out", "{tmp}/run"], ("--lr", "nan")),
    (["train", "--shards", "{shards}", "--seed", str(2**64), "--out", "{tmp}/run"], ("--seed", "2^63")),
    (["eval", "--checkpoint", "{ckpt}", "--shards", "{shards}", "--seed", "-3"], ("--seed", "-3")),
    (["sensors", "fit", "{tmp}", "--base", "vl53l5cx", "--target-reflectance", "nan", "--out", "{tmp}/f.toml"],
     ("--target-reflectance", "nan")),
    (["preview", "{shards}", "--index", str(2**70), "--out", "{tmp}/p.png"], ("--index",)),
])
def test_values_no_command_can_use_are_refused(args, expected, shard_dir, checkpoints, tmp_path):
    fill = {"shards": str(shard_dir), "tmp": str(tmp_path), "ckpt": str(checkpoints["prior"])}
    refused([a.format(**fill) for a in args], *expected)
    assert not (tmp_path / "o").exists() and not (tmp_path / "run").exists() and not (tmp_path / "p.png").exists()


def test_long_or_multiline_profile_names_are_refused(tmp_path):
    big = profile_with(tmp_path, "bigname", name='"' + "x" * 1_000_000 + '"')
    refused(["sensors", "check", str(big)], str(big), "field 'name'", "at most 128 characters")
    two = profile_with(tmp_path, "twolines", name='"a\\nb"')
    refused(["sensors", "check", str(two)], str(two), "field 'name'", "one line")


# --- messages that named nothing --------------------------------------------------------------


def test_scene_without_shapes_names_the_file(tmp_path):
    pytest.importorskip("mitsuba")
    scene = tmp_path / "empty.xml"
    scene.write_text('<scene version="3.0.0"><sensor type="perspective"><float name="fov" value="45"/></sensor>'
                     '<emitter type="constant"/></scene>')
    refused(["render", "--scene", str(scene), "--width", "16", "--height", "12", "--out", str(tmp_path / "r")],
            str(scene), "no shapes")
    refused(["simulate", "--sensor", "vl53l5cx", "--source", f"scene:{scene}", "--resolution", "16x12"],
            str(scene), "no shapes")


def test_binary_ablation_config_names_the_file(tmp_path):
    cfg = tmp_path / "abl.toml"
    cfg.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe" + os.urandom(200))
    refused(["ablate", str(cfg), "--out", str(tmp_path / "o")], str(cfg))
    assert not (tmp_path / "o").exists()


def test_predict_on_a_foreign_folder_says_what_it_looked_for(checkpoints, tmp_path):
    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "a.txt").write_text("hello")
    refused(["predict", "--checkpoint", str(checkpoints["prior"]), "--zones", str(folder), "--out",
             str(tmp_path / "d.npy")], str(folder), "neither a shard directory", "state_ToF.csv")


def test_the_machine_net_keeps_programming_errors_visible(monkeypatch, tmp_path):
    """The CLI's net turns errors of the machine into one line, not every exception."""
    import dtofsim.shards.integrity as integrity

    def boom(directory):
        raise TypeError("a bug")

    monkeypatch.setattr(integrity, "info", boom)
    r = CliRunner().invoke(main, ["shards", "info", str(tmp_path)])
    assert isinstance(r.exception, TypeError)
    monkeypatch.setattr(integrity, "info", lambda d: (_ for _ in ()).throw(MemoryError("Unable to allocate 74 GiB")))
    refused(["shards", "info", str(tmp_path)], "shards info: out of memory", "74 GiB")


def test_subprocess_error_output_has_no_traceback(tmp_path):
    """The installed command (not CliRunner): stderr holds one line."""
    p = subprocess.run([sys.executable, "-m", "dtofsim.cli.main", "simulate", "--sensor", "vl53l5cx",
                        "--resolution", "100000x100000"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr
    assert p.stderr.strip().count("\n") == 0 and "--resolution 100000x100000" in p.stderr, p.stderr
