"""Mitsuba renderers: procedural rooms and XML scene files → Frames (small, fast renders)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from sharedkit import needs_shared as needs_shared_data

from dtofsim import MATERIALS
from dtofsim.renderers import procedural_frame, render_scene
from dtofsim.renderers.aovs import material_of_flags
from dtofsim.renderers.procedural import describe_room
from dtofsim.renderers.scene_file import prepare_xml
from dtofsim.renderers.variant import choose_variant
from scenekit import scene_xml

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "mitsuba"
needs_shared = needs_shared_data("mitsuba")

W, H = 64, 48


def plane_xml(dist: float, bsdf: str, fov: float = 60.0) -> str:
    """A 20 m plane at `dist` with `bsdf`, and a small glass sphere in front of it."""
    shapes = (f'<shape type="rectangle"><transform name="to_world"><scale x="10" y="10"/><translate z="{dist}"/>'
              f'</transform>{bsdf}</shape>'
              f'<shape type="sphere"><point name="center" x="0.6" y="0" z="{dist - 0.5}"/>'
              '<float name="radius" value="0.2"/><bsdf type="dielectric"/></shape>')
    return scene_xml(shapes, W, H, fov_deg=fov, near_clip=0.01)


DIFFUSE = '<bsdf type="twosided"><bsdf type="diffuse"><rgb name="reflectance" value="0.5"/></bsdf></bsdf>'


def test_variant_is_a_known_one() -> None:
    assert choose_variant() in ("cuda_ad_rgb", "llvm_ad_rgb", "scalar_rgb")


def test_material_flags() -> None:
    assert material_of_flags(2 | 32768) == MATERIALS["diffuse"]
    assert material_of_flags(32 | 32768) == MATERIALS["mirror"]
    assert material_of_flags(32 | 64) == MATERIALS["transparent"]
    assert material_of_flags(8) == MATERIALS["glossy"]


def test_plane_scene_planar_depth_normals_and_materials(tmp_path: Path) -> None:
    path = tmp_path / "plane.xml"
    path.write_text(plane_xml(2.0, DIFFUSE))
    f = render_scene(path, W, H, spp=2)
    plane = f.material == MATERIALS["diffuse"]
    # Planar depth is constant on a fronto-parallel plane, also at the image corners.
    np.testing.assert_allclose(f.depth[plane], 2.0, atol=2e-3)
    np.testing.assert_allclose(f.normals[plane], np.broadcast_to([0.0, 0.0, -1.0], f.normals[plane].shape), atol=1e-3)
    np.testing.assert_allclose(f.albedo[plane], 0.5, atol=1e-3)
    glass = f.material == MATERIALS["transparent"]
    assert glass.sum() > 20
    # Looking down +z with +y up, world +x is the camera's *left* (right-handed): the sphere at
    # x = +0.6 lands in the left half, and its leftmost pixels have normals pointing left (x < 0).
    ys, xs = np.nonzero(glass)
    assert xs.mean() < W / 2
    assert f.normals[ys[xs == xs.min()], xs.min(), 0].mean() < -0.5
    assert np.all(f.depth[glass] < 2.0)
    np.testing.assert_allclose(f.intrinsics[0, 0], 0.5 * W / np.tan(np.radians(30)), rtol=1e-6)
    assert f.rgb.dtype == np.uint8 and f.rgb.shape == (H, W, 3)


def test_dark_and_mirror(tmp_path: Path) -> None:
    path = tmp_path / "dark.xml"
    path.write_text(plane_xml(1.5, '<bsdf type="diffuse"><rgb name="reflectance" value="0.02"/></bsdf>'))
    f = render_scene(path, W, H, spp=1)
    assert (f.material == MATERIALS["dark"]).mean() > 0.8
    path.write_text(plane_xml(1.5, '<bsdf type="conductor"/>'))
    f = render_scene(path, W, H, spp=1)
    assert (f.material == MATERIALS["mirror"]).mean() > 0.8


def test_procedural_deterministic_and_varied() -> None:
    a = procedural_frame(seed=3, width=W, height=H, spp=2)
    b = procedural_frame(seed=3, width=W, height=H, spp=2)
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)
    assert np.array_equal(a.material, b.material)
    c = procedural_frame(seed=4, width=W, height=H, spp=2)
    assert not np.array_equal(a.depth, c.depth)
    json.dumps(a.scene)  # provenance is JSON
    assert a.scene["seed"] == 3 and a.source == "procedural:3"
    assert (a.depth > 0).all()  # closed room: every pixel hits something
    assert a.depth.min() > 0.3 and a.depth.max() < 12.0
    n = np.linalg.norm(a.normals, axis=-1)
    np.testing.assert_allclose(n, 1.0, atol=1e-3)


def test_procedural_descriptions_cover_materials_and_ranges() -> None:
    kinds: set[str] = set()
    sizes = []
    for seed in range(40):
        d = describe_room(seed)
        kinds |= {o["material"]["kind"] for o in d["objects"]}
        sizes.append(max(d["room_m"]))
    assert {"diffuse", "dark", "mirror", "glass", "glossy"} <= kinds
    assert min(sizes) >= 3.0 and max(sizes) > 6.0
    assert describe_room(0) == describe_room(0)
    with pytest.raises(ValueError, match="seed"):
        describe_room(-1)


def test_bad_scene_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="does not exist"):
        render_scene(tmp_path / "nope.xml", W, H)
    bad = tmp_path / "mesh.xml"
    bad.write_text('<scene version="3.0.0"><shape type="obj"><string name="filename" value="gone.obj"/></shape></scene>')
    with pytest.raises(FileNotFoundError, match="gone.obj"):
        render_scene(bad, W, H)
    with pytest.raises(ValueError, match="width"):
        render_scene(bad, 0, H)


def test_missing_envmap_becomes_constant(tmp_path: Path) -> None:
    path = tmp_path / "env.xml"
    path.write_text(plane_xml(2.0, DIFFUSE).replace(
        '<emitter type="constant"><rgb name="radiance" value="0.5"/></emitter>',
        '<emitter type="envmap"><string name="filename" value="missing.exr"/><float name="scale" value="2"/></emitter>'))
    prepared = prepare_xml(path)
    assert 'type="constant"' in prepared.text and "missing.exr" in prepared.replaced[0]
    f = render_scene(path, W, H, spp=1)
    assert f.rgb.mean() > 10


@needs_shared
@pytest.mark.shared_data
def test_tutorial_cbox_metres() -> None:
    f = render_scene(SHARED / "mitsuba-tutorials" / "scenes" / "cbox.xml", W, H, spp=2)
    codes = set(np.unique(f.material).tolist())
    assert {MATERIALS["diffuse"], MATERIALS["mirror"], MATERIALS["transparent"]} <= codes
    # camera at z = 4 looking at a box whose back wall is at z = -1
    assert 4.5 < f.depth.max() < 5.1


@needs_shared
@pytest.mark.shared_data
def test_mitsuba_data_cbox_millimetres() -> None:
    f = render_scene(SHARED / "mitsuba-data" / "scenes" / "cbox" / "cbox-rgb.xml", W, H, spp=1, units_to_m=1e-3)
    # camera at z = -800 mm, back wall at z ≈ 560 mm: ~1.36 m
    assert 1.2 < f.depth.max() < 1.5
    assert f.scene["units_to_m"] == 1e-3


@needs_shared
@pytest.mark.shared_data
def test_aluminium_is_mirror() -> None:
    f = render_scene(SHARED / "mitsuba-data" / "docs" / "scenes" / "bsdf_conductor_aluminium.xml", W, H, spp=1)
    assert (f.material == MATERIALS["mirror"]).sum() > 50


@needs_shared
@pytest.mark.shared_data
def test_dining_room_missing_envmap() -> None:
    f = render_scene(SHARED / "bitterli-dining-room" / "scene_v3_lowerfov.xml", W, H, spp=1)
    assert any("spaichingen" in r for r in f.scene["replaced"])
    assert (f.depth > 0).mean() > 0.9


def test_scene_order_is_stable_so_renders_repeat_exactly() -> None:
    """Parallel loading / object merging used to reorder shapes and lights between builds, which
    changed the path-traced noise of the same seed (caught by comparing many renders)."""
    from dtofsim.renderers.procedural import build_scene

    desc = describe_room(3)
    orders = {tuple(s.id() for s in build_scene(desc).shapes()) for _ in range(4)}
    assert len(orders) == 1
    first = procedural_frame(seed=3, width=W, height=H, spp=2).rgb
    for _ in range(3):
        assert np.array_equal(procedural_frame(seed=3, width=W, height=H, spp=2).rgb, first)


def _render_kernels(desc: dict) -> set[str]:
    """Hashes of the JIT kernels Dr.Jit launches to render `desc` (AOVs + 2 spp path tracing)."""
    import drjit as dr

    from dtofsim.renderers.aovs import render_buffers, render_rgb
    from dtofsim.renderers.frames import procedural_camera
    from dtofsim.renderers.procedural import build_scene

    scene, camera = build_scene(desc), procedural_camera(desc, 32, 24)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()  # clears it
        render_buffers(scene, camera)
        render_rgb(scene, camera, spp=2, seed=0)
        return {k["hash"] for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT}
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)


def test_rooms_of_different_structure_share_their_kernels() -> None:
    """Issue 15 item 4: a room's shapes, BSDFs and lights are laid out in a canonical structure,
    so a new room reuses the compiled kernels instead of compiling its own (which cost 2–4× the
    render itself). Rooms 5 and 6 differ in every object's shape and material."""
    if choose_variant().startswith("scalar"):
        pytest.skip("scalar variants compile no kernels")
    a, b = describe_room(5), describe_room(6)
    assert [o["shape"] for o in a["objects"]] != [o["shape"] for o in b["objects"]]
    assert _render_kernels(a) == _render_kernels(b)


def test_parked_shapes_are_never_seen() -> None:
    from dtofsim.renderers.aovs import render_buffers
    from dtofsim.renderers.frames import procedural_camera
    from dtofsim.renderers.procedural import build_scene

    for seed in (0, 5, 6):
        desc = describe_room(seed)
        scene = build_scene(desc)
        ids = [s.id() for s in scene.shapes()]
        parked = np.array([i.startswith("parked_") for i in ids])
        assert parked.any() and len(ids) - parked.sum() >= 6 + len(desc["objects"])
        hit = render_buffers(scene, procedural_camera(desc, W, H)).shape_index
        assert (hit >= 0).all() and not parked[hit].any()
