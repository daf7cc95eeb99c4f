"""Every command with `--json` prints pure JSON on stdout (progress and tables go to stderr)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _json_of(cmd: list[str], timeout: float = 600) -> object:
    env = {**os.environ, "PYTHONPATH": str(REPO / "training")}
    out = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=timeout, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    try:
        return json.loads(out.stdout)
    except json.JSONDecodeError as err:  # show what polluted stdout
        raise AssertionError(f"{cmd[:3]} --json printed non-JSON on stdout: {out.stdout[:500]!r}") from err


def _cli(name: str) -> str:
    path = BIN / name
    return str(path) if path.exists() else shutil.which(name) or name


def test_gmt_play_robot_and_motion_commands_print_json():
    info = _json_of([_cli("gmt-play"), "robot", "info", "--json"])
    assert len(info["joints"]) == 23
    motion = _json_of([_cli("gmt-play"), "motion", "info", "motions/stand.npz", "--json"])
    assert motion["name"] == "stand"
    filt = _json_of([_cli("gmt-play"), "motion", "filter", "motions/stand.npz", "--json"])
    assert len(filt["clips"]) == 1


def test_gmt_play_play_prints_json():
    out = _json_of([_cli("gmt-play"), "play", "--policy", "policies/gmt_g1_default.onnx", "--motion",
                    "motions/stand.npz", "--duration", "0.2", "--json"])  # fmt: skip
    assert out["steps"] > 0 and out["motion"] == "stand"


@pytest.mark.slow
def test_gmt_train_bench_prints_json():
    rows = _json_of([_cli("gmt-train"), "bench", "--envs", "8", "--workers", "1", "--steps", "2", "--json"])
    assert rows[0]["num_envs"] == 8 and rows[0]["samples_per_s"] > 0


@pytest.mark.slow
def test_learner_benchmark_prints_json_for_teacher_and_student():
    rows = _json_of([sys.executable, "benchmarks/bench_learner.py", "--envs", "8", "--iterations", "2", "--json"])
    assert [r["stage"] for r in rows] == ["teacher", "student"]
    for r in rows:
        assert r["training_samples_per_s"] > 0 and r["env_only_samples_per_s"] > 0
        assert 0 < r["update_share_of_wall"] < 1


@pytest.mark.slow
@pytest.mark.parametrize(
    "cmd",
    [
        ["benchmarks/bench_motion.py", "--envs", "64", "--repeats", "2"],
        ["benchmarks/bench_retarget.py", "--repeats", "1"],
        ["benchmarks/bench_sim.py", "--steps", "50", "--repeats", "3"],
        ["benchmarks/bench_playground.py", "--seconds", "2"],
        ["benchmarks/bench_upload.py", "--seconds", "3"],
        ["benchmarks/bench_hostile.py", "--no-faults"],
    ],
    ids=lambda c: Path(c[0]).stem,
)
def test_benchmarks_print_json(cmd):
    assert _json_of([sys.executable, *cmd, "--json"], timeout=1800) is not None


@pytest.mark.slow
def test_training_profile_prints_json():
    if shutil.which("py-spy") is None and not (BIN / "py-spy").exists():
        pytest.skip("py-spy is not installed (pip install py-spy)")
    env_path = f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}"
    os.environ["PATH"] = env_path
    rows = _json_of([sys.executable, "benchmarks/profile_training.py", "--iterations", "2", "--envs", "16", "--json"])
    assert {r["stage"] for r in rows} == {"teacher", "student"}
    for r in rows:
        assert abs(sum(c["share"] for c in r["categories"].values()) - 1) < 1e-6
