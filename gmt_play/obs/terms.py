"""Observation terms: small pure functions of the context. Every term is listed in TERMS.

Robot terms return (D,). Reference terms take the offsets of their group (policy steps into the
future; (0,) outside a group) and return (H, D), one row per offset.

Terms read bodies and joints by name (params `body`, `bodies`, `anchor`, `joints`), so one spec
serves the 23- and 29-DoF G1 and a user's MJCF. Each term declares its params; a spec that passes
an unknown one, misses a required one or picks a value outside `choices` is refused when compiled.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import cast

import numpy as np

from gmt_play import quat
from gmt_play.obs.context import ObsContext

SizeFn = Callable[[int, int, dict], int]  # (num_joints, num_actions, params) -> size
_F64 = np.dtype(np.float64)


@dataclass(frozen=True)
class Term:
    fn: Callable
    kind: str  # "robot" or "reference"
    doc: str
    size: SizeFn
    params: tuple[str, ...] = ()  # the params it takes
    required: tuple[str, ...] = ()  # ... of which these have no default
    choices: dict[str, tuple] = field(default_factory=dict)  # param -> allowed values
    bodies: Callable[[dict], tuple[str, ...]] = lambda p: ()  # robot bodies it reads, from its params
    aka: str = ""  # what other frameworks call it
    size_doc: str | None = None  # the size column of the docs, when it depends on params
    defaults: dict = field(default_factory=dict)  # the params' default values
    context_field: str = ""  # without params, the term is this ObsContext field as it is

    def dim(self, num_joints: int, num_actions: int, params: dict | None = None) -> int:
        return self.size(num_joints, num_actions, params or {})

    def robot_bodies(self, params: dict) -> tuple[str, ...]:
        """The robot bodies the loop must provide for these params (defaults filled in)."""
        return self.bodies({**self.defaults, **params})


TERMS: dict[str, Term] = {}


def _size_fn(dim: int | Callable[..., int]) -> SizeFn:
    if not callable(dim):
        return lambda j, a, p, d=int(dim): d
    if len(inspect.signature(dim).parameters) == 2:
        return lambda j, a, p: dim(j, a)
    return dim


def term(
    kind: str,
    dim,
    doc: str,
    *,
    aka: str = "",
    choices: dict | None = None,
    bodies=None,
    size_doc=None,
    context_field="",
):
    def wrap(fn):
        sig = list(inspect.signature(fn).parameters.values())[1:]  # after ctx
        names = tuple(p.name for p in sig if p.name != "offsets" and p.kind is not p.VAR_KEYWORD)
        required = tuple(p.name for p in sig if p.name in names and p.default is inspect.Parameter.empty)
        defaults = {p.name: p.default for p in sig if p.name in names and p.name not in required}
        TERMS[fn.__name__] = Term(
            fn, kind, doc, _size_fn(dim), names, required, dict(choices or {}),
            bodies or (lambda p: ()), aka, size_doc, defaults, context_field,
        )  # fmt: skip
        return fn

    return wrap


def _j(j: int, a: int, p: dict) -> int:
    return len(p["joints"]) if p.get("joints") else j


def _a(j: int, a: int) -> int:
    return a


def _per_body(n: int) -> SizeFn:
    return lambda j, a, p: n * len(p.get("bodies") or ())


def _body(p: dict) -> tuple[str, ...]:
    return (p["body"],) if p.get("body") else ()


FRAMES = {"frame": ("body", "heading")}
HEADING = "heading"


def _frame_quat(q: np.ndarray, frame: str) -> np.ndarray:
    """The anchor's full orientation, or only its yaw (the heading frame: gravity stays vertical)."""
    return quat.yaw_quat(q) if frame == HEADING else q


def _rot6d(q: np.ndarray) -> np.ndarray:
    """First two columns of the rotation matrix, row by row (BeyondMimic's `matrix[..., :2]`), (..., 6)."""
    m = quat.to_matrix(q)[..., :, :2]
    return m.reshape(m.shape[:-2] + (6,))


# --- robot (proprioception and privileged state) ---------------------------------------------


def _orientation(ctx: ObsContext, body: str | None) -> np.ndarray:
    """World orientation the base terms read: the pelvis IMU, or the named body."""
    return ctx.imu_quat if body is None else ctx.robot_body(body)[1]


@term("robot", 3, "IMU angular velocity (gyro), pelvis frame, rad/s", aka="Isaac Lab/mjlab `base_ang_vel`",
      context_field="imu_gyro")  # fmt: skip
def base_ang_vel(ctx: ObsContext) -> np.ndarray:
    return ctx.imu_gyro


@term("robot", 3, "IMU linear velocity (velocimeter), pelvis frame, m/s", aka="Isaac Lab/mjlab `base_lin_vel`",
      context_field="imu_lin_vel")  # fmt: skip
def base_lin_vel(ctx: ObsContext) -> np.ndarray:
    return ctx.imu_lin_vel


@term("robot", 2, "roll and pitch of the IMU orientation (or of `body`), rad", aka="GMT `rpy[:2]`", bodies=_body)
def base_roll_pitch(ctx: ObsContext, body: str | None = None) -> np.ndarray:
    return quat.roll_pitch(_orientation(ctx, body))


@term("robot", 4, "IMU orientation (or `body`'s), quaternion w,x,y,z; `unique` = true makes w >= 0",
      aka="Isaac Lab `root_quat_w`", bodies=_body)  # fmt: skip
def base_quat(ctx: ObsContext, body: str | None = None, unique: bool = False) -> np.ndarray:
    q = _orientation(ctx, body)
    return -q if unique and q[0] < 0 else q


@term("robot", 4, "IMU orientation (or `body`'s), quaternion x,y,z,w; `unique` = true makes w >= 0",
      aka="IsaacGym `root_states[3:7]`", bodies=_body)  # fmt: skip
def base_quat_xyzw(ctx: ObsContext, body: str | None = None, unique: bool = False) -> np.ndarray:
    return quat.wxyz_to_xyzw(base_quat(ctx, body, unique))


@term("robot", 6, "IMU orientation (or `body`'s) as the first two rotation-matrix columns, row by row",
      aka="BeyondMimic `robot_anchor_ori_w` (body = anchor)", bodies=_body)  # fmt: skip
def base_rot6d(ctx: ObsContext, body: str | None = None) -> np.ndarray:
    return _rot6d(_orientation(ctx, body))


@term("robot", 3, "gravity direction in the IMU frame (or `body`'s)", aka="Isaac Lab/mjlab `projected_gravity`",
      bodies=_body)  # fmt: skip
def projected_gravity(ctx: ObsContext, body: str | None = None) -> np.ndarray:
    return quat.rotate_inv(_orientation(ctx, body), np.array([0.0, 0.0, -1.0]))


@term("robot", _j, "joint positions minus the default pose, rad; `joints` = [names] picks and orders them",
      aka="Isaac Lab/mjlab `joint_pos_rel`, HumanoidVerse `dof_pos`")  # fmt: skip
def joint_pos_rel(ctx: ObsContext, joints: list[str] | None = None) -> np.ndarray:
    if not joints:
        return ctx.joint_pos - ctx.default_pos
    i = ctx.joint_index(joints)
    return ctx.joint_pos[i] - ctx.default_pos[i]


@term("robot", _j, "joint positions, rad; `joints` = [names] picks and orders them", aka="Isaac Lab `joint_pos`",
      context_field="joint_pos")  # fmt: skip
def joint_pos(ctx: ObsContext, joints: list[str] | None = None) -> np.ndarray:
    return ctx.joint_pos if not joints else ctx.joint_pos[ctx.joint_index(joints)]


@term("robot", _j, "joint velocities, rad/s; `joints` = [names] picks and orders them; `zero` = [indices into "
      "this term] sets those entries to 0 (GMT: ankles)",
      aka="Isaac Lab `joint_vel_rel`, HumanoidVerse `dof_vel`", context_field="joint_vel")  # fmt: skip
def joint_vel(ctx: ObsContext, zero: list[int] | None = None, joints: list[str] | None = None) -> np.ndarray:
    v = ctx.joint_vel if not joints else ctx.joint_vel[ctx.joint_index(joints)]
    if not zero:
        return v
    v = v.copy()
    v[list(zero)] = 0.0
    return v


@term("robot", _a, "the previous raw policy output (action order)",
      aka="Isaac Lab `last_action`, HumanoidVerse `actions`", context_field="last_action")  # fmt: skip
def last_action(ctx: ObsContext) -> np.ndarray:
    return ctx.last_action


@term("robot", 1, "pelvis height above the ground, m (privileged)")
def root_height(ctx: ObsContext) -> np.ndarray:
    return ctx.root_pos[2:3]


@term("robot", 3, "pelvis linear velocity in the heading frame, m/s (privileged)")
def root_lin_vel_heading(ctx: ObsContext) -> np.ndarray:
    return quat.rotate_inv(quat.yaw_quat(ctx.root_quat), ctx.root_lin_vel)


@term("robot", 27, "robot key bodies relative to the root, heading frame (9 x 3), m (privileged)")
def key_body_pos_local(ctx: ObsContext) -> np.ndarray:
    rel = ctx.key_body_pos - ctx.root_pos
    return quat.rotate_inv(quat.yaw_quat(ctx.root_quat), rel).ravel()  # the heading broadcasts over the bodies


@term("robot", 2, "feet in contact, 1 or 0 (left, right): ankle-roll origin below `height` (0.06 m) (privileged)")
def feet_contact(ctx: ObsContext, height: float = 0.06) -> np.ndarray:
    # key bodies (always set by the loop) 2 and 3 are the ankle-roll links (the feet)
    z = cast(np.ndarray, ctx.key_body_pos)[[2, 3], 2]
    return (z < height).astype(np.float64)


@term("robot", 6, "dynamics the teacher saw: base mass delta, base COM offset (3), friction, gravity-z offset; "
      "param `values` (default: nominal) (privileged)")  # fmt: skip
def dynamics_params(ctx: ObsContext, values=(0.0, 0.0, 0.0, 0.0, 1.0, 0.0)) -> np.ndarray:
    return np.asarray(values, dtype=np.float64)


@term(
    "robot",
    lambda j, a: 2 * j,
    "motor strength: kp then kd scale per joint; param `value` (default 1) (privileged)",
    size_doc="2·J",
)
def motor_strength(ctx: ObsContext, value: float = 1.0) -> np.ndarray:
    return np.full(2 * len(ctx.joint_pos), float(value))


def _anchor_and(p: dict) -> tuple[str, ...]:
    return (p["anchor"], *p["bodies"])


@term("robot", _per_body(3), "robot `bodies` relative to the robot's `anchor` body (default torso_link), in its "
      "frame (`frame` = body) or heading frame (`frame` = heading), B x 3, m",
      aka="BeyondMimic `robot_body_pos_b`", choices=FRAMES, bodies=_anchor_and, size_doc="3·B")  # fmt: skip
def robot_body_pos_b(ctx: ObsContext, bodies: list[str], anchor: str = "torso_link", frame: str = "body") -> np.ndarray:
    pos, _ = ctx.robot_bodies(bodies)
    a_pos, a_q = ctx.robot_body(anchor)
    return quat.rotate_inv(_frame_quat(a_q, frame), pos - a_pos).ravel()  # the anchor broadcasts over the bodies


@term("robot", _per_body(6), "orientation of robot `bodies` relative to the robot's `anchor` (default torso_link) "
      "frame, first two rotation-matrix columns row by row, B x 6",
      aka="BeyondMimic `robot_body_ori_b`", choices=FRAMES, bodies=_anchor_and, size_doc="6·B")  # fmt: skip
def robot_body_ori_b(ctx: ObsContext, bodies: list[str], anchor: str = "torso_link", frame: str = "body") -> np.ndarray:
    _, q = ctx.robot_bodies(bodies)
    _, a_q = ctx.robot_body(anchor)
    return quat.relative_rot6d(_frame_quat(a_q, frame), q).ravel()


# --- reference motion --------------------------------------------------------------------------


@term("reference", 1, "reference root height, m", aka="GMT mimic `root_pos[2]`")
def ref_root_height(ctx: ObsContext, offsets=(0,)) -> np.ndarray:
    return ctx.ref_state(offsets).root_pos[:, 2:3]


@term("reference", 2, "reference root roll and pitch, rad", aka="GMT mimic `roll, pitch`")
def ref_root_roll_pitch(ctx: ObsContext, offsets=(0,)) -> np.ndarray:
    return quat.roll_pitch(ctx.ref_state(offsets).root_quat_wxyz)


@term("reference", 3, "reference root linear velocity in the reference root frame (full rotation), m/s",
      aka="GMT mimic `root_vel`")  # fmt: skip
def ref_root_lin_vel_local(ctx: ObsContext, offsets=(0,)) -> np.ndarray:
    s = ctx.ref_state(offsets)
    return quat.rotate_inv(s.root_quat_wxyz, s.root_lin_vel)


@term("reference", 3, "reference root angular velocity in the reference root frame, rad/s",
      aka="GMT mimic `root_ang_vel`")  # fmt: skip
def ref_root_ang_vel_local(ctx: ObsContext, offsets=(0,)) -> np.ndarray:
    s = ctx.ref_state(offsets)
    return quat.rotate_inv(s.root_quat_wxyz, s.root_ang_vel)


@term("reference", 3, "reference root linear velocity in the reference heading frame, m/s")
def ref_root_lin_vel_heading(ctx: ObsContext, offsets=(0,)) -> np.ndarray:
    s = ctx.ref_state(offsets)
    return quat.rotate_inv(quat.yaw_quat(s.root_quat_wxyz), s.root_lin_vel)


@term("reference", _j, "reference joint positions, rad (observation joint order); `joints` = [names] picks them",
      aka="BeyondMimic `command` (first half), GMT mimic `dof_pos`")  # fmt: skip
def ref_joint_pos(ctx: ObsContext, offsets=(0,), joints: list[str] | None = None) -> np.ndarray:
    cols = ctx.ref_joint_index if not joints else ctx.ref_joint_cols(joints)
    q = ctx.ref_state(offsets).joint_pos
    return q if cols is None else q.take(cols, axis=1)  # q[:, cols], at a third of its cost


@term("reference", _j, "reference joint velocities, rad/s (observation joint order); `joints` = [names] picks them",
      aka="BeyondMimic `command` (second half)")  # fmt: skip
def ref_joint_vel(ctx: ObsContext, offsets=(0,), joints: list[str] | None = None) -> np.ndarray:
    cols = ctx.ref_joint_index if not joints else ctx.ref_joint_cols(joints)
    v = ctx.ref_state(offsets).joint_vel
    return v if cols is None else v.take(cols, axis=1)


@term("reference", 27, "reference key bodies relative to its root, heading frame (9 x 3), m")
def ref_key_body_pos_local(ctx: ObsContext, offsets=(0,)) -> np.ndarray:
    s = ctx.ref_state(offsets)
    return s.key_body_pos_local().reshape(len(offsets), -1)


@term("reference", 1, "motion phase: clip time / clip duration, 0 to 1 (wraps on a looping clip)",
      aka="HumanoidVerse/ASAP `ref_motion_phase`")  # fmt: skip
def motion_phase(ctx: ObsContext, offsets=(0,)) -> np.ndarray:
    return ctx.ref_phase(offsets)[:, None]


@term("reference", 2, "motion phase as sin(2π·phase), cos(2π·phase)", aka="phase clocks (sin/cos)")
def motion_phase_sin_cos(ctx: ObsContext, offsets=(0,)) -> np.ndarray:
    angle = 2.0 * np.pi * ctx.ref_phase(offsets)
    return np.stack([np.sin(angle), np.cos(angle)], axis=-1)


@term("reference", 1, "time left in the clip, s (to its end; on a looping clip, to the end of this loop)",
      aka="time-to-go")  # fmt: skip
def motion_time_left(ctx: ObsContext, offsets=(0,)) -> np.ndarray:
    return (ctx.reference_duration() - ctx.ref_clip_times(offsets))[:, None]


def _anchor_frame(ctx: ObsContext, body: str, frame: str) -> tuple[np.ndarray, np.ndarray]:
    """The robot body's position and its frame's orientation: robot_body and _frame_quat in one call,
    the sensed pose first (this runs every step)."""
    pos, q = ctx.body_pose.get(body) or ctx.robot_body(body)
    return pos, quat.yaw_quat(q) if frame == HEADING else q


@term("reference", 3, "reference position of `body` (default torso_link) relative to the robot's same body, in "
      "its frame (`frame` = body) or heading frame (`frame` = heading), m; body = pelvis: the reference root",
      aka="BeyondMimic `motion_anchor_pos_b`", choices=FRAMES, bodies=_body)  # fmt: skip
def motion_anchor_pos_b(ctx: ObsContext, offsets=(0,), body: str = "torso_link", frame: str = "body") -> np.ndarray:
    ref_pos, _ = ctx.ref_body_pose(body, offsets)
    pos, q = _anchor_frame(ctx, body, frame)
    if (
        ref_pos.shape == (1, 3)
        and pos.shape == (3,)
        and q.shape == (4,)
        and ref_pos.dtype == pos.dtype == q.dtype == _F64
    ):
        # One offset (the usual case): the subtraction and rotate_inv's rotation on floats, written out:
        # v rotated by the conjugate (w, -u), v + w t + (-u) x t with t = 2 (-u) x v, the same operations.
        ((r0, r1, r2),) = ref_pos.tolist()
        p0, p1, p2 = pos.tolist()
        w, x, y, z = q.tolist()
        x, y, z, v0, v1, v2 = -x, -y, -z, r0 - p0, r1 - p1, r2 - p2
        t0, t1, t2 = 2.0 * (y * v2 - z * v1), 2.0 * (z * v0 - x * v2), 2.0 * (x * v1 - y * v0)
        return np.array(
            [[v0 + w * t0 + (y * t2 - z * t1), v1 + w * t1 + (z * t0 - x * t2), v2 + w * t2 + (x * t1 - y * t0)]]
        )
    return quat.rotate_inv(q, ref_pos - pos)  # q broadcasts over the offsets


@term("reference", 6, "orientation of the reference `body` (default torso_link) relative to the robot's same body "
      "(or its heading), first two columns of R_robotᵀ·R_ref, row by row",
      aka="BeyondMimic `motion_anchor_ori_b`", choices=FRAMES, bodies=_body)  # fmt: skip
def motion_anchor_ori_b(ctx: ObsContext, offsets=(0,), body: str = "torso_link", frame: str = "body") -> np.ndarray:
    _, ref_q = ctx.ref_body_pose(body, offsets)
    _, q = _anchor_frame(ctx, body, frame)
    if ref_q.shape == (1, 4) and q.shape == (4,) and ref_q.dtype == q.dtype == _F64:
        # One offset (the usual case): relative_rot6d's float path, written out, as (1, 6): the product
        # conj(q)·ref_q, then the first two columns of its rotation matrix, the same operations.
        a0, a1, a2, a3 = q.tolist()
        a1, a2, a3 = -a1, -a2, -a3
        ((b0, b1, b2, b3),) = ref_q.tolist()
        w = a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3
        x = a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2
        y = a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1
        z = a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0
        return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * y + w * z),
                          1 - 2 * (x * x + z * z), 2 * (x * z - w * y), 2 * (y * z + w * x)]])  # fmt: skip
    return quat.relative_rot6d(q, ref_q)  # (H, 6): q broadcasts over the offsets


@term("reference", 4, "orientation of the reference `body` relative to the robot's same body (or its heading), "
      "quaternion w,x,y,z with w >= 0", choices=FRAMES, bodies=_body)  # fmt: skip
def motion_anchor_quat_b(ctx: ObsContext, offsets=(0,), body: str = "torso_link", frame: str = "body") -> np.ndarray:
    _, ref_q = ctx.ref_body_pose(body, offsets)
    _, q = ctx.robot_body(body)
    rel = quat.mul(quat.conj(_frame_quat(q, frame)), ref_q)
    return np.where(rel[..., :1] < 0, -rel, rel)


def _anchor(p: dict) -> tuple[str, ...]:
    return (p["anchor"],)


def _reference_bodies(ctx: ObsContext, bodies, offsets, anchor: str, aligned: bool):
    """Reference body poses (H, B, 3), (H, B, 4): in the world, or `aligned` as BeyondMimic's
    `body_pos_relative_w`: the reference moved so that its anchor sits at the robot's anchor (x, y;
    the reference's own height) with the robot anchor's heading."""
    pos, q = ctx.ref_body_poses(bodies, offsets)
    if not aligned:
        return pos, q
    ref_a_pos, ref_a_q = ctx.ref_body_pose(anchor, offsets)  # (H, 3), (H, 4)
    a_pos, a_q = ctx.robot_body(anchor)
    turn = quat.yaw_quat(quat.mul(a_q, quat.conj(ref_a_q)))[:, None, :]  # (H, 1, 4)
    shift = np.concatenate([np.broadcast_to(a_pos[:2], (len(offsets), 2)), ref_a_pos[:, 2:]], axis=-1)
    return shift[:, None, :] + quat.rotate(turn, pos - ref_a_pos[:, None, :]), quat.mul(turn, q)


@term("reference", _per_body(3), "reference `bodies` relative to the robot's `anchor` body (default torso_link), in "
      "its frame (or heading frame), B x 3, m; `aligned` = true first moves the reference onto the robot's anchor "
      "(x, y and heading), as BeyondMimic's body_pos_relative_w", aka="BeyondMimic `motion_body_pos_b`",
      choices=FRAMES, bodies=_anchor, size_doc="3·B")  # fmt: skip
def motion_body_pos_b(ctx: ObsContext, bodies: list[str], offsets=(0,), anchor: str = "torso_link",
                      frame: str = "body", aligned: bool = False) -> np.ndarray:  # fmt: skip
    ref_pos, _ = _reference_bodies(ctx, bodies, offsets, anchor, aligned)  # (H, B, 3)
    a_pos, a_q = ctx.robot_body(anchor)
    return quat.rotate_inv(_frame_quat(a_q, frame), ref_pos - a_pos).reshape(len(offsets), -1)


@term("reference", _per_body(6), "orientation of reference `bodies` relative to the robot's `anchor` frame (or "
      "heading), first two rotation-matrix columns row by row, B x 6; `aligned` as for motion_body_pos_b",
      aka="BeyondMimic `motion_body_ori_b`", choices=FRAMES, bodies=_anchor, size_doc="6·B")  # fmt: skip
def motion_body_ori_b(ctx: ObsContext, bodies: list[str], offsets=(0,), anchor: str = "torso_link",
                      frame: str = "body", aligned: bool = False) -> np.ndarray:  # fmt: skip
    _, ref_q = _reference_bodies(ctx, bodies, offsets, anchor, aligned)
    _, a_q = ctx.robot_body(anchor)
    return quat.relative_rot6d(_frame_quat(a_q, frame), ref_q).reshape(len(offsets), -1)


@term("reference", _per_body(3), "reference `bodies` relative to the reference's own `anchor` (default pelvis), in "
      "its heading frame (`frame` = heading, default) or full frame, B x 3, m",
      aka="GMT `ref_key_body_pos_local` for named bodies", choices=FRAMES, size_doc="3·B")  # fmt: skip
def ref_body_pos_local(ctx: ObsContext, bodies: list[str], offsets=(0,), anchor: str = "pelvis",
                       frame: str = "heading") -> np.ndarray:  # fmt: skip
    ref_pos, _ = ctx.ref_body_poses(bodies, offsets)  # (H, B, 3)
    a_pos, a_q = ctx.ref_body_pose(anchor, offsets)  # (H, 3), (H, 4)
    q = _frame_quat(a_q, frame)[:, None, :]  # broadcasts over the bodies
    return quat.rotate_inv(q, ref_pos - a_pos[:, None, :]).reshape(len(offsets), -1)


def describe_terms() -> str:
    """Markdown table of every term (for the docs and `gmt-play spec terms`)."""
    rows = ["| term | kind | size | meaning | params | other frameworks |", "|---|---|---|---|---|---|"]
    for name, t in TERMS.items():
        probe = t.dim(5, 7)  # distinct joint and action counts tell which one a size follows
        size = t.size_doc or ("J (joints)" if probe == 5 else "A (actions)" if probe == 7 else str(probe))
        params = ", ".join(f"`{p}`" + ("*" if p in t.required else "") for p in t.params) or "–"
        rows.append(f"| `{name}` | {t.kind} | {size} | {t.doc} | {params} | {t.aka or '–'} |")
    return "\n".join(rows)
