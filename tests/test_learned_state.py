"""The learned backlash and speed ratio survive a restart: the state file and its wiring."""

from __future__ import annotations

import json
import uuid
from pathlib import Path

import can
import cantools
import pytest

from driveline_rt.can.codec import OutputEncoder
from driveline_rt.can.dbc import load_database
from driveline_rt.onboard import learned_state
from driveline_rt.onboard.pipeline import load_runtime
from driveline_rt.onboard.service import Service
from driveline_rt.service_config import load_service_config
from driveline_rt.signals import ObserverOutputs

ROOT = Path(__file__).resolve().parents[1]
LEARNED = {"backlash_half_rad_est": 0.05, "ratio_error_est": 0.007, "torque_offset_nm_est": 22.5,
           "torque_scale_est": -0.012}


def test_state_file_round_trip_is_atomic_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "sub" / "learned.json"
    assert learned_state.save_learned(path, "abc", LEARNED)
    assert learned_state.load_learned(path, "abc") == LEARNED
    assert [p.name for p in path.parent.iterdir()] == ["learned.json"]
    assert json.loads(path.read_text())["format"] == learned_state.FORMAT


def test_state_of_another_vehicle_file_is_ignored(tmp_path):
    path = tmp_path / "learned.json"
    learned_state.save_learned(path, "old-vehicle-hash", LEARNED)
    assert learned_state.load_learned(path, "new-vehicle-hash") is None


@pytest.mark.parametrize("text", ["", "{not json", '{"format": "x"}', '[1, 2]',
                                  '{"format": "driveline-rt-learned/1", "vehicle_hash": "abc", '
                                  '"learned": {"ratio_error_est": "high"}}'])
def test_a_missing_or_malformed_state_file_starts_from_the_vehicle_file(tmp_path, text):
    path = tmp_path / "learned.json"
    assert learned_state.load_learned(path, "abc") is None  # missing
    path.write_text(text)
    assert learned_state.load_learned(path, "abc") is None


def test_an_unwritable_state_file_is_a_warning_not_a_crash(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert not learned_state.save_learned(blocker / "learned.json", "abc", LEARNED)


def test_state_path_from_the_config_else_from_systemds_state_directory(tmp_path):
    cfg = tmp_path / "service.toml"
    assert learned_state.default_state_path("", cfg, {}) is None
    assert learned_state.default_state_path("", cfg, {"STATE_DIRECTORY": "/var/lib/x:/y"}) == \
        Path("/var/lib/x/learned.json")
    assert learned_state.default_state_path("st.json", cfg, {"STATE_DIRECTORY": "/v"}) == \
        tmp_path / "st.json"


def test_a_restarted_pipeline_starts_from_what_the_last_one_learned(tmp_path):
    rt = load_runtime(load_service_config(ROOT / "config" / "service.toml"))
    path = tmp_path / "learned.json"
    vehicle_hash = rt.vehicle.content_hash()
    first = rt.pipeline()
    n = rt.table.n_gears
    by_gear = [None] * n
    by_gear[3] = -0.004
    # as if learned on the road: gear 4's own ratio error, the last value elsewhere
    first.observer.restore({**LEARNED, "ratio_error_by_gear": by_gear})
    assert first.save_learned(path, vehicle_hash)
    second = rt.pipeline()
    assert second.observer.learned()["ratio_error_est"] == 0.0
    assert second.restore_learned(path, vehicle_hash)
    learned = second.observer.learned()
    # how sure the offset filter was (here its prior: nothing was learned on the road)
    assert learned.pop("torque_filter_cov") == pytest.approx(first.observer.learned()
                                                            ["torque_filter_cov"])
    assert learned == {**LEARNED, "ratio_error_by_gear": by_gear, "inertia_error_est": 0.0}
    # the vehicle file changed: the learned values are not this one's
    third = rt.pipeline()
    assert not third.restore_learned(path, "another vehicle file")
    assert third.observer.backlash_half_rad_est == rt.vehicle.backlash.half_rad


def test_drv_est3_carries_the_learned_values_as_cantools_decodes_them():
    db = load_database()
    enc = OutputEncoder(db, 0x2A)
    out = ObserverOutputs(backlash_half_rad_est=0.0471, ratio_error_est=-0.0123,
                          torque_offset_nm_est=-41.37, torque_scale_est=0.0123)
    data = enc.encode_est3(out)
    msg = cantools.database.load_file(str(ROOT / "dbc" / "driveline_rt.dbc")) \
        .get_message_by_name("DRV_EST3")
    assert enc.est3_id & 0x1FFFFFFF == (msg.frame_id & 0x1FFFFF00) | 0x2A
    dec = msg.decode(bytes(data))
    assert dec["EstBacklashHalf"] == pytest.approx(0.0471, abs=1e-5)
    assert dec["EstRatioError"] == pytest.approx(-0.0123, abs=2e-6)
    assert dec["EstTorqueOffset"] == pytest.approx(-41.37, abs=0.005)
    assert dec["EstTorqueScale"] == pytest.approx(0.0123, abs=1.3e-5)
    out.ratio_error_est = float("nan")  # the static estimator learns nothing: not available
    raw = int.from_bytes(enc.encode_est3(out), "little")
    assert (raw >> 16) & 0xFFFF == 0xFFFF


def test_the_service_keeps_what_it_learned_in_systemds_state_directory(tmp_path, monkeypatch):
    """StateDirectory= gives the unit $STATE_DIRECTORY: the service writes its learned values
    there while it runs (every SAVE_INTERVAL_S, from a thread) and at stop, and the next start
    begins from them."""
    monkeypatch.setenv("STATE_DIRECTORY", str(tmp_path))
    monkeypatch.setattr(learned_state, "SAVE_INTERVAL_S", 0.05)  # every 5 ticks
    rt = load_runtime(load_service_config(ROOT / "config" / "service.toml"))
    channel = f"test-{uuid.uuid4().hex[:8]}"
    with can.Bus(interface="virtual", channel=channel) as bus:
        first = Service(rt, bus)
        first.pipeline.observer.restore(LEARNED)  # as if learned on the road
        writes = []
        real_save = learned_state.save_learned
        monkeypatch.setattr(learned_state, "save_learned",
                            lambda *a: writes.append(a[2]) or real_save(*a))
        assert first.run(max_ticks=60) == 0  # outputs (and saves) begin after the claim
    assert len(writes) >= 3  # while running, and at stop
    saved = json.loads((tmp_path / "learned.json").read_text(encoding="utf-8"))
    assert saved["vehicle_hash"] == rt.vehicle.content_hash()
    with can.Bus(interface="virtual", channel=channel) as bus:
        second = Service(rt, bus)
    assert second.pipeline.observer.backlash_half_rad_est == pytest.approx(0.05)
    assert second.pipeline.observer.ratio_error_est == pytest.approx(0.007)
