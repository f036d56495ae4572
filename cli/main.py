"""`dtofsim` entry point: a click group whose sub-commands load lazily.

Each sub-command lives in its own module of this package, registered in `COMMANDS` as
"module:attribute" and imported only when it is looked up (torch, mitsuba and ray are imported by
the commands that need them).
"""

from __future__ import annotations

import os
from typing import Any

import click

from dtofsim.registry import Registry

COMMANDS: Registry[click.Command] = Registry("command")
"""Sub-command name → its click command (imported on first lookup)."""

for _name, _target in {
    "sensors": "sensors_cmd:sensors",
    "simulate": "simulate_cmd:simulate",
    "generate": "generate_cmd:generate",
    "shards": "shards_cmd:shards",
    "export": "export_cmd:export",
    "preview": "preview_cmd:preview",
    "render": "render_cmd:render",
    "datasets": "datasets_cmd:datasets",
    "detect": "detect_cmd:detect",
    "train": "train_cmd:train",
    "eval": "eval_cmd:eval_",
    "predict": "predict_cmd:predict",
    "ablate": "ablate_cmd:ablate",
}.items():
    COMMANDS.add_lazy(_name, f"{__package__}.{_target}")


class LazyGroup(click.Group):
    """A group that imports a sub-command's module the first time it is used."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS.names())

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in COMMANDS:
            return None  # click then says "No such command"
        return COMMANDS[name]

    def resolve_command(self, ctx: click.Context, args: list[str]) -> Any:
        name, cmd, rest = super().resolve_command(ctx, args)
        ctx.meta["dtofsim.argv"] = list(rest)  # what follows the sub-command, for `invoke`'s messages
        return name, cmd, rest

    def invoke(self, ctx: click.Context) -> Any:
        """Run the sub-command; what the machine refuses (a full disk, a read-only or missing
        path, memory) ends as one line naming the file instead of a traceback. Programming errors
        keep their traceback; `DTOFSIM_TRACEBACK=1` keeps it for these too."""
        try:
            return super().invoke(ctx)
        except (click.ClickException, click.exceptions.Exit, click.Abort):
            raise
        except (OSError, MemoryError) as err:
            from .options import machine_error

            message = machine_error(err)
            if message is None or os.environ.get("DTOFSIM_TRACEBACK"):
                raise
            name = ctx.invoked_subcommand or "dtofsim"
            rest = ctx.meta.get("dtofsim.argv", [])
            if name in COMMANDS and isinstance(COMMANDS[name], click.Group) and rest:  # `shards convert`
                name += f" {rest[0]}"
            raise click.ClickException(f"{name}: {message}") from err


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="dtofsim")
def main() -> None:
    """Simulate lightweight dToF sensors and build RGB-guided depth-completion data."""


if __name__ == "__main__":
    main()
