"""Safe choice of the Mitsuba 3 variant: `cuda_ad_rgb` where CUDA and OptiX render, else
`llvm_ad_rgb` when a usable LLVM is present, else `scalar_rgb`.

Why a subprocess: Dr.Jit loads whatever `libLLVM` it finds, and some versions (15/16) abort the
whole process with an uncatchable `LLVM ERROR` the first time a kernel is compiled (see
docs/INSTALL.md §2). So the LLVM variant is tried once in a child Python that renders a
tiny scene; only if that child exits cleanly does the caller's process switch to it. The answer is
cached per process (and in the environment, so worker processes do not probe again). The CUDA
variant is probed the same way, but only where the CUDA driver and OptiX libraries can be found at
all, so CPU machines pay nothing. `select_variant` is the decision itself, a pure function of the
compiled variants, the probes and `DTOFSIM_MITSUBA_VARIANT` (docs/INSTALL.md §2), so it is tested
without a GPU.
"""

from __future__ import annotations

import ctypes
import logging
import os
import subprocess
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path

__all__ = ["CUDA_VARIANT", "LLVM_VARIANT", "SCALAR_VARIANT", "choose_variant", "cuda_libraries_present",
           "cuda_usable", "llvm_usable", "select_variant", "set_thread_count", "single_thread", "use_variant"]

log = logging.getLogger(__name__)

CUDA_VARIANT = "cuda_ad_rgb"
LLVM_VARIANT = "llvm_ad_rgb"
SCALAR_VARIANT = "scalar_rgb"
_ENV_KEY = "DTOFSIM_LLVM_USABLE"  # "1"/"0": cached probe result inherited by child processes
_ENV_CUDA_KEY = "DTOFSIM_CUDA_USABLE"  # the same for the CUDA probe
_ENV_FORCE = "DTOFSIM_MITSUBA_VARIANT"  # set by a user to force a variant

# Renders one pixel of a one-shape scene: compiles and runs a real kernel, which is where a wrong
# LLVM aborts (and where a CUDA variant without a working driver or OptiX fails).
_PROBE = """
import sys
import mitsuba as mi
mi.set_variant(sys.argv[1])
scene = mi.load_dict({"type": "scene", "s": {"type": "sphere"}, "i": {"type": "path"},
    "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 2, "height": 2}}})
img = mi.render(scene, spp=1)
import numpy as np
assert np.isfinite(np.asarray(img)).all()
print("ok")
"""

# Shared libraries a CUDA variant loads: the driver API and OptiX (shipped with the NVIDIA driver).
_CUDA_LIBS = ("libcuda.so.1", "libnvoptix.so.1")


_LIB_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64", "/usr/lib", "/usr/local/lib",
             "/usr/lib/llvm-*/lib", "/usr/lib/wsl/lib")
_LIB_PATTERNS = ("libLLVM*.so*", "libcuda.so*", "libnvoptix.so*")


def _probe_key(variant: str) -> str:
    """What a probe's answer depends on: the variant, Mitsuba's and Dr.Jit's versions, the Python,
    and every LLVM / CUDA / OptiX library Dr.Jit could load (path, size, modification time)."""
    import glob
    import hashlib
    import json

    import drjit
    import mitsuba

    dirs = [*_LIB_DIRS, *os.environ.get("LD_LIBRARY_PATH", "").split(os.pathsep)]
    libs = set()
    for d in filter(None, dirs):
        for pat in _LIB_PATTERNS:
            libs.update(glob.glob(os.path.join(d, pat)))
    forced = os.environ.get("DRJIT_LIBLLVM_PATH")
    if forced:
        libs.add(forced)
    stats = []
    for lib in sorted(libs):
        try:
            st = os.stat(lib)
            stats.append([lib, os.path.realpath(lib), st.st_size, st.st_mtime_ns])
        except OSError:
            stats.append([lib, None, None, None])
    key = [variant, mitsuba.__version__, getattr(drjit, "__version__", "?"), sys.executable, sys.version, stats]
    return hashlib.sha256(json.dumps(key).encode()).hexdigest()


def _probe_cache_file() -> Path:
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(root) / "dtofsim" / "variant-probes.json"


def _cached_probe(key: str) -> bool | None:
    import json

    try:
        answer = json.loads(_probe_cache_file().read_text()).get(key)
    except (OSError, ValueError, AttributeError):
        return None
    return answer if isinstance(answer, bool) else None


def _store_probe(key: str, ok: bool) -> None:
    import json

    from dtofsim.atomic import atomic_write_text

    path = _probe_cache_file()
    try:
        table = json.loads(path.read_text())
        table = table if isinstance(table, dict) else {}
    except (OSError, ValueError):
        table = {}
    table[key] = ok
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, json.dumps(table, indent=1, sort_keys=True))
    except OSError as exc:  # a read-only home only costs the next process another probe
        log.info("variant probe result not cached (%s): %s", path, exc)


def _probe(variant: str, env_key: str, timeout_s: float) -> bool:
    """True when `variant` renders in a child process (cached in `env_key` for child processes,
    and on disk keyed by `_probe_key`, so the next process does not start a child again: the
    child costs 1–2 s, a noticeable share of a short `generate`). Only successes are stored."""
    cached = os.environ.get(env_key)
    if cached in {"0", "1"}:
        return cached == "1"
    key = None
    try:
        key = _probe_key(variant)
        known = _cached_probe(key)
        if known is not None:
            os.environ[env_key] = "1" if known else "0"
            return known
    except ImportError:
        pass
    try:
        import mitsuba as mi

        if variant not in mi.variants():
            ok = False
        else:
            res = subprocess.run([sys.executable, "-c", _PROBE, variant], capture_output=True, text=True,
                                 timeout=timeout_s, check=False)
            ok = res.returncode == 0 and res.stdout.strip().endswith("ok")
            if not ok:
                tail = (res.stderr or res.stdout).strip().splitlines()[-1:] or ["(no output)"]
                log.info("%s variant probe failed (exit %s): %s", variant, res.returncode, tail[0])
    except (OSError, subprocess.SubprocessError, ImportError) as exc:
        log.info("%s variant probe could not run: %s", variant, exc)
        ok = False
    os.environ[env_key] = "1" if ok else "0"
    if key is not None and ok:  # only successes: a failure may be a timeout on a loaded machine
        _store_probe(key, ok)
    return ok


@lru_cache(maxsize=1)
def llvm_usable(timeout_s: float = 120.0) -> bool:
    """True when `llvm_ad_rgb` renders in a child process without crashing (cached)."""
    return _probe(LLVM_VARIANT, _ENV_KEY, timeout_s)


def cuda_libraries_present(libs: Sequence[str] = _CUDA_LIBS) -> bool:
    """True when the CUDA driver and OptiX libraries load (cheap; no GPU work, no child process)."""
    for name in libs:
        try:
            ctypes.CDLL(name)
        except OSError:
            return False
    return True


@lru_cache(maxsize=1)
def cuda_usable(timeout_s: float = 120.0) -> bool:
    """True when `cuda_ad_rgb` renders in a child process (cached). Machines without the CUDA driver
    or OptiX libraries answer False at once, without starting a child."""
    cached = os.environ.get(_ENV_CUDA_KEY)
    if cached in {"0", "1"}:
        return cached == "1"
    if not cuda_libraries_present():
        os.environ[_ENV_CUDA_KEY] = "0"
        return False
    return _probe(CUDA_VARIANT, _ENV_CUDA_KEY, timeout_s)


def select_variant(available: Sequence[str], *, forced: str | None = None,
                   cuda_ok: Callable[[], bool] = lambda: False,
                   llvm_ok: Callable[[], bool] = lambda: False) -> tuple[str, str]:
    """(variant, why): the decision of `choose_variant`, free of Mitsuba and of the machine.

    `available` lists the compiled variants (`mi.variants()`); `cuda_ok` / `llvm_ok` are the
    probes, called only when needed and in that order (GPU first, then the LLVM CPU variant, then
    `scalar_rgb`). `forced` is `DTOFSIM_MITSUBA_VARIANT`: any compiled variant, checked by its
    probe when it is a CUDA or LLVM one, so a forced variant never falls back silently.
    """
    if forced:
        if forced not in available:
            raise ValueError(f"{_ENV_FORCE}={forced!r}: not a compiled Mitsuba variant; "
                             f"expected one of {', '.join(sorted(available))}")
        if forced.startswith("cuda_") and not cuda_ok():
            raise RuntimeError(f"{_ENV_FORCE}={forced!r} but the CUDA/OptiX probe failed (see log)")
        if forced.startswith("llvm_") and not llvm_ok():
            raise RuntimeError(f"{_ENV_FORCE}={forced!r} but the LLVM probe failed (see log)")
        return forced, f"forced by {_ENV_FORCE}"
    if CUDA_VARIANT in available and cuda_ok():
        return CUDA_VARIANT, "CUDA and OptiX found: rendering on the GPU"
    if LLVM_VARIANT in available and llvm_ok():
        return LLVM_VARIANT, "a usable LLVM was found"
    return SCALAR_VARIANT, "no GPU and no usable LLVM: rendering is several times slower"


@lru_cache(maxsize=1)
def choose_variant() -> str:
    """The variant dtofsim renders with; logged once. `DTOFSIM_MITSUBA_VARIANT` overrides."""
    import mitsuba as mi

    variant, why = select_variant(mi.variants(), forced=os.environ.get(_ENV_FORCE) or None,
                                  cuda_ok=cuda_usable, llvm_ok=llvm_usable)
    log.info("Mitsuba variant %s (%s)", variant, why)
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
