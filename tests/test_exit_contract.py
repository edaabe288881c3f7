"""The exit contract: 0 done, 2 a user's mistake in one line naming file, field or line, 75 what
may heal by itself (a CAN interface not there or not up yet), 1 only for a bug.

Each bad input of issue 13 goes through ``cli.main`` as the command line would (argv in, exit
code and stderr out); two go through a real subprocess to show the console script ends the
same way. Logs are made from a short simulated run.
"""

from __future__ import annotations

import gzip
import json
import os
import shutil
import subprocess
import sys
import uuid
from pathlib import Path

import pytest
from simcache import simulate_cached

from driveline_rt import cli
from driveline_rt.can.logs import CanLogReader, write_candump_log, write_log
from driveline_rt.offline.simulate import LOG_EPOCH_S, write_truth
from driveline_rt.onboard.service import socketcan_link_problem
from driveline_rt.params import default_config_dir

CONFIG_DIR = default_config_dir()
SCENARIO = """
vehicle = "config/truck_4x2.toml"
duration_s = 4.0
seed = 3
initial_speed_kmh = 11.5
gears = [[0.0, 4]]
engine_torque_nm = [[0.0, 300.0], [2.5, 300.0], [2.8, 1200.0]]
"""
EEC1_PGN = 0xF004


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def one_error_line(err: str, command: str) -> str:
    """stderr is exactly one line, ``driveline-rt CMD: error: ...``, and no traceback."""
    lines = [x for x in err.splitlines() if x.strip() and not x.startswith("note:")]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"driveline-rt {command}: error: "), err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """A 4 s gear-4 run: its scenario file, candump -L log, truth and frames."""
    work = tmp_path_factory.mktemp("exit")
    scenario = work / "scenario.toml"
    scenario.write_text(SCENARIO, encoding="utf-8")
    _, trace, frames = simulate_cached(scenario)
    log = work / "run.log"
    write_candump_log(log, (f._replace(t_s=LOG_EPOCH_S + f.t_s) for f in frames))
    truth = work / "truth.csv"
    write_truth(trace, truth)
    return {"scenario": scenario, "log": log, "truth": truth, "frames": frames}


def _service_config(tmp_path: Path, **files: Path) -> Path:
    """config/service.toml with absolute paths, some of its files replaced."""
    text = (CONFIG_DIR / "service.toml").read_text(encoding="utf-8")
    defaults = {"dbc": CONFIG_DIR.parent / "dbc" / "driveline_rt.dbc",
                "vehicle": CONFIG_DIR / "truck_4x2.toml",
                "gain_table": CONFIG_DIR / "gains_truck_4x2.json"}
    defaults.update(files)
    lines = []
    for line in text.splitlines():
        key = line.split("=", 1)[0].strip()
        if key in defaults and "=" in line:
            line = f'{key} = "{defaults[key]}"'
        lines.append(line)
    cfg = tmp_path / "service.toml"
    cfg.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return cfg


def _vehicle_with(tmp_path: Path, old: str, new: str) -> Path:
    text = (CONFIG_DIR / "truck_4x2.toml").read_text(encoding="utf-8")
    assert old in text, old
    path = tmp_path / "truck.toml"
    path.write_text(text.replace(old, new, 1), encoding="utf-8")
    return path


# --- the contract is written down ----------------------------------------------------------------

def test_help_states_the_exit_codes(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for line in ("0   done", "2   bad input or config", "75  may heal by itself (EX_TEMPFAIL)",
                 "1   a bug"):
        assert line in out, out


def test_readme_states_the_exit_codes_and_lists_every_command(repo_root):
    readme = (repo_root / "README.md").read_text(encoding="utf-8")
    assert "| 75 | may heal by itself (`EX_TEMPFAIL`)" in readme
    assert "| 2 | bad input or config" in readme
    commands = [name for name, _ in cli.SUBCOMMANDS]
    listed = readme[readme.index("## The command line"):readme.index("**Exit codes**")]
    for name in commands:
        assert f"driveline-rt {name} " in listed, name


# --- logs ----------------------------------------------------------------------------------------

def test_replay_of_a_missing_log_is_exit_2_naming_it(capsys, tmp_path):
    code, _, err = run_cli(capsys, "replay", str(tmp_path / "nope.log"), "--offline")
    assert code == 2
    assert "nope.log: no such file" in one_error_line(err, "replay")


def test_replay_of_a_folder_is_exit_2(capsys, tmp_path):
    code, _, err = run_cli(capsys, "replay", str(tmp_path), "--offline")
    assert code == 2
    assert "is a directory, not a file" in one_error_line(err, "replay")


def test_replay_needs_offline_or_channel(capsys, sim):
    code, _, err = run_cli(capsys, "replay", str(sim["log"]))
    assert code == 2
    assert "give --offline" in one_error_line(err, "replay")
    code, _, err = run_cli(capsys, "replay", str(sim["log"]), "--offline", "--channel", "vcan0")
    assert code == 2
    assert "exclude each other" in one_error_line(err, "replay")


@pytest.mark.parametrize("damage", ["truncated", "corrupt"])
def test_a_damaged_log_gz_is_exit_2_naming_the_file(capsys, sim, tmp_path, damage):
    data = gzip.compress(sim["log"].read_bytes())
    bad = tmp_path / f"{damage}.log.gz"
    bad.write_bytes(data[: len(data) // 2] if damage == "truncated"
                    else data[:20] + bytes(200) + data[220:])
    code, _, err = run_cli(capsys, "replay", str(bad), "--offline")
    assert code == 2
    line = one_error_line(err, "replay")
    assert f"{bad}: cannot read: truncated or corrupt gzip data" in line


def test_check_of_a_missing_log_fails_naming_it(capsys, tmp_path):
    code, out, _ = run_cli(capsys, "check", "--log", str(tmp_path / "nope.log"))
    assert code == 2
    assert "nope.log: cannot read: No such file or directory" in out
    assert out.rstrip().endswith("the service would not start")


def test_replay_offline_reads_a_gzipped_asc_log(capsys, sim, tmp_path):
    asc = tmp_path / "run.asc.gz"
    write_log(asc, CanLogReader(sim["log"]))
    code, out, _ = run_cli(capsys, "replay", str(asc), "--offline")
    assert code == 0
    assert f"{len(sim['frames'])} frames" in out


# --- outputs are checked before the work ---------------------------------------------------------

@pytest.mark.parametrize("option", ["--truth", "--log"])
def test_simulate_refuses_an_output_folder_that_does_not_exist_before_simulating(
        capsys, sim, tmp_path, monkeypatch, option):
    def never(*_a, **_k):
        raise AssertionError("simulated before checking the output paths")

    monkeypatch.setattr("driveline_rt.cli.simulate.simulate_scenario", never)
    out = tmp_path / "no-such-folder" / "x.log"
    code, _, err = run_cli(capsys, "simulate", "--scenario", str(sim["scenario"]), option,
                           str(out))
    assert code == 2
    assert f"{option} {out}: folder {out.parent} does not exist" in one_error_line(err,
                                                                                     "simulate")


def test_simulate_refuses_an_unknown_log_format_before_simulating(capsys, sim, tmp_path,
                                                                  monkeypatch):
    monkeypatch.setattr("driveline_rt.cli.simulate.simulate_scenario",
                        lambda *_a, **_k: pytest.fail("simulated first"))
    code, _, err = run_cli(capsys, "simulate", "--scenario", str(sim["scenario"]), "--log",
                           str(tmp_path / "x.pcap"))
    assert code == 2
    assert "unknown log format '.pcap'" in one_error_line(err, "simulate")


@pytest.mark.parametrize("option", ["--out", "--plot"])
def test_replay_refuses_an_output_folder_that_does_not_exist(capsys, sim, tmp_path, option):
    out = tmp_path / "missing" / "x.png"
    code, _, err = run_cli(capsys, "replay", str(sim["log"]), "--offline", option, str(out))
    assert code == 2
    assert f"{option} {out}: folder {out.parent} does not exist" in one_error_line(err, "replay")


def test_an_output_path_that_is_a_folder_is_refused(capsys, sim, tmp_path):
    code, _, err = run_cli(capsys, "replay", str(sim["log"]), "--offline", "--out", str(tmp_path))
    assert code == 2
    assert "is a directory, not a file" in one_error_line(err, "replay")


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into any folder")
def test_an_output_folder_that_is_not_writable_is_refused(capsys, sim, tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    code, _, err = run_cli(capsys, "replay", str(sim["log"]), "--offline", "--out",
                           str(locked / "est.csv"))
    assert code == 2
    assert "is not writable" in one_error_line(err, "replay")


@pytest.mark.parametrize(("command", "args"), [
    ("design", ["--out"]), ("modal", ["--plot"]),
])
def test_design_and_modal_check_their_outputs_first(capsys, tmp_path, command, args):
    out = tmp_path / "missing" / "x"
    code, _, err = run_cli(capsys, command, *args, str(out))
    assert code == 2
    assert "does not exist" in one_error_line(err, command)


def test_evaluate_of_an_empty_estimate_file_is_exit_2_not_nan(capsys, sim, tmp_path):
    empty = tmp_path / "est.csv"
    empty.write_text("t_s,shaft_torque_nm,road_slope_rad,mode,valid\n", encoding="utf-8")
    code, out, err = run_cli(capsys, "evaluate", "--estimates", str(empty), "--truth",
                             str(sim["truth"]), "--json")
    assert code == 2 and out == ""
    assert f"{empty}: no estimates, only a header" in one_error_line(err, "evaluate")
    empty.write_text("", encoding="utf-8")
    code, _, err = run_cli(capsys, "evaluate", "--estimates", str(empty), "--truth",
                           str(sim["truth"]))
    assert code == 2
    assert "empty file" in one_error_line(err, "evaluate")


def test_evaluate_of_estimates_never_valid_says_n_a_not_nan(capsys, sim, tmp_path):
    est = tmp_path / "est.csv"
    rows = "".join(f"{k * 0.01:.2f},nan,0.0,3,0\n" for k in range(400))
    est.write_text("t_s,shaft_torque_nm,road_slope_rad,mode,valid\n" + rows, encoding="utf-8")
    code, out, _ = run_cli(capsys, "evaluate", "--estimates", str(est), "--truth",
                           str(sim["truth"]))
    assert code == 0
    assert "nan" not in out.lower()
    assert "torque_rms_nm" in out and "n/a" in out
    assert [x.split()[1] for x in out.splitlines() if x.startswith("valid_fraction")] == ["0"]


# --- numbers in the files ------------------------------------------------------------------------

def test_an_infinite_mass_is_exit_2_naming_the_field(capsys, tmp_path):
    vehicle = _vehicle_with(tmp_path, "mass_kg = ", "mass_kg = inf # ")
    code, _, err = run_cli(capsys, "design", "--vehicle", str(vehicle),
                           "--out", str(tmp_path / "g.json"))
    assert code == 2
    assert f"{vehicle}: vehicle.mass_kg: Input should be a finite number" in one_error_line(
        err, "design")


def test_a_nan_in_the_clutch_curve_is_exit_2_naming_the_entry(capsys, tmp_path):
    text = (CONFIG_DIR / "truck_4x2.toml").read_text(encoding="utf-8")
    start = text.index("torque_nm = [", text.index("[clutch_damper]")) + len("torque_nm = [")
    vehicle = tmp_path / "truck.toml"
    vehicle.write_text(text[:start] + "nan, " + text[start:], encoding="utf-8")
    code, _, err = run_cli(capsys, "design", "--vehicle", str(vehicle),
                           "--out", str(tmp_path / "g.json"))
    assert code == 2
    line = one_error_line(err, "design")
    assert "clutch_damper.torque_nm.0: Input should be a finite number" in line


def test_check_fails_an_infinite_backlash(capsys, tmp_path):
    text = (CONFIG_DIR / "truck_4x2.toml").read_text(encoding="utf-8")
    start = text.index("half_rad = ", text.index("[backlash]"))
    vehicle = tmp_path / "truck.toml"
    vehicle.write_text(text[:start] + "half_rad = inf\n#" + text[start:], encoding="utf-8")
    code, out, _ = run_cli(capsys, "check", "--config", str(_service_config(tmp_path,
                                                                               vehicle=vehicle)))
    assert code == 2
    assert "backlash.half_rad: Input should be a finite number" in out
    assert not out.rstrip().endswith("would start with this config")


def _edited_gain_table_is_refused(capsys, sim, tmp_path: Path, table: dict, expected: str):
    """``check`` and ``replay`` with ``table`` as the service's gain table exit 2, check naming
    the file and ``expected``, replay ``expected`` in its one error line."""
    bad = tmp_path / "gains.json"
    bad.write_text(json.dumps(table), encoding="utf-8")  # json writes NaN, as a hand edit would
    cfg = _service_config(tmp_path, gain_table=bad)
    code, out, _ = run_cli(capsys, "check", "--config", str(cfg))
    assert code == 2
    assert f"{bad}: {expected}" in out
    code, _, err = run_cli(capsys, "replay", str(sim["log"]), "--offline", "--config", str(cfg))
    assert code == 2
    assert expected in one_error_line(err, "replay")


def test_a_gain_table_with_a_nan_fails_check_and_replay(capsys, sim, tmp_path):
    table = json.loads((CONFIG_DIR / "gains_truck_4x2.json").read_text(encoding="utf-8"))
    table["gears"][3]["contact"]["gains"]["both"][2][1] = float("nan")
    _edited_gain_table_is_refused(capsys, sim, tmp_path, table,
                                  "gears.3.contact.gains.both: not a finite number")


@pytest.mark.parametrize(("tuning", "expected"), [
    ({}, "tuning.contact.r_diag: missing or malformed"),
    ({"contact": {"r_diag": [float("nan"), 0.0004]}}, "tuning.contact.r_diag.0: nan"),
    ({"contact": {"r_diag": [-0.01, 0.0004]}}, "tuning.contact.r_diag.0: -0.01"),
])
def test_a_gain_table_whose_engine_speed_noise_is_missing_or_not_positive_is_exit_2(
        capsys, sim, tmp_path, tuning, expected):
    """The observer scales its engine side's share by the design's engine-speed noise: a
    hand-edited table without it must not start (a NaN there published NaN as valid)."""
    table = json.loads((CONFIG_DIR / "gains_truck_4x2.json").read_text(encoding="utf-8"))
    table["tuning"] = tuning
    _edited_gain_table_is_refused(capsys, sim, tmp_path, table, expected)


def test_an_infinite_number_in_the_service_config_is_exit_2(capsys, sim, tmp_path):
    cfg = _service_config(tmp_path)
    text = cfg.read_text(encoding="utf-8")
    cfg.write_text(text.replace("est2_period_s = 0.1", "est2_period_s = inf"), encoding="utf-8")
    code, _, err = run_cli(capsys, "replay", str(sim["log"]), "--offline", "--config", str(cfg))
    assert code == 2
    assert "outputs.est2_period_s: Input should be a finite number" in one_error_line(err,
                                                                                        "replay")


def test_an_infinite_number_in_a_scenario_is_exit_2(capsys, tmp_path):
    scenario = tmp_path / "s.toml"
    scenario.write_text(SCENARIO.replace("seed = 3", "seed = 3\nmass_kg = inf"), encoding="utf-8")
    code, _, err = run_cli(capsys, "simulate", "--scenario", str(scenario))
    assert code == 2
    assert f"{scenario}: mass_kg: Input should be a finite number" in one_error_line(
        err, "simulate")


def test_a_dbc_without_our_output_messages_is_exit_2_not_a_restart_loop(capsys, tmp_path):
    text = (CONFIG_DIR.parent / "dbc" / "driveline_rt.dbc").read_text(encoding="latin-1")
    dbc = tmp_path / "theirs.dbc"
    dbc.write_text(text.replace("DRV_EST1", "OEM_EST1"), encoding="latin-1")
    cfg = _service_config(tmp_path, dbc=dbc)
    code, _, err = run_cli(capsys, "run", "--config", str(cfg), "--interface", "virtual",
                           "--channel", "exit-contract", "--duration", "0.1")
    assert code == 2
    assert f"DBC {dbc} has no message 'DRV_EST1'" in one_error_line(err, "run")
    code, out, _ = run_cli(capsys, "check", "--config", str(cfg))
    assert code == 2 and "has no message 'DRV_EST1'" in out


# --- the bus -------------------------------------------------------------------------------------

def _sysfs(tmp_path: Path, **links: int) -> Path:
    root = tmp_path / "class_net"
    for name, flags in links.items():
        (root / name).mkdir(parents=True)
        (root / name / "flags").write_text(f"{flags:#x}\n")
    root.mkdir(exist_ok=True)
    return root


def test_link_state_from_sysfs_names_a_missing_or_down_interface(tmp_path):
    net = _sysfs(tmp_path, can0=0x1, can1=0x80)  # IFF_UP; only IFF_NOARP
    assert socketcan_link_problem("can0", net) == ""
    assert "is not there" in socketcan_link_problem("can2", net)
    assert "is down" in socketcan_link_problem("can1", net)
    assert socketcan_link_problem("can2", tmp_path / "no-sysfs") == ""  # nothing claimed


def _has_af_can() -> bool:
    import socket

    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError:
        return False
    return True


@pytest.mark.skipif(_has_af_can(), reason="this kernel has SocketCAN")
def test_a_kernel_without_socketcan_is_exit_2_with_a_hint(capsys):
    code, _, err = run_cli(capsys, "run", "--channel", "can0", "--duration", "0.1")
    assert code == 2
    line = one_error_line(err, "run")
    assert "[Errno 97]" in line and "scripts/uml-run" in line and "--interface virtual" in line


def test_run_on_the_virtual_bus_says_it_is_in_process_only(capsys):
    code, _, err = run_cli(capsys, "run", "--interface", "virtual", "--channel", "exit-note",
                           "--duration", "0.2")
    assert code == 0
    assert "virtual bus is in-process only" in err and "driveline-rt demo" in err


# --- what replay and check say -------------------------------------------------------------------

def test_replay_says_the_valid_share_evaluate_counts_and_why_ticks_are_invalid(capsys, sim):
    code, out, _ = run_cli(capsys, "replay", str(sim["log"]), "--offline")
    assert code == 0
    assert "from 2 s on, as `evaluate` counts: 100.0 %" in out, out
    assert "invalid ticks by cause: " in out and "observer settling" in out, out


def test_a_log_without_the_engine_says_the_engine_was_never_received(capsys, sim, tmp_path):
    log = tmp_path / "no_engine.log"
    write_candump_log(log, (f._replace(t_s=LOG_EPOCH_S + f.t_s) for f in sim["frames"]
                            if (f.can_id >> 8) & 0x3FFFF != EEC1_PGN))
    code, out, _ = run_cli(capsys, "replay", str(log), "--offline")
    assert code == 0
    assert " 0 valid ticks (0.0 %" in out
    ticks = int(out.split(" ticks (")[0].rsplit(" ", 1)[1])
    assert f"{ticks} engine_speed (EEC1 from 0x00): never received a value" in out, out
    assert f"{ticks} engine_torque (EEC1 from 0x00): never received a value" in out, out


def test_check_log_fails_an_engine_at_half_its_rate(capsys, sim, tmp_path):
    half = tmp_path / "half_eec1.log"
    eec1 = [f for f in sim["frames"] if (f[1] >> 8) & 0x3FFFF == EEC1_PGN]
    dropped = {id(f) for f in eec1[::2]}
    write_candump_log(half, (f._replace(t_s=LOG_EPOCH_S + f.t_s) for f in sim["frames"]
                             if id(f) not in dropped))
    code, out, _ = run_cli(capsys, "check", "--log", str(sim["log"]))
    assert code == 0, out
    code, out, _ = run_cli(capsys, "check", "--log", str(half))
    assert code == 2
    problem = next(x for x in out.splitlines() if "inputs.engine_speed" in x)
    assert "EEC1 from 0x00 arrives" in problem and "50 % of the expected rate" in problem
    assert "settings.engine_speed_period_s" in problem


# --- the console script --------------------------------------------------------------------------

def test_the_console_script_exits_2_with_one_line(tmp_path, repo_root):
    exe = shutil.which("driveline-rt")
    cmd = [exe] if exe else [sys.executable, "-m", "driveline_rt"]
    env = {**os.environ, "PYTHONPATH": str(repo_root)}
    proc = subprocess.run([*cmd, "replay", str(tmp_path / "nope.log"), "--offline"],
                          capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"driveline-rt replay: error: LOG {tmp_path / 'nope.log'}: no such file"]


@pytest.mark.vcan
def test_an_interface_not_there_or_down_is_75_until_it_is_up(capsys, sim, tmp_path):
    """The boot where can0 comes a second late, on real SocketCAN: 75 while the interface is
    missing, 75 while it is down, and the service runs once it is up."""
    name = f"vcx{uuid.uuid4().hex[:8]}"

    def run(*argv: str) -> tuple[int, str]:
        code, _, err = run_cli(capsys, *argv)
        return code, err

    service = ("run", "--interface", "socketcan", "--channel", name, "--duration", "0.3")
    code, err = run(*service)
    assert code == 75
    assert f"CAN interface {name!r} is not there (yet)" in one_error_line(err, "run")
    for argv in (("monitor", "--interface", "socketcan", "--channel", name, "--duration", "0.1"),
                 ("replay", str(sim["log"]), "--channel", name)):
        code, err = run(*argv)
        assert code == 75 and "is not there (yet)" in one_error_line(err, argv[0])
    subprocess.run(["ip", "link", "add", name, "type", "vcan"], check=True)
    try:
        code, err = run(*service)
        assert code == 75
        assert f"CAN interface {name!r} is down (not up yet)" in one_error_line(err, "run")
        subprocess.run(["ip", "link", "set", name, "up"], check=True)
        code, err = run(*service)
        assert code == 0, err
    finally:
        subprocess.run(["ip", "link", "del", name], check=False)
