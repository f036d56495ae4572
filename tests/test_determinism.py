"""Rendered sources are byte-reproducible (issue 14 item 7): the path tracer's film accumulation
must not depend on thread scheduling. The shard-level check (same `generate --source procedural`
command twice, 1 vs 2 workers, every dataset byte for byte) is in test_generate.py."""

from __future__ import annotations

import pytest

mi = pytest.importorskip("mitsuba")
dr = pytest.importorskip("drjit")


@pytest.fixture
def two_jit_threads():
    """Two Dr.Jit threads in this process, as on a 2-core CI machine (where the bug showed)."""
    before = dr.thread_count()
    dr.set_thread_count(2)
    yield
    dr.set_thread_count(before)


def test_rgb_render_repeats_bit_for_bit_with_two_threads(two_jit_threads):
    from dtofsim.renderers.aovs import render_rgb_linear
    from dtofsim.renderers.frames import procedural_camera
    from dtofsim.renderers.procedural import build_scene, describe_room
    from dtofsim.renderers.variant import use_variant

    use_variant()
    desc = describe_room(3)
    scene, camera = build_scene(desc), procedural_camera(desc, 320, 240)
    images = [render_rgb_linear(scene, camera, spp=4, seed=3).tobytes() for _ in range(3)]
    assert len(set(images)) == 1  # without the fix: 3 distinct of 3 at this size (2 threads)
    assert dr.thread_count() == 2  # the one-thread section restores the caller's setting
