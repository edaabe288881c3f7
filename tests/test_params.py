"""Vehicle file validation: every bad file names the file, the field and the reason."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from driveline_rt.cli import main
from driveline_rt.errors import ConfigError
from driveline_rt.params import default_vehicle_path, load_vehicle, load_vehicle_string

DEFAULT = default_vehicle_path()


def _edited(text: str, pattern: str, replacement: str) -> str:
    new, n = re.subn(pattern, replacement, text, count=1, flags=re.M)
    assert n == 1, pattern
    return new


@pytest.fixture
def text() -> str:
    return DEFAULT.read_text()


def test_default_truck_loads_with_twelve_gears_and_40_t():
    v = load_vehicle(DEFAULT)
    assert v.n_gears == 12
    assert v.vehicle.mass_kg == pytest.approx(40000.0)
    assert v.total_ratio(12) == pytest.approx(2.64)


def test_missing_field_names_file_and_field(text):
    bad = _edited(text, r"^wheel_radius_m = .*$", "")
    with pytest.raises(ConfigError, match=r"bad\.toml: vehicle\.wheel_radius_m: missing field"):
        load_vehicle_string(bad, "bad.toml")


def test_wrong_type_names_field(text):
    bad = _edited(text, r"^mass_kg = .*$", 'mass_kg = "heavy"')
    with pytest.raises(ConfigError, match=r"bad\.toml: vehicle\.mass_kg: .*number"):
        load_vehicle_string(bad, "bad.toml")


def test_negative_inertia_is_refused(text):
    bad = _edited(text, r"^engine = 5\.15", "engine = -5.15")
    with pytest.raises(ConfigError, match=r"inertias_kg_m2\.engine: .*greater than 0"):
        load_vehicle_string(bad, "bad.toml")


def test_unknown_key_is_refused(text):
    bad = _edited(text, r"^\[vehicle\]$", "[vehicle]\nmass_lb = 88000")
    with pytest.raises(ConfigError, match=r"vehicle\.mass_lb: unknown key"):
        load_vehicle_string(bad, "bad.toml")


def test_per_gear_list_of_wrong_length_is_refused(text):
    bad = _edited(text, r"^gear_ratios = .*$", "gear_ratios = [3.0, 2.0, 1.0]")
    with pytest.raises(ConfigError, match=r"has 3 gears"):
        load_vehicle_string(bad, "bad.toml")


def test_any_number_of_gears_is_accepted(text):
    # the real truck of the log: an automatic with ratios 1.810, 1.406, 1.000 among others
    t = _edited(text, r"^gear_ratios = .*$", "gear_ratios = [3.51, 1.81, 1.406, 1.0, 0.75]")
    t = re.sub(r"^(transmission_(input|output)) = \[.*\]$", r"\1 = 0.3", t, flags=re.M)
    v = load_vehicle_string(t, "auto.toml")
    assert v.n_gears == 5
    assert v.gear_ratio(3) == pytest.approx(1.406)


def test_not_toml_names_the_file(tmp_path: Path):
    p = tmp_path / "broken.toml"
    p.write_text("name = \n")
    with pytest.raises(ConfigError, match=r"broken\.toml: not valid TOML"):
        load_vehicle(p)


def test_cli_exits_2_with_the_file_and_field_on_a_bad_vehicle(tmp_path, text, capsys):
    p = tmp_path / "bad.toml"
    p.write_text(_edited(text, r"^engine = 5\.15", "engine = -1.0"))
    assert main(["design", "--vehicle", str(p), "--out", str(tmp_path / "g.json")]) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and "inertias_kg_m2.engine" in err
    assert not (tmp_path / "g.json").exists()


def test_hash_changes_with_any_parameter(text):
    a = load_vehicle_string(text)
    b = load_vehicle_string(_edited(text, r"^half_rad = 0\.0\d+", "half_rad = 0.05"))
    assert a.content_hash() != b.content_hash()
    assert a.content_hash() == load_vehicle_string(text).content_hash()
