"""Open the training / evaluation data the commands name: `dtofsim.data.ShardDataset(DIR)`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from torch.utils.data import Dataset

__all__ = ["check_prior", "open_shards", "prior_modes"]


def open_shards(directory: str | Path, option: str = "--shards") -> Dataset:
    """A ShardDataset over the shards in `directory`; clear errors for a bad folder."""
    path = Path(directory)
    if not path.exists():
        raise FileNotFoundError(f"{option} {path}: no such file or folder")
    try:
        from dtofsim.data import ShardDataset
    except ImportError as exc:
        raise RuntimeError(f"{option} {path}: dtofsim.data.ShardDataset is not available ({exc})") from exc
    ds = ShardDataset(path)
    if len(ds) == 0:
        raise ValueError(f"{option} {path}: no frames found")
    return ds


def _shard_datasets(dataset: Any) -> list[Any]:
    """The ShardDatasets behind a dataset: itself, a ConcatDataset's parts or a Subset's base."""
    if hasattr(dataset, "datasets"):  # ConcatDataset
        return [d for part in dataset.datasets for d in _shard_datasets(part)]
    if hasattr(dataset, "dataset") and hasattr(dataset, "indices"):  # Subset
        return _shard_datasets(dataset.dataset)
    return [dataset] if hasattr(dataset, "_names") and hasattr(dataset, "_file") else []


def prior_modes(dataset: Any) -> tuple[tuple[str, ...], list[str]]:
    """The `--prior` modes a dataset supports, and its shards (DIR/NAME) without a stored `mde_inv`.

    `none` and `synthetic` need only the ground truth every shard stores; `shard` needs every
    shard to hold `mde_inv` (`dtofsim detect DIR --prior P --store-prior` or
    `dtofsim.mde.store` attach one; fresh `dtofsim generate` output has none). Reads each
    shard's dataset names only, through the dataset's own handles (local or object store)."""
    missing = [f"{ds.root}/{name}" for ds in _shard_datasets(dataset) for name in ds._names
               if "mde_inv" not in ds._file(name)]
    return (("none", "synthetic") if missing else ("none", "shard", "synthetic")), missing


def check_prior(dataset: Any, mode: str, option: str = "--shards") -> None:
    """Refuse `prior=shard` on shards without a stored prior before anything is built or written,
    naming the shards and the modes they do support."""
    if mode != "shard":
        return
    modes, missing = prior_modes(dataset)
    if not missing:
        return
    folder, _, name = missing[0].rpartition("/")
    more = f" and {len(missing) - 1} more" if len(missing) > 1 else ""
    raise ValueError(
        f"prior='shard': {option} {folder}: {name}{more} store no MDE prior (mde_inv; fresh "
        f"`dtofsim generate` output has none). These shards support "
        f"{' or '.join(repr(m).join(('prior=', '')) for m in modes)}: 'synthetic' derives a prior from the "
        "ground truth, 'none' trains the no-prior model; or attach a prior first with "
        f"`dtofsim detect {folder} --prior synthetic --store-prior`")
