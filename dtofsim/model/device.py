"""Where training and evaluation run (`--device auto|cpu|cuda[:N]`) and in which precision.

Mixed precision: on CUDA the forward pass runs under `torch.autocast` in bfloat16 by default
(`precision="auto"`; same exponent range as float32, so SILog's logarithms need no loss scaling);
"fp16" uses float16 with a gradient scaler. On the CPU "auto" means float32: bfloat16 autocast pays
only on CPUs with AMX / AVX512-BF16 (bench/train_small.py --precision bf16 measures it) and is
much slower elsewhere, so it is asked for explicitly with "bf16". The parameter-free parts of the model (the aligned base, the CSPN
propagation) always run in float32 (dtofsim.model.net).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch

__all__ = ["PRECISIONS", "autocast", "autocast_dtype", "resolve_device"]

PRECISIONS = ("auto", "fp32", "bf16", "fp16")


def resolve_device(name: str | torch.device, option: str = "--device") -> torch.device:
    """torch.device for "auto" (CUDA when available, else CPU), "cpu", "cuda", "cuda:N"; clear errors."""
    if isinstance(name, torch.device):
        name = str(name)
    text = str(name).strip().lower()
    if text == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(text)
    except RuntimeError as exc:
        raise ValueError(f"{option} {name!r}: not a torch device (use auto, cpu, cuda or cuda:N)") from exc
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"{option} {name!r}: CUDA is not available in this torch build / machine (use cpu or auto)")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(f"{option} {name!r}: only {torch.cuda.device_count()} CUDA device(s) present")
    elif dev.type != "cpu":
        raise ValueError(f"{option} {name!r}: only cpu and cuda devices are supported")
    return dev


def autocast_dtype(device: torch.device, precision: str = "auto") -> torch.dtype | None:
    """The autocast dtype for a device and precision setting, or None for float32."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision {precision!r}: choose one of {PRECISIONS}")
    if precision == "fp32":
        return None
    if precision == "auto":
        return torch.bfloat16 if device.type == "cuda" else None
    if precision == "fp16" and device.type != "cuda":
        raise ValueError("precision 'fp16': float16 autocast is for CUDA; use bf16 or fp32 on the CPU")
    return torch.bfloat16 if precision == "bf16" else torch.float16


@contextlib.contextmanager
def autocast(device: torch.device, precision: str = "auto") -> Iterator[None]:
    """`torch.autocast` for the setting (a no-op context for float32)."""
    dtype = autocast_dtype(device, precision)
    if dtype is None:
        yield
    else:
        with torch.autocast(device.type, dtype=dtype):
            yield
