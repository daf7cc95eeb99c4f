"""Retargeting: round trip through the G1's own skeleton, real human clips, malformed inputs, CLI."""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np
import pytest
from conftest import REPO, shared_path

from gmt_play.motion.formats.native import read_native
from gmt_play.retarget.human import CANONICAL, HumanMotion
from gmt_play.retarget.ik import fk_points
from gmt_play.retarget.quality import motion_qpos
from gmt_play.retarget.retarget import (
    ContactConfig,
    Contacts,
    hold,
    hysteresis,
    retarget,
    retarget_robot,
)

MDM = ("data", "human", "mdm", "toolbox_results.npy")
BVH = ("data", "human", "bvh_cmu", "scaled_131_01.bvh")
# Mean speed of the sole points (under the ankle, under the ball of the foot) while they are within
# 1 cm of the floor. 5 cm/s is 1 mm per 50 fps frame: a planted foot that creeps, not one that
# slides; the two real sources skate ~11 cm/s themselves by the same measure (report.extra), and a
# slow human walk moves its swing foot at ~100 cm/s.
MAX_SKATING_CM_S = 5.0


def load_shipped(name: str):
    path = REPO / "motions" / f"{name}.npz"
    return read_native(path, np.load(path, allow_pickle=False))


def robot_as_human(motion, drop: tuple[str, ...] = ()) -> HumanMotion:
    """The G1's own body points (FK of `motion`) relabelled as a human skeleton."""
    robot = retarget_robot("g1_23dof")
    roles = [r for r in CANONICAL if r not in drop]
    pos = fk_points(robot, motion_qpos(robot, motion), roles)
    return HumanMotion(
        fps=motion.fps, joint_names=list(roles), parents=[-1] * len(roles), positions=pos,
        canonical={r: i for i, r in enumerate(roles)}, name=motion.name, source="test: G1 FK",
    )  # fmt: skip


@pytest.fixture(scope="module")
def walk():
    return load_shipped("walk_forward")


@pytest.fixture(scope="module")
def walk_retargeted(walk):
    return retarget(robot_as_human(walk), dof=23, fps=walk.fps)


def test_round_trip_recovers_joint_angles(walk, walk_retargeted):
    motion, report = walk_retargeted
    assert motion.joint_set == "g1_23dof" and motion.num_frames == walk.num_frames and motion.fps == walk.fps
    err = np.abs(motion.joint_pos - walk.joint_pos)
    assert err.mean() < 0.05, f"mean joint error {err.mean():.4f} rad"
    assert np.abs(motion.root_pos - walk.root_pos).mean() < 0.01
    # The robot's own proportions: every bone scale ~1.
    assert all(abs(s - 1.0) < 0.02 for s in motion.meta["scales"].values()), motion.meta["scales"]
    assert report.position_error_mean_mm < 5.0
    assert report.penetration_mm < 1.0 and report.max_limit_violation <= 1e-6
    assert report.foot_skating_mean_cm_s < MAX_SKATING_CM_S
    assert report.self_collision_frames == 0
    json.dumps(report.to_dict())  # plain JSON
    json.dumps(motion.meta, default=str)


def test_round_trip_29_dof_and_resampling(walk):
    motion, report = retarget(robot_as_human(walk), dof=29, fps=30.0)
    assert motion.joint_set == "g1_29dof" and motion.dof == 29 and motion.fps == 30.0
    assert motion.num_frames == int(np.floor(walk.duration * 30.0 + 1e-9)) + 1
    shared = [motion.joint_names.index(j) for j in walk.joint_names]
    t = np.arange(motion.num_frames) / 30.0 * walk.fps  # the source frames the output frames sample
    f0 = np.floor(t).astype(int)
    f1 = np.minimum(f0 + 1, walk.num_frames - 1)
    a = (t - f0)[:, None]
    expected = walk.joint_pos[f0] * (1 - a) + walk.joint_pos[f1] * a
    err = np.abs(motion.joint_pos[:, shared] - expected)
    assert err.mean() < 0.05, f"mean joint error {err.mean():.4f} rad"
    assert report.max_limit_violation <= 1e-6


def test_missing_optional_roles_are_bridged(walk):
    """No spine, neck or toes: the chain skips to the nearest present ancestor and still solves."""
    human = robot_as_human(walk, drop=("spine", "neck", "left_foot", "right_foot"))
    motion, report = retarget(human, fps=walk.fps)
    assert np.abs(motion.joint_pos - walk.joint_pos).mean() < 0.08
    assert report.penetration_mm < 1.0


def test_hold_keeps_planted_target_still():
    # Moving, then creeping 1 mm a frame while planted (a sliding source foot), then moving again.
    speed = np.where((np.arange(40) >= 10) & (np.arange(40) < 25), 0.001, 0.02)
    track = np.column_stack([np.cumsum(speed) - speed[0], np.zeros(40), np.full(40, 0.05)])
    contact = np.zeros(40, dtype=bool)
    contact[10:25] = True
    held, weight = hold(track, contact, floor_z=0.0, blend_frames=4)
    assert np.allclose(held[10:25], [track[10, 0], 0.0, 0.0])
    assert np.all(weight[10:25] == 1.0) and weight[5] == 0.0 and 0.0 < weight[8] < 1.0
    assert np.allclose(held[:5], track[:5]) and np.allclose(held[30:], track[30:])
    assert np.all(np.abs(np.diff(held[:, 0])) <= 0.03)  # blended in and out, no jumps


def test_hysteresis_and_contact_detection():
    on = np.array([0, 1, 0, 0, 0, 0], dtype=bool)
    stay = np.array([0, 1, 1, 1, 0, 1], dtype=bool)
    assert hysteresis(on, stay).tolist() == [False, True, True, True, False, False]
    # One foot stands still at the floor, the other swings over it.
    t = np.arange(50) / 50.0
    standing = np.zeros((50, 3))
    swinging = np.column_stack([t, np.zeros(50), 0.1 * np.sin(np.pi * t)])
    positions = np.stack([standing, standing, swinging, swinging], axis=1)
    human = HumanMotion(
        fps=50.0, joint_names=["la", "lf", "ra", "rf"], parents=[-1] * 4, positions=positions,
        canonical={"left_ankle": 0, "left_foot": 1, "right_ankle": 2, "right_foot": 3},
    )  # fmt: skip
    contacts = Contacts.detect(human, ContactConfig())
    assert contacts.points["left_ankle"].all() and contacts.support[:, 0].all()
    assert contacts.points["right_foot"][25] == False  # noqa: E712  (mid-swing)


# --- malformed inputs -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def stand_human():
    return robot_as_human(load_shipped("stand"))


def test_missing_required_role_is_named(stand_human):
    canonical = {r: i for r, i in stand_human.canonical.items() if r != "left_knee"}
    with pytest.raises(ValueError, match=r"HumanMotion\.canonical.*left_knee"):
        retarget(dataclasses.replace(stand_human, canonical=canonical))


def test_nan_positions_are_named(stand_human):
    pos = stand_human.positions.copy()
    pos[7, stand_human.canonical["right_wrist"], 1] = np.nan
    with pytest.raises(ValueError, match=r"HumanMotion\.positions.*NaN.*right_wrist.*\[7\]"):
        retarget(dataclasses.replace(stand_human, positions=pos))


def test_too_few_frames_is_named(stand_human):
    with pytest.raises(ValueError, match=r"HumanMotion\.positions: 3 frame"):
        retarget(dataclasses.replace(stand_human, positions=stand_human.positions[:3]))


@pytest.mark.parametrize(
    ("change", "pattern"),
    [
        (lambda h: {"fps": 0.0}, r"HumanMotion\.fps"),
        (lambda h: {"positions": h.positions[:, :, :2]}, r"HumanMotion\.positions: expected shape"),
        (lambda h: {"joint_names": h.joint_names[:-1]}, r"HumanMotion\.joint_names"),
        (lambda h: {"canonical": {**h.canonical, "head": 99}}, r"HumanMotion\.canonical\['head'\]"),
        (lambda h: {"orientations": np.ones((2, 2, 4))}, r"HumanMotion\.orientations"),
        (
            lambda h: {"canonical": {**h.canonical, "left_knee": h.canonical["left_hip"]}},
            r"HumanMotion\.canonical: bone left_hip->left_knee has zero length",
        ),
    ],
)
def test_malformed_fields_are_named(stand_human, change, pattern):
    with pytest.raises(ValueError, match=pattern):
        retarget(dataclasses.replace(stand_human, **change(stand_human)))


def test_bad_arguments(stand_human):
    with pytest.raises(ValueError, match="dof"):
        retarget(stand_human, dof=25)
    with pytest.raises(ValueError, match="fps"):
        retarget(stand_human, fps=-1.0)


# --- real human clips (need the readers and ../shared) ----------------------------------------


def _load_human():
    try:
        from gmt_play.retarget.formats import load_human
    except ImportError as err:
        pytest.skip(f"the human-motion readers are not available ({err})")
    return load_human


@pytest.mark.parametrize("parts", [MDM, BVH], ids=["mdm", "bvh"])
def test_real_clip_quality(parts):
    load_human = _load_human()
    human = load_human(shared_path(*parts))
    motion, report = retarget(human, dof=23, fps=50.0)
    assert motion.num_frames == int(np.floor((human.num_frames - 1) / human.fps * 50.0 + 1e-9)) + 1
    assert np.isfinite(motion.joint_pos).all() and np.isfinite(motion.root_pos).all()
    assert report.penetration_mm < 10.0
    assert report.foot_skating_mean_cm_s < MAX_SKATING_CM_S, report.to_dict()
    lo, hi = retarget_robot("g1_23dof").joint_ranges.T
    assert np.all(motion.joint_pos >= lo - 1e-6) and np.all(motion.joint_pos <= hi + 1e-6)
    assert report.max_limit_violation <= 1e-6
    assert motion.source == human.source and motion.description == human.description
    assert "scales" in motion.meta and "config" in motion.meta


def test_cli_and_upload_loader(tmp_path):
    _load_human()
    from gmt_play.motion.io import load_motion
    from gmt_play.retarget import cli
    from gmt_play.retarget.load import load_human_motion

    src = shared_path(*MDM)
    parser = argparse.ArgumentParser()
    cli.register(parser.add_subparsers(dest="command"))
    out, report = tmp_path / "toolbox.npz", tmp_path / "report.json"
    args = parser.parse_args(["retarget", str(src), "--out", str(out), "--sample", "0", "--report", str(report)])
    assert args.func(args) == 0
    motion = load_motion(out)
    assert motion.joint_set == "g1_23dof" and motion.fps == 50.0
    assert "toolbox" in motion.description
    assert json.loads(report.read_text())["penetration_mm"] < 10.0
    args = parser.parse_args(["retarget", str(src), "--out", str(out), "--repetition", "9"])
    with pytest.raises(ValueError):
        args.func(args)
    uploaded = load_human_motion(src)
    assert uploaded.num_frames == motion.num_frames and "quality" in uploaded.meta
