"""`dtofsim generate --config job.toml`: options from a file, flags override, unknown keys refused;
the manifest's resolved job regenerates the same bytes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from dtofsim.cli.main import main
from dtofsim.generate.jobfile import CONTENT_KEYS, canonical_command, load_job_file
from dtofsim.shards.integrity import verify
from dtofsim.shards.manifest import Manifest, file_sha256

JOB = """\
sensor = "vl53l5cx"
source = "synthetic"
frames = 3
seed = 4
out = "a"                 # relative to this file's folder
resolution = [48, 36]
shard_size = 2
components = ["od", "ra"]
compression = "gzip"
quiet = true
"""


def run(*args: str):
    return CliRunner().invoke(main, ["generate", *args])


def test_job_file_then_the_manifest_reproduces_the_bytes(tmp_path: Path, monkeypatch) -> None:
    jobs = tmp_path / "jobs"
    jobs.mkdir()
    (jobs / "job.toml").write_text(JOB)
    monkeypatch.chdir(tmp_path)  # paths in the file are the file's, not the working directory's
    r = run("--config", "jobs/job.toml")
    assert r.exit_code == 0, r.output
    a = jobs / "a"
    man = Manifest.load(a)
    assert verify(a).ok and man.frames_total == 3 and man.job["compression"] == "gzip"
    job = man.resolved_job
    assert job is not None and set(CONTENT_KEYS) <= set(job) and not set(job) & {"out", "workers", "quiet", "config"}
    assert job["seed"] == 4 and job["resolution"] == "48x36" and job["components"] == ["od", "ra"]
    assert man.commands == [canonical_command(job)] and "--out" not in man.commands[0]
    # regenerate from the stored job alone, elsewhere: byte-identical shards
    r = run("--config", str(a / "manifest.json"), "--out", str(tmp_path / "b"), "-q")
    assert r.exit_code == 0, r.output
    names = sorted(man.shards)
    assert names == ["shard-00000.h5", "shard-00001.h5"]
    assert [file_sha256(a / n) for n in names] == [file_sha256(tmp_path / "b" / n) for n in names]
    assert Manifest.load(tmp_path / "b").resolved_job == job


def test_flags_override_the_file(tmp_path: Path) -> None:
    (tmp_path / "job.toml").write_text(JOB)
    r = run("--config", str(tmp_path / "job.toml"), "--seed", "9", "--out", str(tmp_path / "c"), "--shard-size", "3")
    assert r.exit_code == 0, r.output
    man = Manifest.load(tmp_path / "c")
    assert man.job["seed"] == 9 and man.shard_size == 3 and man.resolved_job["seed"] == 9
    assert man.job["components"] == ["od", "ra"] and not (tmp_path / "a").exists()  # the rest from the file


def test_bad_job_files_name_the_file_and_key(tmp_path: Path) -> None:
    p = tmp_path / "job.toml"
    for body, message in (
        (JOB + 'shard-size = 3\n', "unknown key 'shard-size'; did you mean 'shard_size'?"),
        (JOB + 'colour = "red"\n', "unknown key 'colour'; known keys: address, components"),
        (JOB.replace("frames = 3", 'frames = "three"'), "key 'frames' must be an integer, got 'three' (a string)"),
        (JOB.replace("frames = 3", 'frames = "3"'), "key 'frames' must be an integer, got '3' (a string)"),
        (JOB.replace("frames = 3", "frames = 2.5"), "key 'frames' must be an integer, got 2.5 (a number)"),
        (JOB + "spp = true\n", "key 'spp' must be an integer, got true (a boolean)"),
        (JOB + "workers = [1]\n", "key 'workers' must be an integer, got [1] (a list)"),
        (JOB.replace('components = ["od", "ra"]', 'components = "od"'), "key 'components' must be a list of component names"),
        (JOB + "units_to_m = true\n", "key 'units_to_m' must be a number, got true (a boolean)"),
        (JOB + "units_to_m = nan\n", "key 'units_to_m': expected a finite number"),
        (JOB.replace("resolution = [48, 36]", "resolution = [32]"), "key 'resolution' must be a \"WxH\" string or a list [W, H]"),
        (JOB.replace('sensor = "vl53l5cx"', "sensor = 3"), "key 'sensor' must be a string, got 3 (an integer)"),
        (JOB.replace('compression = "gzip"', 'compression = "zip"'), "key 'compression': 'zip' is not one of"),
        (JOB.replace("quiet = true", 'quiet = "yes"'), "key 'quiet' must be true or false"),
        (JOB + "[extra]\nx = 1\n", "key 'extra' is a table"),
        ("frames = [", "not valid TOML"),
    ):
        p.write_text(body)
        r = run("--config", str(p))
        assert r.exit_code != 0, body
        assert str(p) in r.output and message in r.output, r.output
    p.write_text('frames = 2\nseed = 0\nsource = "synthetic"\n')
    r = run("--config", str(p), "--out", str(tmp_path / "x"))
    assert r.exit_code != 0 and "missing option --sensor" in r.output and str(p) in r.output
    r = run("--config", str(tmp_path / "nope.toml"))
    assert r.exit_code != 0 and "nope.toml: no such file" in r.output
    (tmp_path / "m.json").write_text(json.dumps({"format": "dtofsim-shards-manifest"}))
    r = run("--config", str(tmp_path / "m.json"))
    assert r.exit_code != 0 and "no 'resolved_job'" in r.output


def test_relative_paths_follow_the_job_file(tmp_path: Path) -> None:
    sub = tmp_path / "proj"
    sub.mkdir()
    (sub / "job.toml").write_text('source = "scene:scenes/room.xml"\nsensor = "my.toml"\nout = "out"\n'
                                  'datasets_file = "d.toml"\nviews = "random"\nunits_to_m = 0.001\n')
    allowed = {"source", "sensor", "out", "datasets_file", "views", "units_to_m"}
    got = load_job_file(sub / "job.toml", allowed)
    assert got["source"] == f"scene:{sub / 'scenes' / 'room.xml'}"
    assert got["sensor"] == str(sub / "my.toml") and got["out"] == str(sub / "out")
    assert got["datasets_file"] == str(sub / "d.toml") and got["views"] == "random" and got["units_to_m"] == 0.001
    with pytest.raises(ValueError, match=r"job\.toml: unknown key 'sensor'"):
        load_job_file(sub / "job.toml", {"source"})
