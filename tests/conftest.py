"""Shared fixtures: where the repository and the team's shared data live, and the vcan0 that
every test marked ``vcan`` needs."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

#: The SocketCAN interface of the ``vcan`` tests (scripts/run-vcan-tests brings it up).
VCAN_CHANNEL = os.environ.get("DRIVELINE_VCAN", "vcan0")
_vcan_checked: list[bool] = []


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
