"""`dtofsim ablate`: strict config validation, a tiny end-to-end ablation, and resume."""

from __future__ import annotations

import csv
import json
import tomllib
from pathlib import Path

import pytest
from click.testing import CliRunner

from dtofsim.ablation.config import ConfigError, load_config, parse_config
from dtofsim.ablation.runner import AblationError, check_no_overlap, run_ablation
from dtofsim.shards.manifest import Manifest

REPO = Path(__file__).resolve().parents[1]

TINY = """
seeds = [0]
[ablation]
name = "tiny"
sensor = "vl53l5cx"
[train]
source = "synthetic"
frames = 6
val_frames = 2
resolution = "64x48"
shard_size = 4
simulate = "stored"
[test]
kind = "generated"
source = "synthetic"
frames = 3
seed = 1000
preset = "depthor++"
[model]
config = "tiny"
[budget]
steps = 2
batch_size = 2
eval_batch_size = 3
[run]
baselines = false
[[variants]]
name = "Standard"
preset = "depthor++"
components = ["od", "sr", "ce", "ra"]
[[variants]]
name = "w/o SR"
preset = "depthor++"
components = ["od", "ce", "ra"]
"""

EXTRA_VARIANT = """
[[variants]]
name = "Deltar"
preset = "deltar"
"""


def _write(tmp: Path, text: str, name: str = "abl.toml") -> Path:
    p = tmp / name
    p.write_text(text)
    return p


def _doc(**edits: object) -> dict:
    data = tomllib.loads(TINY)
    for dotted, value in edits.items():
        section, key = dotted.split("__")
        data[section][key] = value
    return data


# ---------------------------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------------------------


def test_unknown_key_names_file_and_key(tmp_path: Path) -> None:
    p = _write(tmp_path, TINY.replace('[model]\nconfig = "tiny"', '[model]\nconfig = "tiny"\nlayers = 3'))
    with pytest.raises(ConfigError, match=r"abl\.toml.*\[model\] unknown key 'layers'"):
        load_config(p)


def test_unknown_top_level_and_variant_key(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="unknown key 'epochs' at top level"):
        load_config(_write(tmp_path, "epochs = 3\n" + TINY))
    with pytest.raises(ConfigError, match=r"\[variants\[2\]\] unknown key 'preset_name'"):
        load_config(_write(tmp_path, TINY + '[[variants]]\nname = "x"\npreset_name = "mipi"\n'))


def test_bad_variant_preset(tmp_path: Path) -> None:
    p = _write(tmp_path, TINY + '[[variants]]\nname = "Bogus"\npreset = "nosuch"\n')
    with pytest.raises(ConfigError, match=r"abl\.toml: variants\[2\] \('Bogus'\)\.preset: unknown preset 'nosuch'"):
        load_config(p)


def test_components_with_baseline_preset(tmp_path: Path) -> None:
    p = _write(tmp_path, TINY + '[[variants]]\nname = "Deltar+RA"\npreset = "deltar"\ncomponents = ["ra"]\n')
    with pytest.raises(ConfigError, match="complete public simulation"):
        load_config(p)
    # an empty list is allowed: nothing on top of the baseline
    ok = load_config(_write(tmp_path, TINY + '[[variants]]\nname = "Deltar"\npreset = "deltar"\ncomponents = []\n'))
    assert ok.variants[-1].preset == "deltar"


def test_type_and_value_errors_name_the_key() -> None:
    with pytest.raises(ConfigError, match=r"budget\.steps: expected an integer >= 1, got 0"):
        parse_config(_doc(budget__steps=0), "x.toml")
    with pytest.raises(ConfigError, match=r"train\.frames: expected an integer, got '6'"):
        parse_config(_doc(train__frames="6"), "x.toml")
    with pytest.raises(ConfigError, match=r"model\.config: 'huge' is not one of"):
        parse_config(_doc(model__config="huge"), "x.toml")
    with pytest.raises(ConfigError, match=r"test\.components: unknown component"):
        parse_config(_doc(test__components=["od", "xx"]), "x.toml")
    with pytest.raises(ConfigError, match=r"train\.resolution"):
        parse_config(_doc(train__resolution="64by48"), "x.toml")
    data = tomllib.loads(TINY)
    data["seeds"] = [0, 0]
    with pytest.raises(ConfigError, match="repeated seed"):
        parse_config(data, "x.toml")
    data = tomllib.loads(TINY)
    data["variants"][1]["name"] = "Standard"
    with pytest.raises(ConfigError, match="'Standard' is used twice"):
        parse_config(data, "x.toml")


def test_same_seed_train_and_test_is_refused() -> None:
    with pytest.raises(ConfigError, match="test frames would be the training frames"):
        parse_config(_doc(test__seed=0), "x.toml")


def test_test_resolution_defaults_to_training() -> None:
    cfg = parse_config(_doc(), "x.toml")
    assert cfg.test.resolution == cfg.train_resolution == (64, 48)


@pytest.mark.parametrize("name", ["quick.toml", "paper.toml"])
def test_shipped_configs_parse(name: str) -> None:
    cfg = load_config(REPO / "ablations" / name)
    names = [v.name for v in cfg.variants]
    assert names == ["Standard", "w/o RA", "w/o OD", "w/o SR", "w/o RA+OD", "w/o OD+SR", "Deltar", "MIPI"]
    comps = {v.name: v.resolved_components() for v in cfg.variants}
    assert comps["Standard"] == ("od", "sr", "ce", "ra")
    assert comps["w/o RA+OD"] == ("sr", "ce")
    assert comps["w/o OD+SR"] == ("ce", "ra")


# ---------------------------------------------------------------------------------------------
# end to end
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ablation(tmp_path_factory: pytest.TempPathFactory):
    tmp = tmp_path_factory.mktemp("ablate")
    cfg_path = _write(tmp, TINY)
    out = tmp / "out"
    result = run_ablation(cfg_path, out, progress=False, log=lambda m: None)
    return cfg_path, out, result


def test_end_to_end_writes_every_output(ablation) -> None:
    _, out, result = ablation
    assert sorted(result.trained) == [("Standard", 0), ("w/o SR", 0)] and result.skipped == []
    for name in ("results.csv", "results.json", "results.md", "results.png", "ablation.json"):
        assert (out / name).is_file(), name
    assert (out / "results.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert [r["variant"] for r in rows] == ["Standard", "w/o SR"]
    for r in rows:
        assert 0.0 <= float(r["d1"]) <= 1.0 and float(r["rmse"]) > 0
    md = (out / "results.md").read_text()
    assert "train: Standard = depthor++ [od,sr,ce,ra]; w/o SR = depthor++ [od,ce,ra]" in md
    assert "test: depthor++ [od,sr,ce,ra] seed 1000 on synthetic 48×64" in md
    # Standard trains on the test simulation: the loud warning, and only for it
    assert "WARNING: variant 'Standard' trains on the test simulation" in md
    assert "'w/o SR' trains on the test simulation" not in md
    header = md.splitlines()
    assert any(line.startswith("| Variant | Training simulation | δ1 ↑ | δ2 ↑ | Rel ↓ | RMSE ↓ | log10 ↓ | EWMAE ↓")
               for line in header)
    # each run keeps its per-frame test metrics; the report pairs them with Standard's
    per_frame = json.loads((out / "runs" / "w-o-sr" / "seed-0" / "test_per_frame.json").read_text())
    assert per_frame["test_frames"] == 3 and len(per_frame["metrics"]["rmse"]) == 3
    assert "Paired differences from 'Standard'" in md and "| w/o SR | " in md
    doc = json.loads((out / "results.json").read_text())
    assert [r["metric"] for r in doc["paired"]["rows"]] == ["rmse", "d1", "rel", "ewmae"]
    assert doc["summary"]["Standard"]["rmse"]["n"] == 1
    assert doc["summary"]["Standard"]["rmse"]["mean"] == pytest.approx(float(rows[0]["rmse"]), rel=1e-5)


def test_run_records_exact_configuration(ablation) -> None:
    _, out, _ = ablation
    rec = json.loads((out / "runs" / "w-o-sr" / "seed-0" / "run.json").read_text())
    assert rec["variant"]["components"] == ["od", "ce", "ra"]
    assert "preset=depthor++" in rec["train_simulation"] and "od" in rec["train_simulation"]
    assert "sr" not in rec["train_simulation"].split("components=")[1].split("(")[0].lower().replace("shift", "")
    assert rec["config"]["steps"] == 2 and rec["seed"] == 0
    train_dir = Path(rec["train_shards"]["dir"])
    man = Manifest.load(train_dir)
    assert rec["train_shards"]["shards"] == {n: r.sha256 for n, r in man.shards.items()}
    assert man.job["components"] == ["od", "ce", "ra"] and man.job["frames"] == 8
    test_dir = Path(rec["test_shards"]["dir"])
    assert Manifest.load(test_dir).job["seed"] == 1000
    assert rec["result"]["checkpoint"] == "best.pt"
    # the two variants share the test set but not the training shards
    other = json.loads((out / "runs" / "standard" / "seed-0" / "run.json").read_text())
    assert other["test_shards"] == rec["test_shards"]
    assert other["train_shards"]["job_id"] != rec["train_shards"]["job_id"]


def test_train_and_test_frames_never_overlap(ablation) -> None:
    _, out, _ = ablation
    rec = json.loads((out / "runs" / "standard" / "seed-0" / "run.json").read_text())
    train_dir, test_dir = Path(rec["train_shards"]["dir"]), Path(rec["test_shards"]["dir"])
    check_no_overlap(train_dir, test_dir, "synthetic", "synthetic")  # passes
    with pytest.raises(AblationError, match="share 8 frame seeds"):
        check_no_overlap(train_dir, train_dir, "synthetic", "synthetic")


def test_resume_skips_finished_runs(ablation, tmp_path: Path) -> None:
    cfg_path, out, _ = ablation
    done = {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*/seed-*/DONE")}
    assert len(done) == 2
    with pytest.raises(AblationError, match="pass resume=True"):
        run_ablation(cfg_path, out, progress=False, log=lambda m: None)
    again = run_ablation(cfg_path, out, resume=True, progress=False, log=lambda m: None)
    assert again.trained == [] and sorted(again.skipped) == [("Standard", 0), ("w/o SR", 0)]
    assert {p: p.stat().st_mtime_ns for p in done} == done
    # an interrupted run (no DONE marker) is redone, the finished one is not; a new variant is added
    (out / "runs" / "w-o-sr" / "seed-0" / "DONE").unlink()
    cfg2 = _write(cfg_path.parent, TINY + EXTRA_VARIANT, "abl2.toml")
    third = run_ablation(cfg2, out, resume=True, progress=False, log=lambda m: None)
    assert sorted(third.trained) == [("Deltar", 0), ("w/o SR", 0)] and third.skipped == [("Standard", 0)]
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert [r["variant"] for r in rows] == ["Standard", "w/o SR", "Deltar"]
    # one process per folder
    from dtofsim.ablation.runner import _lock

    with _lock(out), pytest.raises(AblationError, match="another `dtofsim ablate` is running"):
        run_ablation(cfg2, out, resume=True, progress=False, log=lambda m: None)
    # a changed budget never reuses a finished run
    cfg3 = _write(cfg_path.parent, TINY.replace("steps = 2", "steps = 3"), "abl3.toml")
    with pytest.raises(AblationError, match="finished with another configuration.*steps 2 -> 3"):
        run_ablation(cfg3, out, resume=True, progress=False, log=lambda m: None)
    # nor does a changed sensor profile (it enters through the shards' job hash), and the
    # refusal comes before any shard is generated
    prof = (REPO / "sensors" / "vl53l5cx.toml").read_text()
    edited = _write(cfg_path.parent, prof.replace('name = "vl53l5cx"', 'name = "vl53l5cx-edit"', 1), "edit.toml")
    assert edited.read_text() != prof
    cfg4 = _write(cfg_path.parent, TINY.replace('sensor = "vl53l5cx"', f'sensor = "{edited}"'), "abl4.toml")
    before = sorted(p.name for p in (out / "shards").iterdir())
    with pytest.raises(AblationError, match="training shards' generation job"):
        run_ablation(cfg4, out, resume=True, progress=False, log=lambda m: None)
    assert sorted(p.name for p in (out / "shards").iterdir()) == before


# ---------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------


def test_cli_help_documents_every_option() -> None:
    from dtofsim.cli.ablate_cmd import ablate

    res = CliRunner().invoke(ablate, ["--help"])
    assert res.exit_code == 0
    for opt in ablate.params:
        if isinstance(opt, type(ablate.params[-1])) and getattr(opt, "help", None) is not None:
            assert opt.help.strip(), opt.name
    for flag in ("--out", "--resume", "--engine", "--workers"):
        assert flag in res.output


def test_cli_bad_config_is_a_clear_error(tmp_path: Path) -> None:
    from dtofsim.cli.ablate_cmd import ablate

    p = _write(tmp_path, TINY.replace("[budget]", "[budget]\nepochs = 3"))
    res = CliRunner().invoke(ablate, [str(p), "--out", str(tmp_path / "o")])
    assert res.exit_code == 1
    assert "[budget] unknown key 'epochs'" in res.output and "abl.toml" in res.output


def test_recorded_real_sensor_test_set(tmp_path: Path) -> None:
    """A dataset test set with recorded zones (ZJU-L5 format, written here): nothing simulated,
    the recorded depths are what the models see; pixel coordinates follow the resize."""
    import numpy as np

    from dtofsim.data import ShardDataset
    from fixtures_datasets import rand_rgb, write_json, write_zju_h5, zju_zones

    rng = np.random.default_rng(0)
    root = tmp_path / "zju"
    fr = zju_zones()
    hist = np.stack([np.linspace(0.5, 3.6, 64), np.full(64, 0.02)], 1)
    mask = np.ones(64, bool)
    mask[[0, 9]] = False
    for name in ("0001", "0002"):
        write_zju_h5(root / "s" / f"{name}.h5", rand_rgb(rng, 480, 640), rng.uniform(0.3, 4, (480, 640)), hist, fr, mask)
    write_json(root / "data.json", {"test": [{"filename": "s/0001.h5"}, {"filename": "s/0002.h5"}]})
    (tmp_path / "datasets.toml").write_text('[datasets.zju]\nadapter = "zju-l5"\nroot = "zju"\n')
    text = TINY.replace('kind = "generated"\nsource = "synthetic"\nframes = 3\nseed = 1000\npreset = "depthor++"',
                        'kind = "dataset"\ndataset = "zju"\nmeasurements = "recorded"\nresolution = "64x48"')
    text = text.replace('sensor = "vl53l5cx"', 'sensor = "vl53l5cx"\ndatasets_file = "datasets.toml"', 1)
    text = text.split("[[variants]]")[0] + '[[variants]]\nname = "Standard"\npreset = "depthor++"\n'
    cfg = load_config(_write(tmp_path, text))
    assert cfg.test.recorded and cfg.test.resolution == (64, 48)
    res = run_ablation(cfg, tmp_path / "out", progress=False, log=lambda m: None)
    assert res.trained == [("Standard", 0)]
    rec = json.loads((tmp_path / "out" / "runs" / "standard" / "seed-0" / "run.json").read_text())
    assert rec["test_simulation"].startswith("recorded real-sensor")
    ds = ShardDataset(Path(rec["test_shards"]["dir"]))
    assert len(ds) == 2 and ds.attrs["preset"] == "recorded"
    item = ds[0]
    assert tuple(item["rgb"].shape) == (3, 48, 64)
    np.testing.assert_allclose(item["zone_depth"][0, 1].item(), hist[1, 0], rtol=1e-6)
    assert not bool(item["zone_valid"][0, 0])
    cx = (fr[19, 1] + fr[19, 3]) / 2 - 0.5  # half-open pixel slice [x0, x1) → pixel-centre coordinate
    assert item["zone_uv"][2, 3, 0].item() == pytest.approx((cx + 0.5) * 0.1 - 0.5, abs=1e-4)
    md = (tmp_path / "out" / "results.md").read_text()
    assert "test: recorded real-sensor zones on zju 48×64, all frames" in md and "WARNING: variant" not in md


def test_online_simulation_shares_one_gt_set(tmp_path: Path) -> None:
    """train.simulate = "online": one GT shard set for all variants, zones re-simulated per variant."""
    import numpy as np

    from dtofsim.data import ShardDataset

    text = (TINY.replace('simulate = "stored"', 'simulate = "online"').replace("seeds = [0]", "seeds = [0, 1]")
            .replace("baselines = false", "baselines = true").replace("eval_batch_size = 3", 'eval_batch_size = 3\nselect = "last"'))
    res = run_ablation(_write(tmp_path, text), tmp_path / "out", progress=False, log=lambda m: None)
    assert sorted(res.trained) == [("Standard", 0), ("Standard", 1), ("w/o SR", 0), ("w/o SR", 1)]
    recs = [json.loads((tmp_path / "out" / "runs" / s / "seed-0" / "run.json").read_text()) for s in ("standard", "w-o-sr")]
    assert recs[0]["train_shards"] == recs[1]["train_shards"]
    assert recs[0]["train_shards"]["job"]["preset"] == "ideal"
    assert recs[0]["train_simulation_mode"].startswith("online")
    assert len(list((tmp_path / "out" / "shards").glob("train-*"))) == 1
    d = recs[0]["train_shards"]["dir"]
    a = ShardDataset(d, resimulate=True, preset="depthor++", components=("od", "sr", "ce", "ra"))
    b = ShardDataset(d, resimulate=True, preset="depthor++", components=("od", "ce", "ra"))
    za = np.stack([a[i]["zone_valid"].numpy() for i in range(len(a))])
    zb = np.stack([b[i]["zone_valid"].numpy() for i in range(len(b))])
    assert (za != zb).any()  # SR removes or corrupts regions: the variants see different zones
    md = (tmp_path / "out" / "results.md").read_text()
    assert "zones re-simulated online from shared GT" in md
    # every row against its own untrained base, which is among the baselines; no selection: last.pt
    assert "Against the untrained base (aligned-prior" in md and "| aligned-prior |" in md
    assert "scored with each run's last checkpoint" in md and recs[0]["result"]["checkpoint"] == "last.pt"
    doc = json.loads((tmp_path / "out" / "results.json").read_text())
    vb = {r["variant"]: r for r in doc["versus_base"]["rows"]}
    assert set(vb) == {"Standard", "w/o SR"} and vb["Standard"]["seeds"] == [0, 1]
    base = json.loads((tmp_path / "out" / "baselines.json").read_text())
    assert len(base["per_frame"]["aligned-prior"]["rmse"]) == 3
    assert doc["best_versus_baselines"]["baseline"] in base["rows"]


# ---------------------------------------------------------------------------------------------
# transient test set, paired differences
# ---------------------------------------------------------------------------------------------


def test_transient_test_physics_is_parsed_and_checked() -> None:
    from dtofsim.ablation.shards import test_spec

    cfg = parse_config(_doc(test__source="procedural", test__physics="transient", test__transient_spp=64), "x.toml")
    assert cfg.test.physics == "transient" and cfg.test.transient_spp == 64
    assert "transient physics (64 spp)" in cfg.test.sim_label()
    spec = test_spec(cfg)
    assert spec is not None and spec.physics == "transient" and spec.transient_spp == 64
    with pytest.raises(ConfigError, match="test.physics = 'transient' renders the scene.*'synthetic'"):
        parse_config(_doc(test__physics="transient"), "x.toml")
    with pytest.raises(ConfigError, match="test.physics"):
        parse_config(_doc(test__physics="photon"), "x.toml")


def test_report_warns_only_when_a_variant_trains_on_the_test_simulation() -> None:
    from dtofsim.ablation.report import header_lines

    _, warnings = header_lines(parse_config(_doc(), "x.toml"))  # test = Standard's own simulation
    assert any("'Standard' trains on the test simulation" in w for w in warnings)
    cfg = parse_config(_doc(test__source="procedural", test__physics="transient"), "x.toml")
    _, warnings = header_lines(cfg)  # same preset and components, but rendered transients: no variant has them
    assert not any("trains on the test simulation" in w for w in warnings)
    assert any("rendered transients" in w for w in warnings)


@pytest.mark.parametrize("name", ["quick.toml", "paper.toml"])
def test_shipped_configs_test_on_transient_renders(name: str) -> None:
    cfg = load_config(REPO / "ablations" / name)
    assert cfg.test.kind == "generated" and cfg.test.source == "procedural" and cfg.test.physics == "transient"
    # other frames than training: another source, or other rooms of the same seeded source
    assert cfg.train_source != cfg.test.source or cfg.train_seed != cfg.test.seed
    assert cfg.train_simulate == "online"  # rendered once, every variant simulated on the same frames
    if name == "quick.toml":  # trains on the kind of scene the test renders (issue 20)
        assert cfg.train_source == "procedural" and cfg.select == "last" and len(cfg.seeds) >= 4


def test_ground_truth_physics_keeps_job_ids() -> None:
    from dtofsim.generate.job import GenerateSpec
    from dtofsim.profile import load_profile

    prof = load_profile("vl53l5cx")
    gt = GenerateSpec(sensor="vl53l5cx", source="procedural", frames=2, seed=0)
    assert "physics" not in gt.job(prof)  # shard folders made before the option are reused
    tr = GenerateSpec(sensor="vl53l5cx", source="procedural", frames=2, seed=0, physics="transient")
    assert tr.job(prof)["physics"] == "transient"
    with pytest.raises(ValueError, match="physics='transient'.*synthetic"):
        GenerateSpec(sensor="vl53l5cx", source="synthetic", frames=2, seed=0, physics="transient")
    with pytest.raises(ValueError, match="physics: expected one of"):
        GenerateSpec(sensor="vl53l5cx", source="procedural", frames=2, seed=0, physics="photons")


def _per_frame(values: dict[str, list[list[float]]]) -> dict:
    """{variant: [[rmse of frame f for seed s] for s]} → the report's per-frame layout."""
    return {name: {s: {"rmse": rows[s], "d1": rows[s], "rel": rows[s], "ewmae": rows[s]}
                   for s in range(len(rows))} for name, rows in values.items()}


def test_paired_differences_separate_a_constant_offset_only() -> None:
    import numpy as np

    from dtofsim.ablation.report import paired_differences

    rng = np.random.default_rng(0)
    base = rng.uniform(0.3, 0.9, (3, 40))  # frames differ a lot: unpaired spreads would hide 0.02
    noise = rng.normal(0.0, 0.05, (3, 40))
    noise -= noise.mean()  # exactly zero mean
    per = _per_frame({"Standard": base.tolist(), "Worse": (base + 0.02).tolist(), "Same": (base + noise).tolist()})
    rows = {r["variant"]: r for r in paired_differences(per, ["Standard", "Worse", "Same"], "Standard")
            if r["metric"] == "rmse"}
    assert rows["Worse"]["mean"] == pytest.approx(0.02) and rows["Worse"]["excludes_zero"]
    assert rows["Worse"]["lo"] == pytest.approx(0.02) and rows["Worse"]["frames"] == 40
    assert rows["Same"]["lo"] < 0 < rows["Same"]["hi"] and not rows["Same"]["excludes_zero"]
    assert rows["Worse"]["separates"] and not rows["Same"]["separates"]  # Holm over the two rows
    assert rows["Same"]["p_holm"] == pytest.approx(min(1.0, 2 * rows["Same"]["p"])) or \
        rows["Same"]["p_holm"] == pytest.approx(max(rows["Same"]["p"], 2 * rows["Worse"]["p"]))
    again = paired_differences(per, ["Standard", "Worse", "Same"], "Standard")
    assert [r for r in again if r["metric"] == "rmse"] == list(rows.values())  # seeded: same interval
    per["Same"][1]["rmse"] = per["Same"][1]["rmse"][:10]
    with pytest.raises(ValueError, match="share one test set"):
        paired_differences(per, ["Standard", "Same"], "Standard")


def test_report_marks_rows_whose_interval_excludes_zero(tmp_path: Path) -> None:
    import numpy as np

    from dtofsim.ablation.report import write_report

    cfg = parse_config({**_doc(), "seeds": [0, 1]}, "x.toml")
    base = np.random.default_rng(2).uniform(0.3, 0.9, (2, 12))
    per = _per_frame({"Standard": base.tolist(), "w/o SR": (base + 0.05).tolist()})
    runs = [{"variant": v, "seed": s, "metrics": {k: float(np.mean(per[v][s]["rmse"])) for k in
                                                   ("d1", "d2", "d3", "rel", "rmse", "log10", "silog", "ewmae")}}
            for v in ("Standard", "w/o SR") for s in (0, 1)]
    files, _ = write_report(cfg, tmp_path, runs, {}, test_rec={"job_id": "x"}, timing={}, per_frame=per)
    md = files["md"].read_text()
    assert "| w/o SR † | " in md and "| Standard † |" not in md
    assert "+0.0500 [+0.0500, +0.0500]*" in md
    assert "RMSE separates from Standard (Holm): w/o SR." in md
    assert files["png"].read_bytes()[:4] == b"\x89PNG"


def test_transient_test_shards_come_from_rendered_transients(tmp_path: Path) -> None:
    import h5py
    import numpy as np

    from dtofsim.generate.job import GenerateSpec, run_generate
    from dtofsim.renderers import llvm_usable

    if not llvm_usable():
        pytest.skip("transient rendering needs llvm_ad_rgb (no usable LLVM)")
    common = dict(sensor="vl53l5cx", source="procedural", frames=1, seed=1000, resolution=(64, 48), spp=4,
                  preset="physical", keep_histogram=False)
    zones = {}
    for physics in ("gt", "transient"):
        spec = GenerateSpec(**common, physics=physics, transient_spp=64)  # type: ignore[arg-type]
        man = run_generate(spec, tmp_path / physics, progress=False)
        assert man.job.get("physics", "gt") == physics
        with h5py.File(tmp_path / physics / "shard-00000.h5", "r") as f:
            zones[physics] = np.asarray(f["zone_depth"][0])
            rgb = np.asarray(f["rgb"][0])
        zones[physics + "-rgb"] = rgb
    np.testing.assert_array_equal(zones["gt-rgb"], zones["transient-rgb"])  # same frame, other physics
    assert np.isfinite(zones["transient"]).any()
    assert not np.array_equal(zones["gt"], zones["transient"], equal_nan=True)
