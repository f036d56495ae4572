"""Issue 19 §4: a seeded, bounded fuzz over every sub-command (enumerated from the click group,
so a new command is fuzzed too, and must get a baseline below).

Each case is one valid baseline invocation with one parameter replaced by a generated bad value
chosen from the parameter's type: wrong types, NaN/inf/negative/out-of-range/huge numbers,
unknown choices, empty/binary/truncated/foreign/malicious files, empty or poisoned folders (a
manifest entry that leaves its folder), read-only or impossible output paths. Every case must
exit non-zero with one `Error:` line that names the input (its flag or argument, its value or
its file), print no traceback, and change nothing in the sandbox outside its own output folder
(a snapshot of the whole sandbox tree before and after); no checkpoint payload may run.

Bounded: every cheap case (refused while parsing or on first reading an input) runs; of the
cases that make a command work before it fails (outputs it must write), a seeded sample of
`DTOFSIM_FUZZ_HEAVY` (default 8) runs. `DTOFSIM_FUZZ_SEED` picks another seed for a local run.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import shutil
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np
import pytest
from click.testing import CliRunner

from dtofsim.cli.main import main
from dtofsim.cli.options import Components, FiniteFloat, Resolution
from dtofsim.cli.shards_cmd import ShardLocation

pytestmark = pytest.mark.fuzz

SEED = int(os.environ.get("DTOFSIM_FUZZ_SEED", "19"))
HEAVY = int(os.environ.get("DTOFSIM_FUZZ_HEAVY", "8"))
REPO = Path(__file__).resolve().parents[1]

# Valid arguments of every leaf command (placeholders: {shards} a finished 2-frame job, {copy} a
# private copy of it inside the case's output folder (commands that write into their input),
# {ckpt} a checkpoint, {capture} a csv zone log, {profile} a profile file, {ablation} a config,
# {out} the case's own output folder). Bad values go into one parameter at a time.
BASE: dict[str, list[str]] = {
    "ablate": ["{ablation}", "--out", "{out}/abl", "-q"],
    "datasets list": [],
    "datasets show": ["no-such-entry"],
    "detect": ["{copy}", "--prior", "synthetic"],
    "eval": ["--checkpoint", "{ckpt}", "--shards", "{shards}", "--prior", "synthetic", "--no-baselines"],
    "export": ["{shards}", "--format", "zju-l5", "--out", "{out}/z", "-q"],
    "generate": ["--sensor", "vl53l5cx", "--source", "synthetic", "--frames", "1", "--seed", "0", "--resolution",
                 "32x24", "--out", "{out}/g", "-q"],
    "predict": ["--checkpoint", "{ckpt}", "--zones", "{shards}", "--mde-inv", "{mde}", "--out", "{out}/d.npy"],
    "preview": ["{shards}", "--out", "{out}/p.png"],
    "render": ["--seed", "0", "--width", "16", "--height", "12", "--spp", "1", "--out", "{out}/r"],
    "sensors check": ["{profile}"],
    "sensors fit": ["{capture}", "--base", "vl53l5cx", "--out", "{out}/fit.toml"],
    "sensors list": [],
    "sensors new": ["x", "--rows", "8", "--cols", "8", "--fov-deg", "45,45", "--max-range-m", "2.45",
                    "--at-reflectance", "0.17", "--ambient", "dark", "--out", "{out}/new.toml"],
    "sensors show": ["vl53l5cx"],
    "shards convert": ["{shards}", "--compression", "gzip", "--out", "{out}/c"],
    "shards info": ["{shards}"],
    "shards verify": ["{shards}"],
    "simulate": ["--sensor", "vl53l5cx", "--resolution", "32x24"],
    "train": ["--shards", "{shards}", "--prior", "synthetic", "--steps", "1", "--val-every", "0", "--out",
              "{out}/run"],
}
DROP_WITH = {("render", "scene_path"): ["--seed", "0"]}
"""Baseline options to leave out when fuzzing a parameter they exclude (render: --seed or --scene)."""
MAY_ACCEPT = {
    ("detect", "mde_model"): "used only with --prior depth-anything-v2; the baseline's synthetic prior ignores it",
    ("detect", "device"): "used only by --backend torch and Depth Anything; ignored by the baseline",
    ("sensors new", "reference"): "free text cited in the profile (control characters are refused)",
    ("sensors new", "description"): "free text recorded in the profile (control characters are refused)",
    ("datasets show", "name"): "any text names an entry; unknown ones fail, which the baseline already does",
}
"""Parameters whose generated bad value a command may rightly ignore: checked for no traceback,
one-line errors and the sandbox, not for the exit status."""
WRITES_INTO_INPUT = {"detect"}


@dataclass(frozen=True)
class Case:
    command: str
    param: str
    value: str
    kind: str  # what the value is, for the report
    heavy: bool  # the command works before it can fail


class Sandbox:
    """The fuzz's world: input files, a read-only folder, one output folder per case."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.inputs = root / "in"
        self.outs = root / "out"
        self.work = root / "work"
        for d in (self.inputs, self.outs, self.work):
            d.mkdir(parents=True)
        self.readonly = root / "ro"
        self.files: dict[str, Path] = {}

    def snapshot(self, skip: Path) -> dict[str, str]:
        """relative path → size + content hash of every entry outside `skip` (and the RO mount)."""
        out = {}
        for dirpath, dirnames, filenames in os.walk(self.root):
            here = Path(dirpath)
            if here == skip or skip in here.parents:
                dirnames.clear()
                continue
            for name in sorted(dirnames):
                out[str((here / name).relative_to(self.root)) + "/"] = "dir"
            for name in filenames:
                p = here / name
                data = p.read_bytes() if p.stat().st_size < (4 << 20) else b""
                out[str(p.relative_to(self.root))] = f"{p.stat().st_size}:{hashlib.sha256(data).hexdigest()[:16]}"
        return out


class _Payload:
    """Unpickling this would run `touch MARKER`: the malicious checkpoint's payload."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.fixture(scope="module")
def sandbox(tmp_path_factory) -> Iterator[Sandbox]:
    import torch
    from test_generate_guards import _mount_tmpfs

    from dtofsim.model import build
    from dtofsim.model.checkpoint import save_checkpoint

    box = Sandbox(tmp_path_factory.mktemp("fuzz"))
    f, i = box.files, box.inputs
    r = CliRunner().invoke(main, ["generate", "--sensor", "vl53l5cx", "--source", "synthetic", "--frames", "2",
                                  "--seed", "0", "--resolution", "32x24", "--out", str(i / "shards"), "-q"])
    assert r.exit_code == 0, r.output
    f["shards"] = i / "shards"
    model = build("tiny")
    f["ckpt"] = save_checkpoint(i / "c.pt", {"model_config": model.cfg.to_dict(), "model": model.state_dict()})
    np.save(i / "mde.npy", np.ones((24, 32), np.float32))
    f["mde"] = i / "mde.npy"
    (i / "cap.csv").write_text("frame,zone,range_m,valid,reference_m\n" + "".join(
        f"{k},{z},{0.3 + k / 20:.3f},1,{0.3 + k / 20:.3f}\n" for k in range(60) for z in range(64)))
    f["capture"] = i / "cap.csv"
    f["profile"] = REPO / "sensors" / "vl53l5cx.toml"
    f["ablation"] = REPO / "ablations" / "quick.toml"
    # bad inputs
    (i / "empty.bin").write_bytes(b"")
    (i / "binary.bin").write_bytes(np.random.default_rng(SEED).bytes(4096))
    (i / "text.txt").write_text("hello, not what you expected\n")
    shard = i / "shards" / "shard-00000.h5"
    (i / "truncated.h5").write_bytes(shard.read_bytes()[: shard.stat().st_size // 3])
    (i / "empty_dir").mkdir()
    (i / "garbage_dir").mkdir()
    (i / "garbage_dir" / "manifest.json").write_bytes(np.random.default_rng(SEED + 1).bytes(700))
    poisoned = i / "poisoned"
    shutil.copytree(i / "shards", poisoned)
    text = (poisoned / "manifest.json").read_text().replace('"shard-00000.h5"', '"../victim/shard-00000.h5"')
    (poisoned / "manifest.json").write_text(text)
    (i / "victim").mkdir()
    shutil.copy(shard, i / "victim" / "shard-00000.h5")
    box.marker = i / "pwned"  # type: ignore[attr-defined]
    torch.save({"model_config": model.cfg.to_dict(), "model": model.state_dict(), "format": 1,
                "extra": _Payload(box.marker)}, i / "malicious.pt")  # type: ignore[attr-defined]
    (i / "pickle.pt").write_bytes(pickle.dumps(_Payload(box.marker)))  # type: ignore[attr-defined]
    (i / "blocker").write_text("a file where a folder should be")
    if not _mount_tmpfs(box.readonly, "1m", "ro"):
        if os.geteuid() == 0:
            box.readonly = None  # type: ignore[assignment]
        else:
            box.readonly.mkdir()
            box.readonly.chmod(0o555)
    yield box
    if (box.readonly is not None and box.readonly.exists()
            and subprocess.run(["umount", "-l", str(box.readonly)], capture_output=True).returncode != 0):
        box.readonly.chmod(0o755)


def leaf_commands() -> dict[str, click.Command]:
    """Every runnable sub-command, by its path ("shards info"), read from the click group."""
    out: dict[str, click.Command] = {}

    def walk(group: click.Group, prefix: str) -> None:
        ctx = click.Context(group)
        for name in group.list_commands(ctx):
            cmd = group.get_command(ctx, name)
            assert cmd is not None
            path = f"{prefix} {name}".strip()
            if isinstance(cmd, click.Group):
                walk(cmd, path)
            else:
                out[path] = cmd

    walk(main, "")
    return out


def _bad_numbers(t: click.ParamType) -> list[tuple[str, str]]:
    """(value, kind) that a numeric parameter of type `t` must refuse."""
    vals = [("abc", "not a number"), ("", "empty")]
    lo, hi = getattr(t, "min", None), getattr(t, "max", None)
    if isinstance(t, click.types.IntParamType):
        vals += [("1.5", "a fraction"), ("nan", "NaN")]
        if lo is not None:
            vals.append((str(lo - 1), "below the range"))
        if hi is not None:
            vals += [(str(hi + 1), "above the range"), (str(10**30), "huge")]
        if lo is None and hi is None:
            vals += [(str(2**64), "huge"), (str(-(2**64)), "hugely negative")]
    else:
        vals += [("nan", "NaN"), ("inf", "infinite"), ("-inf", "-infinite"), ("1e400", "overflows to inf")]
        if lo is not None:
            vals.append((str(lo - 1.0) if not getattr(t, "min_open", False) else str(lo), "at/below the minimum"))
        if hi is not None:
            vals.append((str(hi + 1.0), "above the maximum"))
    return vals


def bad_values(command: str, param: click.Parameter, box: Sandbox) -> list[tuple[str, str, bool]]:
    """(value, kind, heavy) for one parameter, from its type."""
    t = param.type
    i = box.inputs
    if isinstance(t, ShardLocation):  # a shard folder, or an object store's URL (checked when read)
        t = click.Path(exists=True, file_okay=False)
    if isinstance(param, click.Option) and param.is_flag:
        return []
    if isinstance(t, Resolution):
        return [("0x0", "zero size", False), ("axb", "not numbers", False), ("-5x5", "negative", False),
                ("1x1", "smaller than the zone grid", False), ("100000x100000", "too large for memory", False)]
    if isinstance(t, Components):
        return [("bogus", "unknown component", False), ("od,,zz", "unknown component", False)]
    if isinstance(t, click.types.IntParamType | click.types.FloatParamType):
        if isinstance(t, click.types.FloatParamType) and not isinstance(t, FiniteFloat):
            pytest.fail(f"{command} {param.opts}: a float option without cli.options.FiniteFloat accepts NaN")
        return [(v, k, False) for v, k in _bad_numbers(t)]
    if isinstance(t, click.Choice):
        return [("no-such-choice", "unknown choice", False)]
    if isinstance(t, click.Path):
        if t.exists:
            vals = [(str(i / "missing" / "x"), "missing path", False)]
            if t.dir_okay:
                vals += [(str(i / "empty_dir"), "empty folder", False),
                         (str(i / "garbage_dir"), "folder with a binary manifest", False),
                         (str(i / "poisoned"), "manifest entry outside its folder", False)]
            if t.file_okay:
                vals += [(str(i / "empty.bin"), "empty file", False), (str(i / "binary.bin"), "binary file", False),
                         (str(i / "text.txt"), "text file", False), (str(i / "truncated.h5"), "truncated shard", False)]
            if param.name == "checkpoint":
                vals += [(str(i / "malicious.pt"), "checkpoint with a code payload", False),
                         (str(i / "pickle.pt"), "plain pickle payload", False)]
            return vals
        vals = [(str(i / "blocker" / "x.out"), "output under a regular file", True)]
        if box.readonly is not None:
            vals.append((str(box.readonly / "x.out"), "read-only output", True))
        return vals
    # free text: sensor names, sources, devices, split lists, ...
    return [("", "empty text", False), ("no\x00such", "NUL byte", False),
            ("../../../no/such/thing", "traversal path", False), ("x" * 3000, "3000 characters", False),
            ("nan,nan,nan,nan", "NaN list", False)]


def _fill(args: list[str], box: Sandbox, out: Path) -> list[str]:
    fill = {k: str(v) for k, v in box.files.items()} | {"out": str(out), "copy": str(out / "copy")}
    return [a.format(**fill) for a in args]


def cases(box: Sandbox) -> list[Case]:
    found = []
    for command, cmd in leaf_commands().items():
        if command not in BASE:
            pytest.fail(f"new sub-command {command!r}: add a valid baseline to tests/test_fuzz.py BASE")
        for param in cmd.params:
            if param.name in ("help",) or param.name is None:
                continue
            for value, kind, heavy in bad_values(command, param, box):
                found.append(Case(command, param.name, value, kind, heavy))
    return found


def _invocation(case: Case, cmd: click.Command, box: Sandbox, out: Path) -> list[str]:
    base = list(BASE[case.command])
    drop = DROP_WITH.get((case.command, case.param), [])
    for k in range(0, len(drop), 2):
        at = base.index(drop[k])
        del base[at:at + 1 + (drop[k + 1] is not None)]
    param = next(p for p in cmd.params if p.name == case.param)
    if isinstance(param, click.Argument):
        positional = _positional(cmd, base)
        if positional:
            base[positional[0]] = case.value
        else:
            base.insert(0, case.value)
    else:
        flag = max(param.opts, key=len)
        if flag in base:
            base[base.index(flag) + 1] = case.value
        else:
            base += [flag, case.value]
    return case.command.split() + _fill(base, box, out)


def _positional(cmd: click.Command, tokens: list[str]) -> list[int]:
    """Indices of the positional tokens of a baseline (those no option consumes)."""
    takes_value = {o: not p.is_flag for p in cmd.params if isinstance(p, click.Option) for o in p.opts}
    out, k = [], 0
    while k < len(tokens):
        if tokens[k] in takes_value:
            k += 2 if takes_value[tokens[k]] else 1
            continue
        out.append(k)
        k += 1
    return out


def _names_input(line: str, case: Case, param: click.Parameter) -> bool:
    """Whether the error line names the input: its flag or metavar, its value, or its file."""
    names = [*param.opts, param.name or "", (param.name or "").replace("_", "-"), (param.name or "").upper()]
    value = case.value
    shown = [value, value[:40], repr(value)[1:41], Path(value).name if value else ""]
    return any(n and n in line for n in names) or any(s and s in line for s in shown)


def test_every_sub_command_has_a_baseline_and_is_fuzzed(sandbox):
    all_cases = cases(sandbox)
    commands = {c.command for c in all_cases} | {c for c, cmd in leaf_commands().items() if not cmd.params}
    assert commands == set(leaf_commands()) and set(BASE) == set(leaf_commands())
    assert len(all_cases) > 200


def _selected(box: Sandbox) -> list[Case]:
    every = cases(box)
    cheap = [c for c in every if not c.heavy]
    heavy = [c for c in every if c.heavy]
    rng = np.random.default_rng(SEED)
    pick = sorted(rng.choice(len(heavy), size=min(HEAVY, len(heavy)), replace=False)) if heavy else []
    return cheap + [heavy[k] for k in pick]


@pytest.mark.parametrize("command", sorted(BASE))
def test_fuzz_every_sub_command(command, sandbox, monkeypatch, capfd):
    """One sub-command's cases (parametrized so that `-n 2` spreads the fuzz over both workers)."""
    monkeypatch.chdir(sandbox.work)
    monkeypatch.setenv("DTOFSIM_DATASETS", str(REPO / "datasets.toml"))
    commands = leaf_commands()
    failures: list[str] = []
    ran = accepted = 0
    for n, case in enumerate(_selected(sandbox)):
        if case.command != command:
            continue
        out = sandbox.outs / f"{command.replace(' ', '-')}-{n:04d}"
        out.mkdir()
        cmd = commands[case.command]
        if case.command in WRITES_INTO_INPUT:
            shutil.copytree(sandbox.files["shards"], out / "copy")
        args = _invocation(case, cmd, sandbox, out)
        before = sandbox.snapshot(skip=out)
        result = CliRunner().invoke(main, args)
        after = sandbox.snapshot(skip=out)
        ran += 1
        label = f"{case.command} {case.param}={case.value[:60]!r} ({case.kind})"
        if result.exception is not None and not isinstance(result.exception, SystemExit):
            failures.append(f"{label}: traceback {type(result.exception).__name__}: {result.exception}")
            continue
        if before != after:
            changed = sorted(set(before.items()) ^ set(after.items()))[:4]
            failures.append(f"{label}: wrote outside its output folder: {changed}")
        if sandbox.marker.exists():  # type: ignore[attr-defined]
            failures.append(f"{label}: a checkpoint payload ran")
            sandbox.marker.unlink()  # type: ignore[attr-defined]
        may_accept = (case.command, case.param) in MAY_ACCEPT
        if result.exit_code == 0:
            accepted += 1
            if not may_accept:
                failures.append(f"{label}: accepted (exit 0)")
            continue
        lines = result.output.rstrip("\n").split("\n")
        if not lines[-1].startswith("Error: ") or "Traceback" in result.output:
            failures.append(f"{label}: no one-line error at the end: {result.output[-300:]!r}")
            continue
        param = next(p for p in cmd.params if p.name == case.param)
        if not may_accept and not _names_input(lines[-1], case, param):
            failures.append(f"{label}: the error names neither the input nor its value: {lines[-1][:200]!r}")
    capfd.readouterr()
    print(f"fuzz seed {SEED}: {ran} cases of {command!r}, {len(failures)} failures, {accepted} accepted where allowed")
    assert not failures, f"{len(failures)} of {ran} fuzz cases failed:\n" + "\n".join(failures[:60])

