"""Shared fixtures: where the reference data lives, skipping cleanly when it is absent, and how OpenMP waits."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# OpenMP threads (torch's) spin while they wait for each other. On a loaded 2-core machine a spinning
# thread keeps the one it waits for off the CPU, and a few PPO updates of a 16-unit network take 40 s
# instead of 1.5 s. Waiting threads sleep instead: the same threads and results, set before any test
# module imports torch and inherited by the processes the tests start.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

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
