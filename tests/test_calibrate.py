"""``driveline-rt calibrate``: each identification on signals with a known answer, bad logs,
and a simulated truck unlike its base vehicle file identified from a calibration drive.

The end-to-end test simulates a shortened calibration drive (the shipped scenario with a shorter
coast and stop) of a truck whose ABS ECU uses another tyre radius than the base file and whose
mass, stiffnesses, backlash and torque bias differ from it too, calibrates against the base
file, and checks the issue's tolerances. The observer designed from
the calibrated file then replays another manoeuvre of the same truck.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from driveline_rt.cli import main
from driveline_rt.offline.calibrate.backlash import contact_levels
from driveline_rt.offline.calibrate.engine_inertia import identify_engine_inertia
from driveline_rt.offline.calibrate.mode1 import file_mode1_hz, fit_ringing
from driveline_rt.offline.calibrate.signals import LogSignals
from driveline_rt.offline.calibrate.speed_ratio import identify_radius
from driveline_rt.offline.calibrate.torque_bias import identify_bias_at_idle
from driveline_rt.params import load_vehicle

BASE = "config/truck_4x2.toml"
TRUE_RADIUS_M = 0.5115  # the ABS ECU's radius; the base file says 0.522
TRUE = {"mass_kg": 33000.0, "stiffness_scale": 0.8, "backlash_half_rad": 0.05,
        "torque_bias_pct": 1.5}


@pytest.fixture
def in_repo(repo_root, monkeypatch):
    monkeypatch.chdir(repo_root)  # BASE and the check output are relative to the repository
    return repo_root


def _signals(n: int, period: float = 0.01, **cols) -> LogSignals:
    t = np.arange(n) * period
    full = {"engine_torque_nm": np.full(n, 500.0), "engine_speed_rad_s": np.full(n, 120.0),
            "wheel_speed_rad_s": np.full(n, 10.0), "gear": np.full(n, 8),
            "gear_ratio": np.full(n, math.nan), "coupled": np.ones(n, bool),
            "valid": np.ones(n, bool), "engine_speed_new": np.ones(n, bool),
            "wheel_speed_new": np.ones(n, bool), "clutch_open": np.zeros(n, bool)}
    full.update(cols)
    return LogSignals(source="synthetic", period_s=period, wheel_radius_m=0.522, t_s=t,
                      frames=n, **full)


# --- each identification against a known answer ----------------------------------------------
def test_radius_comes_from_the_engine_to_wheel_speed_ratio_of_steady_gears():
    base = load_vehicle(BASE)
    rng = np.random.default_rng(1)
    r_true, n = 0.51, 3000
    parts = []
    for g in (6, 8, 10):
        w_wheel = np.full(n, 12.0) + rng.normal(0, 0.02, n)
        w_eng = base.total_ratio(g) * 0.522 / r_true * 12.0 + rng.normal(0, 0.02, n)
        parts.append((g, w_eng, w_wheel))
    sig = _signals(3 * n, gear=np.concatenate([np.full(n, g) for g, _, _ in parts]),
                   engine_speed_rad_s=np.concatenate([p[1] for p in parts]),
                   wheel_speed_rad_s=np.concatenate([p[2] for p in parts]))
    radius, errs = identify_radius([sig], base)
    assert radius.value == pytest.approx(r_true, rel=2e-4)
    assert radius.stderr < 1e-3 * r_true and radius.segments == 3
    assert all(abs(e) < 5e-4 for e in errs.value.values())


def test_a_gear_whose_ratio_disagrees_with_the_others_is_reported_by_number():
    base = load_vehicle(BASE)
    n = 3000
    k = {6: base.total_ratio(6), 8: base.total_ratio(8) * 1.012, 10: base.total_ratio(10)}
    sig = _signals(3 * n, gear=np.repeat([6, 8, 10], n),
                   engine_speed_rad_s=np.repeat([12.0 * k[g] for g in (6, 8, 10)], n),
                   wheel_speed_rad_s=np.full(3 * n, 12.0))
    radius, errs = identify_radius([sig], base)
    assert radius.value == pytest.approx(0.522, rel=1e-4)
    assert errs.detail["outlier_gears"] == [8]
    assert errs.value[8] == pytest.approx(0.012, abs=1e-4)
    assert any(note.startswith("gear 8:") for note in radius.notes)


def test_one_steady_gear_gives_its_ratio_error_but_no_radius():
    base = load_vehicle(BASE)
    n = 3000
    sig = _signals(n, gear=np.full(n, 8), wheel_speed_rad_s=np.full(n, 12.0),
                   engine_speed_rad_s=np.full(n, 12.0 * base.total_ratio(8) * 1.006))
    radius, errs = identify_radius([sig], base)
    assert radius.value is None and "one gear only (gear 8)" in radius.missing
    assert errs.value[8] == pytest.approx(0.006, abs=1e-4)


def test_ringing_fit_finds_a_damped_sinusoid_under_a_trend():
    t = np.arange(0.0, 2.0, 0.01)
    f, sigma = 2.7, 0.8
    y = 100 + 3 * t - 0.5 * t * t + 4 * np.exp(-sigma * t) * np.sin(2 * np.pi * f * t + 0.3)
    y += np.random.default_rng(2).normal(0, 0.05, len(t))
    fit = fit_ringing(t, y, f_guess=3.2)
    assert fit["f_damped_hz"] == pytest.approx(f, rel=0.01)
    assert fit["sigma_1_s"] == pytest.approx(sigma, abs=0.15)


def test_ringing_fit_refuses_noise_without_an_oscillation():
    t = np.arange(0.0, 2.0, 0.01)
    y = 100 + np.random.default_rng(3).normal(0, 0.5, len(t))
    assert fit_ringing(t, y, f_guess=3.0) is None


def test_contact_levels_are_the_two_rests_of_the_twist_around_a_reversal():
    t = np.arange(0.0, 4.0, 0.01)
    z = np.where(t < 1.0, -0.04, np.where(t < 1.3, -0.04 + (t - 1.0) / 0.3 * 0.08, 0.04))
    lo, hi = contact_levels(z + np.random.default_rng(4).normal(0, 5e-4, len(t)), 0.03)
    assert (lo, hi) == (pytest.approx(-0.04, abs=1e-3), pytest.approx(0.04, abs=1e-3))
    assert contact_levels(np.full(len(t), 0.01), 0.03) is None


def test_torque_bias_is_what_the_engine_claims_beyond_its_loss_at_idle():
    base = load_vehicle(BASE)
    w = 62.83
    n = 500
    sig = _signals(n, gear=np.zeros(n, int), engine_speed_rad_s=np.full(n, w),
                   engine_torque_nm=np.full(n, base.losses_nm_s_rad.engine * w + 23.0))
    est = identify_bias_at_idle([sig], base)
    assert est.value == pytest.approx(23.0, abs=0.5) and est.segments == 1


def _free_engine_signals(base, j_true: float, bias_nm: float, ends_nm=(-250.0, 1500.0, -300.0)
                         ) -> LogSignals:
    """AMT neutrals of an engine of inertia ``j_true``: the true torque goes from 0 toward each
    end (40 ms lag) over 0.3 s, EEC1 claims it plus ``bias_nm``; 0.5 s coupled between."""
    dt, b = 0.01, base.losses_nm_s_rad.engine
    w = 150.0
    cols: dict[str, list] = {"engine_torque_nm": [], "engine_speed_rad_s": [], "clutch_open": [],
                             "gear": []}
    for end in ends_nm:
        for phase, ticks in ((False, 50), (True, 30)):
            u = 0.0
            for _ in range(ticks):
                cols["engine_torque_nm"].append(u + bias_nm)
                cols["engine_speed_rad_s"].append(w)
                cols["clutch_open"].append(phase)
                cols["gear"].append(0 if phase else 4)
                for _ in range(50):  # the engine over the tick, fine steps
                    if phase:
                        u += (end - u) * (dt / 50) / 0.04
                        w += (u - b * w) / j_true * dt / 50
    cols["gear"] += [4] * 10  # the last neutral synchronises too
    cols["engine_torque_nm"] += [0.0] * 10
    cols["engine_speed_rad_s"] += [w] * 10
    cols["clutch_open"] += [False] * 10
    return _signals(len(cols["gear"]), **{k: np.asarray(v) for k, v in cols.items()})


def test_engine_inertia_comes_from_the_free_engine_of_an_amts_neutrals():
    base = load_vehicle(BASE)
    j_true = 1.08 * base.inertias_kg_m2.engine
    sig = _free_engine_signals(base, j_true, bias_nm=30.0)
    est = identify_engine_inertia([sig], base, 30.0)
    assert est.value == pytest.approx(j_true, rel=0.01) and est.segments == 3
    unknown = identify_engine_inertia([sig], base, None)  # no idle: the offset is not known
    assert unknown.ok and "taken as 0" in unknown.notes[-1]
    assert identify_engine_inertia([_signals(500)], base, 0.0).missing  # never free
    # the last neutral is a shift into neutral: no gear after it, the clutch may close on the
    # input shaft, so it is left out
    from dataclasses import replace
    gear = sig.gear.copy()
    gear[-10:] = 0
    assert identify_engine_inertia([replace(sig, gear=gear)], base, 30.0).segments == 2


def test_engine_inertia_of_a_simulated_truck_comes_through_the_can_log_of_its_upshifts(
        repo_root, tmp_path):
    """The shipped 1 -> 6 upshift on a truck whose engine is 8 % heavier than the file says,
    through simulate's candump log and the service's own decoding."""
    from driveline_rt.offline.calibrate.signals import decode_log
    from driveline_rt.params import default_config_dir
    from driveline_rt.service_config import load_service_config

    base = load_vehicle(repo_root / BASE)
    text = (repo_root / "config/scenarios/upshift_1_to_6.toml").read_text()
    text = re.sub(r'^vehicle = .*$', f'vehicle = "{repo_root / BASE}"', text, flags=re.M)
    text = re.sub(r"^seed = (.*)$", r"seed = \1\nengine_inertia_scale = 1.08", text, flags=re.M)
    (tmp_path / "up.toml").write_text(text)
    log = tmp_path / "up.log"
    assert main(["simulate", "--scenario", str(tmp_path / "up.toml"), "--log", str(log)]) == 0
    cfg = load_service_config(default_config_dir() / "service.toml")
    sig = decode_log(log, cfg, base.vehicle.wheel_radius_m)
    est = identify_engine_inertia([sig], base, 0.0)
    assert est.value == pytest.approx(1.08 * base.inertias_kg_m2.engine, rel=0.01)
    assert est.segments >= 3 and est.stderr < 0.01 * est.value


def test_the_printed_design_command_carries_an_inertia_sd_design_accepts():
    """``design --engine-inertia-sd`` takes (0, 1]; a J fitted exactly (stderr 0) gets the
    observer's floor of the prior, not a 0 that design would refuse."""
    from driveline_rt.cli.calibrate import design_inertia_sd
    from driveline_rt.onboard.observer import FREE_P_INERTIA_CALIBRATED

    assert design_inertia_sd(0.0, 2.5) == FREE_P_INERTIA_CALIBRATED
    assert design_inertia_sd(0.0123456, 1.0) == 0.0123  # the digits the command prints
    assert design_inertia_sd(4.0, 2.0) == 1.0


# --- bad logs ----------------------------------------------------------------------------------
def _write(path: Path, lines: list[str]) -> Path:
    path.write_text("".join(f"{x}\n" for x in lines), encoding="ascii")
    return path


def test_a_log_with_nothing_to_identify_exits_2_listing_every_missing_estimate(
        in_repo, tmp_path, capsys):
    # a minute of an unrelated PGN: decodes fine, carries nothing
    log = _write(tmp_path / "idle_bus.log",
                 [f"({1_700_000_000 + 0.1 * i:.6f}) can0 18FEF100#FFFFFFFFFFFFFFFF"
                  for i in range(600)])
    out = tmp_path / "my_truck.toml"
    code = main(["calibrate", str(log), "--vehicle", BASE, "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert not out.exists()
    assert "Traceback" not in err
    assert "idle_bus.log: nothing to identify from" in err
    for key in ("wheel_radius_m", "gear_ratio_errors", "mass_kg", "rolling_resistance",
                "drag_area_m2", "mode1_hz", "stiffness_scale", "backlash_half_rad",
                "torque_bias_nm", "engine_inertia_kg_m2"):
        assert re.search(rf"^  {key}: \S", err, re.M), key


def test_a_malformed_log_line_exits_2_naming_file_and_line(in_repo, tmp_path, capsys):
    log = _write(tmp_path / "bad.log", ["(1700000000.000000) can0 18FEF100#FFFFFFFFFFFFFFFF",
                                        "(1700000000.010000) can0 18FEF100#FFZZ"])
    code = main(["calibrate", str(log), "--vehicle", BASE, "--out", str(tmp_path / "o.toml")])
    err = capsys.readouterr().err
    assert code == 2 and "bad.log:2:" in err and "Traceback" not in err


# --- a simulated truck unlike its base file ----------------------------------------------------
def _short_drive(repo_root: Path, tmp: Path, vehicle: Path) -> Path:
    """The shipped calibration drive, with the truth's keys, a 6 s coast and a short stop."""
    text = (repo_root / "config/scenarios/calibration_drive.toml").read_text()
    text = re.sub(r'^vehicle = .*$', f'vehicle = "{vehicle}"', text, flags=re.M)
    text = re.sub(r"^duration_s = .*$", "duration_s = 54.0\n"
                  f"mass_kg = {TRUE['mass_kg']}\nbacklash_half_rad = {TRUE['backlash_half_rad']}"
                  f"\nstiffness_scale = {TRUE['stiffness_scale']}", text, flags=re.M)
    text = re.sub(r"^brake_torque_nm = .*$", "brake_torque_nm = [[0.0, 0.0], [46.5, 0.0], "
                  "[47.5, 25000.0], [50.0, 25000.0], [50.5, 0.0]]", text, flags=re.M)
    text = text.replace("torque_bias_pct = 0.0", f"torque_bias_pct = {TRUE['torque_bias_pct']}")
    path = tmp / "short_calibration_drive.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def other_truck(tmp_path_factory, repo_root):
    """(vehicle file of the truth, its calibration log, calibrate's JSON, output dir)."""
    tmp = tmp_path_factory.mktemp("calibrate")
    # the truck's ABS ECU turns wheel rotation into km/h with another radius than the base file
    vehicle = tmp / "other_truck.toml"
    vehicle.write_text(re.sub(r"^wheel_radius_m = \S+", f"wheel_radius_m = {TRUE_RADIUS_M}",
                              (repo_root / BASE).read_text(), flags=re.M))
    scenario = _short_drive(repo_root, tmp, vehicle)
    log = tmp / "drive.log"
    assert main(["simulate", "--scenario", str(scenario), "--log", str(log)]) == 0
    return vehicle, scenario, log, tmp


@pytest.fixture(scope="module")
def calibrated(other_truck, repo_root):
    import contextlib
    import io

    _, _, log, tmp = other_truck
    out = tmp / "my_truck.toml"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["calibrate", str(log), "--vehicle", str(repo_root / BASE), "--out", str(out),
                     "--json", "--report", str(tmp / "report.md")])
    assert code == 0
    return json.loads(buf.getvalue()), out


def test_every_key_has_value_stderr_and_segments(calibrated):
    est, _ = calibrated
    for key in ("wheel_radius_m", "gear_ratio_errors", "mass_kg", "mode1_hz", "stiffness_scale",
                "backlash_half_rad", "torque_bias_nm", "rolling_resistance",
                "engine_inertia_kg_m2"):
        assert set(est[key]) >= {"value", "stderr", "segments"}, key
        assert est[key]["value"] is not None and est[key]["segments"] >= 1, key
    # the coasts of this drive span too few speeds for drag: said, not made up
    assert est["drag_area_m2"]["value"] is None and est["drag_area_m2"]["missing"]


def test_calibration_drive_meets_the_issue_tolerances(other_truck, calibrated):
    from driveline_rt.offline.plant.scenario import load_scenario

    est, _ = calibrated
    truth = load_scenario(other_truck[1]).params
    assert est["wheel_radius_m"]["value"] == pytest.approx(TRUE_RADIUS_M, rel=0.002)
    assert est["mass_kg"]["value"] == pytest.approx(TRUE["mass_kg"], rel=0.05)
    for g, f in est["mode1_hz"]["value"].items():
        assert f == pytest.approx(file_mode1_hz(truth, int(g)), rel=0.05), g
    assert est["backlash_half_rad"]["value"] == pytest.approx(TRUE["backlash_half_rad"], rel=0.2)
    t_ref = truth.engine.reference_torque_nm
    assert abs(est["torque_bias_nm"]["value"] - TRUE["torque_bias_pct"] / 100 * t_ref) \
        < 0.01 * t_ref
    assert est["stiffness_scale"]["value"] == pytest.approx(TRUE["stiffness_scale"], rel=0.05)
    # its two upshifts (4 -> 6 -> 8); the shift into neutral at the end is no synchronisation
    assert est["engine_inertia_kg_m2"]["value"] == pytest.approx(truth.inertias_kg_m2.engine,
                                                                 rel=0.01)
    assert est["engine_inertia_kg_m2"]["segments"] == 2


def test_written_vehicle_file_carries_the_values_with_their_evidence(calibrated, repo_root):
    est, out = calibrated
    text = out.read_text()
    cal = load_vehicle(out)
    assert cal.vehicle.mass_kg == pytest.approx(est["mass_kg"]["value"], rel=1e-5)
    assert cal.backlash.half_rad == pytest.approx(est["backlash_half_rad"]["value"], rel=1e-5)
    assert re.search(r"^mass_kg = \S+ +# calibrated: .* ± .*segments, from drive\.log", text,
                     re.M)
    assert re.search(r"^# calibrate: drag_area_m2 not identified \(.*\): kept from the base file"
                     r"\ndrag_area_m2 = 5\.3 ", text, re.M)
    assert (out.parent / "gains_my_truck.json").is_file()
    # the J it identified, and how well, reach the table the observer learns with
    from driveline_rt.onboard.gain_table import load_table
    table = load_table(out.parent / "gains_my_truck.json")
    j = est["engine_inertia_kg_m2"]
    assert table.engine_inertia_kg_m2 == pytest.approx(j["value"], rel=1e-5)
    assert table.engine_inertia_rel_sd == pytest.approx(j["stderr"] / j["value"], rel=1e-2)
    assert (out.parent / "report.md").read_text().count("![") >= 3


def test_observer_from_the_calibrated_file_tracks_another_manoeuvre(other_truck, calibrated,
                                                                     repo_root):
    from driveline_rt.offline.evaluate import evaluate, load_csv

    vehicle, _, _, tmp = other_truck
    _, out = calibrated
    sc = (repo_root / "config/scenarios/tipin_gear8.toml").read_text()
    sc = re.sub(r'^vehicle = .*$', f'vehicle = "{vehicle}"', sc, flags=re.M)
    sc = re.sub(r"^seed = .*$", f"seed = 3\nmass_kg = {TRUE['mass_kg']}\nbacklash_half_rad = "
                f"{TRUE['backlash_half_rad']}\nstiffness_scale = {TRUE['stiffness_scale']}", sc,
                flags=re.M)
    (tmp / "g8.toml").write_text(sc)
    log, truth_csv, est_csv = tmp / "g8.log", tmp / "g8.csv", tmp / "g8_est.csv"
    assert main(["simulate", "--scenario", str(tmp / "g8.toml"), "--log", str(log),
                 "--truth", str(truth_csv)]) == 0
    assert main(["replay", str(log), "--offline", "--out", str(est_csv), "--vehicle", str(out),
                 "--gain-table", str(out.parent / "gains_my_truck.json")]) == 0
    cols = ("t_s", "shaft_torque_nm", "road_slope_rad", "valid")
    fig = evaluate(load_csv(est_csv, cols),
                   load_csv(truth_csv, ("t_s", "shaft_torque_nm", "road_slope_rad",
                                        "in_backlash", "driveline_engaged")))
    assert fig["torque_rms_pct_of_peak"] < 5.0


def test_check_log_says_which_estimates_the_log_supports(in_repo, other_truck, capsys):
    code = main(["check", "--log", str(other_truck[2])])
    out = capsys.readouterr().out
    assert code == 0
    m = re.search(r"calibration: this log supports (\d+) of 10 estimates", out)
    assert m and int(m.group(1)) >= 8
    assert re.search(r"^  missing drag_area_m2: the coast-downs span only", out, re.M)
