"""Many views from one scene file (`--views fixed|jitter|random`), `--units-to-m` on generate and
simulate, and the warning for implausible depth (said once per job)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from dtofsim.cli.main import main
from dtofsim.generate.job import GenerateSpec, run_generate
from dtofsim.renderers import render_scene
from dtofsim.renderers.camera import camera_from_scene
from dtofsim.renderers.scene_file import load_scene_file
from dtofsim.renderers.variant import use_variant
from dtofsim.renderers.views import CLEARANCE, MIN_VIEW, sample_view
from dtofsim.shards.integrity import iter_frames
from dtofsim.sources import open_source
from scenekit import scene_xml

CBOX = Path(__file__).resolve().parents[2] / "shared" / "data" / "mitsuba" / "mitsuba-data" / "scenes" / "cbox" / "cbox.xml"
W, H = 48, 36
DIFFUSE = '<bsdf type="twosided"><bsdf type="diffuse"><rgb name="reflectance" value="{a}"/></bsdf></bsdf>'


def room_xml(scale: float = 1.0) -> str:
    """A closed 4 × 3 × 6 m room (walls as two-sided rectangles) with a 1 m box on the floor, in
    units of `scale` metres; the camera at the origin looks +z."""
    s = 1.0 / scale

    def wall(sx: float, sy: float, rot: str, t: str, a: float) -> str:
        return (f'<shape type="rectangle"><transform name="to_world"><scale x="{sx * s}" y="{sy * s}"/>{rot}'
                f'<translate {t}/></transform>{DIFFUSE.format(a=a)}</shape>')

    shapes = "".join([
        wall(2, 1.5, "", f'z="{4 * s}"', 0.6),  # back wall, z = 4 m
        wall(2, 1.5, '<rotate y="1" angle="180"/>', f'z="{-2 * s}"', 0.5),  # front, z = -2 m
        wall(3, 1.5, '<rotate y="1" angle="90"/>', f'x="{-2 * s}" z="{1 * s}"', 0.4),
        wall(3, 1.5, '<rotate y="1" angle="-90"/>', f'x="{2 * s}" z="{1 * s}"', 0.7),
        wall(2, 3, '<rotate x="1" angle="90"/>', f'y="{-1.5 * s}" z="{1 * s}"', 0.3),  # floor / ceiling
        wall(2, 3, '<rotate x="1" angle="-90"/>', f'y="{1.5 * s}" z="{1 * s}"', 0.8),
        f'<shape type="cube"><transform name="to_world"><scale value="{0.5 * s}"/>'
        f'<translate x="{0.5 * s}" y="{-1.0 * s}" z="{2.5 * s}"/></transform>{DIFFUSE.format(a=0.5)}</shape>',
    ])
    return scene_xml(shapes, W, H, fov_deg=60.0, near_clip=0.001)


@pytest.fixture(autouse=True)
def _variant() -> None:
    use_variant(None)  # the fast variant where it works (what render_scene does itself)


@pytest.fixture
def room(tmp_path: Path) -> Path:
    p = tmp_path / "room.xml"
    p.write_text(room_xml())
    return p


def _to_world(frame) -> np.ndarray:
    return np.asarray(frame.scene["camera_render"]["to_world"])


def test_random_views_inside_bounds_clear_of_surfaces_and_seeded(room: Path) -> None:
    scene, _ = load_scene_file(room)
    base = camera_from_scene(scene, W, H)
    bb = scene.bbox()
    lo, hi = np.asarray(bb.min).reshape(3), np.asarray(bb.max).reshape(3)
    diag = float(np.linalg.norm(hi - lo))
    poses = [sample_view(scene, base, "random", seed).to_world for seed in range(6)]
    again = sample_view(scene, base, "random", 3).to_world
    np.testing.assert_array_equal(again, poses[3])  # one seed, one pose
    origins = np.array([p[:3, 3] for p in poses])
    assert ((origins > lo) & (origins < hi)).all()
    assert len({tuple(np.round(o, 6)) for o in origins}) == 6
    # a rendered random view looks at geometry, from no closer than the clearance
    frame = render_scene(room, W, H, spp=1, views="random", view_seed=2)
    np.testing.assert_allclose(_to_world(frame), sample_view(scene, base, "random", 2).to_world, atol=1e-8)
    hit = frame.depth > 0
    assert hit.mean() == 1.0  # a closed room: every pixel sees a surface
    assert np.median(frame.depth[hit]) >= MIN_VIEW * diag * 0.9  # planar ≤ radial, a little slack
    assert frame.depth[hit].min() > 0.5 * CLEARANCE * diag
    assert frame.scene["views"] == "random" and frame.scene["view_seed"] == 2


def test_jitter_stays_near_the_scene_camera_and_fixed_is_it(room: Path) -> None:
    scene, _ = load_scene_file(room)
    base = camera_from_scene(scene, W, H)
    assert sample_view(scene, base, "fixed", 7) is base
    for seed in range(4):
        cam = sample_view(scene, base, "jitter", seed).to_world
        assert np.linalg.norm(cam[:3, 3] - base.to_world[:3, 3]) < 1.2  # σ = 3 % of the 7.8 m diagonal per axis
        cos = float(np.dot(cam[:3, 2], base.to_world[:3, 2]))
        assert 0.9 < cos < 1.0  # turned a few degrees
    with pytest.raises(ValueError, match="views='orbit'"):
        sample_view(scene, base, "orbit", 0)


def test_no_view_where_there_is_nothing_to_see(tmp_path: Path) -> None:
    p = tmp_path / "speck.xml"  # one tiny sphere: no pose sees geometry over 80 % of its view
    p.write_text(scene_xml('<shape type="sphere"><float name="radius" value="0.01"/></shape>', W, H))
    with pytest.raises(ValueError, match=r"speck\.xml: no collision-free random view"):
        render_scene(p, W, H, spp=1, views="random", view_seed=0)


def test_units_to_m_scales_a_scene_and_random_views_follow(tmp_path: Path) -> None:
    mm = tmp_path / "room_mm.xml"
    mm.write_text(room_xml(scale=0.001))  # the same room in millimetres
    metres = tmp_path / "room.xml"
    metres.write_text(room_xml())
    a = render_scene(metres, W, H, spp=1, views="random", view_seed=5)
    b = render_scene(mm, W, H, spp=1, views="random", view_seed=5, units_to_m=0.001)
    np.testing.assert_allclose(b.depth, a.depth, rtol=2e-3, atol=2e-3)
    src = open_source(f"scene:{mm}", root_seed=1, resolution=(W, H), spp=1, views="random", units_to_m=0.001)
    (f0, s0), (f1, s1) = src.frame(0), src.frame(1)
    assert s0 != s1 and not np.array_equal(f0.depth, f1.depth)  # a new view per frame
    assert 0.05 < np.median(f0.depth[f0.depth > 0]) < 7.0
    with pytest.raises(ValueError, match="views applies to scene:PATH sources only"):
        open_source("synthetic", root_seed=0, views="random")


def test_generate_many_views_and_warn_once(room: Path, tmp_path: Path, caplog) -> None:
    mm = tmp_path / "room_mm.xml"
    mm.write_text(room_xml(scale=0.001))
    spec = GenerateSpec(sensor="vl53l5cx", source=f"scene:{mm}", frames=3, seed=0, shard_size=2,
                        resolution=(W, H), spp=1)
    with caplog.at_level(logging.WARNING, logger="dtofsim.generate"):
        run_generate(spec, tmp_path / "wrong-units", progress=False)
    said = [r.getMessage() for r in caplog.records if "maximum range" in r.getMessage()]
    assert len(said) == 1 and "--units-to-m" in said[0] and "said once per job" in said[0]
    caplog.clear()
    spec = GenerateSpec(sensor="vl53l5cx", source=f"scene:{mm}", frames=3, seed=0, shard_size=2,
                        resolution=(W, H), spp=1, views="random", units_to_m=0.001)
    with caplog.at_level(logging.WARNING, logger="dtofsim.generate"):
        run_generate(spec, tmp_path / "views", progress=False)
    assert not [r for r in caplog.records if "maximum range" in r.getMessage()]
    recs = dict(iter_frames(tmp_path / "views"))
    poses = {tuple(np.round(np.asarray(__import__("json").loads(r["scene_json"])["camera_render"]["to_world"]), 6).ravel())
             for r in recs.values()}
    assert len(poses) == 3 and all(r["frame_seed"] != 0 for r in recs.values())
    assert sum(int(r["zone_valid"].sum()) for r in recs.values()) > 60  # metres now: the zones see the room


@pytest.mark.shared_data
def test_mitsuba_data_cornell_box_views_and_units(shared_data: Path, tmp_path: Path) -> None:
    r = CliRunner().invoke(main, ["simulate", "--sensor", "vl53l5cx", "--source", f"scene:{CBOX}",
                                  "--resolution", f"{W}x{H}"])
    assert r.exit_code == 0, r.output
    assert "warning:" in r.output and "--units-to-m" in r.output  # millimetres read as metres
    r = CliRunner().invoke(main, ["simulate", "--sensor", "vl53l5cx", "--source", f"scene:{CBOX}",
                                  "--resolution", f"{W}x{H}", "--units-to-m", "0.001", "--views", "random",
                                  "--index", "1"])
    assert r.exit_code == 0, r.output
    # in metres the box is seen: no warning, and zones with a return (valid, or taken by the firmware's
    # rules: within 0.6 m the shipped VL53L5CX drops frames as the real one did, docs/PHYSICS.md §16.3)
    assert "warning:" not in r.output
    assert " 0 valid" not in r.output or "rejected by the firmware" in r.output or "dropped frame" in r.output
    out = tmp_path / "cbox"
    r = CliRunner().invoke(main, ["generate", "--sensor", "vl53l5cx", "--source", f"scene:{CBOX}", "--frames", "2",
                                  "--seed", "0", "--resolution", f"{W}x{H}", "--spp", "1", "--views", "jitter",
                                  "--units-to-m", "0.001", "--out", str(out), "-q"])
    assert r.exit_code == 0, r.output
    recs = dict(iter_frames(out))
    for rec in recs.values():
        d = rec["depth"][rec["depth"] > 0]
        assert 0.3 < np.median(d) < 1.6  # the 0.56 m box seen from ≈ 0.8–1.4 m, in metres
        assert rec["zone_valid"].sum() > 10
    assert not np.array_equal(recs[0]["depth"], recs[1]["depth"])
