"""A real Ray cluster writing into an object store (issue 24 §2): a head node and a worker node
started here with `ray start` (1 CPU each, their own ports and temp folder), `dtofsim generate
--engine ray --address …` into `s3://` on a loopback S3 server (moto), then `--resume` on the
cluster after a shard is lost. The shards are byte-identical to a local inline run of the same
job file. Every process of the cluster is stopped at the end, also when the test fails: each
`ray start --block` runs in a session of its own and stops its node on SIGTERM; anything of
those sessions still alive after that is killed by its pid.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from dtofsim.shards.integrity import verify
from dtofsim.shards.store import open_store
from s3kit import client, environ_with, moto_s3, need_s3, objects, use_env

need_s3()
pytest.importorskip("ray", reason="ray is in dtofsim's `test` extra")
pytestmark = pytest.mark.slow

BUCKET = "dtofsim-cluster"
RAY = [sys.executable, "-c", "import sys; from ray.scripts.scripts import main; sys.argv[0] = 'ray'; main()"]
"""`ray` run by this interpreter, so the nodes' workers import this checkout's dtofsim."""
START_TIMEOUT_S = 180


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _node_args() -> list[str]:
    """One CPU, a small object store, and every listening port chosen here (not Ray's defaults,
    which another Ray on this machine may hold)."""
    args = ["--num-cpus", "1", "--object-store-memory", str(80 << 20), "--disable-usage-stats", "--block",
            "--node-ip-address", "127.0.0.1"]
    for flag in ("--node-manager-port", "--object-manager-port", "--metrics-export-port", "--runtime-env-agent-port",
                 "--dashboard-agent-listen-port", "--dashboard-agent-grpc-port"):
        args += [flag, str(_free_port())]
    return args


def _session_pids(sid: int) -> list[int]:
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            with contextlib.suppress(OSError):
                if os.getsid(int(entry.name)) == sid:
                    pids.append(int(entry.name))
    return pids


def _stop(nodes: list[subprocess.Popen]) -> None:
    for proc in reversed(nodes):  # workers first, then the head
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
    for proc in reversed(nodes):
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=60)
    for proc in nodes:  # whatever of a node's session is still alive (each `ray start` leads its own)
        for pid in _session_pids(proc.pid):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=10)


def _wait_started(proc: subprocess.Popen, log: Path) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        text = log.read_text(errors="replace")
        if "Ray runtime started" in text:
            return
        if proc.poll() is not None:
            raise RuntimeError(f"ray start exited with {proc.returncode}:\n{text[-3000:]}")
        time.sleep(0.25)
    raise RuntimeError(f"ray start did not finish within {START_TIMEOUT_S} s:\n{log.read_text(errors='replace')[-3000:]}")


@contextlib.contextmanager
def ray_cluster(env: dict[str, str]) -> Iterator[str]:
    """A head and one worker node on loopback; yields the head's address."""
    tmp = Path(tempfile.mkdtemp(prefix="dtofsim-ray-", dir="/tmp"))  # short: Ray's socket paths are length-limited
    env = {**env, "RAY_USAGE_STATS_ENABLED": "0"}
    env.pop("RAY_ADDRESS", None)
    address = f"127.0.0.1:{_free_port()}"
    nodes: list[subprocess.Popen] = []
    try:
        for i, role in enumerate((["--head", "--port", address.rsplit(":", 1)[1], "--include-dashboard=false",
                                   "--temp-dir", str(tmp)], ["--address", address])):
            log = tmp / f"node{i}.log"
            with open(log, "w") as out:
                nodes.append(subprocess.Popen([*RAY, "start", *role, *_node_args()], env=env, stdout=out,
                                              stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                              start_new_session=True))
            _wait_started(nodes[-1], log)
        yield address
    finally:
        sessions = [proc.pid for proc in nodes]
        _stop(nodes)
        shutil.rmtree(tmp, ignore_errors=True)
        left = [pid for sid in sessions for pid in _session_pids(sid)]
        assert not left, f"processes of the test's Ray cluster still alive: {left}"


def _alive_nodes(address: str, env: dict[str, str], want: int = 2) -> int:
    """Alive nodes as the head's status reports them (it learns of a joining node within seconds)."""
    deadline, count, text = time.monotonic() + 90, 0, ""
    while time.monotonic() < deadline:
        r = subprocess.run([*RAY, "status", "--address", address], env=env, capture_output=True, text=True, timeout=120)
        text = r.stdout + r.stderr
        active = text.split("Active:", 1)[-1].split("Pending:", 1)[0]
        count = active.count("node_")
        if count >= want:
            return count
        time.sleep(2)
    raise AssertionError(f"{count} alive node(s) after 90 s:\n{text[-2000:]}")


def _generate(job: Path, *extra: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "dtofsim.cli.main", "generate", "--config", str(job), "-q", *extra]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)


def test_a_ray_cluster_writes_into_s3_and_resumes_there(tmp_path, monkeypatch):
    job = tmp_path / "job.toml"
    job.write_text('sensor = "vl53l5cx"\nsource = "synthetic"\nframes = 6\nseed = 3\nresolution = "40x30"\n'
                   "shard_size = 2\n")
    with moto_s3() as s3env:
        use_env(monkeypatch, s3env)
        client(s3env).create_bucket(Bucket=BUCKET)
        env = {**environ_with(s3env), "PYTHONWARNINGS": "ignore"}
        url = f"s3://{BUCKET}/cluster-run"
        local = tmp_path / "local"
        r = _generate(job, "--out", str(local), env=env)
        assert r.returncode == 0, r.stderr[-3000:]
        want = {p.name: p.read_bytes() for p in local.glob("shard-*.h5")}
        with ray_cluster(env) as address:
            assert _alive_nodes(address, env) == 2  # head + worker joined
            r = _generate(job, "--out", url, "--engine", "ray", "--address", address, env=env)
            assert r.returncode == 0, r.stderr[-3000:]
            got = {k.rsplit("/", 1)[1]: v for k, v in objects(s3env, BUCKET, "cluster-run/").items()}
            assert set(got) == {*want, "manifest.json"}  # no lock, no staging file left in the store
            assert {k: got[k] for k in want} == want  # byte-identical to the local inline run
            assert verify(url).ok

            store = open_store(url)  # a lost shard: listed, object gone; and one never listed
            store.delete("shard-00001.h5")
            man = store.load_manifest()
            del man.shards["shard-00002.h5"]
            store.save_manifest(man)
            assert not verify(url).ok
            r = _generate(job, "--out", url, "--engine", "ray", "--address", address, "--resume", env=env)
            assert r.returncode == 0, r.stderr[-3000:]
            got = {k.rsplit("/", 1)[1]: v for k, v in objects(s3env, BUCKET, "cluster-run/").items()}
            assert {k: got[k] for k in want} == want
            report = verify(url)
            assert report.ok and report.checked == 3, report.problems
