"""The stage generators of one simulated sample, made faster than numpy makes them, bit for bit the same.

Every frame needs one generator per simulation stage, `default_rng(SeedSequence([seed, sample_id],
spawn_key=(k,)))` (`dtofsim.seeds.stage_rng`). Making six of them cost ~5 % of a VL53L5CX frame,
and most of it is the same work six times: SeedSequence's entropy mixing (numpy's documented,
version-stable algorithm) first mixes the run entropy [seed, sample_id], which all stages share,
and only then the spawn key. `SampleStreams` mixes the shared part once and each stage's key on
top, and hands numpy's PCG64 the resulting pool through the `ISeedSequence` interface, so the
generators are exactly numpy's own (tests/test_fastpath.py compares them with `stage_rng`).
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np
from numpy.random.bit_generator import ISeedSequence

from .seeds import SIM_STAGES

__all__ = ["SampleStreams"]

_M32 = 0xFFFFFFFF
_INIT_A, _MULT_A = 0x43B0D7E5, 0x931E8875  # SeedSequence's entropy hash
_INIT_B, _MULT_B = 0x8B51F9DD, 0x58F38DED  # its output hash
_MIX_L, _MIX_R = 0xCA01F9DD, 0x4973F715
_POOL = 4  # SeedSequence's default pool size (words of 32 bits)


def _words(n: int) -> list[int]:
    """A non-negative int as little-endian 32-bit words, as SeedSequence reads it (0 is one word)."""
    if n == 0:
        return [0]
    out = []
    while n:
        out.append(n & _M32)
        n >>= 32
    return out


def _hashmix(value: int, const: int) -> tuple[int, int]:
    value ^= const
    const = (const * _MULT_A) & _M32
    value = (value * const) & _M32
    return value ^ (value >> 16), const


def _mix(x: int, y: int) -> int:
    r = (_MIX_L * x - _MIX_R * y) & _M32
    return r ^ (r >> 16)


class _Pool(ISeedSequence):
    """A mixed entropy pool: what `SeedSequence.generate_state` derives a bit generator's seed from."""

    __slots__ = ("pool",)

    def __init__(self, pool: list[int]) -> None:
        self.pool = pool

    def generate_state(self, n_words: int, dtype: Any = np.uint32) -> np.ndarray:
        dt = np.dtype(dtype)
        if dt not in (np.dtype(np.uint32), np.dtype(np.uint64)):
            raise ValueError(f"generate_state: dtype must be uint32 or uint64, got {dt}")
        n = n_words * 2 if dt == np.uint64 else n_words
        const, out = _INIT_B, []
        for i in range(n):
            v = self.pool[i % _POOL] ^ const
            const = (const * _MULT_B) & _M32
            v = (v * const) & _M32
            out.append(v ^ (v >> 16))
        words = np.array(out, "<u4")  # SeedSequence's words, little-endian whatever the host
        return words.view("<u8").astype(np.uint64) if dt == np.uint64 else words.astype(np.uint32)


class SampleStreams:
    """One generator per simulation stage (`dtofsim.seeds.SIM_STAGES`) of sample (seed, sample_id),
    made on demand: `streams["physics"]` is `stage_rng(SeedSequence([seed, sample_id]), "physics")`."""

    def __init__(self, seed: int, sample_id: int) -> None:
        for name, value in (("seed", seed), ("sample_id", sample_id)):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
                raise ValueError(f"{name}: expected a non-negative integer, got {value!r}")
        run = _words(int(seed)) + _words(int(sample_id))
        if len(run) > _POOL:  # both words fit below 2^64 each; a larger value would need numpy's own path
            raise ValueError(f"seed, sample_id: expected values below 2^64, got {seed}, {sample_id}")
        run += [0] * (_POOL - len(run))  # a spawn key follows: the run entropy fills the pool first
        const, mixer = _INIT_A, [0] * _POOL
        for i in range(_POOL):
            mixer[i], const = _hashmix(run[i], const)
        for src in range(_POOL):
            for dst in range(_POOL):
                if src != dst:
                    v, const = _hashmix(mixer[src], const)
                    mixer[dst] = _mix(mixer[dst], v)
        self._mixer, self._const = mixer, const
        self._made: dict[str, np.random.Generator] = {}

    def __getitem__(self, stage: str) -> np.random.Generator:
        rng = self._made.get(stage)
        if rng is None:
            mixer, const = list(self._mixer), self._const
            for w in _words(SIM_STAGES[stage]):  # the spawn key, mixed into every pool word
                for dst in range(_POOL):
                    v, const = _hashmix(w, const)
                    mixer[dst] = _mix(mixer[dst], v)
            # numpy: "BitGenerator implementations should treat any object that adheres to this
            # interface [ISeedSequence] as a seed sequence"; its stubs list SeedSequence only.
            pool = cast(np.random.SeedSequence, _Pool(mixer))
            rng = self._made[stage] = np.random.Generator(np.random.PCG64(pool))
        return rng
