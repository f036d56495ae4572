"""The CLI as a user meets it: every command documents every option; sensors and simulate work."""

from __future__ import annotations

import click
import pytest
from click.testing import CliRunner

from dtofsim.cli.main import COMMANDS, main


def _walk(cmd: click.Command, path: str):
    yield path, cmd
    if isinstance(cmd, click.Group):
        ctx = click.Context(cmd)
        for name in cmd.list_commands(ctx):
            yield from _walk(cmd.get_command(ctx, name), f"{path} {name}")


def test_every_mapped_command_exists() -> None:
    ctx = click.Context(main)
    assert sorted(main.list_commands(ctx)) == sorted(COMMANDS)


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_option_has_help(name: str) -> None:
    cmd = main.get_command(click.Context(main), name)
    for path, sub in _walk(cmd, name):
        assert sub.help or sub.short_help, f"`dtofsim {path}` has no help text"
        for p in sub.params:
            if isinstance(p, click.Option) and p.name not in ("help",):
                assert p.help, f"`dtofsim {path}` option {p.opts} has no help"
        res = CliRunner().invoke(main, [*path.split(), "--help"])
        assert res.exit_code == 0, res.output


def test_sensors_list_show_check(tmp_path) -> None:
    r = CliRunner().invoke(main, ["sensors", "list"])
    assert r.exit_code == 0 and "vl53l5cx" in r.output and "phone-40x30" in r.output
    r = CliRunner().invoke(main, ["sensors", "show", "l515-30x40"])
    assert r.exit_code == 0 and "histogram.bin_width_ps" in r.output and "ps" in r.output
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\ndescription = "y"\n[zones]\nrows = 0\n')
    r = CliRunner().invoke(main, ["sensors", "check", str(bad)])
    assert r.exit_code != 0 and "zones.rows" in r.output and str(bad) in r.output


def test_simulate_command_writes_measurement_and_preview(tmp_path) -> None:
    out, png = tmp_path / "m.npz", tmp_path / "p.png"
    r = CliRunner().invoke(main, ["simulate", "--sensor", "vl53l5cx", "--source", "synthetic", "--resolution", "160x120",
                                  "--out", str(out), "--preview", str(png)])
    assert r.exit_code == 0, r.output
    assert "8×8 zones" in r.output and out.is_file() and png.stat().st_size > 1000
    import numpy as np

    z = np.load(out)
    assert z["zone_depth"].shape == (8, 8) and z["sparse"].shape == (120, 160)


def test_library_errors_name_parameters_and_the_cli_names_its_flags(tmp_path) -> None:
    """Library errors name the function's parameters (issue 10); each command translates them."""
    from dtofsim.cli.options import flag_message
    from dtofsim.sources import open_source

    with pytest.raises(ValueError) as exc:
        open_source("synthetic", root_seed=0, views="random")
    assert str(exc.value).startswith("views applies") and "source='synthetic'" in str(exc.value)
    flags = {"views": "--views", "source": "--source", "resume": "--resume", "out_dir": "--out"}
    assert flag_message(exc.value, flags) == "--views applies to scene:PATH sources only, not --source synthetic"
    assert flag_message(ValueError("/x: pass resume=True, or choose another `out_dir`"), flags) == \
        "/x: pass --resume, or choose another --out"
    assert flag_message(ValueError("out_dir '/a b': (out_dir='/a b')"), flags) == "--out '/a b': (--out /a b)"
    assert flag_message(ValueError("sources only"), flags) == "sources only"  # no partial words
    r = CliRunner().invoke(main, ["generate", "--sensor", "vl53l5cx", "--source", "", "--frames", "1", "--seed", "0",
                                  "--out", str(tmp_path / "o")])
    assert r.exit_code == 1 and "--source: empty" in r.output, r.output
