"""`ShardDataset`: the exact keys the training code relies on, values equal to the stored arrays,
DataLoader workers, and online re-simulation that is fresh per epoch and reproducible."""

from __future__ import annotations

import h5py
import hdf5plugin  # noqa: F401
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from dtofsim.data import ShardDataset, epoch_seed, item_at
from dtofsim.generate.job import GenerateSpec, run_generate
from dtofsim.measurement import sparse_map

KEYS = {"rgb", "depth", "sparse", "zone_depth", "zone_valid", "zone_label", "zone_uv", "intrinsics", "max_range_m", "index",
        "material"}  # material: stored by every source here (optional in general, like mde_inv)


@pytest.fixture(scope="module")
def shard_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("data") / "d"
    # seed 4: every frame has valid zones under the A0-fitted vl53l5cx (dim synthetic rooms at 2–3 m
    # can leave none, as a real VL53L5CX would on dark walls)
    spec = GenerateSpec(sensor="vl53l5cx", source="synthetic", frames=5, seed=4, shard_size=2, resolution=(48, 36))
    run_generate(spec, out, progress=False, command="")
    return out


def test_item_keys_shapes_and_values(shard_dir):
    ds = ShardDataset(shard_dir)
    assert len(ds) == 5
    item = ds[3]  # second frame of the second shard
    assert set(item) == KEYS
    assert item["rgb"].shape == (3, 36, 48) and item["rgb"].dtype == torch.float32
    assert item["rgb"].min() >= 0.0 and item["rgb"].max() <= 1.0
    assert item["depth"].shape == item["sparse"].shape == (1, 36, 48)
    assert item["zone_depth"].shape == (8, 8) and item["zone_valid"].dtype == torch.bool
    assert item["zone_uv"].shape == (8, 8, 2) and item["intrinsics"].shape == (3, 3)
    assert item["max_range_m"].item() == pytest.approx(4.0) and item["index"].item() == 3
    assert item["material"].shape == (1, 36, 48) and item["material"].dtype == torch.uint8
    with h5py.File(shard_dir / "shard-00001.h5", "r") as f:
        np.testing.assert_array_equal(item["rgb"].numpy(), f["rgb"][1].transpose(2, 0, 1) / np.float32(255))
        np.testing.assert_array_equal(item["depth"][0].numpy(), f["depth"][1])
        np.testing.assert_array_equal(item["zone_depth"].numpy(), f["zone_depth"][1])
        np.testing.assert_array_equal(item["material"][0].numpy(), f["material"][1])
        want = sparse_map(f["zone_depth"][1], f["zone_valid"][1], f["zone_uv"][1], (36, 48))
    np.testing.assert_array_equal(item["sparse"][0].numpy(), want)
    assert (item["sparse"] > 0).sum() > 0
    assert torch.equal(ds[-1]["index"], torch.tensor(4))
    with pytest.raises(IndexError, match="out of range for 5 frames"):
        ds[5]


def test_dataloader_with_workers_matches_serial(shard_dir):
    ds = ShardDataset(shard_dir)
    serial = [ds[i] for i in range(len(ds))]  # opens handles in this process before the workers fork
    loader = DataLoader(ds, batch_size=2, num_workers=2, shuffle=False)
    got = [b for batch in loader for b in [{k: v[i] for k, v in batch.items()} for i in range(len(batch["index"]))]]
    assert [int(g["index"]) for g in got] == list(range(5))
    for a, b in zip(serial, got, strict=True):
        assert torch.equal(a["rgb"], b["rgb"]) and torch.equal(a["sparse"], b["sparse"])


def test_resimulate_is_fresh_per_epoch_and_reproducible(shard_dir):
    stored = ShardDataset(shard_dir)[1]
    e0 = ShardDataset(shard_dir, resimulate=True, epoch=0)
    e0_again = ShardDataset(shard_dir, resimulate=True, epoch=0)[1]
    a = e0[1]
    e0.set_epoch(1)
    b = e0[1]
    assert set(a) == KEYS
    assert torch.equal(a["zone_valid"], e0_again["zone_valid"])
    torch.testing.assert_close(a["zone_depth"], e0_again["zone_depth"], equal_nan=True)
    assert torch.equal(a["rgb"], stored["rgb"]) and torch.equal(a["depth"], stored["depth"])

    def same(x, y):
        return torch.equal(x["zone_valid"], y["zone_valid"]) and torch.allclose(x["zone_depth"], y["zone_depth"], equal_nan=True)

    assert not same(a, b) and not same(a, stored)
    assert epoch_seed(2, 0) != epoch_seed(2, 1)
    # another epoch's draw on request, also through Subsets (what training asks for, per epoch)
    fresh = ShardDataset(shard_dir, resimulate=True)
    assert same(fresh.item(1, 1), b) and same(fresh.item(1, 0), a)
    sub = torch.utils.data.Subset(torch.utils.data.Subset(fresh, [4, 1]), [1])
    assert same(item_at(sub, 0, 1), b) and same(item_at(ShardDataset(shard_dir), 1, 5), stored)


def test_resimulate_with_another_preset(shard_dir):
    ideal = ShardDataset(shard_dir, resimulate=True, preset="ideal")[0]
    with h5py.File(shard_dir / "shard-00000.h5", "r") as f:
        gt = f["depth"][0]
    # ideal: GT at each zone centre, no noise, so every valid zone's depth is a GT value
    z = ideal["zone_depth"][ideal["zone_valid"]].numpy()
    assert z.size and np.isin(np.round(z, 4), np.round(gt, 4)).mean() > 0.9


def test_empty_or_foreign_directory(tmp_path):
    with pytest.raises(FileNotFoundError, match="no manifest"):
        ShardDataset(tmp_path)
