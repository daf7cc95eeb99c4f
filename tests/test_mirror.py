"""Left-right mirroring: an involution whose key bodies are the mirror images of the original's."""

from __future__ import annotations

import numpy as np
import pytest

from gmt_play.motion.io import load_motion
from gmt_play.motion.kinematics import body_positions
from gmt_play.motion.mirror import joint_map, mirror, mirror_body_names
from gmt_play.robot.g1_data import KEY_BODY_NAMES


@pytest.mark.parametrize("clip", ["wave", "walk_forward", "arm_circles"])
def test_mirroring_twice_is_the_identity(clip):
    m = load_motion(f"motions/{clip}.npz")
    back = mirror(mirror(m))
    assert back.name == m.name
    np.testing.assert_array_equal(back.joint_pos, m.joint_pos)
    np.testing.assert_array_equal(back.root_pos, m.root_pos)
    np.testing.assert_array_equal(back.root_quat_wxyz, m.root_quat_wxyz)


@pytest.mark.parametrize("clip", ["wave", "walk_forward", "arm_circles"])
def test_mirrored_key_bodies_are_the_mirror_images_of_the_originals(robot23, clip):
    m = load_motion(f"motions/{clip}.npz")
    mm = mirror(m)
    swap = mirror_body_names(KEY_BODY_NAMES)
    assert [KEY_BODY_NAMES[i] for i in swap][:2] == ["right_hand", "left_hand"]
    p, pm = body_positions(robot23, m), body_positions(robot23, mm)
    reflected = p[:, swap].copy()
    reflected[..., 1] *= -1
    assert np.abs(pm - reflected).max() < 1e-3  # 1 mm
    assert mm.name == f"{m.name}~mirror"


def test_joint_map_swaps_sides_and_flips_roll_and_yaw(robot23):
    index, sign = joint_map("g1_23dof")
    names = robot23.joint_names
    li, ri = names.index("left_hip_roll_joint"), names.index("right_hip_roll_joint")
    assert index[li] == ri and sign[li] == -1
    assert sign[names.index("left_knee_joint")] == 1 and sign[names.index("waist_yaw_joint")] == -1
    assert index[names.index("waist_pitch_joint")] == names.index("waist_pitch_joint")
    # limits map onto limits: the twin's range, negated for roll/yaw
    lo, hi = robot23.joint_ranges[:, 0], robot23.joint_ranges[:, 1]
    mapped = np.sort(np.stack([lo[index] * sign, hi[index] * sign], 1), axis=1)
    np.testing.assert_allclose(mapped, robot23.joint_ranges, atol=1e-3)
