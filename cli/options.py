"""Option parsers shared by the commands, so one option means one thing everywhere, and the
translation of library errors into the commands' flags."""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Callable, Iterable, Mapping

import click


class RegistryChoice(click.Choice):
    """A `click.Choice` whose choices are a registry's names (`dtofsim.registry`), read when first
    needed: the registry's modules load when the option is parsed or its help printed, not when
    the command's module is imported (so `dtofsim --help` stays fast)."""

    def __init__(self, names: Callable[[], Iterable[str]], case_sensitive: bool = True) -> None:
        self._names = names
        self._cached: tuple[str, ...] | None = None
        self.case_sensitive = case_sensitive

    @property
    def choices(self) -> tuple[str, ...]:  # type: ignore[override]
        if self._cached is None:
            self._cached = tuple(self._names())
        return self._cached


def engines() -> tuple[str, ...]:
    """`--engine` choices: `dtofsim.executor.ENGINES`."""
    from dtofsim.executor import ENGINES

    return ENGINES.names()


def compressions() -> tuple[str, ...]:
    """`--compression` choices: `dtofsim.shards.schema.COMPRESSIONS`."""
    from dtofsim.shards.schema import COMPRESSIONS

    return COMPRESSIONS.names()


def detector_methods() -> tuple[str, ...]:
    """`--detect-method` choices: `dtofsim.detect.base.DETECTORS`."""
    from dtofsim.detect.base import DETECTORS

    return DETECTORS.names()


def mde_priors() -> tuple[str, ...]:
    """MDE priors a command can compute: `dtofsim.mde.PRIORS`."""
    from dtofsim.mde import PRIORS

    return PRIORS.names()


def capture_formats() -> tuple[str, ...]:
    """`sensors fit --format` choices: zone logs (`dtofsim.fit.logs.FORMATS`) and histogram captures
    (`dtofsim.fit.tmf882x.HISTOGRAM_FORMATS`)."""
    from dtofsim.fit.logs import FORMATS
    from dtofsim.fit.tmf882x import HISTOGRAM_FORMATS

    return (*FORMATS, *HISTOGRAM_FORMATS)


def flag_message(exc: BaseException, flags: Mapping[str, str]) -> str:
    """A library error in the terms of the command that called it.

    Library errors name the function's parameters, not flags: a message starts with the parameter
    (`zones /x.csv: no such file`, `source: empty; ...`), hints spell a call (`pass resume=True`,
    `e.g. prior='synthetic'`) or quote the name (`pass ``rgb_shape```). `flags` maps those
    parameter names to the command's options (`{"zones": "--zones"}`); the result reads as if the
    library had named flags: `--zones /x.csv: no such file`, `pass --resume`, `e.g. --prior synthetic`.
    """
    text = str(exc.args[0]) if isinstance(exc, KeyError) and len(exc.args) == 1 else str(exc)  # no quotes
    for name, flag in flags.items():
        n = re.escape(name)
        text = re.sub(rf"^{n}(?=[\s:])", flag, text)
        text = re.sub(rf"(?<![\w-]){n}=True\b", flag, text)
        text = re.sub(rf"(?<![\w-]){n}=(?:'([^']*)'|\"([^\"]*)\"|([^\s,;)]+))",
                      functools.partial(_as_flag, flag), text)
        text = text.replace(f"`{name}`", flag)
    return text


def _as_flag(flag: str, match: re.Match[str]) -> str:
    """`flag VALUE` for a matched `name=VALUE` (VALUE unquoted)."""
    return f"{flag} {next(g for g in match.groups() if g is not None)}"


def library_error(exc: BaseException, flags: Mapping[str, str]) -> click.ClickException:
    """`click.ClickException` (exit status 1) with `flag_message(exc, flags)` (an error of the
    machine, a full disk or a read-only file, in `machine_error`'s words)."""
    text = machine_error(exc) if isinstance(exc, OSError | MemoryError) else None
    return click.ClickException(text if text is not None else flag_message(exc, flags))


def machine_error(err: BaseException) -> str | None:
    """One line for an error of the machine rather than of dtofsim, or None for anything else.

    A full disk is `DiskFullError`'s own message; an OSError that names its file (read-only file
    system, permission, missing folder) is "FILE: reason"; MemoryError says how much was asked."""
    from dtofsim.atomic import WriteError
    from dtofsim.diskspace import DiskFullError, is_enospc

    if isinstance(err, DiskFullError | WriteError):
        return str(err)
    if isinstance(err, MemoryError):
        detail = str(err) or "an allocation failed"
        return (f"out of memory ({detail}); the input or the sizes asked for are larger than this machine "
                "can hold")
    if isinstance(err, OSError) and err.errno is not None:
        if is_enospc(err):
            return f"no space left on the device while writing {err.filename or 'a file'} ({err.strerror})"
        if err.filename is not None:
            where = f"{err.filename} -> {err.filename2}" if err.filename2 else str(err.filename)
            return f"{where}: {err.strerror or err}"
    return None



class FiniteFloat(click.FloatRange):
    """A float option that refuses NaN and ±inf (click's FLOAT and FloatRange accept both: every
    comparison with NaN is false), optionally within a range."""

    name = "float"

    def convert(self, value, param, ctx):
        rv = click.FLOAT.convert(value, param, ctx)
        if not math.isfinite(rv):
            self.fail(f"expected a finite number, got {value!r}", param, ctx)
        return super().convert(rv, param, ctx)


class Seed(click.IntRange):
    """A root seed: an integer with 0 ≤ seed < 2^63 (`dtofsim.seeds.SEED_LIMIT`; 0 is a seed)."""

    name = "seed"

    def __init__(self) -> None:
        from dtofsim.seeds import SEED_LIMIT

        super().__init__(0, SEED_LIMIT - 1)

    def convert(self, value, param, ctx):
        try:
            return super().convert(value, param, ctx)
        except click.BadParameter:
            self.fail(f"expected an integer with 0 ≤ seed < 2^63, got {value!r}", param, ctx)


def frame_index(negative: bool = False) -> click.IntRange:
    """A frame index: 0 ≤ i < 2^63 (frame indices are int64 in shards), or −2^63 ≤ i where
    negative positions count from the end."""
    from dtofsim.seeds import SEED_LIMIT

    return click.IntRange(-SEED_LIMIT if negative else 0, SEED_LIMIT - 1)


class Resolution(click.ParamType):
    """`WxH` → (width, height) in pixels, both ≥ 1 (the sensor's zone grid and the memory left set
    the real floor and ceiling: `dtofsim.generate.resources.check_frame`)."""

    name = "WxH"

    def convert(self, value, param, ctx):
        if isinstance(value, tuple):
            return value
        try:
            w, h = (int(v) for v in str(value).lower().split("x"))
        except ValueError:
            self.fail(f"expected WxH such as 640x480, got {value!r}", param, ctx)
        if w < 1 or h < 1:
            self.fail(f"sizes must be positive, got {value!r}", param, ctx)
        return (w, h)


class Components(click.ParamType):
    """`od,sr` → the realism components in the paper's order; '' or 'none' → () (physics only)."""

    name = "LIST"

    def convert(self, value, param, ctx):
        from dtofsim.sim.presets import all_components

        if isinstance(value, tuple):
            return value
        parts = tuple(p.strip() for p in str(value).split(",") if p.strip())
        if parts in ((), ("none",)):
            return ()
        known = all_components()
        bad = [p for p in parts if p not in known]
        if bad:
            self.fail(f"unknown component(s) {bad}; choose from {','.join(known)} (or 'none')", param, ctx)
        return tuple(c for c in known if c in parts)


def parse_resolution(ctx: click.Context | None, param: click.Parameter | None,
                     value: str | None) -> tuple[int, int] | None:
    """`--resolution WxH` → (width, height) in pixels, both ≥ 1; None when not given."""
    if value is None or value == "":
        return None
    return Resolution().convert(value, param, ctx)


def parse_components(ctx: click.Context | None, param: click.Parameter | None,
                     value: str | None) -> tuple[str, ...] | None:
    """`--components od,sr` → the names in the paper's order; '' or 'none' → () (physics only);
    None when not given (the preset's own components)."""
    if value is None:
        return None
    return Components().convert(value, param, ctx)
