"""Safe choice of the Mitsuba 3 variant (`llvm_ad_rgb` when a usable LLVM is present, else `scalar_rgb`).

Why a subprocess: Dr.Jit loads whatever `libLLVM` it finds, and some versions (15/16) abort the
whole process with an uncatchable `LLVM ERROR` the first time a kernel is compiled (see
docs/INSTALL.md §2). So the LLVM variant is tried once in a child Python that renders a
tiny scene; only if that child exits cleanly does the caller's process switch to it. The answer is
cached per process (and in the environment, so worker processes do not probe again).
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from functools import lru_cache

__all__ = ["LLVM_VARIANT", "SCALAR_VARIANT", "choose_variant", "llvm_usable", "set_thread_count", "single_thread",
           "use_variant"]

log = logging.getLogger(__name__)

LLVM_VARIANT = "llvm_ad_rgb"
SCALAR_VARIANT = "scalar_rgb"
_ENV_KEY = "DTOFSIM_LLVM_USABLE"  # "1"/"0": cached probe result inherited by child processes
_ENV_FORCE = "DTOFSIM_MITSUBA_VARIANT"  # set by a user to force a variant

# Renders one pixel of a one-shape scene: compiles and runs a real kernel, which is where a wrong
# LLVM aborts.
_PROBE = """
import mitsuba as mi
mi.set_variant("llvm_ad_rgb")
scene = mi.load_dict({"type": "scene", "s": {"type": "sphere"}, "i": {"type": "path"},
    "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 2, "height": 2}}})
img = mi.render(scene, spp=1)
import numpy as np
assert np.isfinite(np.asarray(img)).all()
print("ok")
"""


@lru_cache(maxsize=1)
def llvm_usable(timeout_s: float = 120.0) -> bool:
    """True when `llvm_ad_rgb` renders in a child process without crashing (cached)."""
    cached = os.environ.get(_ENV_KEY)
    if cached in {"0", "1"}:
        return cached == "1"
    try:
        import mitsuba as mi

        if LLVM_VARIANT not in mi.variants():
            ok = False
        else:
            res = subprocess.run(
                [sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=timeout_s, check=False
            )
            ok = res.returncode == 0 and res.stdout.strip().endswith("ok")
            if not ok:
                tail = (res.stderr or res.stdout).strip().splitlines()[-1:] or ["(no output)"]
                log.info("LLVM variant probe failed (exit %s): %s", res.returncode, tail[0])
    except (OSError, subprocess.SubprocessError, ImportError) as exc:
        log.info("LLVM variant probe could not run: %s", exc)
        ok = False
    os.environ[_ENV_KEY] = "1" if ok else "0"
    return ok


@lru_cache(maxsize=1)
def choose_variant() -> str:
    """The variant dtofsim renders with; logged once. `DTOFSIM_MITSUBA_VARIANT` overrides."""
    forced = os.environ.get(_ENV_FORCE)
    if forced:
        if forced not in (LLVM_VARIANT, SCALAR_VARIANT):
            raise ValueError(f"{_ENV_FORCE}={forced!r}: expected {LLVM_VARIANT!r} or {SCALAR_VARIANT!r}")
        if forced == LLVM_VARIANT and not llvm_usable():
            raise RuntimeError(f"{_ENV_FORCE}={forced!r} but the LLVM probe failed (see log)")
        variant = forced
        log.info("Mitsuba variant %s (forced by %s)", variant, _ENV_FORCE)
    elif llvm_usable():
        variant = LLVM_VARIANT
        log.info("Mitsuba variant %s (a usable LLVM was found)", variant)
    else:
        variant = SCALAR_VARIANT
        log.info("Mitsuba variant %s (no usable LLVM: rendering is several times slower)", variant)
    return variant


def use_variant(variant: str | None = None):
    """Set the Mitsuba variant (default: `choose_variant()`) and return the `mitsuba` module."""
    import mitsuba as mi

    variant = variant or choose_variant()
    if mi.variant() != variant:
        mi.set_variant(variant)
    return mi


def set_thread_count(n: int = 1) -> None:
    """Limit Dr.Jit's worker threads (call with 1 in worker processes so 2 cores aren't oversubscribed)."""
    if n < 1:
        raise ValueError(f"set_thread_count: n must be >= 1, got {n}")
    import drjit as dr

    dr.set_thread_count(int(n))


@contextmanager
def single_thread() -> Iterator[None]:
    """Run the enclosed renders on one Dr.Jit thread, then restore the previous count.

    Why: the LLVM backend splits a render's wavefront into blocks that its thread pool takes in
    whatever order the threads get to them, and every sample is splatted into the film with an
    atomic float add (the Gaussian filter also spreads it over neighbouring pixels). Float
    addition is not associative, so with two or more threads the sum in a pixel depends on
    scheduling and the low bits (and, after sRGB quantisation, a few uint8 values) change from
    run to run; with one thread the blocks are summed in a fixed order and the bytes repeat
    (docs/SHARDS.md, "Determinism and checksums"). Scalar variants are single-threaded anyway.
    """
    import drjit as dr

    before = int(dr.thread_count())
    if before == 1:
        yield
        return
    dr.set_thread_count(1)
    try:
        yield
    finally:
        dr.set_thread_count(before)
