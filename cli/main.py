"""`dtofsim` entry point: a click group whose sub-commands load lazily.

Each sub-command lives in its own module of this package; importing it only when it runs keeps
`dtofsim --help` fast (torch, mitsuba and ray are imported by the commands that need them).
"""

from __future__ import annotations

import importlib
import importlib.util

import click

# command name -> "module:attribute" inside dtofsim.cli
COMMANDS: dict[str, str] = {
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
}


class LazyGroup(click.Group):
    """A group that imports a sub-command's module the first time it is used."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(name for name in COMMANDS if self._available(name))

    @staticmethod
    def _available(name: str) -> bool:
        module = COMMANDS[name].split(":")[0]
        return importlib.util.find_spec(f"{__package__}.{module}") is not None

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in COMMANDS or not self._available(name):
            return None
        module, attr = COMMANDS[name].split(":")
        return getattr(importlib.import_module(f"{__package__}.{module}"), attr)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="dtofsim")
def main() -> None:
    """Simulate lightweight dToF sensors and build RGB-guided depth-completion data."""


if __name__ == "__main__":
    main()
