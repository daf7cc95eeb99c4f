"""The training environment's observations: the runtime's observation terms (gmt_play.obs.terms) for
N environments at once. Each block is the batched form of the runtime term of the same name, with the
scales and parameters of the runtime's built-in specs (gmt_play.obs.builtin) and the same quaternion
helpers, so a policy trained here sees at run time what it saw in training. `runtime_spec` names the
spec each observation group reproduces; tests/test_train_env.py compares them block by block.
"""

from __future__ import annotations

import numpy as np

from gmt_play import quat
from gmt_play.motion.library import MotionState
from gmt_play.obs.builtin import gmt_play_spec, gmt_play_teacher_spec, gmt_proprio
from gmt_play.obs.spec import ObsSpec

PROPRIO_DIM = 74
TARGET_DIM = 59

# GMT's proprioception as the runtime defines it: base_ang_vel, base_roll_pitch, joint_pos_rel,
# joint_vel (ankles zeroed), last_action; its scales come from that definition.
_PROPRIO = {ts.term: ts for ts in gmt_proprio()}
GYRO_SCALE = _PROPRIO["base_ang_vel"].scale
JOINT_VEL_SCALE = _PROPRIO["joint_vel"].scale
ZEROED_JOINT_VEL = list(_PROPRIO["joint_vel"].params["zero"])
FEET_CONTACT_HEIGHT = 0.06  # m, `feet_contact`'s default


def runtime_spec(group: str, next_frame: bool, window_offsets: list[int], history: int) -> ObsSpec:
    """The runtime spec whose layout the `student` or `teacher` group reproduces (what an exported
    policy of that group declares in its metadata)."""
    if group == "student":
        return gmt_play_spec(next_frame=next_frame, window_offsets=window_offsets, history=history)
    if group == "teacher":
        return gmt_play_teacher_spec(next_frame=next_frame, window_offsets=window_offsets)
    raise ValueError(f"observation group {group!r}: expected 'student' or 'teacher'")


def proprio(gyro, imu_quat, q, default, qd, last_action) -> np.ndarray:
    """(N, 74), `gmt_proprio()`: gyro·0.25, IMU roll/pitch, q − default, q̇·0.05 with the ankles
    zeroed, last action."""
    qd = qd * JOINT_VEL_SCALE
    qd[:, ZEROED_JOINT_VEL] = 0.0
    return np.concatenate([gyro * GYRO_SCALE, quat.roll_pitch(imu_quat), q - default, qd, last_action], axis=1)


def privileged(root_quat, root_lin_vel, root_height, key_body_local, foot_z, dynamics, strength) -> np.ndarray:
    """(N, 85), the teacher's privileged terms: root_lin_vel_heading, root_height, key_body_pos_local,
    feet_contact, dynamics_params, motor_strength (the last two from the env's model variant).

    `foot_z` is the ankle-roll bodies' origin height; the runtime's feet_contact reads the ankle
    key-body sites, 1.6 cm higher on a flat foot, so the two differ while a foot's origin is 4.4 to
    6 cm up. Kept as trained: teachers' checkpoints learned this definition."""
    return np.concatenate(
        [quat.rotate_inv(quat.yaw_quat(root_quat), root_lin_vel), root_height, key_body_local,
         (foot_z < FEET_CONTACT_HEIGHT).astype(np.float64), dynamics, strength], axis=1,
    )  # fmt: skip


def motion_targets(s: MotionState) -> np.ndarray:
    """(N, H, 59), `motion_target_terms()` per frame: ref_joint_pos, ref_root_lin_vel_heading,
    ref_root_ang_vel_local, ref_root_roll_pitch, ref_key_body_pos_local, ref_root_height."""
    q = s.root_quat_wxyz.astype(np.float64)
    lin = quat.rotate_inv(quat.yaw_quat(q), s.root_lin_vel)
    ang = quat.rotate_inv(q, s.root_ang_vel)
    keys = s.key_body_pos_local()
    shape = s.root_pos.shape[:-1]
    return np.concatenate(
        [s.joint_pos, lin, ang, quat.roll_pitch(q), keys.reshape(shape + (-1,)), s.root_pos[..., 2:3]], axis=-1
    )


def local_key_bodies(key_pos: np.ndarray, root_pos: np.ndarray, root_quat: np.ndarray) -> np.ndarray:
    """(N, K, 3) key bodies relative to the root, in its heading frame (`key_body_pos_local`)."""
    heading = quat.yaw_quat(root_quat)[:, None, :]
    rel = key_pos - root_pos[:, None, :]
    return quat.rotate_inv(np.broadcast_to(heading, rel.shape[:-1] + (4,)), rel)
