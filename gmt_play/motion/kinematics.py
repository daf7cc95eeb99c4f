"""Forward kinematics of whole clips on a loaded robot."""

from __future__ import annotations

import mujoco
import numpy as np

from gmt_play.motion.motion import Motion, to_dof
from gmt_play.robot.robot import Robot


def body_positions(robot: Robot, motion: Motion, bodies: list[str] | None = None) -> np.ndarray:
    """(T, B, 3) world positions of the given bodies (default: key bodies) for every frame."""
    motion = to_dof(motion, robot.nj)
    data = mujoco.MjData(robot.model)
    ids = None if bodies is None else np.array([robot.body_id(b) for b in bodies])
    out = np.empty((motion.num_frames, len(robot.key_body_ids) if ids is None else len(ids), 3))
    for t in range(motion.num_frames):  # mj_kinematics is per state; ~5 µs a frame
        robot.set_qpos(data, motion.root_pos[t], motion.root_quat_wxyz[t], motion.joint_pos[t])
        mujoco.mj_kinematics(robot.model, data)
        out[t] = robot.key_body_positions(data) if ids is None else data.xpos[ids]
    return out


def lowest_point(robot: Robot, motion: Motion, geom_group: int = 3) -> np.ndarray:
    """(T,) lowest z of any collision geom's bounding sphere bottom — a cheap penetration check."""
    motion = to_dof(motion, robot.nj)
    data = mujoco.MjData(robot.model)
    m = robot.model
    geoms = np.nonzero((m.geom_group == geom_group) & (m.geom_bodyid > 0))[0]
    out = np.empty(motion.num_frames)
    for t in range(motion.num_frames):
        robot.set_qpos(data, motion.root_pos[t], motion.root_quat_wxyz[t], motion.joint_pos[t])
        mujoco.mj_kinematics(m, data)
        out[t] = lowest_geom_z(m, data, geoms)
    return out


def lowest_geom_z(m: mujoco.MjModel, data: mujoco.MjData, geoms: np.ndarray) -> float:
    """Lowest z of the given geoms (capsule ends and sphere bottoms exact, other shapes by their size)."""
    lo = np.inf
    for g in geoms:
        kind = m.geom_type[g]
        pos = data.geom_xpos[g]
        r = m.geom_size[g, 0]
        if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            axis = data.geom_xmat[g].reshape(3, 3)[:, 2] * m.geom_size[g, 1]
            z = min(pos[2] + axis[2], pos[2] - axis[2]) - r
        else:
            z = pos[2] - r
        lo = min(lo, z)
    return float(lo)
