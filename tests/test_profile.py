"""Sensor profiles: shipped ones load, malformed ones fail with file, field and expectation."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

import dtofsim
from dtofsim.profile import ProfileError, field_table, load_profile
from framekit import plane_frame

SENSORS = Path(__file__).resolve().parents[1] / "sensors"
BASE = (SENSORS / "vl53l5cx.toml").read_text()


def test_every_shipped_profile_loads_and_is_frozen() -> None:
    names = dtofsim.list_profiles()
    assert {"vl53l5cx", "phone-40x30", "l515-30x40"} <= set(names)
    for name in names:
        p = load_profile(name)
        assert p.name == name
        assert p.rows > 0 and p.cols > 0
        with pytest.raises(dataclasses.FrozenInstanceError):
            p.zones.rows = 3  # type: ignore[misc]


def test_issue_values_of_shipped_profiles() -> None:
    v = load_profile("vl53l5cx")
    assert (v.rows, v.cols, v.fov_deg, v.range.max_m, v.photons.max_targets) == (8, 8, (45.0, 45.0), 4.0, 4)
    ph = load_profile("phone-40x30")
    assert (ph.rows, ph.cols, ph.camera.width, ph.camera.height) == (30, 40, 912, 684)
    assert ph.range.max_m == pytest.approx(8.0)
    lb = load_profile("l515-30x40")
    assert (lb.rows, lb.cols, lb.camera.width, lb.camera.height) == (30, 40, 640, 480)


def test_load_by_path_equals_load_by_name() -> None:
    assert load_profile(SENSORS / "vl53l5cx.toml") == load_profile("vl53l5cx")
    assert load_profile("vl53l5cx").sha256 == load_profile(str(SENSORS / "vl53l5cx.toml")).sha256


def _write(tmp_path: Path, text: str) -> Path:
    f = tmp_path / "custom.toml"
    f.write_text(text)
    return f


@pytest.mark.parametrize(
    ("old", "new", "needle"),
    [
        ("fill_factor = 1.0", "fil_factor = 1.0", "unknown field 'zones.fil_factor'"),
        ("rows = 8", "rows = -3", "field 'zones.rows': expected a value in [1, 512]"),
        ("rows = 8", "rows = 8.5", "field 'zones.rows': expected an integer"),
        ("fov_deg = [45.0, 45.0]", "fov_deg = [45.0]", "field 'zones.fov_deg': expected a list of 2 numbers"),
        ("max_m = 4.0", "max_m = 40.0", "field 'range.max_m': 40.0 m exceeds the histogram span"),
        ('target_order = "strongest"', 'target_order = "loudest"', "field 'photons.target_order': expected one of"),
        ("[realism.ra]", "[realism.rb]", "unknown field 'realism.rb'"),
        ("region_size = [0.1, 0.25]", "region_size = [0.3, 0.25]", "low ≤ high"),
    ],
)
def test_malformed_profile_names_file_field_and_expectation(tmp_path: Path, old: str, new: str, needle: str) -> None:
    assert old in BASE
    path = _write(tmp_path, BASE.replace(old, new, 1))
    with pytest.raises(ProfileError) as exc:
        load_profile(path)
    assert str(path) in str(exc.value)
    assert needle in str(exc.value)


def test_missing_required_field_and_table(tmp_path: Path) -> None:
    with pytest.raises(ProfileError, match=r"missing field 'histogram.bins'"):
        load_profile(_write(tmp_path, BASE.replace("bins = 128\n", "")))
    text = BASE[: BASE.index("[photons]")] + BASE[BASE.index("[camera]"):]
    with pytest.raises(ProfileError, match=r"missing table '\[photons\]'"):
        load_profile(_write(tmp_path, text))


def test_bad_toml_and_unknown_name(tmp_path: Path) -> None:
    with pytest.raises(ProfileError, match="not valid TOML"):
        load_profile(_write(tmp_path, "name = ["))
    with pytest.raises(ProfileError, match="shipped profiles are"):
        load_profile("no-such-sensor")
    with pytest.raises(ProfileError, match="no such profile file"):
        load_profile(tmp_path / "absent.toml")


def test_new_sensor_is_one_copied_toml(tmp_path: Path) -> None:
    text = BASE.replace('name = "vl53l5cx"', 'name = "my-4x4"').replace("rows = 8", "rows = 4").replace("cols = 8", "cols = 4")
    p = load_profile(_write(tmp_path, text))
    assert (p.name, p.rows, p.cols) == ("my-4x4", 4, 4)
    m = dtofsim.simulate(plane_frame(1.5), p, seed=0, preset="physical")
    assert m.depth.shape == (4, 4)


def test_field_table_documents_every_field_with_unit() -> None:
    rows = field_table(load_profile("vl53l5cx"))
    names = [r[0] for r in rows]
    assert "histogram.bin_width_ps" in names and "realism.ce.max_shift_zones" in names
    assert all(r[2] and r[3] for r in rows), [r for r in rows if not (r[2] and r[3])]


def test_replace_reaches_nested_fields_and_records_override() -> None:
    p = load_profile("vl53l5cx").replace(realism__ra__noise_fraction=0.3)
    assert p.realism.ra.noise_fraction == 0.3
    assert "override: realism__ra__noise_fraction" in p.toml_text
    assert p.sha256 != load_profile("vl53l5cx").sha256


def test_realism_section_is_built_from_the_registered_tables() -> None:
    """`[realism]` has one table per realism component, in the paper's order, each the component's
    own parameter class: the profile asks `REALISM_TABLES`, which the components fill."""
    from dtofsim.profile import REALISM_TABLES, Realism
    from dtofsim.sim.components import COMPONENTS

    assert [f.name for f in dataclasses.fields(Realism)] == list(COMPONENTS.names()) == ["od", "sr", "ce", "ra"]
    assert {name: t.params for name, t in REALISM_TABLES.items()} == {
        name: cls.params_class for name, cls in COMPONENTS.items()}
    assert isinstance(load_profile("vl53l5cx").realism, Realism)
