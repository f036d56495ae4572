"""`dtofsim` entry point: a click group whose sub-commands load lazily.

Each sub-command lives in its own module of this package, registered in `COMMANDS` as
"module:attribute" and imported only when it is looked up (torch, mitsuba and ray are imported by
the commands that need them).
"""

from __future__ import annotations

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


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="dtofsim")
def main() -> None:
    """Simulate lightweight dToF sensors and build RGB-guided depth-completion data."""


if __name__ == "__main__":
    main()
