"""Offline design: observability, minimal realisations, discretisation, gains and gain tables."""

from __future__ import annotations

import json
import math

import control
import numpy as np
import pytest

from driveline_rt.cli import main
from driveline_rt.errors import GainTableMismatch
from driveline_rt.offline.design import gains as dg
from driveline_rt.offline.design.observability import minimal_realisation, observable_states
from driveline_rt.offline.design.table import design_table, dumps_table, write_table
from driveline_rt.offline.model import two_mass as tm
from driveline_rt.onboard.gain_table import FORMAT, check_table, load_table, table_from_json
from driveline_rt.params import default_vehicle_path, load_vehicle

V = load_vehicle(default_vehicle_path())


@pytest.fixture(scope="module")
def table():
    return design_table(V, created="2026-01-01T00:00:00Z")


@pytest.mark.parametrize("gear", range(1, 13))
def test_contact_has_5_and_backlash_4_observable_states(gear):
    p = tm.derive_two_mass(V, gear)
    C = tm.c_matrix()
    assert observable_states(tm.a_contact(p), C) == 5
    assert observable_states(tm.a_backlash(p), C) == 4


def test_minimal_realisations_keep_the_papers_states():
    p = tm.derive_two_mass(V, 1)
    B, C = tm.b_matrix(p), tm.c_matrix()
    co = minimal_realisation("contact", tm.a_contact(p), B, C)
    bl = minimal_realisation("backlash", tm.a_backlash(p), B, C)
    assert [tm.STATE_NAMES[i] for i in co.kept] == ["w_m", "w_w", "dtheta", "delta", "v_delta"]
    assert [tm.STATE_NAMES[i] for i in bl.kept] == ["w_m", "w_w", "delta", "v_delta"]
    assert observable_states(co.A, co.C) == 5 and observable_states(bl.A, bl.C) == 4


def test_zoh_matches_the_scalar_closed_form():
    Ad, Bd = dg.zoh(np.array([[-2.0]]), np.array([[3.0]]), 0.1)
    assert Ad[0, 0] == pytest.approx(math.exp(-0.2), rel=1e-14)
    assert Bd[0, 0] == pytest.approx(1.5 * (1 - math.exp(-0.2)), rel=1e-12)


def test_van_loan_matches_the_scalar_closed_form():
    a, q, T = -2.0, 5.0, 0.1
    Qd = dg.van_loan_q(np.array([[a]]), np.array([[q]]), T)
    assert Qd[0, 0] == pytest.approx(q * (math.exp(2 * a * T) - 1) / (2 * a), rel=1e-12)


def test_scalar_steady_state_gain_matches_the_closed_form():
    # x+ = a x + w, y = x + v: P = a² P R/(P+R) + Q  →  closed-form positive root
    a, Q, R = 0.9, 0.5, 2.0
    M, P = dg.steady_state_filter_gain(np.array([[a]]), np.array([[1.0]]), np.array([[Q]]),
                                       np.array([[R]]))
    bq = R * (1 - a**2) - Q
    P_exact = (-bq + math.sqrt(bq**2 + 4 * Q * R)) / 2
    assert P[0, 0] == pytest.approx(P_exact, rel=1e-10)
    assert M[0, 0] == pytest.approx(P_exact / (P_exact + R), rel=1e-10)


def test_scalar_transient_gains_follow_the_riccati_recursion_in_closed_form():
    # x+ = a x + w, y = x + v from P0: M_j = P_j/(P_j + R), P_j+1 = a² P_j R/(P_j + R) + Q
    a, Q, R, P0 = 0.9, 0.5, 2.0, 100.0
    # (a second output that sees nothing, so every measurement subset exists)
    C, Rm = np.array([[1.0], [0.0]]), np.diag([R, 1.0])
    steps = dg.transient_gains(np.array([[a]]), C, np.array([[Q]]), Rm, [(0,)],
                               np.array([[P0]]), 6)
    P = P0
    for step in steps:
        assert step["engine"][0, 0] == pytest.approx(P / (P + R), rel=1e-12)
        assert step["wheel"][0, 1] == 0.0
        P = a * a * P * R / (P + R) + Q
    # from a large P0 the first gain nearly takes the measurement; they fall towards steady
    M_ss, _ = dg.steady_state_filter_gain(np.array([[a]]), np.array([[1.0]]), np.array([[Q]]),
                                          np.array([[R]]))
    assert steps[0]["engine"][0, 0] > 0.97
    assert steps[-1]["engine"][0, 0] == pytest.approx(M_ss[0, 0], rel=0.05)


def test_table_has_0_2_s_of_transient_contact_gains_per_gear(table):
    n = round(table.settings.transient_s / table.period_s)
    assert n == 20
    for g in table.gears:
        assert len(g.contact.transient) == n and g.backlash.transient == ()
        assert np.all(g.contact.transient[0]["both"][tm.IDX_THETA_B] == 0.0)  # unobservable


def test_python_control_dlqe_is_the_predictor_form_of_our_filter_gain():
    """dlqe returns L = A_d·M (predictor form), MATLAB returns M; the runtime uses M."""
    p = tm.derive_two_mass(V, 6)
    red = minimal_realisation("contact", tm.a_contact(p), tm.b_matrix(p), tm.c_matrix())
    Ad, _ = dg.zoh(red.A, red.B, 0.01)
    Qd = dg.van_loan_q(red.A, np.diag([4.0, 1.0, 1e-6, 1e-6, 1e-4]), 0.01)
    R = np.diag([0.01, 0.0004])
    M, _ = dg.steady_state_filter_gain(Ad, red.C, Qd, R)
    L, _, _ = control.dlqe(Ad, np.eye(5), red.C, Qd, R)
    np.testing.assert_allclose(np.asarray(L), Ad @ M, rtol=1e-6, atol=1e-12)
    assert not np.allclose(np.asarray(L), M, rtol=1e-3)  # the two forms really differ


def test_all_24_observer_error_matrices_are_stable(table):
    radii = [(g.gear, m, g.mode(m).spectral_radius, g.mode(m).periodic_spectral_radius)
             for g in table.gears for m in ("contact", "backlash")]
    assert len(radii) == 24
    for gear, mode, rho, rho_p in radii:
        assert 0.0 < rho < 1.0, (gear, mode, rho)
        assert 0.0 < rho_p < 1.0, (gear, mode, rho_p)


def test_padded_gains_are_zero_for_unobservable_states(table):
    for g in table.gears:
        for s, K in g.contact.gains.items():
            assert np.all(K[tm.IDX_THETA_B] == 0.0), s
        for s, K in g.backlash.gains.items():
            assert np.all(K[[tm.IDX_DTHETA, tm.IDX_THETA_B]] == 0.0), s
        # a subset gain has no column for the measurement it does not use
        assert np.all(g.contact.gains["engine"][:, 1] == 0.0)
        assert np.all(g.contact.gains["wheel"][:, 0] == 0.0)


def test_periodic_gain_for_a_slower_wheel_speed_is_larger():
    fast = design_table(V, dg_settings(0.02))
    slow = design_table(V, dg_settings(0.1))
    k_fast = fast.gear(4).contact.gains["both"][tm.IDX_WW, 1]
    k_slow = slow.gear(4).contact.gains["both"][tm.IDX_WW, 1]
    assert k_slow > k_fast


def dg_settings(wheel_period):
    from driveline_rt.onboard.gain_table import DesignSettings
    return DesignSettings(period_s=0.01, wheel_speed_period_s=wheel_period)


def test_table_round_trip_is_exact(tmp_path, table):
    path = tmp_path / "g.json"
    write_table(table, path)
    back = load_table(path)
    assert back.vehicle_hash == table.vehicle_hash and back.period_s == table.period_s
    for a, b in zip(table.gears, back.gears, strict=True):
        for m in ("contact", "backlash"):
            np.testing.assert_allclose(b.mode(m).Ad, a.mode(m).Ad, rtol=1e-14)
            np.testing.assert_allclose(b.mode(m).gains["both"], a.mode(m).gains["both"],
                                       rtol=1e-14)
    assert dumps_table(back) == dumps_table(table)


def test_the_engine_inertias_uncertainty_is_in_the_table_only_when_given(tmp_path, capsys):
    """``design --engine-inertia-sd`` (calibrate passes its own): the table carries it; without
    it the key is absent and the value NaN (not known); a value out of (0, 1] is exit 2."""
    known, unknown = tmp_path / "known.json", tmp_path / "unknown.json"
    assert main(["design", "--out", str(known), "--engine-inertia-sd", "0.004"]) == 0
    assert main(["design", "--out", str(unknown)]) == 0
    assert load_table(known).engine_inertia_rel_sd == 0.004
    assert math.isnan(load_table(unknown).engine_inertia_rel_sd)
    assert "engine_inertia_rel_sd" not in json.loads(unknown.read_text())
    capsys.readouterr()
    assert main(["design", "--out", str(tmp_path / "bad.json"), "--engine-inertia-sd", "0"]) == 2
    err = capsys.readouterr().err
    assert "--engine-inertia-sd: 0.0:" in err and "Traceback" not in err


def test_table_for_another_vehicle_is_refused(table):
    other = V.with_overrides(mass_kg=30000.0)
    with pytest.raises(GainTableMismatch, match=r"vehicle_hash: designed for vehicle"):
        check_table(table, other)


def test_table_for_another_period_is_refused(table):
    check_table(table, V, period_s=0.01)
    with pytest.raises(GainTableMismatch, match=r"settings\.period_s: .*0\.01 s.*0\.001 s"):
        check_table(table, V, period_s=0.001)


def test_malformed_table_names_the_file(tmp_path):
    p = tmp_path / "t.json"
    p.write_text('{"format": "something else"}')
    with pytest.raises(Exception, match=r"t\.json: format"):
        load_table(p)
    with pytest.raises(Exception, match="malformed gain table"):
        table_from_json({"format": FORMAT}, "x.json")


def test_design_json_reports_every_gear(tmp_path, capsys):
    out = tmp_path / "g.json"
    assert main(["design", "--out", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["period_s"] == 0.01 and s["vehicle_hash"] == V.content_hash()
    assert [g["gear"] for g in s["gears"]] == list(range(1, 13))
    for g in s["gears"]:
        assert g["contact"]["observable_states"] == 5
        assert g["backlash"]["observable_states"] == 4
        assert g["contact"]["spectral_radius"] < 1 and g["backlash"]["spectral_radius"] < 1
    assert load_table(out).n_gears == 12


def test_delayed_output_matches_the_scalar_closed_form():
    # x' = a x + b u, y = x(t - d): y = e^{-a d} x - e^{-a d} (e^{a d} - 1) b/a u
    a, b, d = -3.0, 2.0, 0.005
    C, D = dg_table_delayed(np.array([[a]]), np.array([[b]]), np.array([[1.0]]), (d,))
    assert C[0, 0] == pytest.approx(math.exp(-a * d), rel=1e-12)
    assert D[0, 0] == pytest.approx(-(1 - math.exp(-a * d)) * b / a, rel=1e-10)
    C0, D0 = dg_table_delayed(np.array([[a]]), np.array([[b]]), np.array([[1.0]]), (0.0,))
    assert C0[0, 0] == 1.0 and D0[0, 0] == 0.0


def dg_table_delayed(*args):
    from driveline_rt.offline.design.table import delayed_output
    return delayed_output(*args)


def test_engine_speed_is_back_dated_half_a_tick_and_the_rim_row_is_the_model_s(table):
    assert table.settings.engine_speed_delay_s == pytest.approx(0.005)
    assert table.settings.wheel_speed_delay_s == 0.0
    g = table.gear(4)
    p = g.two_mass
    np.testing.assert_allclose(g.contact.C[1], tm.c_measured(p, "contact")[1], rtol=1e-12)
    np.testing.assert_allclose(g.backlash.C[1], tm.c_matrix()[1], rtol=1e-12)
    # the engine speed half a tick ago: the engine-side acceleration over 5 ms taken back
    A = tm.a_contact(p)
    assert g.contact.C[0, 2] == pytest.approx(-A[0, 2] * 0.005, rel=0.02)
    assert g.contact.D[0, 0] == pytest.approx(-0.005 / p.j_engine_side, rel=0.02)
