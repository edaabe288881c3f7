"""Every shipped config belongs together: service configs load with their DBC, vehicle and gain
table, and every committed gain table is what `design` makes of its vehicle file (to rounding)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from driveline_rt.errors import ConfigError
from driveline_rt.offline.design.table import design_table, dumps_table
from driveline_rt.onboard.gain_table import DesignSettings
from driveline_rt.onboard.pipeline import load_runtime
from driveline_rt.params import default_config_dir, load_vehicle
from driveline_rt.service_config import load_service_config

CONFIG = default_config_dir()
SERVICE_CONFIGS = sorted(CONFIG.glob("service*.toml"))
TABLES = sorted(CONFIG.glob("gains_*.json"))


@pytest.mark.parametrize("path", SERVICE_CONFIGS, ids=lambda p: p.name)
def test_shipped_service_config_starts(path):
    rt = load_runtime(load_service_config(path))
    assert rt.table.period_s == rt.config.config.loop.period_s
    assert rt.table.n_gears == rt.vehicle.n_gears


@pytest.mark.parametrize("path", TABLES, ids=lambda p: p.name)
def test_committed_gain_table_is_what_design_generates(path):
    committed = json.loads(path.read_text())
    vehicle = load_vehicle(CONFIG / f"{committed['vehicle_name']}.toml")
    settings = DesignSettings(**committed["settings"])
    fresh = json.loads(dumps_table(design_table(vehicle, settings,
                                                created=committed["provenance"]["created_utc"])))
    where = _first_difference(fresh, committed)
    assert where is None, \
        f"{path.name} is stale at {where}: regenerate it with `driveline-rt design`"


def _first_difference(a, b, at: str = "") -> str | None:
    """Where two JSON documents differ, a matrix's numbers compared to 1e-9 of its largest:
    another CPU's BLAS takes another SIMD path and moves the last digits of a gain (seen:
    ...554e-10 against ...556e-10, and 2e-19 where the exact value is 0 beside entries near 1),
    while a stale table differs in the leading digits or its structure."""
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return f"{at or '/'} keys {sorted(a.keys() ^ b.keys())}"
        return next((d for k in a if (d := _first_difference(a[k], b[k], f"{at}/{k}"))), None)
    if _is_numeric(a) and _is_numeric(b):
        x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        if x.shape != y.shape:
            return f"{at}: shape {x.shape} != {y.shape}"
        scale = max(float(np.max(np.abs(y), initial=0.0)), 1e-300)
        bad = ~np.isclose(x, y, rtol=1e-9, atol=1e-9 * scale)
        if bad.any():
            i = tuple(int(k) for k in np.argwhere(bad)[0])
            return f"{at}{''.join(f'/{k}' for k in i)}: {float(x[i])!r} != {float(y[i])!r}"
        return None
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return f"{at} length {len(a)} != {len(b)}"
        return next((d for i, (x, y) in enumerate(zip(a, b, strict=True))
                     if (d := _first_difference(x, y, f"{at}/{i}"))), None)
    return None if a == b else f"{at}: {a!r} != {b!r}"


def _is_numeric(v) -> bool:
    """A number, or a (nested) list of numbers: one vector or matrix of the table."""
    if isinstance(v, list):
        return bool(v) and all(_is_numeric(x) for x in v)
    return isinstance(v, int | float) and not isinstance(v, bool)


def test_a_gain_table_that_differs_beyond_rounding_is_stale():
    table = {"gears": [{"K": [[1.0, 2.5e-10]]}], "name": "x"}
    assert _first_difference(table, json.loads(json.dumps(table))) is None
    assert _first_difference(table, {"gears": [{"K": [[1.0, 2.5e-10 * (1 + 1e-13)]]}],
                                     "name": "x"}) is None
    assert _first_difference(table, {"gears": [{"K": [[1.0, 1e-18]]}], "name": "x"}) is None
    assert _first_difference(table, {"gears": [{"K": [[1.0, 2.6e-6]]}], "name": "x"}) \
        == "/gears/0/K/0/1: 2.5e-10 != 2.6e-06"
    assert _first_difference(table, {"gears": [{"K": [[1.0]]}], "name": "x"}) \
        == "/gears/0/K: shape (1, 2) != (1, 1)"
    assert _first_difference(table, {"gears": [], "name": "x"}) == "/gears length 1 != 0"
    assert _first_difference(table, {"gears": table["gears"], "name": "y"}) == "/name: 'x' != 'y'"


def test_every_service_config_and_table_is_covered():
    assert len(SERVICE_CONFIGS) >= 3 and len(TABLES) >= 3


@pytest.mark.parametrize("path", SERVICE_CONFIGS, ids=lambda p: p.name)
def test_only_a_driveline_without_a_converter_claims_through_a_shift(path):
    """The AMT configs keep the torque claimed through a shift's ramp-down; the recorded
    automatic (converter lock-up required) does not."""
    rt = load_runtime(load_service_config(path))
    automatic = rt.config.config.inputs.torque_converter_lockup.required
    assert automatic == ("real_truck" in path.name)
    for kind in ("hybrid", "linear"):
        assert rt.pipeline(kind).observer._claim_shift is not automatic


def _service_copy(tmp_path, replace: tuple[str, str], name: str = "service.toml"):
    """A copy of a shipped service config with one text replaced, naming the shipped files."""
    text = (CONFIG / name).read_text()
    assert replace[0] in text
    text = text.replace(*replace)
    for key in ("dbc", "vehicle", "gain_table"):  # the copy names the shipped files
        text = text.replace(f'{key} = "', f'{key} = "{CONFIG}/', 1)
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize(("name", "setting"), [("service.toml", False),
                                               ("service_real_truck.toml", True)])
def test_loop_claim_through_shift_overrides_what_the_converter_says(tmp_path, name, setting):
    """A dual-clutch AMT hands the torque between clutches like an automatic: the user can
    say so (and the other way round)."""
    path = _service_copy(tmp_path, ("# claim_through_shift = true",
                                    f"claim_through_shift = {str(setting).lower()}"), name)
    rt = load_runtime(load_service_config(path))
    assert rt.config.config.loop.claim_through_shift is setting
    assert rt.pipeline().observer._claim_shift is setting


def test_loop_claim_through_shift_must_be_a_boolean(tmp_path):
    path = _service_copy(tmp_path, ("# claim_through_shift = true",
                                    'claim_through_shift = "sometimes"'))
    with pytest.raises(ConfigError, match=r"loop\.claim_through_shift"):
        load_service_config(path)


@pytest.mark.parametrize(("value", "bound"), [("0.0", math.inf), ("1.5", 1.5)])
def test_loop_consistency_bound_reaches_the_hybrid_and_zero_turns_it_off(tmp_path, value, bound):
    path = _service_copy(tmp_path, ("consistency_engine_rad_s = 0.6",
                                    f"consistency_engine_rad_s = {value}"))
    rt = load_runtime(load_service_config(path))
    assert rt.pipeline("hybrid").observer._cons2 == bound * bound
    assert rt.pipeline("linear").observer._cons2 == math.inf  # the baseline never checks


@pytest.mark.parametrize("value", ["-0.1", "nan", "1e9"])
def test_loop_consistency_bound_out_of_range_is_a_config_error(tmp_path, value):
    path = _service_copy(tmp_path, ("consistency_engine_rad_s = 0.6",
                                    f"consistency_engine_rad_s = {value}"))
    with pytest.raises(ConfigError, match=r"loop\.consistency_engine_rad_s"):
        load_service_config(path)
