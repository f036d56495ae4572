"""Option parsers shared by the commands, so one option means one thing everywhere, and the
translation of library errors into the commands' flags."""

from __future__ import annotations

import functools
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
    text = str(exc)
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
    """`click.ClickException` (exit status 1) with `flag_message(exc, flags)`."""
    return click.ClickException(flag_message(exc, flags))


def parse_resolution(ctx: click.Context | None, param: click.Parameter | None,
                     value: str | None) -> tuple[int, int] | None:
    """`--resolution WxH` → (width, height) in pixels, both ≥ 1; None when not given."""
    if value is None or value == "":
        return None
    try:
        w, h = (int(v) for v in value.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"expected WxH such as 640x480, got {value!r}") from None
    if w < 1 or h < 1:
        raise click.BadParameter(f"sizes must be positive, got {value!r}")
    return (w, h)


def parse_components(ctx: click.Context | None, param: click.Parameter | None,
                     value: str | None) -> tuple[str, ...] | None:
    """`--components od,sr` → the names in the paper's order; '' or 'none' → () (physics only);
    None when not given (the preset's own components)."""
    from dtofsim.sim.presets import all_components

    if value is None:
        return None
    parts = tuple(p.strip() for p in value.split(",") if p.strip())
    if parts in ((), ("none",)):
        return ()
    known = all_components()
    bad = [p for p in parts if p not in known]
    if bad:
        raise click.BadParameter(f"unknown component(s) {bad}; choose from {','.join(known)} (or 'none')")
    return tuple(c for c in known if c in parts)
