"""Where a profile came from: the provenance blocks at the head of its TOML, and whether captures
fitted to it are of the same device.

Each tool that writes a profile (`dtofsim sensors fit`, `dtofsim sensors new`) puts one comment
block on top, beginning "# <Verb> by `dtofsim <tool>`" and ending "# end of `dtofsim <tool>`
provenance". `write_provenance` replaces the block the same tool wrote before, so fitting a copy
of a fitted profile never stacks headers, and keeps everything else: other tools' blocks, the
profile's own comments, every field.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..profile import SensorProfile

__all__ = ["device_mismatch", "read_provenance", "write_provenance"]

_LEGACY_END = {"sensors fit": "# Valid-but-wrong returns"}
"""How blocks written before the end marker existed end (the fit's last line then)."""


def _start(tool: str) -> re.Pattern[str]:
    return re.compile(rf"^# \w+ by `dtofsim {re.escape(tool)}`")


def _end(tool: str) -> str:
    return f"# end of `dtofsim {tool}` provenance"


def _blocks(lines: list[str], tool: str) -> list[tuple[int, int]]:
    """[start, stop) line ranges of `tool`'s blocks in `lines`."""
    start, end, legacy = _start(tool), _end(tool), _LEGACY_END.get(tool)
    out = []
    i = 0
    while i < len(lines):
        if not start.match(lines[i]):
            i += 1
            continue
        run = i + 1  # the comment lines that follow the start
        while run < len(lines) and lines[run].startswith("#"):
            run += 1
        ends = [j for j in range(i + 1, run) if lines[j].strip() == end]
        olds = [j for j in range(i + 1, run) if legacy and lines[j].startswith(legacy)]
        stop = ends[0] + 1 if ends else (olds[0] + 1 if olds else i + 1)
        out.append((i, stop))
        i = stop
    return out


def read_provenance(text: str, tool: str) -> list[str]:
    """The comment lines (without "# ") of `tool`'s block in `text`; [] when it has none."""
    lines = text.splitlines()
    found = _blocks(lines, tool)
    if not found:
        return []
    a, b = found[0]
    return [ln[2:] if ln.startswith("# ") else ln.lstrip("#") for ln in lines[a:b] if ln.strip() != _end(tool)]


def write_provenance(text: str, tool: str, lines: Sequence[str]) -> str:
    """`text` with `lines` (comment text; a leading "# " is optional) as `tool`'s provenance block
    on top, in place of any block `tool` wrote before; every other line is kept.

    The first line must begin "<Verb> by `dtofsim <tool>`" so the next write finds the block."""
    body = [ln if ln.startswith("#") else f"# {ln}" for ln in lines]
    if not body or not _start(tool).match(body[0]):
        raise ValueError(f"lines: the first line must begin '<Verb> by `dtofsim {tool}`', got {body[:1]!r}")
    old = text.splitlines()
    drop = {k for a, b in _blocks(old, tool) for k in range(a, b)}
    kept = [ln for k, ln in enumerate(old) if k not in drop]
    return "\n".join([*body, _end(tool), *kept]) + "\n"


def _model(device: str) -> str:
    """The model code of a device description ("ST VL53L5CX" → "vl53l5cx"): its last word with a digit."""
    words = [w for w in re.findall(r"[A-Za-z0-9][A-Za-z0-9-]*", device) if any(c.isdigit() for c in w)]
    return re.sub(r"[^a-z0-9]", "", (words[-1] if words else device).lower())


def device_mismatch(device: str, profile: SensorProfile) -> str | None:
    """A warning when captures of `device` (what the capture format says, e.g. "ST VL53L5CX") are
    fitted on a profile whose name, description and reference name another sensor; None when they
    name the same model or the captures do not say."""
    model = _model(device) if device else ""
    if not model:
        return None
    said = re.sub(r"[^a-z0-9]", "", f"{profile.name} {profile.description} {profile.reference}".lower())
    if model in said:
        return None
    return (f"the captures are of an {device}, but the base profile {profile.name!r} is of another device "
            f"({profile.description!r}): the fit puts the {device}'s photon budget and noise into it")
