"""Scenario files: validation errors name file and field, vehicle lookup, overrides, shipped set."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from driveline_rt.errors import ConfigError
from driveline_rt.offline.plant.scenario import (
    load_scenario,
    load_scenario_string,
    repo_root,
)

SCENARIOS = repo_root() / "config" / "scenarios"

MINIMAL = """
vehicle = "config/truck_4x2.toml"
duration_s = 2.0
seed = 7
initial_speed_kmh = 15.0
gears = [[0.0, 4]]
engine_torque_nm = [[0.0, 300.0], [1.0, 1200.0]]
"""


def test_minimal_scenario_loads_with_defaults():
    ls = load_scenario_string(MINIMAL)
    s = ls.scenario
    assert s.sensors.wheel_speed_source == "HRW" and s.sensors.torque_bias_pct == 0.0
    assert s.grade_pct == [(0.0, 0.0)]
    assert ls.vehicle_path == repo_root() / "config" / "truck_4x2.toml"


def test_overrides_applied():
    ls = load_scenario_string(MINIMAL + "mass_kg = 30000.0\nbacklash_half_rad = 0.04\n")
    assert ls.params.vehicle.mass_kg == 30000.0
    assert ls.params.backlash.half_rad == 0.04


@pytest.mark.parametrize(("extra", "field", "reason"), [
    ("colour = 'red'\n", "colour", "unknown key"),
    ("[sensors]\nwheel_speed_source = 'GPS'\n", "sensors.wheel_speed_source", ""),
    ("[sensors]\nnoise = 1.0\n", "sensors.noise", "unknown key"),
])
def test_loader_errors_name_file_and_field(tmp_path, extra, field, reason):
    f = tmp_path / "bad.toml"
    f.write_text(MINIMAL + extra)
    with pytest.raises(ConfigError) as exc:
        load_scenario(f)
    msg = str(exc.value)
    assert str(f) in msg and field in msg and reason in msg


def test_missing_field_and_bad_times_are_reported(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text(MINIMAL.replace("duration_s = 2.0\n", "").replace(
        "[[0.0, 300.0], [1.0, 1200.0]]", "[[1.0, 300.0], [0.5, 1200.0]]"))
    with pytest.raises(ConfigError) as exc:
        load_scenario(f)
    msg = str(exc.value)
    assert f"{f}: duration_s: missing field" in msg
    assert "engine_torque_nm" in msg and "non-decreasing" in msg


def test_gear_beyond_the_vehicle_is_an_error():
    with pytest.raises(ConfigError, match=r"<string>: gears.0: gear 13"):
        load_scenario_string(MINIMAL.replace("[[0.0, 4]]", "[[0.0, 13]]"))


def test_unknown_vehicle_file_is_an_error():
    with pytest.raises(ConfigError, match="vehicle: file not found"):
        load_scenario_string(MINIMAL.replace("config/truck_4x2.toml", "nope.toml"))


def test_vehicle_relative_to_scenario_file_wins(tmp_path):
    src = (repo_root() / "config" / "truck_4x2.toml").read_text()
    (tmp_path / "my_truck.toml").write_text(src.replace('name = "truck_4x2"', 'name = "mine"'))
    f = tmp_path / "s.toml"
    f.write_text(MINIMAL.replace("config/truck_4x2.toml", "my_truck.toml"))
    ls = load_scenario(f)
    assert ls.params.name == "mine" and ls.vehicle_path == tmp_path / "my_truck.toml"
    # a path that only exists from the repository root falls back to it
    g = tmp_path / "t.toml"
    g.write_text(MINIMAL)
    assert load_scenario(g).params.name == "truck_4x2"


def test_broken_vehicle_file_error_names_both_files(tmp_path):
    (tmp_path / "v.toml").write_text("name = 'x'\n")
    f = tmp_path / "s.toml"
    f.write_text(MINIMAL.replace("config/truck_4x2.toml", "v.toml"))
    with pytest.raises(ConfigError) as exc:
        load_scenario(f)
    assert str(f) in str(exc.value) and "v.toml" in str(exc.value)


SHIPPED = ["tipin_gear1", "tipin_gear4", "tipin_gear8", "tipin_gear12", "grade_profile",
           "upshift_1_to_6", "braking_coasting"]


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenarios_load(name):
    ls = load_scenario(SCENARIOS / f"{name}.toml")
    assert ls.scenario.duration_s >= 9.0
    assert {"torque_bias_pct", "torque_scale_pct", "wheel_speed_source"} <= set(
        ls.scenario.sensors.model_fields_set)


@pytest.mark.slow
def test_upshift_scenario_runs_through_gears_at_plausible_engine_speeds():
    tr = load_scenario(SCENARIOS / "upshift_1_to_6.toml").simulate()
    assert sorted(set(tr.gear.tolist())) == [0, 1, 2, 3, 4, 5, 6]
    rpm = tr.engine_speed_rad_s * 30 / math.pi
    in_gear = tr.driveline_engaged & ~tr.shift_in_process
    assert rpm[in_gear].min() > 600 and rpm[in_gear].max() < 2000


def test_tipin_scenario_crosses_backlash_and_measures():
    ls = load_scenario(SCENARIOS / "tipin_gear8.toml")
    tr = ls.simulate()
    assert tr.in_backlash.any() and np.all(tr.shaft_torque_nm[tr.in_backlash] == 0.0)
    rpm = tr.engine_speed_rad_s * 30 / math.pi
    assert 600 < rpm.min() and rpm.max() < 2000
    ev = ls.measure(tr)
    assert {e.name for e in ev} == {"EEC1", "ETC1", "ETC2", "EBC2", "HRW", "EC1"}
    assert ev == ls.measure(tr)  # seeded
    assert ev[-1].t_s <= ls.scenario.duration_s


def test_scenario_vehicle_path_in_shipped_files_resolves_from_repo_root():
    ls = load_scenario(SCENARIOS / "tipin_gear4.toml")
    assert ls.vehicle_path.resolve() == (repo_root() / "config" / "truck_4x2.toml").resolve()
    assert Path(ls.source).name == "tipin_gear4.toml"
    assert ls.params.vehicle.mass_kg == 30000.0


def test_truth_difference_keys_default_to_the_vehicle_file():
    ls = load_scenario_string(MINIMAL)
    s = ls.scenario
    assert (s.wheel_radius_scale, s.stiffness_scale, s.engine_inertia_scale,
            s.tyre_slip_stiffness_n) == (1.0, 1.0, 1.0, 0.0)
    assert ls.params == ls.nominal


def test_truth_difference_keys_change_the_truth_not_the_nominal_vehicle():
    ls = load_scenario_string(MINIMAL + "wheel_radius_scale = 1.01\nstiffness_scale = 0.8\n"
                              "tyre_slip_stiffness_n = 8.0e5\nmass_kg = 20000.0\n"
                              "engine_inertia_scale = 1.08\n")
    truth, nominal = ls.params, ls.nominal
    assert truth.vehicle.wheel_radius_m == pytest.approx(1.01 * nominal.vehicle.wheel_radius_m)
    assert truth.vehicle.mass_kg == 20000.0 and nominal.vehicle.mass_kg == 40000.0
    for name, k in nominal.stiffness_nm_rad:
        assert getattr(truth.stiffness_nm_rad, name) == pytest.approx(0.8 * k)
    assert truth.clutch_damper.torque_nm == pytest.approx(
        [0.8 * t for t in nominal.clutch_damper.torque_nm])
    assert truth.clutch_damper.twist_rad == nominal.clutch_damper.twist_rad
    assert truth.damping_nm_s_rad == nominal.damping_nm_s_rad
    assert truth.inertias_kg_m2.engine == pytest.approx(1.08 * nominal.inertias_kg_m2.engine)
    assert truth.inertias_kg_m2.clutch == nominal.inertias_kg_m2.clutch
    assert ls.scenario.tyre_slip_stiffness_n == 8.0e5


@pytest.mark.parametrize(("line", "field"), [
    ("wheel_radius_scale = 1.5\n", "wheel_radius_scale"),
    ("wheel_radius_scale = nan\n", "wheel_radius_scale"),
    ("stiffness_scale = 0.0\n", "stiffness_scale"),
    ("stiffness_scale = inf\n", "stiffness_scale"),
    ("tyre_slip_stiffness_n = -1.0\n", "tyre_slip_stiffness_n"),
    ("engine_inertia_scale = 0.1\n", "engine_inertia_scale"),
])
def test_truth_difference_keys_out_of_range_name_the_field(line, field):
    with pytest.raises(ConfigError, match=rf"<string>: {field}: "):
        load_scenario_string(MINIMAL + line)


def test_onboard_code_never_reads_the_truth_difference_keys():
    onboard = repo_root() / "driveline_rt" / "onboard"
    for f in onboard.rglob("*.py"):
        text = f.read_text(encoding="utf-8")
        for key in ("wheel_radius_scale", "stiffness_scale", "engine_inertia_scale",
                    "tyre_slip_stiffness_n"):
            assert key not in text, f"{f.name} reads {key}"
