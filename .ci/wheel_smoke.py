"""CI: what a user of the built wheel gets (issue 18 §1).

Builds the wheel as an index would (`pip wheel --no-deps` from a clean copy of the source tree),
installs it without `-e` into a fresh venv (`--system-site-packages` for the heavy third-party
packages only), and from a folder outside the checkout checks that

- the wheel holds every module of the source tree (the roots of setup.py: `dtofsim/`, `cli/`,
  `renderers/`, `sensors/`) and nothing outside `dtofsim/`, plus the shipped sensor TOMLs and
  `datasets.toml`; every module imports from the venv's copy, never from the checkout (an editable
  install elsewhere on the machine would otherwise fill the gap silently);
- `dtofsim --help` and every sub-command's `--help` work (enumerated from the click group, so a
  new command is covered without editing this file);
- a tiny `generate` (synthetic source) passes `shards verify` (and `shards info` by `file://`
  URL); `export` writes the ZJU-L5 layout; `sensors fit` fits a capture written here in the ETH
  Matrix-ToF format (CI has no ../shared);
  `sensors new` makes a profile from datasheet figures on the installed base profile;
  `datasets list` finds the installed datasets.toml.

A missing module, data file or broken command fails this script (exit status 1).
Run: `python3 .ci/wheel_smoke.py [--keep]` (`--keep` leaves the temporary folder for a look).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
IGNORE = (".git", ".venv", "build", "dist", "*.egg-info", "__pycache__", ".mypy_cache", ".pytest_cache",
          ".ruff_cache", ".hypothesis", ".benchmarks")


def say(msg: str) -> None:
    print(f"[wheel-smoke] {msg}", flush=True)


def run(cmd: list[str], *, cwd: Path, env: dict[str, str], timeout: float = 600) -> str:
    """Run `cmd`; its output on failure, then exit 1."""
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        shown = " ".join(a if len(a) < 200 else a[:200] + "…" for a in cmd)
        say(f"FAILED ({proc.returncode}): {shown}\n{proc.stdout}\n{proc.stderr}")
        sys.exit(1)
    return proc.stdout


def copy_source(dest: Path) -> None:
    """The tracked and untracked-but-not-ignored files (git), else the tree minus build products."""
    try:
        files = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                               cwd=ROOT, capture_output=True, check=True).stdout.decode().split("\0")
    except (OSError, subprocess.CalledProcessError):
        shutil.copytree(ROOT, dest, ignore=shutil.ignore_patterns(*IGNORE))
        return
    for name in filter(None, files):
        src = ROOT / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)


def source_modules(src: Path) -> list[str]:
    """Installed names of every `.py` file below the package roots of `src/setup.py`, read off the
    file tree (not off the packaging config, which is what is being checked)."""
    sys.path.insert(0, str(src))
    try:
        import setup as packaging  # the copy's setup.py (its setup() runs only as __main__)
    finally:
        sys.path.pop(0)
    names = set()
    for pkg, folder in packaging.ROOTS.items():
        for path in (src / folder).rglob("*.py"):
            parts = path.relative_to(src / folder).with_suffix("").parts
            if "__pycache__" in parts:
                continue
            if parts[-1] == "__init__":
                parts = parts[:-1]
            names.add(".".join([pkg, *parts]))
    return sorted(names)


def check_wheel_files(wheel: Path, src: Path) -> None:
    names = zipfile.ZipFile(wheel).namelist()
    outside = [n for n in names if not (n.startswith("dtofsim/") or n.startswith("dtofsim-"))]
    if outside:
        say(f"FAILED: the wheel installs files outside dtofsim/: {outside[:5]}")
        sys.exit(1)
    need = {f"dtofsim/sensors/{p.name}" for p in (src / "sensors").glob("*.toml")} | {"dtofsim/datasets.toml"}
    missing = sorted(need - set(names))
    if missing:
        say(f"FAILED: the wheel lacks data files: {missing}")
        sys.exit(1)


IMPORT_CHECK = """
import importlib, importlib.util, json, sys
from pathlib import Path
prefix = Path(sys.prefix).resolve()
bad = []
for name in json.loads(sys.argv[1]):
    try:
        spec = importlib.util.find_spec(name)
        importlib.import_module(name)
    except Exception as exc:
        bad.append(f"{name}: {type(exc).__name__}: {exc}")
        continue
    origin = Path(spec.origin).resolve() if spec and spec.origin else None
    if origin is None or prefix not in origin.parents:
        bad.append(f"{name}: imported from {origin}, not from the wheel in {prefix}")
print("\\n".join(bad))
sys.exit(1 if bad else 0)
"""

COMMANDS = """
import json, click
from dtofsim.cli.main import main
def walk(cmd, path):
    yield path
    if isinstance(cmd, click.Group):
        ctx = click.Context(cmd)
        for name in cmd.list_commands(ctx):
            yield from walk(cmd.get_command(ctx, name), [*path, name])
print(json.dumps(list(walk(main, []))))
"""


def write_eth_flight(folder: Path, seed: int = 0) -> None:
    """A small ETH Matrix-ToF flight in its on-disk format (`dtofsim/fit/logs.py`): `state_ToF.csv`
    (per frame a `timestamp_ms,0,0` line, then 64 `distance_mm,nb_targets,status` lines) and
    `state_Vicon.csv` (`name,timeStamp,posx,posy,posz,...` rows of the bodies Drone and Surface).
    The drone swings along x in front of a panel between 0.5 and 3.5 m, so the reader can estimate
    the ToF clock lag (90 ms here)."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True)
    lag_ms, panel_x = 90.0, 4.0
    t_vicon = np.arange(0.0, 40_000.0, 10.0)
    drone_x = panel_x - (2.0 + 1.5 * np.sin(2 * np.pi * t_vicon / 8000.0))
    with (folder / "state_Vicon.csv").open("w") as f:
        f.write("name,timeStamp,posx,posy,posz,qw,qx,qy,qz\n")
        for t, x in zip(t_vicon, drone_x, strict=True):
            f.write(f"Drone,{t:.0f},{x:.4f},0.0,1.0,1,0,0,0\nSurface,{t:.0f},{panel_x:.4f},0.0,1.0,1,0,0,0\n")
    t_tof = np.arange(200.0, 39_000.0, 66.0)  # ≈15 Hz, stamped `lag_ms` after the measurement
    truth = np.interp(t_tof - lag_ms, t_vicon, panel_x - drone_x)
    lines = []
    for t, r in zip(t_tof, truth, strict=True):
        lines.append(f"{t:.0f},0,0")
        dist = r + rng.normal(0.0, 0.02, 64)
        ok = rng.random(64) < np.clip(1.2 - r / 4.0, 0.05, 1.0)  # fewer returns far away
        for d, v in zip(dist, ok, strict=True):
            lines.append(f"{d * 1000.0:.0f},1,5" if v else "0,0,255")
    (folder / "state_ToF.csv").write_text("\n".join(lines) + "\n")


def main() -> int:
    keep = "--keep" in sys.argv[1:]
    tmp = Path(tempfile.mkdtemp(prefix="dtofsim-wheel-"))
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "DTOFSIM_DATASETS", "PYTHONHOME")}
    env["MPLBACKEND"] = "Agg"
    try:
        src, dist, work = tmp / "src", tmp / "dist", tmp / "work"
        src.mkdir()
        work.mkdir()
        copy_source(src)
        modules = source_modules(src)
        say("build the wheel (pip wheel --no-deps)")
        run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(dist), str(src)], cwd=tmp, env=env)
        wheel = next(dist.glob("dtofsim-*.whl"))
        check_wheel_files(wheel, src)
        say(f"install {wheel.name} into a fresh venv (no -e)")
        venv = tmp / "venv"
        run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], cwd=tmp, env=env)
        py, exe = venv / "bin" / "python", venv / "bin" / "dtofsim"
        run([str(py), "-m", "pip", "install", "-q", "--no-deps", str(wheel)], cwd=tmp, env=env)
        shutil.rmtree(src)  # nothing of the checkout's copy is left to import from

        say(f"import all {len(modules)} modules from the wheel")
        run([str(py), "-c", IMPORT_CHECK, json.dumps(modules)], cwd=work, env=env)

        paths = json.loads(run([str(py), "-c", COMMANDS], cwd=work, env=env))
        say(f"--help of `dtofsim` and its {len(paths) - 1} sub-commands")
        for path in paths:
            out = run([str(exe), *path, "--help"], cwd=work, env=env, timeout=120)
            if "Usage:" not in out:
                say(f"FAILED: `dtofsim {' '.join(path)} --help` printed no usage:\n{out}")
                return 1

        say("generate (synthetic) + shards verify + export")
        run([str(exe), "generate", "--sensor", "vl53l5cx", "--source", "synthetic", "--frames", "4",
             "--shard-size", "2", "--seed", "0", "--resolution", "64x48", "--out", "shards", "--quiet"],
            cwd=work, env=env)
        run([str(exe), "shards", "verify", "shards"], cwd=work, env=env)
        run([str(exe), "shards", "info", f"file://{work / 'shards'}"], cwd=work, env=env)  # a URL goes through the store
        run([str(exe), "export", "shards", "--format", "zju-l5", "--out", "export"], cwd=work, env=env)
        if len(list((work / "export").rglob("*.h5"))) != 4:
            say("FAILED: export did not write 4 frames")
            return 1

        say("sensors fit on an ETH Matrix-ToF capture")
        write_eth_flight(work / "flight")
        run([str(exe), "sensors", "fit", "flight", "--base", "vl53l5cx", "--out", "fitted.toml",
             "--json", "fit.json"], cwd=work, env=env)
        run([str(exe), "sensors", "check", "fitted.toml"], cwd=work, env=env)

        say("sensors new from datasheet figures")
        run([str(exe), "sensors", "new", "l8", "--rows", "8", "--cols", "8", "--fov-deg", "45,45", "--max-range-m",
             "2.45", "--at-reflectance", "0.17", "--out", "l8.toml"], cwd=work, env=env)
        run([str(exe), "sensors", "check", "l8.toml"], cwd=work, env=env)

        out = run([str(exe), "datasets", "list"], cwd=work, env=env)
        if "redwood-sample" not in out:
            say(f"FAILED: `dtofsim datasets list` did not read the installed datasets.toml:\n{out}")
            return 1
        say("ok")
        return 0
    finally:
        if keep:
            say(f"kept {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
