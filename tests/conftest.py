"""Shared fixtures: where the repository and the team's shared data live, the vcan0 that
every test marked ``vcan`` needs, and how slow this machine is right now (``slowdown``), by
which the tests stretch the deadlines they wait on."""

from __future__ import annotations

import os
import statistics
import time
from pathlib import Path

import pytest
from judging import UNJUDGED_RERUNS, Unjudged

#: The SocketCAN interface of the ``vcan`` tests (scripts/run-vcan-tests brings it up).
VCAN_CHANNEL = os.environ.get("DRIVELINE_VCAN", "vcan0")
_vcan_checked: list[bool] = []
#: filterpy's KalmanFilter(6, 2, 2) predict + update on the machine the deadlines were set on
#: (benchmarks/performance.md: 18.85 us); the slow machine of issue 15 took 67-109 us.
REFERENCE_KF_STEP_US = 18.85
_measured: dict[str, float] = {}


@pytest.fixture(autouse=True)
def _vcan_is_there(request: pytest.FixtureRequest) -> None:
    """A missing vcan0 fails a ``vcan`` test: a failure of the set-up, never a skip."""
    if request.node.get_closest_marker("vcan") is None or _vcan_checked:
        return
    import can

    try:
        bus = can.Bus(interface="socketcan", channel=VCAN_CHANNEL)
    except Exception as exc:  # whatever python-can raises: say it, then fail
        pytest.fail(f"{VCAN_CHANNEL} cannot be opened ({exc}); run these through "
                    "scripts/run-vcan-tests")
    bus.shutdown()
    _vcan_checked.append(True)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    # A starved live run that could not be judged is run again (judging.py); nothing else is.
    for item in items:
        if item.get_closest_marker("vcan") is not None:
            item.add_marker(pytest.mark.flaky(reruns=UNJUDGED_RERUNS, only_rerun=[Unjudged]))


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def shared_dir(repo_root: Path) -> Path:
    """``../shared`` next to the repository; the real-truck data must be there (no skipping)."""
    shared = repo_root.parent / "shared"
    if not (shared / "data" / "real-truck" / "normal-drive.log").is_file():
        pytest.fail(f"{shared}/data/real-truck/normal-drive.log is missing: tests need it")
    return shared


def measure_slowdown() -> float:
    """This machine's speed now against the reference, >= 1: the median of a few short passes
    of filterpy's predict + update (numpy's small-array calls, like most of our CPU time), so
    other work on the cores counts as slowness too."""
    if "slowdown" not in _measured:
        import numpy as np
        from filterpy.kalman import KalmanFilter

        kf = KalmanFilter(dim_x=6, dim_z=2, dim_u=2)
        kf.F = np.eye(6) * 0.99
        kf.B = np.ones((6, 2)) * 1e-3
        kf.H = np.eye(2, 6)
        kf.Q = np.eye(6) * 1e-4
        kf.R = np.eye(2) * 1e-2
        z, u = np.ones((2, 1)), np.ones((2, 1))
        steps_us = []
        for _ in range(7):
            t0 = time.perf_counter()
            for _ in range(200):
                kf.predict(u)
                kf.update(z)
            steps_us.append((time.perf_counter() - t0) / 200 * 1e6)
        _measured["kf_step_us"] = statistics.median(steps_us)
        _measured["slowdown"] = max(1.0, _measured["kf_step_us"] / REFERENCE_KF_STEP_US)
    return _measured["slowdown"]


#: Deadlines stretch by at most this much: beyond it a wait that never ends would hold a CI run
#: for hours, and a machine that slow cannot keep a 10 ms loop anyway.
MAX_SLOWDOWN = 10.0


@pytest.fixture(scope="session")
def slowdown() -> float:
    """How many times slower than the reference machine this one runs now (1 to 10)."""
    return min(MAX_SLOWDOWN, measure_slowdown())


@pytest.fixture(scope="session")
def startup_timeout_s(slowdown: float) -> float:
    """How long a `driveline-rt` process may take to start inside the user-mode kernel on a busy
    machine: minutes (seen: 3.5 min for `driveline-rt run` to import while it still loaded
    python-can's MF4 reader, now 1 s), more than the CPU speed measured there suggests; a
    start-up that never ends still fails within a CI run's time."""
    return 180.0 * slowdown


def pytest_terminal_summary(terminalreporter) -> None:
    if "slowdown" in _measured:
        terminalreporter.write_line(
            f"machine speed: filterpy predict+update {_measured['kf_step_us']:.1f} us "
            f"(reference {REFERENCE_KF_STEP_US} us): deadlines x{_measured['slowdown']:.1f}")

