"""Defaults that work (issue 24 §4): `train`'s default `--prior shard` on fresh `generate` output
is checked before anything is built or written."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from dtofsim.cli.main import main
from dtofsim.generate.job import GenerateSpec, run_generate

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    """Fresh `generate` output: no mde_inv stored."""
    root = tmp_path_factory.mktemp("fresh")
    spec = GenerateSpec(sensor="vl53l5cx", source="synthetic", frames=2, seed=1, shard_size=1, resolution=(64, 48))
    run_generate(spec, root / "shards", progress=False, command="")
    return root / "shards"


def test_train_default_prior_on_fresh_shards_says_which_modes_they_support(fresh, tmp_path) -> None:
    run = tmp_path / "run"
    r = CliRunner().invoke(main, ["train", "--shards", str(fresh), "--steps", "1", "--out", str(run)])
    assert r.exit_code == 1, r.output
    assert "--prior shard" in r.output and "shard-00000.h5 and 1 more store no MDE prior" in r.output
    assert "--prior none or --prior synthetic" in r.output
    assert "Traceback" not in r.output
    assert not run.exists()  # checked before the model was built or config.json written


def test_train_library_checks_the_prior_first(fresh, tmp_path) -> None:
    from dtofsim.data import ShardDataset
    from dtofsim.model.datasets import prior_modes
    from dtofsim.model.train import TrainConfig, Trainer

    ds = ShardDataset(fresh)
    modes, missing = prior_modes(ds)
    assert modes == ("none", "synthetic") and [p.rpartition("/")[2] for p in missing] == ["shard-00000.h5", "shard-00001.h5"]
    with pytest.raises(ValueError, match=r"prior='shard': train_set .*prior='none' or prior='synthetic'"):
        Trainer(TrainConfig(model="tiny", steps=1, prior="shard"), ds, None, tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_a_stored_prior_makes_the_shard_mode_available(fresh, tmp_path) -> None:
    import shutil

    from dtofsim import mde
    from dtofsim.data import ShardDataset
    from dtofsim.mde.store import add_prior_to_shards
    from dtofsim.model.datasets import check_prior, prior_modes

    copy = tmp_path / "with-prior"
    shutil.copytree(fresh, copy)
    add_prior_to_shards(copy, mde.load("synthetic"), seed=0)
    ds = ShardDataset(copy)
    assert prior_modes(ds) == (("none", "shard", "synthetic"), [])
    check_prior(ds, "shard")  # no error


def test_eval_default_prior_on_fresh_shards_is_refused_up_front(fresh, tmp_path) -> None:
    r = CliRunner().invoke(main, ["train", "--shards", str(fresh), "--steps", "1", "--prior", "none", "--batch-size",
                                  "1", "--config", "tiny", "--out", str(tmp_path / "run")])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(main, ["eval", "--checkpoint", str(tmp_path / "run" / "best.pt"), "--shards", str(fresh)])
    assert r.exit_code == 1 and "store no MDE prior" in r.output, r.output
    assert "--prior none or --prior synthetic" in r.output
    r = CliRunner().invoke(main, ["eval", "--checkpoint", str(tmp_path / "run" / "best.pt"), "--shards", str(fresh),
                                  "--prior", "synthetic", "--max-items", "1"])
    assert r.exit_code == 0, r.output


def test_tests_that_need_shared_data_skip_with_one_wording() -> None:
    """Issue 24 §4: the skip reasons of tests that need ../shared were worded three ways; every
    such test now goes through `sharedkit` (the `shared_data` fixture or `needs_shared`)."""
    import re
    from pathlib import Path

    from sharedkit import SHARED_DATA, skip_reason

    assert skip_reason(SHARED_DATA / "dtof" / "x") == (
        "needs ../shared/data/dtof/x (real data beside the project's checkout; absent in a user's clone)")
    offenders = []
    for path in sorted(Path(__file__).parent.glob("*.py")):
        if path.name == "sharedkit.py":
            continue
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if re.search(r"skipif\(|pytest\.skip\(", line) and re.search(r"shared|SHARED", line) \
                    and "skip_reason" not in line:
                offenders.append(f"{path.name}:{n}: {line.strip()}")
    assert not offenders, offenders


def test_simulate_prints_a_short_header_and_the_configuration_on_request() -> None:
    """Issue 24 §4: `simulate` printed a ~900-character configuration line before its table."""
    args = ["simulate", "--sensor", "vl53l5cx", "--source", "synthetic", "--resolution", "80x60"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    assert max(len(line) for line in r.output.splitlines()) < 110
    assert r.output.startswith("synthetic[0] through vl53l5cx, preset depthor++, seed 0, frame 0")
    assert "zones," in r.output and "od(" not in r.output
    r = CliRunner().invoke(main, [*args, "--verbose"])
    assert r.exit_code == 0, r.output
    lines = r.output.splitlines()
    assert "  components:" in lines and any(line.startswith("    od(max_shift_zones=") for line in lines)
    assert "    reports=perpendicular" in lines and "  physics=gt" in lines


def test_config_lines_split_only_outside_brackets() -> None:
    from dtofsim.cli.simulate_cmd import config_lines

    assert config_lines("a=1; c=[x(p=(1, 2), q=3), y(r=4); s=t]; b=2") == [
        "a=1", "c:", "  x(p=(1, 2), q=3)", "  y(r=4)", "  s=t", "b=2"]
