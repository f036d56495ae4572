"""Batches from several sensors (issue 15 item 6): `collate_mixed` pads zone grids with a mask,
`SensorBatchSampler` batches per sensor; both through a real DataLoader over two sensors' shards."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import ConcatDataset, DataLoader

from dtofsim.data import SensorBatchSampler, ShardDataset, collate_mixed
from dtofsim.generate.job import GenerateSpec, run_generate
from dtofsim.labels import OUTSIDE_FOV


@pytest.fixture(scope="module")
def two_sensors(tmp_path_factory):
    root = tmp_path_factory.mktemp("mixed")
    out = {}
    for sensor, frames in (("vl53l5cx", 3), ("tmf8829-16x16", 2)):
        spec = GenerateSpec(sensor=sensor, source="synthetic", frames=frames, seed=4, shard_size=2, resolution=(40, 30))
        run_generate(spec, root / sensor, progress=False, command="")
        out[sensor] = ShardDataset(root / sensor)
    return out


def test_default_collate_cannot_batch_two_sensors(two_sensors) -> None:
    ds = ConcatDataset(list(two_sensors.values()))
    with pytest.raises(RuntimeError):
        next(iter(DataLoader(ds, batch_size=5)))


def test_collate_mixed_pads_zones_with_a_mask(two_sensors) -> None:
    l5, tmf = two_sensors["vl53l5cx"], two_sensors["tmf8829-16x16"]
    ds = ConcatDataset([l5, tmf])
    batch = next(iter(DataLoader(ds, batch_size=5, collate_fn=collate_mixed)))
    assert batch["zone_depth"].shape == (5, 16, 16) and batch["zone_uv"].shape == (5, 16, 16, 2)
    assert batch["rgb"].shape == (5, 3, 30, 40) and batch["zone_shape"].tolist() == [[8, 8]] * 3 + [[16, 16]] * 2
    mask = batch["zone_mask"]
    assert mask[:3, :8, :8].all() and not mask[:3, 8:].any() and not mask[:3, :, 8:].any() and mask[3:].all()
    # real zones are the items' own arrays; padded ones are "no zone": NaN, not valid, outside the FoV
    for b, item in enumerate([l5[0], l5[1], l5[2], tmf[0], tmf[1]]):
        r, c = item["zone_depth"].shape
        np.testing.assert_array_equal(batch["zone_depth"][b, :r, :c].numpy(), item["zone_depth"].numpy())
        assert torch.equal(batch["zone_valid"][b, :r, :c], item["zone_valid"])
        assert torch.equal(batch["zone_label"][b, :r, :c], item["zone_label"])
        assert torch.equal(batch["sparse"][b], item["sparse"])
    pad = ~mask
    assert torch.isnan(batch["zone_depth"][pad]).all() and not batch["zone_valid"][pad].any()
    assert (batch["zone_label"][pad] == OUTSIDE_FOV).all() and torch.isnan(batch["zone_uv"][pad]).all()
    assert batch["zone_valid"].dtype == torch.bool and batch["zone_label"].dtype == torch.int64
    assert batch["max_range_m"].tolist() == pytest.approx([4.0] * 3 + [float(tmf.max_range_m)] * 2)


def test_collate_mixed_refuses_mixed_image_sizes(two_sensors, tmp_path) -> None:
    spec = GenerateSpec(sensor="vl53l5cx", source="synthetic", frames=1, seed=4, resolution=(48, 36))
    run_generate(spec, tmp_path / "big", progress=False, command="")
    with pytest.raises(ValueError, match=r"images of different sizes.*at one resolution"):
        collate_mixed([two_sensors["vl53l5cx"][0], ShardDataset(tmp_path / "big")[0]])
    with pytest.raises(ValueError, match="empty batch"):
        collate_mixed([])


def test_sensor_batch_sampler_never_mixes_and_covers_everything(two_sensors) -> None:
    l5, tmf = two_sensors["vl53l5cx"], two_sensors["tmf8829-16x16"]
    sampler = SensorBatchSampler([len(l5), len(tmf)], batch_size=2, seed=0)
    batches = list(sampler)
    assert len(batches) == len(sampler) == 3  # 3 → 2 + 1, 2 → 2
    assert sorted(i for b in batches for i in b) == [0, 1, 2, 3, 4]
    assert all(max(b) < 3 or min(b) >= 3 for b in batches)
    assert batches == list(SensorBatchSampler([3, 2], batch_size=2, seed=0))  # seeded
    orders = set()
    for epoch in range(6):
        sampler.set_epoch(epoch)
        orders.add(tuple(map(tuple, sampler)))
    assert len(orders) > 1
    assert len(SensorBatchSampler([3, 2], batch_size=2, drop_last=True)) == 2
    loader = DataLoader(ConcatDataset([l5, tmf]), batch_sampler=SensorBatchSampler([3, 2], batch_size=2))
    shapes = sorted(tuple(b["zone_depth"].shape) for b in loader)
    assert shapes == [(1, 8, 8), (2, 8, 8), (2, 16, 16)]
