"""Every seed stream of a dtofsim job, in one place (the brief's determinism rule).

A job has one root seed (0 ≤ seed < 2^63; seed 0 is a seed). Frame i of the job draws from
numpy `SeedSequence`s derived from (root, i) only, never from a worker, engine or global RNG:

- the simulation of frame i: `SeedSequence([root, i])`, with one child per stage (`SIM_STAGES`,
  spawn key (k,)), so switching one component on or off never changes another's draws;
  `dtofsim.seedstreams.SampleStreams` makes those children bit for bit, sharing their common mixing;
- the conditions of sequence q (frames q·L … q·L + L − 1, L = `conditions.sequence_length`):
  child `CONDITIONS_STREAM` (spawn key (7,)) of `SeedSequence([root, q])` (`conditions_rng`);
- the frame source (procedural room, synthetic room, scene-file view): `SeedSequence([root, i, 1])`
  (`SOURCE_STREAM`), as a 32-bit seed (`source_seed`);
- the transient render of frame i (`physics="transient"`): `SeedSequence([root, i, 2])`
  (`TRANSIENT_STREAM`);
- re-simulation per epoch (`dtofsim.data.ShardDataset(resimulate=True)`): epoch e simulates with
  the root `epoch_seed(root, e)` = 32 bits of `SeedSequence([root, 1 + e])`, which never equals
  the stored draw's root.

The numbers are fixed: changing one changes every shard written since (tests/test_golden.py).
"""

from __future__ import annotations

import numpy as np

__all__ = ["CONDITIONS_STREAM", "SEED_LIMIT", "SIM_STAGES", "SOURCE_STREAM", "TRANSIENT_STREAM", "conditions_rng", "epoch_seed",
           "frame_stream_seed",
           "source_seed", "stage_rng", "transient_seed"]

SEED_LIMIT = 2**63
"""Root seeds and frame indices are 0 ≤ value < 2^63: they are stored as int64 attributes and
datasets and fed to SeedSequence (every command's `--seed` and `--index` take this range)."""

SIM_STAGES: dict[str, int] = {"physics": 0, "od": 1, "sr": 2, "ce": 3, "ra": 4, "baseline": 5, "noise": 6}
"""Simulation stage → child index of the sample's SeedSequence. Fixed numbers, not registry
positions: a stage's draws must not change when another component is added."""

CONDITIONS_STREAM = 7
"""Spawn key of a sequence's conditions under SeedSequence([root, sequence]): after the stages
0–6 of `SIM_STAGES`, so a sequence id that equals a sample id never shares a stage's draws."""

SOURCE_STREAM = 1
"""Third word of frame i's source stream: SeedSequence([root, i, 1])."""

TRANSIENT_STREAM = 2
"""Third word of frame i's transient-render stream: SeedSequence([root, i, 2])."""


def frame_stream_seed(root_seed: int, index: int, stream: int) -> int:
    """32 bits of SeedSequence([root, index, stream]): the seed of one of frame `index`'s streams."""
    return int(np.random.SeedSequence([int(root_seed), int(index), int(stream)]).generate_state(1)[0])


def source_seed(root_seed: int, index: int) -> int:
    """Seed of frame `index` for a seeded source: 32 bits of SeedSequence([root, index, 1])."""
    return frame_stream_seed(root_seed, index, SOURCE_STREAM)


def transient_seed(root_seed: int, index: int) -> int:
    """Seed of frame `index`'s transient render: 32 bits of SeedSequence([root, index, 2])."""
    return frame_stream_seed(root_seed, index, TRANSIENT_STREAM)


def epoch_seed(root_seed: int, epoch: int) -> int:
    """The simulation seed of an epoch when re-simulating (epoch e ≥ 0 never equals the stored draw)."""
    return int(np.random.SeedSequence([int(root_seed), 1 + int(epoch)]).generate_state(1)[0])


def stage_rng(sample: np.random.SeedSequence | tuple[int, int], stage: str) -> np.random.Generator:
    """The generator of simulation `stage` under a sample's SeedSequence([seed, sample_id]):
    child `SIM_STAGES[stage]`, as `SeedSequence.spawn` would number it (spawn key (k,)).
    `sample` may be the (seed, sample_id) pair itself: the child needs only the parent's entropy,
    and not making the parent saves a fifth of the cost."""
    entropy = list(sample) if isinstance(sample, tuple) else sample.entropy
    return np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=(SIM_STAGES[stage],)))


def conditions_rng(root_seed: int, sequence: int) -> np.random.Generator:
    """The generator of sequence `sequence`'s conditions (`dtofsim.sim.conditions`)."""
    return np.random.default_rng(np.random.SeedSequence([int(root_seed), int(sequence)], spawn_key=(CONDITIONS_STREAM,)))
