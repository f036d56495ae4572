"""Will a `generate` job fit? Disk and memory estimates checked before anything is written.

A job that cannot fit is refused at the door with the numbers (issue 14): `--frames 10^11`
used to hang while its shard list grew, `--resolution 100000x100000` and a 512×512-zone
profile failed deep inside the simulator with an 8 GiB allocation.

Disk: finished shards of the same job give the bytes per frame (on `--resume`); otherwise a
lower bound, the uncompressed per-frame size divided by `MAX_COMPRESSION`, so only a job that
surely cannot fit is refused here. Each shard is checked again against its exact size just
before it is written (`dtofsim.shards.writer.publish_image`).

Memory: a per-frame working-set model of the renderer, the simulator (per sub-ray and per
histogram bin arrays, float64) and the in-memory shard image, times the number of processes
working at once, against the memory the kernel reports as available. The coefficients are
upper-end counts of the float64 arrays alive at once; they are an estimate, not a measurement.

The same checks guard every other door that builds frames (issue 19 §2): `dtofsim simulate` and
`dtofsim sensors check` (`check_frame`: one process, one frame; a profile whose zone grid cannot
be simulated at its own camera size is refused by `sensors check`, not accepted and then failed
by `simulate`), and the renderers (`check_render`: Mitsuba renders at most 2^32 samples per pass,
and its multi-pass split fails unless spp divides evenly, so a larger W·H·spp is refused).
"""

from __future__ import annotations

import os
from typing import Any

from ..diskspace import device_of, free_bytes

__all__ = ["DEFAULT_SPP", "MAX_COMPRESSION", "RENDER_SAMPLE_LIMIT", "ResourceError", "available_memory", "check_disk",
           "check_frame", "check_frame_size", "check_memory", "check_render", "frame_memory_bytes",
           "frame_stored_bytes"]

MAX_COMPRESSION = 16.0
"""No shard of rendered or dataset frames compresses better than this (flat synthetic rooms
reach about 5× with Blosc lz4), so raw size / 16 is a safe lower bound of what a frame takes."""

PIXEL_STORED = 3 + 4 + 4 + 6 + 1  # rgb uint8×3, depth, albedo float32, normals float16×3, material
PIXEL_WORKING = 400  # bytes per pixel while rendering + simulating (AOV float64×8, RGB, copies)
RAY_WORKING = 160  # bytes per zone sub-ray (direction, hit point, depth, reflectance, weights; float64)
BIN_WORKING = 48  # bytes per zone histogram bin (expected and drawn counts, float64, + peaks)
DEFAULT_SPP = 16
"""The renderers' samples per pixel when none is asked for (`dtofsim.renderers`)."""
RENDER_SAMPLE_LIMIT = 2**32
"""Path-tracing samples (W·H·spp) Mitsuba's LLVM/CUDA variants take in one pass; beyond it Mitsuba
splits the render into passes, which fails unless spp divides evenly ("sample_count should be a
multiple of samples_per_wavefront"), and any such render would run for days on a CPU."""


class ResourceError(ValueError):
    """The job cannot fit on the disk or in memory; the message has the numbers."""


def _zone_counts(profile: Any) -> tuple[int, int, int, int]:
    z, h = profile.zones, profile.histogram
    return int(z.rows) * int(z.cols), int(z.samples) ** 2, int(h.bins), int(profile.photons.max_targets)


def frame_stored_bytes(profile: Any, width: int, height: int, keep_histogram: bool = True) -> int:
    """Uncompressed bytes of one frame's datasets in a shard."""
    zones, _, bins, targets = _zone_counts(profile)
    per_zone = 4 * 7 + 2 + 8 + 4 * targets + (4 * bins if keep_histogram else 0)
    return int(width) * int(height) * PIXEL_STORED + zones * per_zone + 512


def frame_memory_bytes(profile: Any, width: int, height: int, shard_frames: int = 1,
                       keep_histogram: bool = True) -> int:
    """Estimated peak memory of one process writing a shard of `shard_frames` such frames."""
    zones, rays, bins, _ = _zone_counts(profile)
    working = int(width) * int(height) * PIXEL_WORKING + zones * rays * RAY_WORKING + zones * bins * BIN_WORKING
    # the shard is built in memory and its file image copied once when it is written
    return working + 2 * int(shard_frames) * frame_stored_bytes(profile, width, height, keep_histogram)


def available_memory() -> int | None:
    """MemAvailable from /proc/meminfo (bytes), else free physical pages; None when unknown."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def _mb(n: float) -> str:
    return f"{n / 1e6:,.1f} MB" if n < 1e11 else f"{n / 1e12:,.1f} TB"


def check_disk(out: Any, frames_left: int, bytes_per_frame: float, *, measured: bool) -> None:
    """Refuse when `frames_left` frames of `bytes_per_frame` cannot fit where `out` lives."""
    needed = frames_left * bytes_per_frame
    free = free_bytes(out)
    if needed > free:
        how = "at the finished shards' bytes per frame" if measured else \
            f"at least: raw frame size / {MAX_COMPRESSION:g}, the best compression seen"
        raise ResourceError(f"no space left on {device_of(out)} while writing {out} ({_mb(needed)} needed "
                            f"for {frames_left:,} frames, {how}; {_mb(free)} free): lower `frames` or "
                            "choose another `out_dir`")


def check_memory(profile: Any, width: int, height: int, shard_frames: int, processes: int,
                 keep_histogram: bool) -> None:
    """Refuse when `processes` writers of this frame size cannot fit in the available memory."""
    per = frame_memory_bytes(profile, width, height, shard_frames, keep_histogram)
    avail = available_memory()
    if avail is not None and per * processes > avail:
        z = profile.zones
        raise ResourceError(
            f"resolution {width}x{height} with sensor {profile.name!r} ({z.rows}×{z.cols} zones, "
            f"{z.samples}² rays each, {profile.histogram.bins} bins) and shard_size={shard_frames} needs about "
            f"{_mb(per)} per process × {processes} process(es), but {_mb(avail)} of memory is available: "
            "lower `resolution`, `shard_size` or `workers`, or use a profile with fewer zones")


def check_frame_size(profile: Any, width: int, height: int) -> None:
    """Refuse an RGB frame smaller than the sensor's zone grid: each zone's point must land on a
    pixel of its own for the sparse map at RGB resolution to hold the zones (1x1 frames used to be
    written without a word)."""
    z = profile.zones
    if int(width) < int(z.cols) or int(height) < int(z.rows):
        raise ResourceError(f"resolution {width}x{height} is smaller than the {z.rows}×{z.cols} zone grid of sensor "
                            f"{profile.name!r}: each zone needs a pixel of its own; use at least "
                            f"{z.cols}x{z.rows} (`resolution`)")


def check_render(width: int, height: int, spp: int) -> None:
    """Refuse a render of more than `RENDER_SAMPLE_LIMIT` samples, or whose image buffers cannot
    fit in the available memory."""
    samples = int(width) * int(height) * int(spp)
    if samples >= RENDER_SAMPLE_LIMIT:
        raise ResourceError(f"resolution {width}x{height} at spp={spp} is {samples:,} path-tracing samples; "
                            f"the renderer takes fewer than 2^32 = {RENDER_SAMPLE_LIMIT:,} per frame: lower "
                            "`spp` or `resolution`")
    per = int(width) * int(height) * PIXEL_WORKING
    avail = available_memory()
    if avail is not None and per > avail:
        raise ResourceError(f"resolution {width}x{height} needs about {_mb(per)} to render, but {_mb(avail)} of "
                            "memory is available: lower `resolution`")


def check_frame(profile: Any, width: int, height: int, *, processes: int = 1, shard_frames: int = 1,
                keep_histogram: bool = True, spp: int | None = None) -> None:
    """Every check of a frame of this size with this profile: the zone grid fits the image, the
    render (when `spp` is given: a rendering source) and the simulation fit in memory."""
    check_frame_size(profile, width, height)
    if spp is not None:
        check_render(width, height, spp)
    check_memory(profile, width, height, shard_frames, processes, keep_histogram)
