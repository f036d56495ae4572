"""Training, resume, evaluation baselines and the train / eval / predict commands on toy data."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from dtofsim.model import build
from dtofsim.model import evaluate as E
from dtofsim.model.checkpoint import load_checkpoint
from dtofsim.model.toydata import SmoothDepthDataset
from dtofsim.model.train import EpochSampler, TrainConfig, Trainer, validate

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def toy():
    return SmoothDepthDataset(8, 64, 80, seed=0), SmoothDepthDataset(3, 64, 80, seed=1)


@pytest.mark.parametrize("head, prior, factor", [("bins", "shard", 0.6), ("residual", "none", 0.8)])
def test_a_few_dozen_steps_reduce_the_loss(toy, tmp_path, head, prior, factor):
    # (the residual head with the toy's near-exact prior starts at its base, already near the GT:
    # the no-prior variant, whose base is the points' fill, leaves it something to learn)
    train_set, _ = toy
    cfg = TrainConfig(model="tiny", steps=30, batch_size=2, max_lr=3e-3, prior=prior, val_every=0, ckpt_every=0)
    trainer = Trainer(cfg, train_set, None, tmp_path, model_overrides={"head": head})
    before = validate(trainer.model, train_set, prior)
    result = trainer.run()
    after = validate(trainer.model, train_set, prior)
    assert after["loss"] < factor * before["loss"]
    assert after["rmse"] < before["rmse"]
    assert np.mean(result["losses"][-6:]) < np.mean(result["losses"][:6])
    log = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert log[-1]["step"] == 30 and log[-1]["split"] == "train"


def test_resume_continues_identically(toy, tmp_path):
    train_set, val_set = toy
    val_set = torch.utils.data.Subset(val_set, [0])
    cfg = TrainConfig(model="tiny", steps=4, batch_size=2, prior="none", val_every=2, ckpt_every=2, seed=7)
    Trainer(cfg, train_set, val_set, tmp_path / "a").run()
    # interrupted run: stop after 2 steps (last.pt written at step 2), then resume to 4
    t = Trainer(cfg, train_set, val_set, tmp_path / "b")
    sampler = EpochSampler(len(train_set), 2, 7, 2)
    from torch.utils.data import DataLoader
    for batch in DataLoader(t.train_set, batch_sampler=sampler):
        t.train_step(batch)
        t.step += 1
    from dtofsim.model.checkpoint import save_checkpoint
    save_checkpoint(tmp_path / "b" / "last.pt", t._state())
    Trainer(cfg, train_set, val_set, tmp_path / "b", resume=True).run()
    a = load_checkpoint(tmp_path / "a" / "last.pt")
    b = load_checkpoint(tmp_path / "b" / "last.pt")
    assert a["step"] == b["step"] == 4
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    assert (tmp_path / "a" / "best.pt").is_file()
    with pytest.raises(ValueError, match="steps"):
        Trainer(TrainConfig(model="tiny", steps=9, batch_size=2, prior="none", seed=7), train_set, None,
                tmp_path / "b", resume=True)


def test_epoch_sampler_is_a_seeded_permutation():
    s = EpochSampler(10, 3, seed=0, total_steps=6)
    batches = list(s)
    assert len(batches) == 6 and all(len(b) == 3 for b in batches)
    assert len(set(sum(batches[:3], []))) == 9  # one epoch: no repeats
    assert batches == list(EpochSampler(10, 3, seed=0, total_steps=6))
    assert batches != list(EpochSampler(10, 3, seed=1, total_steps=6))
    assert list(EpochSampler(10, 3, 0, 6, start_step=4)) == batches[4:]


def test_baselines_exact_cases():
    h, w = 20, 30
    y, x = np.mgrid[0:h, 0:w]
    plane = 1.0 + 0.05 * x + 0.02 * y
    sparse = np.zeros((h, w))
    sparse[::4, ::5] = plane[::4, ::5]
    sparse[h - 1, ::5] = plane[h - 1, ::5]
    sparse[::4, w - 1] = plane[::4, w - 1]
    sparse[h - 1, w - 1] = plane[h - 1, w - 1]
    lin = E.interp_linear(sparse)
    assert np.allclose(lin, plane, atol=1e-9)  # a plane is reproduced inside the hull
    near = E.interp_nearest(sparse)
    assert np.allclose(near[sparse > 0], sparse[sparse > 0]) and np.isfinite(near).all()
    depth = 1.0 + 3.0 * np.random.default_rng(0).random((h, w))
    sp = np.where(sparse > 0, depth, 0.0)
    inv = 0.7 / depth + 0.2  # an exact affine inverse-depth prior
    assert np.allclose(E.prior_affine(sp, inv), depth, rtol=1e-9)


def test_evaluate_table_and_detect(toy):
    _, val_set = toy
    torch.manual_seed(0)
    model = build("tiny")
    res = E.evaluate(model, val_set, "shard", detect=True)
    assert set(res) == {"model", "model+detect", "raw", "nearest", "linear", "prior-affine"}
    assert res["raw"]["rmse"] == 0.0 and res["raw"]["rds"] == 0.0  # toy points are exact
    assert res["prior-affine"]["rmse"] < res["nearest"]["rmse"]  # the toy prior is nearly exact
    for row in res.values():
        assert 0 <= row["d1"] <= 1
    table = E.format_table(res)
    assert "prior-affine" in table and "MIPI" in table and "δ1" in table


def _patch_shards(monkeypatch, ds):
    import dtofsim.model.datasets as D

    monkeypatch.setattr(D, "open_shards", lambda path, option="--shards": ds)


def test_cli_train_eval_predict(toy, tmp_path, monkeypatch):
    from dtofsim.cli.eval_cmd import eval_
    from dtofsim.cli.predict_cmd import predict
    from dtofsim.cli.train_cmd import train

    train_set, val_set = toy
    _patch_shards(monkeypatch, val_set)
    run = tmp_path / "run"
    r = CliRunner().invoke(train, ["--shards", str(tmp_path), "--val", str(tmp_path), "--steps", "2",
                                   "--batch-size", "2", "--prior", "none", "--out", str(run)])
    assert r.exit_code == 0, r.output
    assert (run / "best.pt").is_file() and (run / "last.pt").is_file()
    out_json = tmp_path / "eval.json"
    r = CliRunner().invoke(eval_, ["--checkpoint", str(run / "best.pt"), "--shards", str(tmp_path),
                                   "--json", str(out_json)])
    assert r.exit_code == 0, r.output
    assert "linear" in r.output and "RMSE" in r.output
    data = json.loads(out_json.read_text())
    assert set(data["results"]) >= {"model", "raw", "nearest", "linear", "prior-affine"}

    import cv2
    item = val_set[0]
    rgb = (item["rgb"].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "rgb.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    np.savez(tmp_path / "zones.npz", depth_m=item["zone_depth"].numpy(), uv_px=item["zone_uv"].numpy())
    for ext in ("npy", "png", "exr"):
        out = tmp_path / f"depth.{ext}"
        r = CliRunner().invoke(predict, ["--checkpoint", str(run / "best.pt"), "--rgb", str(tmp_path / "rgb.png"),
                                         "--zones", str(tmp_path / "zones.npz"), "--sensor", "vl53l5cx",
                                         "--out", str(out)])
        assert r.exit_code == 0, r.output
        assert out.is_file()
    d = np.load(tmp_path / "depth.npy")
    png = cv2.imread(str(tmp_path / "depth.png"), cv2.IMREAD_UNCHANGED)
    assert d.shape == (64, 80) and png.dtype == np.uint16
    assert np.abs(png.astype(np.float64) / 1000 - d).max() <= 5e-4 + 1e-6
    import OpenEXR
    with OpenEXR.File(str(tmp_path / "depth.exr")) as f:
        assert np.array_equal(f.channels()["Z"].pixels, d)
    # a zones file for the wrong grid is rejected, naming the file and the shapes
    np.savez(tmp_path / "bad.npz", depth_m=np.ones((4, 4)), uv_px=np.zeros((4, 4, 2)))
    r = CliRunner().invoke(predict, ["--checkpoint", str(run / "best.pt"), "--rgb", str(tmp_path / "rgb.png"),
                                     "--zones", str(tmp_path / "bad.npz"), "--sensor", "vl53l5cx",
                                     "--out", str(tmp_path / "x.npy")])
    assert r.exit_code != 0 and "bad.npz" in r.output and "8x8" in r.output


def test_predict_reads_csv_zones(tmp_path):
    from dtofsim.model.zones import read_zones

    p = tmp_path / "z.csv"
    p.write_text("row,col,depth_m,u_px,v_px\n0,0,1.5,10,12\n1,1,,3,4\n0,1,2.0,5,6\n")
    depth, valid, uv = read_zones(p, 2, 2)
    assert valid.tolist() == [[True, True], [False, False]]
    assert depth[0, 0] == 1.5 and np.isnan(depth[1, 1]) and uv[0, 1].tolist() == [5.0, 6.0]
    p.write_text("row,col,depth_m,u_px,v_px\n5,0,1.5,10,12\n")
    with pytest.raises(ValueError, match="line 2"):
        read_zones(p, 2, 2)


def test_device_resolution_and_precision():
    from dtofsim.model.device import autocast_dtype, resolve_device

    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ValueError, match="'tpu'"):
        resolve_device("tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA is not available"):
            resolve_device("cuda")
    assert autocast_dtype(torch.device("cuda"), "auto") == torch.bfloat16  # mixed precision on CUDA
    assert autocast_dtype(torch.device("cpu"), "auto") is None
    assert autocast_dtype(torch.device("cpu"), "bf16") == torch.bfloat16
    with pytest.raises(ValueError, match="fp16"):
        autocast_dtype(torch.device("cpu"), "fp16")
    with pytest.raises(ValueError, match="precision"):
        TrainConfig(precision="fp8")


def test_bf16_autocast_step_and_eval_on_cpu(toy, tmp_path):
    train_set, val_set = toy
    cfg = TrainConfig(model="tiny", steps=2, batch_size=2, prior="shard", val_every=0, ckpt_every=0,
                      precision="bf16", channels_last=True)
    result = Trainer(cfg, train_set, val_set, tmp_path).run()
    assert all(np.isfinite(result["losses"])) and np.isfinite(result["val"]["rmse"])
    model = build("tiny")
    a = E.evaluate(model, val_set, "shard", baselines=False, precision="bf16")["model"]["rmse"]
    b = E.evaluate(model, val_set, "shard", baselines=False, precision="fp32")["model"]["rmse"]
    assert a == pytest.approx(b, rel=0.05)  # bf16 features, float32 base and propagation


def test_loader_workers_and_precomputed_prior_change_nothing(tmp_path):
    from dtofsim.model.prior import Indexed, batch_prior

    ds = SmoothDepthDataset(4, 48, 64, seed=3, with_prior=False)
    wrapped = Indexed(ds, "synthetic", seed=5)
    item = wrapped[2]
    plain = batch_prior({"depth": item["depth"][None], "index": item["index"][None]}, "synthetic", 5)
    assert torch.equal(item["synthetic_prior"][None], plain)
    assert torch.equal(wrapped[2]["synthetic_prior"], item["synthetic_prior"])  # cached, same map
    # a batch precomputed with another seed is not used for this seed
    other = batch_prior({k: v[None] for k, v in Indexed(ds, "synthetic", seed=6)[2].items()}, "synthetic", 5)
    assert torch.equal(other, plain)
    states = []
    for workers in (0, 1):
        cfg = TrainConfig(model="tiny", steps=3, batch_size=2, prior="synthetic", val_every=0, ckpt_every=0,
                          seed=1, num_workers=workers)
        t = Trainer(cfg, ds, None, tmp_path / f"w{workers}")
        t.run()
        states.append(t.model.state_dict())
    for k in states[0]:
        assert torch.equal(states[0][k], states[1][k]), k


def test_cli_device_option_rejects_an_absent_cuda(toy, tmp_path, monkeypatch):
    if torch.cuda.is_available():
        pytest.skip("CUDA present: the error path is for machines without it")
    from dtofsim.cli.train_cmd import train

    _, val_set = toy
    _patch_shards(monkeypatch, val_set)
    r = CliRunner().invoke(train, ["--shards", str(tmp_path), "--steps", "1", "--prior", "none",
                                   "--device", "cuda", "--out", str(tmp_path / "run")])
    assert r.exit_code != 0 and "CUDA is not available" in r.output
