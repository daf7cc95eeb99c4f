"""The shipped clips in motions/: loadable, 23-DoF, plausible on the built-in G1, feet on the ground.

The checks here are computed independently of gmt_play.motion.synth (which made the clips), from
the files and the robot model alone; only the regeneration test uses the generator.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import mujoco
import numpy as np
import pytest

from gmt_play.motion.dataset import load_dataset
from gmt_play.motion.formats.native import read_native
from gmt_play.motion.io import load_motion
from gmt_play.motion.kinematics import lowest_point
from gmt_play.motion.motion import Motion
from gmt_play.robot import ModelOptions, load_robot
from gmt_play.robot.robot import Robot

ROOT = Path(__file__).resolve().parents[1]
MOTIONS = ROOT / "motions"
EXPECTED = {"stand", "squat", "wave", "arm_circles", "step_in_place", "walk_forward", "turn_in_place"}
FILES = sorted(MOTIONS.glob("*.npz"))
STEPPING = ("walk_forward", "step_in_place")
FEET = ("left_ankle_roll_link", "right_ankle_roll_link")


@pytest.fixture(scope="module")
def robot() -> Robot:
    return load_robot("g1_23dof", options=ModelOptions(variant="g1_23dof", actuators="none"))


def _load(path: Path) -> Motion:
    with np.load(path, allow_pickle=False) as npz:
        return read_native(path, npz)


@pytest.fixture(scope="module")
def clips() -> dict[str, Motion]:
    return {p.stem: _load(p) for p in FILES}


def _feet(robot: Robot, motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """Per frame and foot: lowest sole point z (T, 2) and ankle-roll origin x/y (T, 2, 2)."""
    m = robot.model
    data = mujoco.MjData(m)
    ids = [m.body(b).id for b in FEET]
    geoms = [np.nonzero((m.geom_group == 3) & (m.geom_bodyid == b))[0] for b in ids]
    sole = np.empty((motion.num_frames, 2))
    xy = np.empty((motion.num_frames, 2, 2))
    for t in range(motion.num_frames):
        robot.set_qpos(data, motion.root_pos[t], motion.root_quat_wxyz[t], motion.joint_pos[t])
        mujoco.mj_kinematics(m, data)
        for i, g in enumerate(geoms):  # sole capsules: centre z - |half-length axis z| - radius
            half_z = np.abs(data.geom_xmat[g].reshape(-1, 3, 3)[:, 2, 2] * m.geom_size[g, 1])
            sole[t, i] = np.min(data.geom_xpos[g, 2] - half_z - m.geom_size[g, 0])
        xy[t] = data.xpos[ids, :2]
    return sole, xy


def test_the_seven_clips_are_shipped_and_small():
    assert {p.stem for p in FILES} == EXPECTED
    assert sum(p.stat().st_size for p in FILES) < 2 * 1024 * 1024


def test_manifest_is_a_dataset_of_every_clip():
    entries = load_dataset(MOTIONS / "manifest.toml")
    assert {e.name for e in entries} == EXPECTED
    assert all(e.category == "shipped" and e.path.parent == MOTIONS for e in entries)
    # One description line (a comment) right above each clip entry.
    lines = (MOTIONS / "manifest.toml").read_text().splitlines()
    above = [lines[i - 1] for i, line in enumerate(lines) if line == "[[clips]]"]
    assert len(above) == len(EXPECTED) and all(line.startswith("# ") and len(line) > 10 for line in above)


@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_clip_is_well_formed(path: Path, clips: dict[str, Motion], robot: Robot):
    motion = clips[path.stem]
    assert motion.joint_set == "g1_23dof" and motion.dof == 23
    assert motion.fps == 50.0
    assert 4.0 <= motion.duration <= 10.0
    for arr in (motion.root_pos, motion.root_quat_wxyz, motion.joint_pos):
        assert np.all(np.isfinite(arr))
    np.testing.assert_allclose(np.linalg.norm(motion.root_quat_wxyz, axis=1), 1.0, atol=1e-9)
    lo, hi = robot.joint_ranges.T
    assert np.all(motion.joint_pos >= lo - 1e-6) and np.all(motion.joint_pos <= hi + 1e-6)
    assert motion.description
    # The project's general loader (with its validation) takes it too.
    assert load_motion(path).num_frames == motion.num_frames


@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_feet_on_the_ground(path: Path, clips: dict[str, Motion], robot: Robot):
    low = lowest_point(robot, clips[path.stem])
    assert low.min() >= -0.005, f"penetrates the floor by {-1e3 * low.min():.1f} mm"
    assert low.max() <= 0.02, f"floats {1e3 * low.max():.1f} mm above the floor"


@pytest.mark.parametrize("name", STEPPING)
def test_stance_feet_do_not_skate(name: str, clips: dict[str, Motion], robot: Robot):
    motion = clips[name]
    sole, xy = _feet(robot, motion)
    speed = np.linalg.norm(np.diff(xy, axis=0), axis=-1) * motion.fps  # (T-1, 2)
    down = (sole[1:] < 0.01) & (sole[:-1] < 0.01)
    for i, foot in enumerate(FEET):
        assert down[:, i].any(), f"{foot} never on the ground"
        assert speed[down[:, i], i].mean() < 0.02, f"{foot} skates {100 * speed[down[:, i], i].mean():.2f} cm/s"
    # Both feet really step (lift well clear) and every frame keeps one down.
    assert np.all(sole.max(axis=0) > 0.05)
    assert np.all(sole.min(axis=1) < 0.005)


def test_walk_forward_walks(clips: dict[str, Motion]):
    motion = clips["walk_forward"]
    travel = motion.root_pos[-1, 0] - motion.root_pos[0, 0]
    assert 1.2 < travel < 2.2
    speed = np.linalg.norm(np.diff(motion.root_pos[:, :2], axis=0), axis=1) * motion.fps
    assert 0.2 < np.percentile(speed, 75) < 0.45  # ~0.3 m/s once under way


def test_step_in_place_returns_to_its_spots(clips: dict[str, Motion], robot: Robot):
    _, xy = _feet(robot, clips["step_in_place"])
    np.testing.assert_allclose(xy[-1], xy[0], atol=0.005)


def _make_motions():
    spec = importlib.util.spec_from_file_location("make_motions", ROOT / "tools" / "make_motions.py")
    make_motions = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make_motions)
    return make_motions


@pytest.mark.parametrize("name", ["stand", "step_in_place"])
def test_files_match_the_generator(name: str, clips: dict[str, Motion], robot: Robot):
    """The shipped files are what tools/make_motions.py makes now (catches stale files)."""
    from gmt_play.motion.synth import synthesize

    motion, _ = synthesize(_make_motions().CLIPS[name](robot), robot)
    shipped = clips[name]
    assert motion.num_frames == shipped.num_frames
    np.testing.assert_allclose(motion.joint_pos, shipped.joint_pos, atol=1e-6)
    np.testing.assert_allclose(motion.root_pos, shipped.root_pos, atol=1e-6)


@pytest.mark.slow
def test_hand_targets_are_reached(robot: Robot):
    """A clip with hand tasks (wave) passes the generator's checks, and the waving hand follows
    its keyframed path to a few mm once its task has faded in."""
    from gmt_play.motion.synth import assess, problems, synthesize

    motion, targets = synthesize(_make_motions().CLIPS["wave"](robot), robot)
    assert problems(assess(robot, motion, targets)) == []
    data = mujoco.MjData(robot.model)
    for site, path in targets.hands.items():
        held = targets.hand_costs[site] > 0.5 * targets.hand_costs[site].max()
        assert held.sum() > motion.fps  # the hand task is on for more than a second
        site_id = robot.model.site(site).id
        err = []
        for t in np.flatnonzero(held):
            robot.set_qpos(data, motion.root_pos[t], motion.root_quat_wxyz[t], motion.joint_pos[t])
            mujoco.mj_kinematics(robot.model, data)
            err.append(np.linalg.norm(data.site_xpos[site_id] - path[t]))
        assert np.mean(err) < 0.004 and np.max(err) < 0.008, f"{site}: {1e3 * np.mean(err):.1f} mm mean"
