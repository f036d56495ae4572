"""Checkpoints: one `torch.save` dict of plain data, written to a temporary file and renamed.

Contents: "model_config" (ModelConfig dict), "model" (state dict), "optimizer", "scheduler",
"step", "best_val_rmse", "train_config" (the TrainConfig dict: seed, steps, prior, ...), and
"format" (an int, bumped on incompatible changes).

A checkpoint is data, never code: it may hold only tensors, numbers, strings, booleans, None
and lists / tuples / dicts of them. `save_checkpoint` refuses anything else, and
`load_checkpoint` reads with `torch.load(..., weights_only=True)`, whose restricted unpickler
rejects every other pickled global *before* constructing it. A checkpoint from an untrusted
source therefore cannot run code when `eval`, `predict` or `train --resume` opens it.
"""

from __future__ import annotations

import pickle
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from ..atomic import atomic_output
from .configs import get_config
from .net import CompletionNet

__all__ = ["FORMAT", "UnsafeCheckpointError", "load_checkpoint", "load_model", "save_checkpoint"]

FORMAT = 1

_PLAIN_SCALARS = (bool, int, float, str, bytes, type(None))


class UnsafeCheckpointError(ValueError):
    """A checkpoint holds (or would hold) a pickled object that is not plain data."""


def _plain_data_path(value: Any, where: str) -> str | None:
    """The key path of the first value that is not plain data, or None when all of it is."""
    if isinstance(value, (torch.Tensor, *_PLAIN_SCALARS)):
        return None
    if isinstance(value, Mapping):
        for key, item in value.items():
            if not isinstance(key, _PLAIN_SCALARS):
                return f"{where} (key of type {type(key).__name__})"
            bad = _plain_data_path(item, f"{where}[{key!r}]")
            if bad is not None:
                return bad
        return None
    if isinstance(value, list | tuple):
        for i, item in enumerate(value):
            bad = _plain_data_path(item, f"{where}[{i}]")
            if bad is not None:
                return bad
        return None
    return f"{where} ({type(value).__module__}.{type(value).__qualname__})"


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> Path:
    """Atomically write `state` (plus the format tag) to `path`; only plain data is accepted."""
    path = Path(path)
    bad = _plain_data_path(state, "state")
    if bad is not None:
        raise UnsafeCheckpointError(
            f"checkpoint {path}: {bad} is not plain data; checkpoints hold only tensors, numbers, "
            "strings, None and lists/dicts of them (convert configs with asdict / to_dict)")
    with atomic_output(path, suffix=".tmp") as tmp:
        torch.save({**state, "format": FORMAT}, tmp)
    return path


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint written by `save_checkpoint`, refusing anything but plain data.

    Errors name the file: missing, not a torch checkpoint, carrying a pickled object other than
    plain data (refused without constructing it), or not a dtofsim checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path}: no such file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UnsafeCheckpointError(
            f"checkpoint {path}: refused: it holds a pickled object that is not plain data "
            f"(tensors, numbers, strings), and dtofsim never unpickles code ({first})") from exc
    except Exception as exc:  # text or random bytes: KeyError(101), RuntimeError, BadZipFile, ...
        detail = f"{type(exc).__name__}: {exc}" if isinstance(exc, KeyError | IndexError | TypeError) else str(exc)
        raise ValueError(f"checkpoint {path}: not a readable torch checkpoint ({detail})") from exc
    if not isinstance(state, dict) or "model" not in state or "model_config" not in state:
        raise ValueError(f"checkpoint {path}: missing 'model' / 'model_config' (not a dtofsim checkpoint)")
    if state.get("format") != FORMAT:
        raise ValueError(f"checkpoint {path}: format {state.get('format')!r}, this version reads {FORMAT}")
    return state


def load_model(path: str | Path, device: str | torch.device = "cpu") -> tuple[CompletionNet, dict[str, Any]]:
    """(model in eval mode on `device` (auto | cpu | cuda[:N]), checkpoint dict)."""
    from .device import resolve_device

    device = resolve_device(device)
    state = load_checkpoint(path)
    weights = state["model"]
    if not isinstance(weights, Mapping) or not all(isinstance(v, torch.Tensor) for v in weights.values()):
        raise ValueError(f"checkpoint {path}: 'model' is not a state dict of tensors (not a dtofsim checkpoint)")
    for name, tensor in weights.items():
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            bad = int((~torch.isfinite(tensor)).sum())
            raise ValueError(f"checkpoint {path}: weight {name!r} holds {bad} NaN/inf value(s) of {tensor.numel()} "
                             "(a diverged or damaged training run); its predictions would be NaN")
    try:
        model = CompletionNet(get_config(state["model_config"]))
        model.load_state_dict(weights)
    except (RuntimeError, KeyError, TypeError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"checkpoint {path}: its weights do not fit its model_config ({first})") from exc
    return model.to(device).eval(), state
