"""Observation terms: small pure functions of the context. Every term is listed in TERMS.

Robot terms return (D,). Reference terms take the offsets of their group (policy steps into the
future; (0,) outside a group) and return (H, D), one row per offset.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gmt_play import quat
from gmt_play.obs.context import ObsContext


@dataclass(frozen=True)
class Term:
    fn: Callable
    kind: str  # "robot" or "reference"
    doc: str
    dim: Callable[[int, int], int]  # (num_joints, num_actions) -> size; key-body count fixed at 9


TERMS: dict[str, Term] = {}


def term(kind: str, dim, doc: str):
    def wrap(fn):
        TERMS[fn.__name__] = Term(fn, kind, doc, dim if callable(dim) else (lambda j, a, d=dim: d))
        return fn

    return wrap


def _j(j: int, a: int) -> int:
    return j


def _a(j: int, a: int) -> int:
    return a


# --- robot (proprioception and privileged state) ---------------------------------------------


@term("robot", 3, "IMU angular velocity (gyro), pelvis frame, rad/s")
def base_ang_vel(ctx: ObsContext, **_) -> np.ndarray:
    return ctx.imu_gyro


@term("robot", 3, "IMU linear velocity (velocimeter), pelvis frame, m/s")
def base_lin_vel(ctx: ObsContext, **_) -> np.ndarray:
    return ctx.imu_lin_vel


@term("robot", 2, "roll and pitch of the IMU orientation, rad")
def base_roll_pitch(ctx: ObsContext, **_) -> np.ndarray:
    return quat.roll_pitch(ctx.imu_quat)


@term("robot", 4, "IMU orientation quaternion w,x,y,z")
def base_quat(ctx: ObsContext, **_) -> np.ndarray:
    return ctx.imu_quat


@term("robot", 3, "gravity direction in the pelvis frame")
def projected_gravity(ctx: ObsContext, **_) -> np.ndarray:
    return quat.rotate_inv(ctx.imu_quat, np.array([0.0, 0.0, -1.0]))


@term("robot", _j, "joint positions minus the default pose, rad")
def joint_pos_rel(ctx: ObsContext, **_) -> np.ndarray:
    return ctx.joint_pos - ctx.default_pos


@term("robot", _j, "joint positions, rad")
def joint_pos(ctx: ObsContext, **_) -> np.ndarray:
    return ctx.joint_pos


@term("robot", _j, "joint velocities, rad/s; param zero=[indices] sets those entries to 0 (GMT: ankles)")
def joint_vel(ctx: ObsContext, zero: list[int] | None = None, **_) -> np.ndarray:
    if not zero:
        return ctx.joint_vel
    v = ctx.joint_vel.copy()
    v[list(zero)] = 0.0
    return v


@term("robot", _a, "the previous raw policy output")
def last_action(ctx: ObsContext, **_) -> np.ndarray:
    return ctx.last_action


@term("robot", 1, "pelvis height above the ground, m (privileged)")
def root_height(ctx: ObsContext, **_) -> np.ndarray:
    return ctx.root_pos[2:3]


@term("robot", 3, "pelvis linear velocity in the heading frame, m/s (privileged)")
def root_lin_vel_heading(ctx: ObsContext, **_) -> np.ndarray:
    return quat.rotate_inv(quat.yaw_quat(ctx.root_quat), ctx.root_lin_vel)


@term("robot", 27, "robot key bodies relative to the root, heading frame (9 x 3), m (privileged)")
def key_body_pos_local(ctx: ObsContext, **_) -> np.ndarray:
    rel = ctx.key_body_pos - ctx.root_pos
    return quat.rotate_inv(quat.yaw_quat(ctx.root_quat), rel).ravel()  # the heading broadcasts over the bodies


# --- reference motion --------------------------------------------------------------------------


@term("robot", 2, "feet in contact, 1 or 0 (left, right): ankle-roll origin below `height` (0.06 m) (privileged)")
def feet_contact(ctx: ObsContext, height: float = 0.06, **_) -> np.ndarray:
    z = ctx.key_body_pos[[2, 3], 2]  # key bodies 2 and 3 are the ankle-roll links (the feet)
    return (z < height).astype(np.float64)


@term("robot", 6, "dynamics the teacher saw: base mass delta, base COM offset (3), friction, gravity-z offset; "
      "param `values` (default: nominal) (privileged)")  # fmt: skip
def dynamics_params(ctx: ObsContext, values=(0.0, 0.0, 0.0, 0.0, 1.0, 0.0), **_) -> np.ndarray:
    return np.asarray(values, dtype=np.float64)


@term("robot", lambda j, a: 2 * j, "motor strength: kp then kd scale per joint; param `value` (default 1) (privileged)")
def motor_strength(ctx: ObsContext, value: float = 1.0, **_) -> np.ndarray:
    return np.full(2 * len(ctx.joint_pos), float(value))


@term("reference", 1, "reference root height, m")
def ref_root_height(ctx: ObsContext, offsets=(0,), **_) -> np.ndarray:
    return ctx.ref_state(offsets).root_pos[:, 2:3]


@term("reference", 2, "reference root roll and pitch, rad")
def ref_root_roll_pitch(ctx: ObsContext, offsets=(0,), **_) -> np.ndarray:
    return quat.roll_pitch(ctx.ref_state(offsets).root_quat_wxyz)


@term("reference", 3, "reference root linear velocity in the reference root frame (full rotation), m/s")
def ref_root_lin_vel_local(ctx: ObsContext, offsets=(0,), **_) -> np.ndarray:
    s = ctx.ref_state(offsets)
    return quat.rotate_inv(s.root_quat_wxyz, s.root_lin_vel)


@term("reference", 3, "reference root angular velocity in the reference root frame, rad/s")
def ref_root_ang_vel_local(ctx: ObsContext, offsets=(0,), **_) -> np.ndarray:
    s = ctx.ref_state(offsets)
    return quat.rotate_inv(s.root_quat_wxyz, s.root_ang_vel)


@term("reference", 3, "reference root linear velocity in the reference heading frame, m/s")
def ref_root_lin_vel_heading(ctx: ObsContext, offsets=(0,), **_) -> np.ndarray:
    s = ctx.ref_state(offsets)
    return quat.rotate_inv(quat.yaw_quat(s.root_quat_wxyz), s.root_lin_vel)


@term("reference", _j, "reference joint positions, rad")
def ref_joint_pos(ctx: ObsContext, offsets=(0,), **_) -> np.ndarray:
    return ctx.ref_state(offsets).joint_pos


@term("reference", _j, "reference joint velocities, rad/s")
def ref_joint_vel(ctx: ObsContext, offsets=(0,), **_) -> np.ndarray:
    return ctx.ref_state(offsets).joint_vel


@term("reference", 27, "reference key bodies relative to its root, heading frame (9 x 3), m")
def ref_key_body_pos_local(ctx: ObsContext, offsets=(0,), **_) -> np.ndarray:
    s = ctx.ref_state(offsets)
    return s.key_body_pos_local().reshape(len(offsets), -1)


@term("reference", 3, "reference position of `body` (default torso_link) in the robot's frame of that body, m")
def motion_anchor_pos_b(ctx: ObsContext, offsets=(0,), body: str = "torso_link", **_) -> np.ndarray:
    ref_pos, _ = ctx.ref_body_pose(body, offsets)
    pos, q = ctx.body_pose[body]
    return quat.rotate_inv(q, ref_pos - pos)  # q broadcasts over the offsets


@term("reference", 6, "first two columns of R_robotᵀ·R_ref of `body` (default torso_link), row by row")
def motion_anchor_ori_b(ctx: ObsContext, offsets=(0,), body: str = "torso_link", **_) -> np.ndarray:
    _, ref_q = ctx.ref_body_pose(body, offsets)
    _, q = ctx.body_pose[body]
    rel = quat.mul(quat.conj(q), ref_q)  # conj(q) broadcasts over the offsets
    return quat.to_matrix(rel)[..., :, :2].reshape(len(offsets), 6)


def describe_terms() -> str:
    """Markdown table of every term (for the docs and `gmt-play spec terms`)."""
    rows = ["| term | kind | size | meaning |", "|---|---|---|---|"]
    for name, t in TERMS.items():
        probe = t.dim(5, 7)  # distinct joint and action counts tell which one a size follows
        size = "J (joints)" if probe == 5 else "A (actions)" if probe == 7 else str(probe)
        rows.append(f"| `{name}` | {t.kind} | {size} | {t.doc} |")
    return "\n".join(rows)
