"""Shared fixtures: where the repository and the team's shared data live."""

from __future__ import annotations

from pathlib import Path

import pytest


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
