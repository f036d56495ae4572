"""Untrusted files must not run code or reach outside their folder (issue 19 §1)."""

from __future__ import annotations

import json
import os
import pickle
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from dtofsim.cli.main import main
from dtofsim.model import build
from dtofsim.model.checkpoint import UnsafeCheckpointError, load_checkpoint, save_checkpoint


class _Payload:
    """Unpickling this calls os.system: a real code-execution payload, aimed at a marker file."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _malicious_checkpoints(tmp_path: Path) -> dict[str, tuple[Path, Path]]:
    """name -> (checkpoint, marker the payload would create)."""
    cases = {}
    m = build("tiny")
    for name in ("inside", "payload-only"):
        marker = tmp_path / f"pwned-{name}"
        path = tmp_path / f"{name}.pt"
        if name == "inside":  # a genuine-looking checkpoint with one poisoned entry
            state = {"model_config": m.cfg.to_dict(), "model": m.state_dict(), "format": 1,
                     "step": 0, "extra": _Payload(marker)}
        else:
            state = _Payload(marker)
        torch.save(state, path)
        cases[name] = (path, marker)
    # the same payload in a plain pickle (not a torch zip)
    marker = tmp_path / "pwned-pickle"
    (tmp_path / "pickle.pt").write_bytes(pickle.dumps(_Payload(marker)))
    cases["plain-pickle"] = (tmp_path / "pickle.pt", marker)
    return cases


@pytest.mark.filterwarnings("ignore:Detected pickle protocol:UserWarning")  # the plain-pickle case
def test_malicious_checkpoint_is_refused_without_running_code(tmp_path):
    for name, (path, marker) in _malicious_checkpoints(tmp_path).items():
        with pytest.raises(ValueError, match=path.name) as info:
            load_checkpoint(path)
        assert not marker.exists(), f"{name}: the payload ran"
        if name != "plain-pickle":
            assert isinstance(info.value, UnsafeCheckpointError), name


@pytest.fixture(scope="module")
def shard_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("shards")
    r = CliRunner().invoke(main, ["generate", "--sensor", "vl53l5cx", "--source", "synthetic", "--frames", "2",
                                  "--seed", "0", "--resolution", "80x60", "--out", str(out)])
    assert r.exit_code == 0, r.output
    return out


@pytest.mark.parametrize("command", ["eval", "predict", "train-resume"])
def test_commands_refuse_a_malicious_checkpoint(tmp_path, shard_dir, command):
    path, marker = _malicious_checkpoints(tmp_path)["inside"]
    if command == "eval":
        args = ["eval", "--checkpoint", str(path), "--shards", str(shard_dir)]
    elif command == "predict":
        args = ["predict", "--checkpoint", str(path), "--zones", str(shard_dir), "--out", str(tmp_path / "o.npy")]
    else:
        run = tmp_path / "run"
        run.mkdir()
        os.replace(path, run / "last.pt")
        path = run / "last.pt"
        args = ["train", "--shards", str(shard_dir), "--prior", "synthetic", "--out", str(run), "--resume",
                "--steps", "2"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code != 0
    assert not marker.exists(), f"{command}: the payload ran"
    assert "refused" in r.output and path.name in r.output, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception


def test_save_refuses_objects_that_are_not_plain_data(tmp_path):
    with pytest.raises(UnsafeCheckpointError, match=r"state\['extra'\]"):
        save_checkpoint(tmp_path / "c.pt", {"model": {}, "model_config": {}, "extra": Path("x")})
    assert not (tmp_path / "c.pt").exists()


# -- manifest entries that point outside their folder ------------------------------------------

TRAVERSAL = "../victim/shard-00001.h5"


@pytest.fixture()
def poisoned(tmp_path):
    """A finished 2-shard job whose manifest lists shard 1 under a name that leaves the folder,
    with a real shard file waiting there (what an attacker would plant)."""
    out = tmp_path / "job"
    r = CliRunner().invoke(main, ["generate", "--sensor", "vl53l5cx", "--source", "synthetic", "--frames", "4",
                                  "--shard-size", "2", "--seed", "0", "--resolution", "80x60", "--out", str(out)])
    assert r.exit_code == 0, r.output
    victim = tmp_path / "victim"
    victim.mkdir()
    os.replace(out / "shard-00001.h5", victim / "shard-00001.h5")
    man = json.loads((out / "manifest.json").read_text())
    rec = man["shards"].pop("shard-00001.h5")
    man["shards"][TRAVERSAL] = {**rec, "name": TRAVERSAL}
    (out / "manifest.json").write_text(json.dumps(man))
    before = (victim / "shard-00001.h5").read_bytes()
    yield out, victim
    assert sorted(p.name for p in victim.iterdir()) == ["shard-00001.h5"], "a file appeared outside DIR"
    assert (victim / "shard-00001.h5").read_bytes() == before, "a file outside DIR was rewritten"


@pytest.mark.parametrize("command", ["detect", "preview", "export", "info", "train", "generate-resume",
                                     "convert"])
def test_commands_refuse_manifest_entries_outside_the_folder(poisoned, tmp_path, command):
    out, _ = poisoned
    args = {
        "detect": ["detect", str(out), "--prior", "synthetic"],
        "preview": ["preview", str(out), "--index", "3", "--out", str(tmp_path / "p.png")],
        "export": ["export", str(out), "--format", "zju-l5", "--out", str(tmp_path / "zju")],
        "info": ["shards", "info", str(out)],
        "train": ["train", "--shards", str(out), "--prior", "synthetic", "--steps", "1", "--out",
                  str(tmp_path / "run")],
        "generate-resume": ["generate", "--sensor", "vl53l5cx", "--source", "synthetic", "--frames", "4",
                            "--shard-size", "2", "--seed", "0", "--resolution", "80x60", "--out", str(out),
                            "--resume"],
        "convert": ["shards", "convert", str(out), "--compression", "gzip", "--out", str(tmp_path / "gz")],
    }[command]
    r = CliRunner().invoke(main, args)
    assert r.exit_code != 0, r.output
    assert TRAVERSAL in r.output and "not a shard file name" in r.output, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception


def test_verify_reports_the_entry_and_the_dataset_refuses_it(poisoned):
    from dtofsim.data import ShardDataset

    out, _ = poisoned
    r = CliRunner().invoke(main, ["shards", "verify", str(out)])
    assert r.exit_code != 0 and TRAVERSAL in r.output, r.output
    with pytest.raises(ValueError, match="not a shard file name"):
        ShardDataset(out)


@pytest.mark.parametrize("name", ["../x/shard-00000.h5", "/etc/shard-00000.h5", "sub/shard-00000.h5",
                                  "shard-00000.h5/..", "..", "", "shard-0.h5", "shard-00000.h5\x00"])
def test_check_shard_name_refuses_anything_but_a_plain_shard_name(name):
    from dtofsim.shards.manifest import check_shard_name

    with pytest.raises(ValueError, match="not a shard file name"):
        check_shard_name(name)
    assert check_shard_name("shard-00012.h5") == "shard-00012.h5"


# -- job files and manifests choosing where a job writes ---------------------------------------

def test_job_file_out_is_relative_to_the_file_and_announced(tmp_path, monkeypatch):
    jobs = tmp_path / "jobs"
    jobs.mkdir()
    (jobs / "job.toml").write_text('sensor = "vl53l5cx"\nsource = "synthetic"\nframes = 2\nseed = 0\n'
                                   'resolution = "80x60"\nout = "here"\n')
    monkeypatch.chdir(tmp_path)  # the working directory must not matter
    r = CliRunner().invoke(main, ["generate", "--config", str(jobs / "job.toml"), "-q"])
    assert r.exit_code == 0, r.output
    assert f"writing to {(jobs / 'here').resolve()}" in r.output
    assert (jobs / "here" / "manifest.json").is_file() and not (tmp_path / "here").exists()


def test_manifest_out_is_refused_without_out(tmp_path):
    first = tmp_path / "a"
    r = CliRunner().invoke(main, ["generate", "--sensor", "vl53l5cx", "--source", "synthetic", "--frames", "2",
                                  "--seed", "0", "--resolution", "80x60", "--out", str(first), "-q"])
    assert r.exit_code == 0, r.output
    man = json.loads((first / "manifest.json").read_text())
    elsewhere = tmp_path / "elsewhere"
    man["resolved_job"]["out"] = str(elsewhere)
    (first / "manifest.json").write_text(json.dumps(man))
    r = CliRunner().invoke(main, ["generate", "--config", str(first / "manifest.json")])
    assert r.exit_code != 0 and "resolved_job.out" in r.output and "give --out" in r.output, r.output
    assert not elsewhere.exists()
    r = CliRunner().invoke(main, ["generate", "--config", str(first / "manifest.json"), "--out", str(tmp_path / "b"),
                                  "-q"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "b" / "manifest.json").is_file() and not elsewhere.exists()
