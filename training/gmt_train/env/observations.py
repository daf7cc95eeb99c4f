"""Batched observation terms for N environments. They mirror gmt_play.obs.terms term for term (same
quaternion helpers, same scales), so a policy trained here sees at run time exactly what it saw in
training; tests compare the two."""

from __future__ import annotations

import numpy as np

from gmt_play import quat
from gmt_play.motion.library import MotionState
from gmt_play.obs.builtin import GMT_ANKLES

PROPRIO_DIM = 74
TARGET_DIM = 59


def proprio(gyro, imu_quat, q, default, qd, last_action) -> np.ndarray:
    """(N, 74): gyro*0.25, roll/pitch, q - default, qdot*0.05 with ankles zeroed, last action."""
    roll, pitch, _ = quat.to_euler_xyz(imu_quat)
    qd = qd * 0.05
    qd[:, GMT_ANKLES] = 0.0
    return np.concatenate([gyro * 0.25, roll[:, None], pitch[:, None], q - default, qd, last_action], axis=1)


def motion_targets(s: MotionState) -> np.ndarray:
    """(N, H, 59) per-frame g: joints, lin vel (heading), ang vel (root), roll/pitch, key bodies, height."""
    q = s.root_quat_wxyz.astype(np.float64)
    roll, pitch, _ = quat.to_euler_xyz(q)
    lin = quat.rotate_inv(quat.yaw_quat(q), s.root_lin_vel)
    ang = quat.rotate_inv(q, s.root_ang_vel)
    keys = s.key_body_pos_local()
    shape = s.root_pos.shape[:-1]
    return np.concatenate(
        [s.joint_pos, lin, ang, roll[..., None], pitch[..., None], keys.reshape(shape + (-1,)), s.root_pos[..., 2:3]],
        axis=-1,
    )


def local_key_bodies(key_pos: np.ndarray, root_pos: np.ndarray, root_quat: np.ndarray) -> np.ndarray:
    heading = quat.yaw_quat(root_quat)[:, None, :]
    rel = key_pos - root_pos[:, None, :]
    return quat.rotate_inv(np.broadcast_to(heading, rel.shape[:-1] + (4,)), rel)
