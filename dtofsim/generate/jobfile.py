"""Job files: every option of `dtofsim generate` in one TOML file (`--config job.toml`).

A job file holds the command's options as top-level keys, named as the options with `-` → `_`
(`shard_size`, `datasets_file`, `no_histogram`, `units_to_m`; `out` for `--out`); flags given on
the command line override the file, and an unknown key is refused naming the file and the key.
Relative paths in the file (`out`, `datasets_file`, a `scene:` source, a sensor `.toml`) are read
relative to the file's folder, so a job file travels with its assets.

The manifest stores the *resolved* job (`resolved_job`: every option that shapes the content,
paths absolute) so a dataset is reproduced from one file: `dtofsim generate --config
DIR/manifest.json --out NEW` reads it back. For such runs the shards' `command` attribute is the
job's canonical command line (`canonical_command`, without `--out` and the run-only options), so a
regenerated shard is byte-identical to the original.
"""

from __future__ import annotations

import json
import shlex
from pathlib import Path
from typing import Any

__all__ = ["CONTENT_KEYS", "RUN_KEYS", "canonical_command", "load_job_file"]

CONTENT_KEYS = ("sensor", "source", "frames", "seed", "resolution", "shard_size", "preset", "components",
                "datasets_file", "compression", "no_histogram", "spp", "views", "units_to_m")
"""Options the shard content depends on: what `resolved_job` stores."""
RUN_KEYS = ("out", "workers", "engine", "address", "resume", "quiet")
"""Options of one run (where, how many processes, progress): accepted in a job file, not stored."""
_PATH_KEYS = ("out", "datasets_file")


def _resolve_paths(data: dict[str, Any], base: Path) -> dict[str, Any]:
    out = dict(data)
    for key in _PATH_KEYS:
        if isinstance(out.get(key), str) and out[key] and "://" not in out[key] \
                and not Path(out[key]).expanduser().is_absolute():  # an object store's URL stays as it is
            out[key] = str((base / out[key]).resolve())
    source = out.get("source")
    if isinstance(source, str) and source.startswith("scene:"):
        p = Path(source[len("scene:"):]).expanduser()
        out["source"] = f"scene:{p if p.is_absolute() else (base / p).resolve()}"
    sensor = out.get("sensor")
    if isinstance(sensor, str) and sensor.endswith(".toml") and not Path(sensor).expanduser().is_absolute():
        out["sensor"] = str((base / sensor).resolve())
    return out


def load_job_file(path: str | Path, allowed: set[str]) -> dict[str, Any]:
    """The options of a job file (TOML, or a shard directory's manifest.json: its `resolved_job`).

    Raises ValueError naming the file (and the key) for unreadable files and unknown keys."""
    from ..tomlfile import parse_toml, read_toml_text

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"path {path}: no such file")
    text = read_toml_text(path, "a job file (or a manifest.json)")
    if path.suffix == ".json":
        try:
            data = json.loads(text)
        except (json.JSONDecodeError, RecursionError) as err:
            raise ValueError(f"{path}: not valid JSON ({err})") from None
        job = data.get("resolved_job") if isinstance(data, dict) else None
        if not isinstance(job, dict):
            raise ValueError(f"{path}: no 'resolved_job' object (a manifest written by `dtofsim generate` "
                             "from this version on stores it)")
        data = job
    else:
        data = parse_toml(text, str(path))
    for key, value in data.items():
        if isinstance(value, dict):
            raise ValueError(f"{path}: key {key!r} is a table; job files hold plain values at the top level")
        if key not in allowed:
            near = [k for k in sorted(allowed) if k.replace("_", "") == key.replace("-", "").replace("_", "")]
            hint = f"; did you mean {near[0]!r}?" if near else f"; known keys: {', '.join(sorted(allowed))}"
            raise ValueError(f"{path}: unknown key {key!r}{hint}")
    return _resolve_paths(data, path.resolve().parent)


def resolved_job(values: dict[str, Any]) -> dict[str, Any]:
    """The content options of a run (every option but `RUN_KEYS` and `config`) as JSON values,
    paths absolute: what the manifest stores. `CONTENT_KEYS` come first, options added later after."""
    keys = [k for k in CONTENT_KEYS if k in values]
    keys += sorted(k for k in values if k not in CONTENT_KEYS and k not in RUN_KEYS and k not in ("config", "out_dir"))
    out: dict[str, Any] = {}
    for key in keys:
        value = values[key]
        if key == "resolution" and value is not None:
            value = f"{value[0]}x{value[1]}"
        elif isinstance(value, tuple | set):
            value = sorted(value) if isinstance(value, set) else list(value)
        elif (key == "datasets_file" and value is not None) or (
                key == "sensor" and isinstance(value, str) and value.endswith(".toml")):
            value = str(Path(value).resolve())
        elif key == "source" and isinstance(value, str) and value.startswith("scene:"):
            value = f"scene:{Path(value[len('scene:'):]).expanduser().resolve()}"
        out[key] = value
    return out


def canonical_command(job: dict[str, Any]) -> str:
    """`dtofsim generate` with the resolved job's options in a fixed order (no --out, no run options)."""
    parts = ["dtofsim", "generate"]
    order = [k for k in CONTENT_KEYS if k in job] + sorted(k for k in job if k not in CONTENT_KEYS)
    for key, value in ((k, job[k]) for k in order):
        if value is None or value is False or (key, value) in (("views", "fixed"), ("units_to_m", 1.0)):
            continue
        opt = "--" + key.replace("_", "-")
        if value is True:
            parts.append(opt)
        elif isinstance(value, list):
            parts += [opt, ",".join(value) or "none"]
        else:
            parts += [opt, str(value)]
    return shlex.join(parts)
