"""Training augmentation: a flipped or cropped item is what the (mirrored / zoomed) rig would have
measured, for RGB, prior, zones, sparse map, GT and intrinsics alike (dtofsim.model.augment)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from dtofsim import Frame
from dtofsim.labels import OUTSIDE_FOV
from dtofsim.measurement import sparse_map
from dtofsim.model.augment import Augment, crop_item, flip_item, jitter_rgb
from dtofsim.profile import load_profile
from dtofsim.sim.simulate import simulate
from dtofsim.sources.synthetic import synthetic_frame

W, H = 64, 48


def as_item(frame: Frame, m) -> dict:
    return {
        "rgb": torch.from_numpy(frame.rgb.transpose(2, 0, 1) / np.float32(255)),
        "depth": torch.from_numpy(frame.depth)[None],
        "sparse": torch.from_numpy(m.sparse_map())[None],
        "zone_depth": torch.from_numpy(m.depth), "zone_valid": torch.from_numpy(m.valid),
        "zone_label": torch.from_numpy(m.label.astype(np.int64)), "zone_uv": torch.from_numpy(m.uv),
        "intrinsics": torch.from_numpy(frame.intrinsics.astype(np.float32)),
        "material": torch.from_numpy(frame.material)[None],
        "synthetic_prior": torch.from_numpy(1.0 / frame.depth)[None],
        "index": torch.tensor(0),
    }


def mirrored(frame: Frame) -> Frame:
    """The frame of the mirrored room, seen by the mirrored camera (x → −x)."""
    k = frame.intrinsics.copy()
    k[0, 2] = (frame.width - 1) - k[0, 2]
    normals = None if frame.normals is None else frame.normals[:, ::-1] * np.array([-1, 1, 1], frame.normals.dtype)
    return Frame(rgb=frame.rgb[:, ::-1], depth=frame.depth[:, ::-1], intrinsics=k,
                 albedo=None if frame.albedo is None else frame.albedo[:, ::-1], normals=normals,
                 material=None if frame.material is None else frame.material[:, ::-1], source="mirrored")


def test_flip_is_the_mirrored_rig_measuring_the_mirrored_room():
    frame = synthetic_frame(11, W, H)
    prof = load_profile("phone-40x30")  # its sensor sits 12 mm right of the camera: parallax
    assert prof.extrinsics.translation_m[0] != 0
    t = prof.extrinsics.translation_m
    mirror_prof = dataclasses.replace(prof, extrinsics=dataclasses.replace(prof.extrinsics,
                                                                          translation_m=(-t[0], t[1], t[2])))
    m = simulate(frame, prof, seed=0, preset="ideal", keep_histogram=False)
    want = simulate(mirrored(frame), mirror_prof, seed=0, preset="ideal", keep_histogram=False)
    item = as_item(frame, m)
    flip_item(item, W)
    # the zone grid is mirrored too: column 0 is still the leftmost zone in the image
    np.testing.assert_allclose(item["zone_uv"].numpy(), want.uv, atol=1e-3)
    np.testing.assert_array_equal(item["zone_valid"].numpy(), want.valid)
    ok = want.valid
    close = np.abs(item["zone_depth"].numpy()[ok] - want.depth[ok]) < 1e-3
    assert close.mean() > 0.97  # up to the parallax lookup's pixel rounding at depth edges
    np.testing.assert_array_equal(item["depth"][0].numpy(), want_depth := mirrored(frame).depth)
    assert want_depth.shape == (H, W)
    np.testing.assert_allclose(item["intrinsics"].numpy(), mirrored(frame).intrinsics, atol=1e-5)
    # back-projected, every zone point is its original one mirrored in x
    k0, k1 = frame.intrinsics, item["intrinsics"].numpy()
    x0 = (m.uv[..., 0] - k0[0, 2]) / k0[0, 0] * m.depth
    x1 = (item["zone_uv"].numpy()[..., 0] - k1[0, 2]) / k1[0, 0] * item["zone_depth"].numpy()
    np.testing.assert_allclose(x1[:, ::-1][m.valid], -x0[m.valid], atol=1e-4)
    assert torch.equal(item["material"][0], torch.from_numpy(frame.material[:, ::-1].copy()))
    assert torch.equal(item["synthetic_prior"][0], torch.from_numpy(1.0 / frame.depth[:, ::-1]))


def test_crop_keeps_zones_on_their_pixels_and_drops_the_ones_outside():
    frame = synthetic_frame(12, W, H)
    m = simulate(frame, "phone-40x30", seed=0, preset="ideal", keep_histogram=False)
    item = as_item(frame, m)
    crop_item(item, x0=8, y0=6, cw=48, ch=36)
    uv, d, v = item["zone_uv"].numpy(), item["zone_depth"].numpy(), item["zone_valid"].numpy()
    assert item["rgb"].shape == (3, H, W) and item["depth"].shape == (1, H, W)
    inside = (uv[..., 0] > -0.5) & (uv[..., 0] < W - 0.5) & (uv[..., 1] > -0.5) & (uv[..., 1] < H - 0.5)
    assert not v[~inside].any() and (item["zone_label"].numpy()[~inside] == OUTSIDE_FOV).all()
    assert (~inside).any() and (v & inside).sum() > 0.4 * m.valid.sum()
    # a zone's depth is still the GT at its pixel (ideal preset: GT at the zone centre)
    gt = item["depth"][0].numpy()
    px = np.floor(uv[v] + 0.5).astype(int)
    assert np.mean(np.abs(gt[px[:, 1], px[:, 0]] - d[v]) < 0.02) > 0.9
    # the zoomed camera: K maps each zone's 3D point onto its new pixel
    k = item["intrinsics"].numpy()
    k0 = frame.intrinsics
    x = (m.uv[..., 0] - k0[0, 2]) / k0[0, 0]
    np.testing.assert_allclose(((uv[..., 0] - k[0, 2]) / k[0, 0])[m.valid], x[m.valid], atol=1e-4)


def test_augment_is_seeded_consistent_and_rebuilds_the_sparse_map():
    frame = synthetic_frame(13, W, H)
    m = simulate(frame, "phone-40x30", seed=0, preset="depthor++", keep_histogram=False)
    item = as_item(frame, m)
    aug = Augment(flip=1.0, crop=1.0, crop_min=0.7)
    a = aug(item, np.random.default_rng(3))
    b = aug(item, np.random.default_rng(3))
    c = aug(item, np.random.default_rng(4))
    for k in a:
        assert torch.equal(a[k].nan_to_num(), b[k].nan_to_num()), k
    assert not torch.equal(a["rgb"], c["rgb"])
    assert torch.equal(item["rgb"], as_item(frame, m)["rgb"])  # the input item is left alone
    want = sparse_map(a["zone_depth"].numpy(), a["zone_valid"].numpy(), a["zone_uv"].numpy(), (H, W))
    np.testing.assert_array_equal(a["sparse"][0].numpy(), want)
    assert a["rgb"].min() >= 0 and a["rgb"].max() <= 1
    none = Augment(flip=0.0, crop=0.0, jitter=0.0)(item, np.random.default_rng(3))
    for k in item:
        assert torch.equal(none[k].nan_to_num(), item[k].nan_to_num()), k
    with pytest.raises(ValueError, match="flip"):
        Augment(flip=2.0)


def test_colour_jitter_changes_only_the_colours():
    rgb = torch.rand(3, 8, 8)
    assert torch.allclose(jitter_rgb(rgb, 1.0, 1.0, 1.0), rgb)
    grey = torch.full((3, 4, 4), 0.5)
    assert torch.allclose(jitter_rgb(grey, 1.0, 1.5, 0.2), grey)  # no contrast or colour to stretch
    assert torch.allclose(jitter_rgb(grey, 1.2, 1.0, 1.0), grey * 1.2)
