"""The README's commands run as written (scaled down where they would take minutes)."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()
CI = (Path(__file__).resolve().parents[1] / ".ci" / "run").read_text()


def _blocks(lang: str = "bash") -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", README, flags=re.S)


def test_quick_start_installs_torch_first_and_ci_runs_the_same_test_command() -> None:
    main_job, tests = _blocks()[0].strip(), _blocks()[1].strip()
    assert main_job.startswith("pip install torch==2.13.0 && ")
    assert "torch==2.13.0" in tests.split("&&")[0]
    assert tests in CI, ".ci/run must run exactly the README's test command"


def test_ci_stops_when_a_step_of_the_test_command_fails(tmp_path: Path) -> None:
    """`set -e` does not stop at a failing command inside an && list: .ci/run must exit there
    itself, or a mypy error skips pytest and the script still passes. Run the script's own line
    with its steps replaced by one that fails."""
    tests = _blocks()[1].strip()
    line = next(ln for ln in CI.splitlines() if tests in ln)
    script = tmp_path / "run"
    failing = line.replace(tests, "true && false && true")
    script.write_text(f"set -euo pipefail\n{failing}\necho went on\n")
    run = subprocess.run(["bash", str(script)], capture_output=True, text=True, timeout=60)
    assert run.returncode != 0 and "went on" not in run.stdout, "a failing step of the test command must end .ci/run"


@pytest.mark.slow
def test_main_job_runs(tmp_path: Path) -> None:
    cmd = _blocks()[0].strip().split("&&")[-1].strip()
    args = shlex.split(cmd)
    assert args[:2] == ["dtofsim", "generate"]
    args = [a.replace("shards/", str(tmp_path / "shards")) for a in args]
    args[args.index("--frames") + 1] = "2"  # the README asks for 64; two prove the command
    args += ["--quiet"]
    run = subprocess.run([sys.executable, "-m", "dtofsim.cli.main", *args[1:]], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    for follow in ("shards info", "shards verify"):
        sub = [sys.executable, "-m", "dtofsim.cli.main", *follow.split(), str(tmp_path / "shards")]
        r = subprocess.run(sub, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stdout + r.stderr
    png = tmp_path / "frame0.png"
    r = subprocess.run([sys.executable, "-m", "dtofsim.cli.main", "preview", str(tmp_path / "shards"), "--index", "0",
                        "--out", str(png)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and png.stat().st_size > 1000, r.stderr


def test_python_tour_runs() -> None:
    code = re.findall(r"```python\n(import dtofsim.*?)```", README, flags=re.S)[0]
    code = code.replace("width=640, height=480, spp=16", "width=80, height=60, spp=1")
    ns: dict = {}
    exec(compile(code, "README.md", "exec"), ns)
    assert ns["sparse"].shape == (60, 80)


def _run_block(block: str, cwd: Path, subs: dict[str, str]) -> None:
    for line in block.strip().splitlines():
        line = line.split("#")[0].strip()
        if not line:
            continue
        for a, b in subs.items():
            line = re.sub(a, b, line)
        args = shlex.split(line)
        assert args[0] == "dtofsim"
        r = subprocess.run([sys.executable, "-m", "dtofsim.cli.main", *args[1:]], cwd=cwd, capture_output=True,
                           text=True, timeout=600)
        assert r.returncode == 0, f"{line}\n{r.stdout[-1500:]}\n{r.stderr[-1500:]}"


@pytest.mark.slow
def test_detect_train_eval_workflow_runs(tmp_path: Path) -> None:
    block = next(b for b in _blocks() if "dtofsim train" in b)
    _run_block(block, tmp_path, {r"--frames \d+": "--frames 3", r"--steps \d+": "--steps 3",
                                 r"--resolution \d+x\d+": "--resolution 80x60", r"--spp \d+": "--spp 1"})
    assert (tmp_path / "run" / "best.pt").is_file() and (tmp_path / "eval.json").is_file()
