"""Reading the TOML files users hand us (profiles, job files, ablation configs): one reader, so
every one of them turns a binary, UTF-16, NUL-laden, malformed or absurdly nested file into one
error naming the file, never a UnicodeDecodeError or a RecursionError (issue 19 §2).

TOML files are UTF-8 (toml.io, "Spec"); a UTF-8 byte-order mark is dropped. Nothing here imports
the rest of dtofsim, so the records (`dtofsim.profile`) can use it.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

__all__ = ["MAX_TOML_BYTES", "parse_toml", "read_toml", "read_toml_text"]

MAX_TOML_BYTES = 16 << 20
"""Larger than any configuration file: a profile with 65536-sample tables is about 1 MB."""


def read_toml_text(path: str | Path, what: str, error: type[Exception] = ValueError) -> str:
    """The UTF-8 text of the TOML file at `path`; `error` naming the file otherwise. `what` says
    what the file should be ("a sensor profile"), for the message."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_TOML_BYTES:
            raise error(f"{path}: {size:,} bytes; {what} is a TOML file of at most {MAX_TOML_BYTES >> 20} MB")
        raw = path.read_bytes()
    except OSError as exc:
        raise error(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if raw[:2] in (b"\xff\xfe", b"\xfe\xff"):
        raise error(f"{path}: is UTF-16 encoded; save {what} as UTF-8 (TOML files are UTF-8)")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not a text file in UTF-8 (byte {exc.start} is 0x{raw[exc.start]:02x}); "
                    f"{what} is a UTF-8 TOML file") from None
    if "\x00" in text:
        raise error(f"{path}: contains NUL bytes (a binary file, or UTF-16 without a byte-order mark); "
                    f"{what} is a UTF-8 TOML file")
    return text


def parse_toml(text: str, where: str, error: type[Exception] = ValueError) -> dict[str, Any]:
    """`tomllib.loads(text)`; `error` naming `where` for malformed TOML and for nesting deeper
    than the parser's recursion (tomllib recurses once per nested array or inline table)."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{where}: not valid TOML: {exc}") from None
    except RecursionError:
        raise error(f"{where}: not valid TOML here: arrays or inline tables nested too deeply") from None


def read_toml(path: str | Path, what: str, error: type[Exception] = ValueError) -> dict[str, Any]:
    """`read_toml_text` + `parse_toml`."""
    return parse_toml(read_toml_text(path, what, error), str(path), error)
