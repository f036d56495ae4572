"""Option parsers shared by the commands, so one option means one thing everywhere."""

from __future__ import annotations

import click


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
