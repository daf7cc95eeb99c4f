"""Forward kinematics on a loaded robot: body points, collision geoms' lowest points, whole clips."""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np

from gmt_play.motion.motion import Motion, to_dof
from gmt_play.robot.robot import Robot

# The ankle-roll origin sits this far above the sole bottom when the foot is flat (sole capsules).
SOLE_DEPTH = 0.035


def collision_geoms(model: mujoco.MjModel, bodies: Sequence[int] | None = None, group: int = 3) -> np.ndarray:
    """The robot's collision geoms (geom group `group`, not the world's floor), of `bodies` only when given."""
    mask = (model.geom_group == group) & (model.geom_bodyid > 0)
    if bodies is not None:
        mask &= np.isin(model.geom_bodyid, bodies)
    return np.flatnonzero(mask)


def geom_bottoms(model: mujoco.MjModel, data: mujoco.MjData, geoms: np.ndarray) -> np.ndarray:
    """Lowest z of each geom (capsule ends and sphere bottoms exact, other shapes by their size)."""
    pos = data.geom_xpos[geoms]
    radius = model.geom_size[geoms, 0]
    axis_z = data.geom_xmat[geoms].reshape(-1, 3, 3)[:, 2, 2] * model.geom_size[geoms, 1]
    capsule = model.geom_type[geoms] == int(mujoco.mjtGeom.mjGEOM_CAPSULE)  # int: an enum compare costs ~0.1 ms
    return pos[:, 2] - np.where(capsule, np.abs(axis_z), 0.0) - radius


def lowest_geom_z(m: mujoco.MjModel, data: mujoco.MjData, geoms: np.ndarray) -> float:
    """Lowest z of the given geoms (`geom_bottoms`); +inf for none."""
    return float(geom_bottoms(m, data, geoms).min(initial=np.inf))


def world_points(data: mujoco.MjData, bodies: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(K, 3) world positions of body-frame points after mj_kinematics."""
    rot = data.xmat[bodies].reshape(-1, 3, 3)
    return data.xpos[bodies] + np.einsum("kij,kj->ki", rot, offsets)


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
    """(T,) lowest z of any collision geom's bottom — a cheap penetration check."""
    motion = to_dof(motion, robot.nj)
    data = mujoco.MjData(robot.model)
    m = robot.model
    geoms = collision_geoms(m, group=geom_group)
    out = np.empty(motion.num_frames)
    for t in range(motion.num_frames):
        robot.set_qpos(data, motion.root_pos[t], motion.root_quat_wxyz[t], motion.joint_pos[t])
        mujoco.mj_kinematics(m, data)
        out[t] = lowest_geom_z(m, data, geoms)
    return out
