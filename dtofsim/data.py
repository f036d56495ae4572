"""`ShardDataset`: a map-style torch Dataset over a shard directory, for training and evaluation.

File handles are opened lazily, per process: a DataLoader worker (fork or spawn) opens its own
on first access (the owning pid is checked, so a handle inherited across fork is never used).
With `resimulate=True` each item is simulated afresh from the stored ground truth, with the
seed SeedSequence([root seed, 1 + epoch]) (`dtofsim.seeds.epoch_seed`) and sample_id = the frame's global index, so every
epoch sees new dToF draws and a given (epoch, sample) is reproducible (DEPTHOR++ §III-B: the
simulation is the augmentation).
"""

from __future__ import annotations

import bisect
import os
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler
from torch.utils.data import default_collate as _default_collate

from .labels import OUTSIDE_FOV
from .measurement import sparse_map
from .seeds import epoch_seed
from .shards.reader import (
    attrs_dict,
    open_shard,
    open_stored_shard,
    parse_components,
    read_frame,
    to_frame,
)
from .shards.store import LocalStore, RemoteStore, open_store

__all__ = ["ShardDataset", "SensorBatchSampler", "collate_mixed", "epoch_seed"]

ZONE_KEYS = ("zone_depth", "zone_valid", "zone_label", "zone_uv")


def _profile_from_text(text: str, where: str) -> Any:
    from . import profile as prof

    if hasattr(prof, "profile_from_toml_text"):
        return prof.profile_from_toml_text(text, where)
    with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as f:
        f.write(text)
    try:
        return prof.load_profile(f.name)
    finally:
        os.unlink(f.name)


def _rgb_chw(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 → (3, H, W) float32 in [0, 1], in numpy (no torch intra-op threads, which
    contend with DataLoader workers)."""
    out = np.empty((3, *rgb.shape[:2]), np.float32)
    np.divide(rgb.transpose(2, 0, 1), np.float32(255.0), out=out, dtype=np.float32)
    return out


class ShardDataset(Dataset):
    """Frames of a shard directory as dicts of tensors.

    Keys (H×W the RGB size, R×C the zones): "rgb" (3,H,W) float32 in [0, 1]; "depth" (1,H,W)
    planar GT m, 0 = unknown; "sparse" (1,H,W) zone depths splatted to pixels, 0 = none;
    "zone_depth" (R,C) float32 NaN = none; "zone_valid" (R,C) bool; "zone_label" (R,C) uint8
    codes as int64; "zone_uv" (R,C,2) pixel x, y; "intrinsics" (3,3) float32; "mde_inv"
    (1,H,W) when stored; "max_range_m" scalar float32; "index" int64 position in this dataset
    (equal to the job's frame index when the directory is complete).

    Args:
        root: a directory written by `dtofsim generate` (its manifest lists the shards), or an
            object store's URL (`s3://bucket/prefix`, dtofsim.shards.store).
        cache_dir: for an object store, a local folder to keep each shard in once downloaded
            (named by its SHA-256, checked against the manifest before use); without it frames
            are read through ranged requests (docs/SHARDS.md, "Object stores", compares the two).
        resimulate: simulate the zones online from the stored GT instead of reading them.
        epoch: the epoch for `resimulate` (or call `set_epoch`); ignored otherwise.
        preset, components: override the stored simulation settings when re-simulating.
        transform: optional callable applied to each item dict.
    """

    def __init__(self, root: str | Path, *, resimulate: bool = False, epoch: int = 0, preset: str | None = None,
                 components: tuple[str, ...] | None = None, transform: Callable[[dict], dict] | None = None,
                 cache_dir: str | Path | None = None) -> None:
        self.store = open_store(root)
        self.root: Path | str = self.store.root if isinstance(self.store, LocalStore) else self.store.location
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        man = self.store.load_manifest()
        self._sha256 = {name: rec.sha256 for name, rec in man.shards.items()}
        if not man.shards:
            raise ValueError(f"{self.root}: the manifest lists no finished shards")
        self._names = sorted(man.shards)
        self._starts: list[int] = []
        total = 0
        for name in self._names:
            self._starts.append(total)
            total += man.shards[name].frames
        self._len = total
        self.resimulate, self.epoch = resimulate, int(epoch)
        self.transform = transform
        self._files: dict[str, Any] = {}
        self._pid: int | None = None
        first = self._open(self._names[0])
        with first:
            attrs = attrs_dict(first)
        self.attrs = attrs
        self.root_seed = int(attrs["root_seed"])
        self.max_range_m = float(attrs["max_range_m"])
        stored = parse_components(attrs["components"])
        if preset is None and components is None:
            self.preset, self.components = attrs["preset"], stored
        else:
            self.preset = preset or attrs["preset"]
            self.components = tuple(components) if components is not None else None
        self._profile: Any = None

    def __len__(self) -> int:
        return self._len

    def set_epoch(self, epoch: int) -> None:
        """Select the re-simulation epoch (takes effect in workers started afterwards)."""
        self.epoch = int(epoch)

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_files"], state["_pid"] = {}, None  # h5py handles never cross processes
        return state

    def _file(self, name: str) -> Any:
        if self._pid != os.getpid():
            self._files, self._pid = {}, os.getpid()
        f = self._files.get(name)
        if f is None:
            f = self._files[name] = self._open(name)
        return f

    def _open(self, name: str) -> Any:
        if isinstance(self.store, RemoteStore) and self.cache_dir is not None:
            return open_shard(self.store.cached_copy(name, self._sha256[name], self.cache_dir))
        return open_stored_shard(self.store, name)

    def locate(self, index: int) -> tuple[str, int]:
        """(shard file name, frame within it) of a global index."""
        if not -self._len <= index < self._len:
            raise IndexError(f"index {index} out of range for {self._len} frames in {self.root}")
        index %= self._len
        k = bisect.bisect_right(self._starts, index) - 1
        return self._names[k], index - self._starts[k]

    def record(self, index: int) -> dict[str, Any]:
        """The raw numpy record of a frame (every stored dataset)."""
        name, i = self.locate(index)
        return read_frame(self._file(name), i)

    def _simulate(self, rec: dict[str, Any]) -> dict[str, Any]:
        from .sim.baselines.prep import prepare_frame
        from .sim.simulate import simulate

        if self._profile is None:
            self._profile = _profile_from_text(self.attrs["profile_toml"], f"{self.root}/{self._names[0]}:profile_toml")
        frame = prepare_frame(self.preset, to_frame(rec))  # a baseline's own GT pre-processing
        m = simulate(frame, self._profile, seed=epoch_seed(self.root_seed, self.epoch),
                     sample_id=int(rec["frame_index"]), preset=self.preset, components=self.components,
                     keep_histogram=False)
        rec = dict(rec)
        rec.update(depth=frame.depth, zone_depth=m.depth, zone_valid=m.valid, zone_label=m.label, zone_uv=m.uv)
        return rec

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        keys = None if self.resimulate else ("rgb", "depth", "intrinsics", "mde_inv", "frame_index", *ZONE_KEYS)
        name, i = self.locate(index)
        rec = read_frame(self._file(name), i, keys)
        if self.resimulate:
            rec = self._simulate(rec)
        h, w = rec["depth"].shape
        sparse = sparse_map(rec["zone_depth"], rec["zone_valid"], rec["zone_uv"], (h, w))
        item = {
            "rgb": torch.from_numpy(_rgb_chw(rec["rgb"])),
            "depth": torch.from_numpy(rec["depth"].astype(np.float32, copy=False))[None],
            "sparse": torch.from_numpy(sparse)[None],
            "zone_depth": torch.from_numpy(rec["zone_depth"].astype(np.float32, copy=False)),
            "zone_valid": torch.from_numpy(rec["zone_valid"].astype(bool)),
            "zone_label": torch.from_numpy(rec["zone_label"].astype(np.int64)),
            "zone_uv": torch.from_numpy(rec["zone_uv"].astype(np.float32, copy=False)),
            "intrinsics": torch.from_numpy(rec["intrinsics"].astype(np.float32)),
            "max_range_m": torch.tensor(self.max_range_m, dtype=torch.float32),
            "index": torch.tensor(index % self._len, dtype=torch.int64),
        }
        if "mde_inv" in rec:
            item["mde_inv"] = torch.from_numpy(rec["mde_inv"].astype(np.float32, copy=False))[None]
        return self.transform(item) if self.transform is not None else item

    def close(self) -> None:
        for f in self._files.values():
            f.close()
        self._files = {}

    def __del__(self) -> None:
        try:
            if self._pid == os.getpid():
                self.close()
        except Exception:
            pass


# ---------------------------------------------------------------------------------------------
# batches from several sensors
# ---------------------------------------------------------------------------------------------

# Padding of a zone grid, per key: what "no zone here" reads as (NaN depth and position, not
# valid, labelled outside the field of view).
_ZONE_PAD: dict[str, Any] = {"zone_depth": float("nan"), "zone_valid": False, "zone_label": OUTSIDE_FOV,
                             "zone_uv": float("nan")}


def collate_mixed(items: Sequence[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Batch `ShardDataset` items whose zone grids differ (several sensors in one batch).

    The zone arrays ("zone_depth", "zone_valid", "zone_label", "zone_uv") are padded at the
    bottom and right to the largest R×C in the batch: padded cells are NaN depth and position,
    not valid, and labelled `OUTSIDE_FOV`, so code that reads only valid zones needs no change.
    Two keys are added: "zone_mask" (B, R, C) bool, True on a sensor's real zones, and
    "zone_shape" (B, 2) int64, each item's own (R, C). Everything else is stacked as
    `default_collate` does; pixel arrays ("rgb", "depth", "sparse", "mde_inv") must share H×W
    (generate every sensor's shards at one `--resolution`). Use it as
    `DataLoader(ConcatDataset([ShardDataset(a), ShardDataset(b)]), collate_fn=collate_mixed)`,
    or batch per sensor with `SensorBatchSampler` and keep the default collate.
    """
    if not items:
        raise ValueError("collate_mixed: empty batch")
    keys = set(items[0])
    for i, it in enumerate(items):
        if set(it) != keys:
            raise ValueError(f"collate_mixed: item {i} has keys {sorted(it)}, item 0 has {sorted(keys)} "
                             "(mix shards with and without mde_inv?)")
    sizes = [tuple(it["rgb"].shape[-2:]) for it in items if "rgb" in it]
    if len(set(sizes)) > 1:
        raise ValueError(f"collate_mixed: images of different sizes in one batch (H, W: {sorted(set(sizes))}); "
                         "generate every sensor's shards at one resolution")
    zone_keys = [k for k in ZONE_KEYS if k in keys]
    batch = _default_collate([{k: v for k, v in it.items() if k not in zone_keys} for it in items])
    if not zone_keys:
        return batch
    shapes = [tuple(it[zone_keys[0]].shape[:2]) for it in items]
    rows, cols = max(r for r, _ in shapes), max(c for _, c in shapes)
    for key in zone_keys:
        first = items[0][key]
        out = torch.full((len(items), rows, cols, *first.shape[2:]), _ZONE_PAD[key], dtype=first.dtype)
        for b, it in enumerate(items):
            r, c = it[key].shape[:2]
            if (r, c) != shapes[b]:
                raise ValueError(f"collate_mixed: item {b}: {key} is {r}x{c}, {zone_keys[0]} {shapes[b]}")
            out[b, :r, :c] = it[key]
        batch[key] = out
    mask = torch.zeros((len(items), rows, cols), dtype=torch.bool)
    for b, (r, c) in enumerate(shapes):
        mask[b, :r, :c] = True
    batch["zone_mask"] = mask
    batch["zone_shape"] = torch.tensor(shapes, dtype=torch.int64)
    return batch


class SensorBatchSampler(Sampler[list[int]]):
    """Batches that never mix sensors, over `ConcatDataset(datasets)` indices.

    `lengths` are the lengths of the concatenated datasets, in order (one per sensor, or per
    shard directory). Each batch holds indices of one dataset only, so the default collate
    works and zone grids stay unpadded; batches of all datasets are interleaved in a seeded
    order (`set_epoch` draws a new one: `numpy.random.Generator(SeedSequence([seed, epoch]))`).
    """

    def __init__(self, lengths: Sequence[int], batch_size: int, *, shuffle: bool = True, seed: int = 0,
                 drop_last: bool = False) -> None:
        if batch_size < 1:
            raise ValueError(f"SensorBatchSampler: batch_size must be >= 1, got {batch_size}")
        if not lengths or any(n < 0 for n in lengths):
            raise ValueError(f"SensorBatchSampler: lengths must be non-negative and not empty, got {list(lengths)}")
        self.lengths, self.batch_size = [int(n) for n in lengths], int(batch_size)
        self.shuffle, self.seed, self.drop_last, self.epoch = shuffle, int(seed), drop_last, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def _batches(self) -> list[list[int]]:
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, self.epoch]))
        batches: list[list[int]] = []
        start = 0
        for n in self.lengths:
            idx = np.arange(start, start + n)
            if self.shuffle:
                idx = rng.permutation(idx)
            for b in range(0, n, self.batch_size):
                chunk = idx[b:b + self.batch_size]
                if len(chunk) == self.batch_size or not self.drop_last:
                    batches.append(chunk.tolist())
            start += n
        if self.shuffle:
            batches = [batches[i] for i in rng.permutation(len(batches))]
        return batches

    def __iter__(self) -> Iterator[list[int]]:
        return iter(self._batches())

    def __len__(self) -> int:
        full = sum(n // self.batch_size for n in self.lengths)
        return full if self.drop_last else full + sum(1 for n in self.lengths if n % self.batch_size)
