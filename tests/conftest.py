"""Shared fixtures: where the reference data lives, and skipping cleanly when it is absent."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


def shared_path(*parts: str) -> Path:
    """A path under ../shared, skipping the test (with the reason) when it is not there."""
    path = SHARED.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"reference data {path} is absent (../shared is not checked out beside the repo)")
    return path


@pytest.fixture(scope="session")
def robot23():
    from gmt_play.robot import load_robot

    return load_robot("g1_23dof")


@pytest.fixture(scope="session")
def robot29():
    from gmt_play.robot import load_robot

    return load_robot("g1_29dof")
