"""campaign: scenarios drawn deterministically over the issue's ranges, run on a LocalCluster."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from driveline_rt.analysis.campaign import (
    ESTIMATORS,
    RANGES,
    RESULT_COLUMNS,
    draw_scenario,
    run_case,
    summarise,
    write_scenarios,
)
from driveline_rt.cli import main
from driveline_rt.offline.plant.scenario import load_scenario, scenario_from_dict
from driveline_rt.params import default_vehicle_path, load_toml, load_vehicle

SUMMARY_KEYS = ["n", "failed", "hybrid_rms_pct_p50", "hybrid_rms_pct_p90", "hybrid_rms_pct_p95",
                "hybrid_rms_pct_max", "linear_rms_pct_p50", "linear_rms_pct_p95",
                "static_rms_pct_p50", "backlash_ratio_p90", "coverage_p05",
                "slope_rms_pct_grade_p95", "worst_cases"]


@pytest.fixture(scope="module")
def nominal():
    return load_vehicle(default_vehicle_path())


def _within(x, lo_hi):
    return lo_hi[0] - 1e-9 <= x <= lo_hi[1] + 1e-9


def test_drawing_is_deterministic_per_seed_and_case(nominal):
    a = [draw_scenario(5, k, nominal) for k in range(20)]
    assert a == [draw_scenario(5, k, nominal) for k in range(20)]
    assert a != [draw_scenario(6, k, nominal) for k in range(20)]
    assert len({json.dumps(d, sort_keys=True) for d in a}) == 20


def test_a_new_truth_key_leaves_a_cases_earlier_draws_as_they_were(nominal):
    """``engine_inertia_scale`` is drawn after everything else: seed 2026's case 5 is the truck
    and drive the campaigns of sessions 12-14 ran (accuracy.md: gear 8, EEC1 bias +61 N m)."""
    d = draw_scenario(2026, 5, nominal, 12.0)
    assert (d["seed"], d["mass_kg"], d["backlash_half_rad"], d["stiffness_scale"]) == (
        1945590971, 27428.0, 0.05742, 0.979)
    assert d["sensors"]["torque_bias_pct"] == 2.652 and d["gears"][0][1] == 8
    assert d["engine_inertia_scale"] != 1.0


def test_drawn_scenarios_load_and_stay_within_the_ranges(nominal):
    drawn = [draw_scenario(11, k, nominal) for k in range(120)]
    alpha = nominal.backlash.half_rad
    e = nominal.engine
    for k, d in enumerate(drawn):
        ls = scenario_from_dict(d, f"case {k}")  # valid, and every gear exists
        s = ls.scenario
        assert _within(s.mass_kg, RANGES["mass_kg"])
        assert _within(s.backlash_half_rad / alpha, RANGES["backlash_factor"])
        assert _within(s.wheel_radius_scale, RANGES["wheel_radius_scale"])
        assert _within(s.engine_inertia_scale, RANGES["engine_inertia_scale"])
        assert _within(s.stiffness_scale, RANGES["stiffness_scale"])
        assert s.tyre_slip_stiffness_n == 0.0 or _within(s.tyre_slip_stiffness_n,
                                                         RANGES["tyre_slip_stiffness_n"])
        assert _within(s.sensors.torque_bias_pct, RANGES["torque_bias_pct"])
        assert _within(s.sensors.torque_scale_pct, RANGES["torque_scale_pct"])
        assert all(_within(g, RANGES["grade_pct"]) for _, g in s.grade_pct)
        assert all(e.min_torque_nm <= y <= e.max_torque_nm for _, y in s.engine_torque_nm)
        assert all(1 <= g <= 12 for _, g in s.gears if g != 0)
        kind = s.description.split(":")[0]
        assert kind in RANGES["manoeuvre"]
        if kind == "shifts":
            assert len({g for _, g in s.gears}) >= 2
        if kind == "braking":
            assert max(b for _, b in s.brake_torque_nm) > 0.0
        else:
            assert max(b for _, b in s.brake_torque_nm) == 0.0
    # the draws span the ranges, not a corner of them
    kinds = {d["description"].split(":")[0] for d in drawn}
    assert kinds == set(RANGES["manoeuvre"])
    assert {d["sensors"]["wheel_speed_source"] for d in drawn} == {"HRW", "EBC2"}
    assert {d["tyre_slip_stiffness_n"] > 0 for d in drawn} == {True, False}
    gears = {g for d in drawn for _, g in d["gears"] if g}
    assert gears == set(range(1, 13))
    masses = np.array([d["mass_kg"] for d in drawn])
    assert masses.min() < 20_000 and masses.max() > 44_000
    ramps = [len(d["grade_pct"]) > 1 for d in drawn]
    assert any(ramps) and not all(ramps)


def test_dwell_cases_hold_the_shaft_near_zero_torque_for_at_least_2_s(nominal):
    dwells = [d for d in (draw_scenario(3, k, nominal, 7.0) for k in range(40))
              if d["description"].startswith("dwell")]
    assert dwells
    for d in dwells:  # steady pull, ramp, the dwell's plateau, ...
        (_, _), (_, _), (t0, y0), (t1, y1) = d["engine_torque_nm"][:4]
        assert y0 == y1 and t1 - t0 >= 2.0
    (_, _), (_, _), (t0, _), (t1, _) = dwells[0]["engine_torque_nm"][:4]
    tr = scenario_from_dict(dwells[0]).simulate()
    ts = tr.shaft_torque_nm
    peak = np.abs(ts).max()
    dwell = (tr.t_s > t0 + 0.5) & (tr.t_s < t1)  # after the first driveline shuffle
    # it rolls into the backlash and knocks against its sides: small torques, mostly none
    assert np.abs(ts[dwell]).max() < 0.1 * peak
    assert np.median(np.abs(ts[dwell])) < 0.03 * peak


def test_written_scenarios_rerun_with_simulate_from_anywhere(tmp_path, monkeypatch, nominal):
    (path,) = write_scenarios(tmp_path / "c", 1, 9, nominal, duration_s=4.0)
    assert path == tmp_path / "c" / "scenarios" / "case_0000.toml"
    assert load_scenario(path).scenario.model_dump() == scenario_from_dict(
        draw_scenario(9, 0, nominal, 4.0)).scenario.model_dump()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert main(["simulate", "--scenario", str(path), "--truth", "t.csv"]) == 0
    assert (elsewhere / "t.csv").stat().st_size > 0


def _row(case, est, rms, cov=1.0, bl=100.0, slope=0.1, braking=0, error=""):
    return {"case": case, "scenario": f"s/{case}.toml", "estimator": est, "braking": braking,
            "torque_rms_pct_of_peak": rms, "coverage": cov,
            "backlash_window_max_abs_err_nm": bl, "slope_rms_pct_grade": slope, "error": error}


def test_summary_has_the_exact_keys_and_honest_figures():
    rows = []
    for k in range(10):
        c = f"case_{k}"
        rows += [_row(c, "hybrid", float(k), cov=1.0 - 0.01 * k, bl=50.0,
                      slope=9.0 if k == 9 else 0.2, braking=int(k == 9)),
                 _row(c, "linear", 2.0 * k, bl=100.0), _row(c, "static", 10.0 + k)]
    rows += [_row("case_x", est, math.nan, error="ConfigError: x") for est in ESTIMATORS]
    s = summarise(rows)
    assert list(s) == SUMMARY_KEYS
    assert s["n"] == 11 and s["failed"] == 1
    assert s["hybrid_rms_pct_p50"] == pytest.approx(4.5)
    assert s["hybrid_rms_pct_max"] == 9.0
    assert s["linear_rms_pct_p95"] == pytest.approx(np.percentile(2.0 * np.arange(10), 95))
    assert s["static_rms_pct_p50"] == pytest.approx(14.5)
    assert s["backlash_ratio_p90"] == pytest.approx(0.5)
    assert s["coverage_p05"] == pytest.approx(np.percentile(1.0 - 0.01 * np.arange(10), 5))
    assert s["slope_rms_pct_grade_p95"] == pytest.approx(0.2)  # the braking case left out
    assert s["worst_cases"] == [f"s/case_{k}.toml" for k in (9, 8, 7, 6, 5)]


def test_a_failing_case_is_a_row_with_its_error(tmp_path):
    from driveline_rt.analysis.campaign import _error_rows
    from driveline_rt.analysis.executor import open_client, run_tasks

    bad = tmp_path / "scenarios" / "case_0000.toml"
    bad.parent.mkdir()
    bad.write_text('duration_s = 5.0\ngears = [[0.0, 4]]\nengine_torque_nm = [[0.0, 1.0]]\n'
                   'wheel_radius_scale = 3.0\n')
    with open_client(workers=1) as client:
        (res,) = run_tasks(client, run_case, [str(bad)], retries=0, error_row=_error_rows)
    rows = res["rows"]
    assert [r["estimator"] for r in rows] == list(ESTIMATORS)
    assert all("wheel_radius_scale" in r["error"] and str(bad) in r["error"] for r in rows)
    assert summarise(rows)["failed"] == 1


@pytest.mark.slow
def test_small_campaign_runs_on_a_local_cluster_and_reruns_to_the_same_figures(tmp_path,
                                                                              capsys):
    out = tmp_path / "camp"
    argv = ["campaign", "--n", "4", "--seed", "17", "--out", str(out), "--workers", "2",
            "--duration", "5", "--json"]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert list(summary) == SUMMARY_KEYS
    assert summary["n"] == 4 and summary["failed"] == 0
    assert math.isfinite(summary["hybrid_rms_pct_p50"]) and summary["coverage_p05"] > 0.0
    assert len(summary["worst_cases"]) == 4
    assert sorted((out / "scenarios").glob("*.toml")) == [
        out / "scenarios" / f"case_{k:04d}.toml" for k in range(4)]
    with open(out / "results.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["case"], r["estimator"]) for r in rows] == [
        (f"case_{k:04d}", e) for k in range(4) for e in ESTIMATORS]
    assert all(r["error"] == "" and float(r["torque_rms_pct_of_peak"]) > 0.0 for r in rows)
    assert {"coverage", "valid_fraction", "backlash_window_max_abs_err_nm",
            "slope_rms_pct_grade", "braking"} <= set(rows[0])
    # the same case run again, here in this process, gives the worker's figures exactly
    again = run_case(str(out / "scenarios" / "case_0002.toml"))["rows"]
    for r, a in zip(rows[6:9], again, strict=True):
        assert float(r["torque_rms_pct_of_peak"]) == a["torque_rms_pct_of_peak"]
        assert float(r["coverage"]) == a["coverage"]


def _benchmark_script(name: str, monkeypatch):
    """``benchmarks/NAME.py`` loaded as a module, as a script finds its neighbours."""
    import importlib.util

    path = Path(__file__).resolve().parent.parent / "benchmarks" / f"{name}.py"
    monkeypatch.syspath_prepend(str(path.parent))
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize(("script", "blocked", "more"), [("campaign_warm", "warm", []),
                                                         ("campaign_budget", "budget", []),
                                                         ("campaign_known", "known",
                                                          ["--know", "eec1"])])
def test_campaign_scripts_name_the_folder_they_cannot_create_and_exit_2(
        script, blocked, more, tmp_path, monkeypatch, capsys, nominal):
    (tmp_path / "scenarios").mkdir()
    (tmp_path / "scenarios" / "case_0000.toml").write_text(
        tomli_w.dumps(draw_scenario(2026, 0, nominal, 12.0)), encoding="utf-8")
    (tmp_path / "results.csv").write_text(",".join(RESULT_COLUMNS) + "\n", encoding="utf-8")
    (tmp_path / blocked).write_text("a file where the script's folder goes", encoding="utf-8")
    assert _benchmark_script(script, monkeypatch).main([str(tmp_path), *more]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(tmp_path / blocked) in err[0] and "cannot create" in err[0]


def test_the_warm_benchmarks_earlier_drives_are_the_same_truck_on_other_drives(monkeypatch):
    """benchmarks/campaign_warm.py: the drives before a case keep what makes the truck the
    truck (its backlash, rolling radius, stiffness, tyres, EEC1 errors, wheel-speed source)
    and draw the rest afresh, so nothing of the case's own drive is learned beforehand."""
    warm = _benchmark_script("campaign_warm", monkeypatch)
    nominal = load_vehicle(default_vehicle_path())
    case = draw_scenario(2026, 7, nominal, 12.0)
    earlier = warm.earlier_drives(case, 7, nominal)
    assert len(earlier) == warm.N_PREVIOUS
    for prev in earlier:
        for k in warm.TRUCK_KEYS:
            assert prev[k] == case[k]
        assert prev["sensors"] == case["sensors"]
        assert prev["engine_torque_nm"] != case["engine_torque_nm"]
        assert prev["seed"] != case["seed"]
        scenario_from_dict(prev)  # a scenario file simulate would take
    assert len({json.dumps(p["engine_torque_nm"]) for p in earlier}) == len(earlier)


def test_the_warm_benchmark_drives_the_earlier_drives_again_each_simulated_once(
        tmp_path, monkeypatch, nominal):
    """``--rounds R``: the earlier drives R times over, the learned values handed on each
    time, as a truck in service drives its routes again, and the case after each round; each
    drive is simulated once."""
    warm = _benchmark_script("campaign_warm", monkeypatch)
    case = draw_scenario(2026, 3, nominal, 4.0)
    paths = []
    for j, doc in enumerate([case, *warm.earlier_drives(case, 3, nominal)[:2]]):
        q = tmp_path / f"d{j}.toml"
        q.write_text(tomli_w.dumps(doc), encoding="utf-8")
        paths.append(str(q))
    simulated, restored = [], []
    real_sim, real_run = warm.simulated_case, warm._hybrid_run
    monkeypatch.setattr(warm, "simulated_case", lambda p: simulated.append(p) or real_sim(p))
    monkeypatch.setattr(warm, "_hybrid_run",
                        lambda sim, learned: restored.append(learned) or real_run(sim, learned))
    rows = warm.warm_case((paths[0], paths[1:], 3))
    assert len(simulated) == 3
    # each round: its two earlier drives, then the case from what they taught
    assert len(restored) == 9 and restored[0] is None and all(restored[1:])
    assert len(rows) == 3
    for row in rows:
        assert row["estimator"] == "hybrid" and row["error"] == ""
        assert 0.0 < row["torque_rms_pct_of_peak"] < 100.0
    with pytest.raises(SystemExit) as stop:
        warm.main([str(tmp_path), "--rounds", "0"])
    assert stop.value.code == 2


def test_the_eec1_floor_is_the_errors_ratio_times_until_the_truth_first_shows_it(monkeypatch):
    """benchmarks/campaign_floor.py: before the truth's first backlash or declutched tick the
    floor estimator is off by i (bias + scale · true torque); from then on by nothing; where
    the driveline is not engaged it claims nothing."""
    floor = _benchmark_script("campaign_floor", monkeypatch)
    t = np.arange(0.0, 6.0, 0.01)
    engine = np.full(t.shape, 500.0)
    gear = np.where(t < 4.0, 1, 2)
    in_backlash = (t >= 3.0) & (t < 3.1)
    engaged = np.ones(t.shape, dtype=bool)
    engaged[(t >= 3.9) & (t < 4.1)] = False  # a shift
    ratios = [40.0, 30.0]
    err, t_reveal = floor.eec1_floor_error(t, engine, gear, in_backlash, engaged, ratios,
                                           bias_nm=50.0, scale=0.02)
    assert t_reveal == pytest.approx(3.0)
    assert np.allclose(err[t < 3.0], 40.0 * (50.0 + 0.02 * 500.0))
    assert np.all(err[(t > 3.0) & engaged] == 0.0)
    assert np.all(np.isnan(err[~engaged]))
    # the floor: RMS over the engaged samples from 2 s on, % of the peak
    shaft = np.full(t.shape, 12000.0)
    late = (t >= 2.0) & engaged
    expected = 100.0 * 2400.0 * math.sqrt(np.mean(t[late] < 3.0)) / 12000.0
    assert floor.floor_figures(t, shaft, err) == pytest.approx(expected)
    # never revealed: the whole drive
    err, t_reveal = floor.eec1_floor_error(t, engine, np.ones(t.shape, int),
                                           np.zeros(t.shape, bool), np.ones(t.shape, bool),
                                           ratios, bias_nm=-30.0, scale=0.0)
    assert t_reveal == math.inf and np.allclose(err, -1200.0)
    # no EEC1 error: no floor
    err, _ = floor.eec1_floor_error(t, engine, gear, in_backlash, engaged, ratios, 0.0, 0.0)
    assert floor.floor_figures(t, shaft, err) == 0.0


def test_the_floor_benchmark_sums_a_campaign_and_names_its_worst_cases_floors(monkeypatch):
    floor = _benchmark_script("campaign_floor", monkeypatch)
    floors = [{"case": f"case_{k:04d}", "floor_rms_pct": float(k), "first_reveal_s": 3.0}
              for k in range(20)] + [{"case": "case_0020", "floor_rms_pct": math.nan,
                                      "first_reveal_s": math.nan, "error": "boom"}]
    rows = [{"case": f"case_{k:04d}", "estimator": "hybrid", "torque_rms_pct_of_peak": 20.0 - k}
            for k in range(20)]
    out = floor.summary(floors, rows)
    assert out["n"] == 20 and out["failed"] == 1
    assert out["floor_rms_pct_max"] == 19.0
    assert out["floor_rms_pct_p50"] == pytest.approx(9.5)
    assert out["worst_cases"][0] == {"case": "case_0000", "hybrid_rms_pct": 20.0,
                                     "floor_rms_pct": 0.0, "first_reveal_s": 3.0}
    assert len(out["worst_cases"]) == floor.N_WORST


@pytest.mark.parametrize("script", ["campaign_floor", "campaign_errors"])
def test_a_campaign_benchmark_on_a_folder_that_is_no_campaign_says_so_and_exits_2(
        script, tmp_path, monkeypatch, capsys):
    bench = _benchmark_script(script, monkeypatch)
    assert bench.main([str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(tmp_path) in err[0] and "not a campaign directory" in err[0]


def _errors_case(monkeypatch):
    """A 6 s drive in gear 1 (i = 40) whose truth is in its backlash for 0.1 s at 3 s and whose
    model leaves its gap 50 ms after the truth; EEC1 claims 50 N m too much, which the model
    takes out from 3.2 s on. Its estimate is off by i times what it has left, plus 10 N m."""
    errors = _benchmark_script("campaign_errors", monkeypatch)
    te = np.round(np.arange(0.0, 6.0, 0.01), 4)
    truth = {"t_s": te, "shaft_torque_nm": np.full(te.shape, 12000.0),
             "in_backlash": ((te >= 3.0) & (te < 3.1)).astype(float),
             "driveline_engaged": np.ones(te.shape), "gear": np.ones(te.shape)}
    beta = np.where(te >= 3.2, 50.0, 0.0)
    est = {"t_s": te, "valid": np.ones(te.shape), "road_slope_rad": np.zeros(te.shape),
           "mode": np.where((te >= 3.0) & (te < 3.15), 1.0, 0.0),
           "shaft_torque_nm": 12000.0 + 40.0 * (50.0 - beta) + 10.0,
           "torque_offset_nm_est": beta, "torque_scale_est": np.zeros(te.shape)}
    claimed = np.full(te.shape, 550.0)  # 500 N m true
    return errors, te, est, truth, claimed


def test_the_error_benchmark_splits_a_case_by_what_truth_and_model_were_doing(monkeypatch):
    errors, te, est, truth, claimed = _errors_case(monkeypatch)
    masks = errors.tick_classes(te, est["mode"] == 1, truth)
    assert masks["before_reveal"].sum() == 300  # 0-3 s
    assert masks["both_gap"].sum() == 10 and masks["model_gap_truth_contact"].sum() == 5
    # 3.15-3.38 s: within 0.3 s of the truth's last tick in its gap (3.09 s)
    assert masks["after_recontact"].sum() == 24
    assert masks["model_contact_truth_gap"].sum() == 0
    assert sum(m.sum() for m in masks.values()) == len(te)
    ratios = np.array([math.nan, 40.0])
    out = errors.case_errors(te, est, truth, claimed, ratios, bias_nm=50.0, scale=0.0)
    norm = 1e4 / (400 * 12000.0 ** 2)  # 400 valid ticks from 2 s on
    assert out["before_reveal_eec1"] == pytest.approx(100 * 2000.0 ** 2 * norm)
    assert out["before_reveal"] == pytest.approx(100 * 2010.0 ** 2 * norm)
    # 3.2 s on the model knows the error: only the 10 N m are left
    assert out["after_steady_eec1"] == 0.0
    # knowing it in contact leaves the 10 N m there and the crossing's 15 ticks out of it
    assert out["without_eec1"] == pytest.approx(
        out["model_gap_truth_contact"] + out["both_gap"] + 385 * 10.0 ** 2 * norm)
    assert out["eps_left_x_eps"] == 0.0  # nothing left after 3.4 s


def test_the_error_benchmark_sums_its_cases_and_counts_the_failed(monkeypatch):
    errors, te, est, truth, claimed = _errors_case(monkeypatch)
    ratios = np.array([math.nan, 40.0])
    one = errors.case_errors(te, est, truth, claimed, ratios, bias_nm=50.0, scale=0.0)
    out = errors.summary([one, one, {"case": "x", "n_ticks": 0, "error": "boom"}])
    assert out["n"] == 2 and out["failed"] == 1
    assert sum(out[c]["share"] for c in errors.CLASSES) == pytest.approx(1.0)
    # 2010 N m off on 100 ticks before 3 s and on 20 of the crossing, 10 N m after 3.2 s
    assert out["before_reveal"]["share"] == pytest.approx(100 / 120, rel=1e-3)
    assert out["before_reveal"]["without"]["p50"] < out["hybrid_rms_pct"]["p50"]


def test_the_error_benchmarks_classes_add_up_to_the_campaigns_own_rms(monkeypatch):
    """benchmarks/campaign_errors.py on a real scenario (a dwell in gear 6, EBC2, an EEC1 bias):
    its classes sum to the squared RMS the campaign's own ``evaluate`` gives the hybrid, and
    in contact before the truth first leaves it the EEC1 error is most of the error."""
    from driveline_rt.analysis.campaign import _evaluate_case

    errors = _benchmark_script("campaign_errors", monkeypatch)
    path = Path(__file__).parent / "files" / "offset_ebc2_gear6.toml"
    out = errors.case_run(str(path))
    hybrid = next(r for r in _evaluate_case(path) if r["estimator"] == "hybrid")
    assert out["total"] == pytest.approx(hybrid["torque_rms_pct_of_peak"] ** 2, rel=1e-9)
    assert sum(out[c] for c in errors.CLASSES) == pytest.approx(out["total"], rel=1e-9)
    assert out["before_reveal_eec1"] > 0.5 * out["before_reveal"] > 0.0
    assert out["without_eec1"] < out["total"]


def test_the_known_value_benchmark_gives_the_observer_the_truths_eec1_error_in_its_terms(
        tmp_path, monkeypatch):
    """benchmarks/campaign_known.py: the offset and scale it tells the observer turn the
    simulated EEC1's claim back into the true engine torque, and the backlash is the truth's."""
    known = _benchmark_script("campaign_known", monkeypatch)
    doc = load_toml(Path(__file__).parent / "files" / "offset_ebc2_gear6.toml")
    doc["vehicle"] = str(Path(__file__).resolve().parent.parent / doc["vehicle"])
    doc["sensors"].update(torque_bias_pct=2.5, torque_scale_pct=-2.0)
    p = tmp_path / "case.toml"
    p.write_text(tomli_w.dumps(doc), encoding="utf-8")
    v = known.known_values(p)
    t_ref = load_vehicle(default_vehicle_path()).engine.reference_torque_nm
    for true_nm in (-300.0, 0.0, 1500.0):
        claimed = true_nm * (1.0 - 0.02) + 0.025 * t_ref  # sensors.py's EEC1
        assert claimed * (1.0 - v["torque_scale"]) - v["torque_offset_nm"] == pytest.approx(
            true_nm, abs=1e-9)
    assert v["backlash_half_rad"] == doc["backlash_half_rad"]


def test_an_observer_told_the_truths_eec1_error_beats_the_one_that_learns_it(monkeypatch):
    """benchmarks/campaign_known.py on a real scenario (an EEC1 offset in gear 6, EBC2): told
    the truth's offset and scale from the start, the hybrid's RMS is below the campaign's own;
    told them after the case's end, it is the campaign's own to the digit."""
    from driveline_rt.analysis.campaign import _evaluate_case

    known = _benchmark_script("campaign_known", monkeypatch)
    path = Path(__file__).parent / "files" / "offset_ebc2_gear6.toml"
    cold = next(r for r in _evaluate_case(path) if r["estimator"] == "hybrid")
    told = known.known_case((str(path), ("eec1",), 0.0))
    never = known.known_case((str(path), ("eec1", "backlash"), 1e9))
    assert told["torque_rms_pct_of_peak"] < 0.8 * cold["torque_rms_pct_of_peak"]
    assert never["torque_rms_pct_of_peak"] == cold["torque_rms_pct_of_peak"]
    assert told["coverage"] > 0.5


@pytest.mark.parametrize("bad", [["--know", "mass"], ["--know", ""],
                                 ["--know", "eec1", "--at", "-1"],
                                 ["--know", "eec1", "--at", "nan"], []])
def test_the_known_value_benchmark_refuses_what_it_cannot_tell_with_exit_2(
        bad, tmp_path, monkeypatch, nominal):
    (tmp_path / "scenarios").mkdir()
    (tmp_path / "scenarios" / "case_0000.toml").write_text(
        tomli_w.dumps(draw_scenario(2026, 0, nominal, 12.0)), encoding="utf-8")
    (tmp_path / "results.csv").write_text(",".join(RESULT_COLUMNS) + "\n", encoding="utf-8")
    with pytest.raises(SystemExit) as stop:
        _benchmark_script("campaign_known", monkeypatch).main([str(tmp_path), *bad])
    assert stop.value.code == 2
