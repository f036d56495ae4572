"""Open the training / evaluation data the commands name: `dtofsim.data.ShardDataset(DIR)`."""

from __future__ import annotations

from pathlib import Path

from torch.utils.data import Dataset

__all__ = ["open_shards"]


def open_shards(directory: str | Path, option: str = "--shards", resimulate: bool = False) -> Dataset:
    """A ShardDataset over the shards in `directory`; clear errors for a bad folder.

    resimulate: draw the zones afresh from the stored GT (per epoch in training, dtofsim.data);
    shards of recorded real-sensor zones (preset "recorded") cannot be, and keep their zones.
    """
    path = Path(directory)
    if not path.exists():
        raise FileNotFoundError(f"{option} {path}: no such file or folder")
    try:
        from dtofsim.data import ShardDataset
    except ImportError as exc:
        raise RuntimeError(f"{option} {path}: dtofsim.data.ShardDataset is not available ({exc})") from exc
    ds = ShardDataset(path)
    if resimulate and ds.preset != "recorded":
        ds = ShardDataset(path, resimulate=True)
    if len(ds) == 0:
        raise ValueError(f"{option} {path}: no frames found")
    return ds
