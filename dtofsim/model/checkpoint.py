"""Checkpoints: one `torch.save` dict, written to a temporary file and renamed into place.

Contents: "model_config" (ModelConfig dict), "model" (state dict), "optimizer", "scheduler",
"step", "best_val_rmse", "train_config" (the TrainConfig dict: seed, steps, prior, ...), and
"format" (an int, bumped on incompatible changes).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from ..atomic import atomic_output
from .configs import get_config
from .net import CompletionNet

__all__ = ["FORMAT", "load_checkpoint", "load_model", "save_checkpoint"]

FORMAT = 1


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> Path:
    """Atomically write `state` (plus the format tag) to `path`."""
    path = Path(path)
    with atomic_output(path, suffix=".tmp") as tmp:
        torch.save({**state, "format": FORMAT}, tmp)
    return path


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint written by `save_checkpoint`; clear errors for a missing / foreign file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path}: no such file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # pickle / zip errors: say which file
        raise ValueError(f"checkpoint {path}: not a readable torch checkpoint ({exc})") from exc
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
    model = CompletionNet(get_config(state["model_config"]))
    model.load_state_dict(state["model"])
    return model.to(device).eval(), state
