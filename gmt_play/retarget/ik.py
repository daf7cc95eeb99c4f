"""The retargeter's IK problem on the built-in G1, stated for the shared solver (`motion.ik.TaskQP`).

Which robot point each canonical human role maps to (`ROLE_POINTS`), the canonical skeleton tree
used for per-bone scaling (`ROLE_PARENT`), the floor and self-collision rows (`ContactBounds`)
and two solvers built once per clip:

`FrameIK` follows the targets frame by frame, a fixed few iterations per frame from the previous
frame's solution (warm start). Its tasks:
  * every mapped point (one stacked 3K-row block);
  * the orientation of the pelvis, the torso and the feet (per-axis costs in the body frame, so
    the pelvis can be held in yaw and roll while its pitch is left to the points, and a planted
    foot held flat);
  * a posture term toward the GMT default pose (regulariser for what the points leave free: arm
    twist when an arm is straight, the 29-DoF wrists);
under the bounds
  * joint ranges and joint speed, as simple bounds on dq;
  * floor: no collision geom (the soles aside) below z = 0;
  * self-collision: the geom pairs of `IKConfig.self_collision_pairs` kept `margin` apart.
Floor and self-collision rows come from one `mj_collision` call on a copy of the model whose
geom margins are the detection distance: mujoco's exact capsule distances, witness points and
normals for every pair close enough to matter, filtered to the configured pairs. A row
  -n · (J2 - J1) dq <= gain · (distance - margin)
lets one iteration close at most `collision_gain` of the gap above the margin, and pushes a pair
that is inside its margin back out (mink's `CollisionAvoidanceLimit` only stops such a pair from
getting deeper). These rows are soft in daqp: when they cannot all hold together with the joint
bounds (a hand wedged between thigh and floor) the QP still has a solution, the least violating.

`RefineIK` is the pass after smoothing: each frame starts from the smoothed, grounded clip and
moves as little as it can (a configuration task toward it) while the sole points and feet follow
their targets (locked where planted, lifted where they would slide, the clip's own elsewhere)
and the same floor and self-collision bounds hold.

Both linearise once per frame by default (`IKConfig.linearize_per_frame`): each numpy call costs
microseconds, so the number of calls per iteration is what sets the speed.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np

from gmt_play.motion.ik import BodyJacobians, TaskQP, posture_costs, target_quats
from gmt_play.motion.kinematics import SOLE_DEPTH, collision_geoms, world_points
from gmt_play.retarget.collision import CollisionPairs, default_collision_pairs, robot_pairs
from gmt_play.robot.presets import get_preset
from gmt_play.robot.robot import Robot

Vec3 = tuple[float, float, float]

# The toe point: on the sole bottom, 12 cm ahead of the ankle-roll origin (the sole capsules run
# from 5 cm behind to 12.5 cm ahead of it), i.e. under the ball of the foot.
TOE_OFFSET: Vec3 = (0.12, 0.0, -SOLE_DEPTH)
# The sole point under the ankle-roll origin: where a planted ankle (heel) point is held.
ANKLE_SOLE_OFFSET: Vec3 = (0.0, 0.0, -SOLE_DEPTH)
# Height of each foot point above the floor when the foot stands flat.
SOLE_HEIGHT = {"ankle": SOLE_DEPTH, "foot": 0.0}

# Canonical role -> (robot body, point in the body frame).
#  * hips: the hip-roll link origin, on the roll axis just below the pitch axis: the closest the
#    G1's offset hip axes come to a ball joint's centre;
#  * spine / neck / head: points on the torso's z axis. The neck sits 5.5 cm above the shoulder
#    line, as a human's neck base sits above the shoulder joints, so the neck -> shoulder bones
#    slope down in both; the head is the project's `key_head` point (0.4 m up the torso);
#  * shoulders: the shoulder-roll link origin (upper-arm root); wrists: the wrist-yaw link origin
#    (the 29-DoF wrist centre; a rigid point of the forearm on the 23-DoF robot).
ROLE_POINTS: dict[str, tuple[str, Vec3]] = {
    "pelvis": ("pelvis", (0.0, 0.0, 0.0)),
    "spine": ("torso_link", (0.0, 0.0, 0.15)),
    "neck": ("torso_link", (0.0, 0.0, 0.30)),
    "head": ("torso_link", (0.0, 0.0, 0.40)),
    **{
        f"{side}_{role}": point
        for side in ("left", "right")
        for role, point in {
            "hip": (f"{side}_hip_roll_link", (0.0, 0.0, 0.0)),
            "knee": (f"{side}_knee_link", (0.0, 0.0, 0.0)),
            "ankle": (f"{side}_ankle_roll_link", (0.0, 0.0, 0.0)),
            "foot": (f"{side}_ankle_roll_link", TOE_OFFSET),
            "shoulder": (f"{side}_shoulder_roll_link", (0.0, 0.0, 0.0)),
            "elbow": (f"{side}_elbow_link", (0.0, 0.0, 0.0)),
            "wrist": (f"{side}_wrist_yaw_link", (0.0, 0.0, 0.0)),
        }.items()
    },
}

# The canonical tree the scaling walks, root first (a parent always precedes its children).
ROLE_PARENT: dict[str, str | None] = {
    "pelvis": None,
    "spine": "pelvis",
    "neck": "spine",
    "head": "neck",
    **{
        f"{side}_{child}": (f"{side}_{parent}" if parent not in ("pelvis", "neck") else parent)
        for side in ("left", "right")
        for child, parent in (
            ("hip", "pelvis"),
            ("knee", "hip"),
            ("ankle", "knee"),
            ("foot", "ankle"),
            ("shoulder", "neck"),
            ("elbow", "shoulder"),
            ("wrist", "elbow"),
        )
    },
}
# Roles a skeleton must have: without them the legs or arms are not determined. Spine, neck,
# head and the toes are optional (a missing role is bridged to its nearest present ancestor).
REQUIRED_ROLES: tuple[str, ...] = (
    "pelvis",
    *(f"{s}_{r}" for s in ("left", "right") for r in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist")),
)


def role_parent(role: str, present: Sequence[str]) -> str | None:
    """Nearest ancestor of `role` in the canonical tree that the skeleton has."""
    parent = ROLE_PARENT[role]
    while parent is not None and parent not in present:
        parent = ROLE_PARENT[parent]
    return parent


def default_joint_pos(robot: Robot) -> np.ndarray:
    """The GMT default pose for the robot's joints (joints GMT does not have, the wrists, at 0)."""
    preset = get_preset("gmt")
    values = dict(zip(preset.joint_names, preset.default_pos))
    return np.array([values.get(name, 0.0) for name in robot.joint_names])


def default_qpos(robot: Robot) -> np.ndarray:
    q = np.zeros(robot.model.nq)
    q[2] = 0.793
    q[3] = 1.0
    q[robot.qpos_adr] = default_joint_pos(robot)
    return q


def point_ids(robot: Robot, roles: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """(body ids (K,), offsets (K, 3)) of the robot points of `roles`."""
    bodies = np.array([robot.body_id(ROLE_POINTS[r][0]) for r in roles], dtype=np.int64)
    offsets = np.array([ROLE_POINTS[r][1] for r in roles], dtype=np.float64)
    return bodies, offsets


def fk_points(robot: Robot, qpos: np.ndarray, roles: Sequence[str]) -> np.ndarray:
    """(T, K, 3) robot points of `roles` for every configuration in `qpos` (T, nq)."""
    bodies, offsets = point_ids(robot, roles)
    data = mujoco.MjData(robot.model)
    out = np.empty((qpos.shape[0], len(roles), 3))
    for t in range(qpos.shape[0]):  # mj_kinematics is per state; a few µs a frame
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(robot.model, data)
        out[t] = world_points(data, bodies, offsets)
    return out


@dataclass(frozen=True)
class IKConfig:
    # Position cost per role (1/m): feet highest (contacts), then hands and the pelvis (the
    # root carries the whole clip), knees and elbows (limb plane), trunk points lowest.
    point_costs: dict[str, float] = field(
        default_factory=lambda: {
            "pelvis": 10.0,
            "spine": 2.0,
            "neck": 2.0,
            "head": 2.0,
            "hip": 3.0,
            "knee": 5.0,
            "ankle": 12.0,
            "foot": 10.0,
            "shoulder": 3.0,
            "elbow": 4.0,
            "wrist": 6.0,
        }
    )
    # Orientation costs (1/rad) about the body's x (roll), y (pitch), z (yaw) axes. The pelvis
    # pitch is left to the points: the hip line gives no pitch and skeletons disagree on it.
    pelvis_orientation_cost: Vec3 = (2.0, 0.0, 4.0)
    torso_orientation_cost: Vec3 = (2.0, 2.0, 2.0)
    posture_leg_cost: float = 0.02
    posture_waist_cost: float = 0.3
    posture_arm_cost: float = 0.05
    posture_wrist_cost: float = 0.3
    contact_cost_boost: float = 3.0  # planted foot points' cost multiplier
    # A foot with both its points planted is held flat (roll, pitch) facing its toe (yaw).
    foot_flat_cost: float = 3.0
    foot_yaw_cost: float = 1.0
    damping: float = 1e-3  # Levenberg-Marquardt term on every DoF (floating base included)
    iterations: int = 3  # per frame, warm-started from the previous frame
    first_frame_iterations: int = 80  # from the default pose
    # Task Jacobians and floor / self-collision rows from a frame's first iteration only, not
    # every iteration (`FrameIK.solve`): about a quarter less time, the same clips to a fraction of a mm.
    linearize_per_frame: bool = True
    max_joint_speed: float = 20.0  # rad/s, a guard against IK flips (not a motor model)
    joint_limit_gain: float = 0.95  # share of the way to a joint limit one iteration may go
    avoid_self_collision: bool = True
    # Which bodies are kept apart, and by how much (`collision.CollisionPairs`).
    self_collision_pairs: tuple[CollisionPairs, ...] = field(default_factory=default_collision_pairs)
    collision_detection: float = 0.04  # m: pairs (and geoms over the floor) closer than this are bounded
    collision_gain: float = 0.5  # share of the gap above the margin one iteration may close
    floor_margin: float = 0.0  # m kept between the floor and the collision geoms (the soles too in `RefineIK`)
    # The pass after smoothing (`RefineIK`): iterations per frame and the costs of staying at the
    # smoothed pose (1/m for the root position, 1/rad for its rotation and the joints) against
    # the held sole points (1/m) and feet (1/rad).
    refine_iterations: int = 2
    refine_root_position_cost: float = 5.0
    refine_root_rotation_cost: float = 3.0
    refine_leg_cost: float = 0.3
    refine_upper_body_cost: float = 1.0
    refine_sole_cost: float = 60.0
    refine_foot_cost: float = 6.0
    refine_max_step: float = 0.3  # rad per iteration and joint: the pass corrects, it does not re-solve

    def cost_of(self, role: str) -> float:
        return self.point_costs.get(role.removeprefix("left_").removeprefix("right_"), 0.0)


def sole_geoms(robot: Robot, model: mujoco.MjModel | None = None) -> list[np.ndarray]:
    """Collision geoms of the left and right foot (ankle-roll link)."""
    model = model or robot.model
    return [collision_geoms(model, [robot.body_id(f"{s}_ankle_roll_link")]) for s in ("left", "right")]


def ik_model(robot: Robot, detection: float) -> mujoco.MjModel:
    """A copy of the robot's model whose collision geoms report contacts within `detection` m
    (geom margin), so one `mj_collision` finds every pair and floor contact a bound may need."""
    model = copy.copy(robot.model)
    geoms = collision_geoms(model)
    model.geom_margin[geoms] = detection
    model.geom_gap[geoms] = 0.0
    return model


class ContactBounds:
    """Floor and self-collision rows of the QP from one `mj_collision` call.

    `margin[g1, g2]` is the minimum distance kept between geoms g1 and g2 (NaN: not bounded);
    the floor's row holds each robot geom's floor margin. Contacts of other pairs (a sole on the
    floor in `FrameIK`, pairs no group names) are dropped.
    """

    def __init__(self, model: mujoco.MjModel, cfg: IKConfig, floor_free: Sequence[int] | np.ndarray = ()):
        self.model = model
        self.gain = cfg.collision_gain
        self.margin = np.full((model.ngeom, model.ngeom), np.nan)
        if cfg.avoid_self_collision:
            pairs = robot_pairs(model, cfg.self_collision_pairs)
            self.margin[pairs.g1, pairs.g2] = pairs.margin
            self.margin[pairs.g2, pairs.g1] = pairs.margin
            self.pairs = pairs
        else:
            self.pairs = None
        robot_geoms = collision_geoms(model)
        self.floor = np.flatnonzero((model.geom_bodyid == 0) & (model.geom_type == int(mujoco.mjtGeom.mjGEOM_PLANE)))
        bounded = np.setdiff1d(robot_geoms, np.asarray(floor_free, dtype=np.int64))
        for f in self.floor:
            self.margin[f, bounded] = self.margin[bounded, f] = cfg.floor_margin
        self.geom_body = model.geom_bodyid.copy()

    def rows(self, data: mujoco.MjData, jac: BodyJacobians) -> tuple[np.ndarray, np.ndarray] | None:
        """(G, gap) for every bounded contact, or None when there is none: G = -d(distance)/dq
        and gap = distance - margin, so G dq <= gain · gap lets the gap shrink by at most that share."""
        mujoco.mj_collision(self.model, data)
        n = data.ncon
        if n == 0:
            return None
        con = data.contact
        geom = con.geom[:n]
        margin = self.margin[geom[:, 0], geom[:, 1]]
        keep = np.flatnonzero(margin == margin)  # not NaN
        if keep.size == 0:
            return None
        geom, margin = geom[keep], margin[keep]
        dist, normal = con.dist[keep], con.frame[keep, :3]  # normal from geom 1 to geom 2
        half = (0.5 * dist)[:, None] * normal  # the contact point is midway between the surfaces
        pos = con.pos[keep]
        j = jac.points(data, self.geom_body[geom.T.ravel()], np.concatenate([pos - half, pos + half]))
        k = keep.size
        rows = -(normal[:, None, :] @ (j[k:] - j[:k]))[:, 0]  # -d(distance)/dq
        return rows, dist - margin


@dataclass
class ClipTargets:
    """Every task's target for every frame of a clip (computed vectorised before the IK loop)."""

    points: np.ndarray  # (T, K, 3) world positions of the mapped points, `FrameIK.roles` order
    point_costs: np.ndarray  # (T, K)
    pelvis: np.ndarray  # (T, 3, 3) world rotation targets
    torso: np.ndarray  # (T, 3, 3)
    feet: np.ndarray  # (T, 2, 3, 3) left, right ankle-roll link
    foot_costs: np.ndarray  # (T, 2, 3) roll, pitch, yaw costs (0 while a foot is free)

    @property
    def num_frames(self) -> int:
        return int(self.points.shape[0])


class FrameIK(TaskQP):
    """Reusable per-frame IK: build once, then `set_frame(...)` and `solve(...)` each frame, each
    solve starting from the previous frame's solution."""

    def __init__(self, robot: Robot, roles: Sequence[str], cfg: IKConfig | None = None):
        cfg = cfg or IKConfig()
        model = ik_model(robot, cfg.collision_detection)
        self.roles = tuple(roles)
        bodies, offsets = point_ids(robot, self.roles)
        rotations = [
            robot.body_id(b) for b in ("pelvis", "torso_link", "left_ankle_roll_link", "right_ankle_roll_link")
        ]
        posture = posture_costs(
            robot, cfg.posture_leg_cost, cfg.posture_waist_cost, cfg.posture_arm_cost, cfg.posture_wrist_cost
        )
        # The soles are left off the floor bound: their targets put them on the floor already,
        # and a bound active on a planted sole every iteration makes the ankles chatter.
        contacts = ContactBounds(model, cfg, np.concatenate(sole_geoms(robot)))
        super().__init__(
            robot, bodies, offsets, rotations, posture, cfg.damping,
            joint_limit_gain=cfg.joint_limit_gain, model=model, soft_rows=contacts,
        )  # fmt: skip
        self.cfg = cfg
        self.rotation_w2[0] = np.square(cfg.pelvis_orientation_cost)
        self.rotation_w2[1] = np.square(cfg.torso_orientation_cost)
        self.q_default = default_qpos(robot)
        self.reference[:] = self.q_default
        self._quats: np.ndarray | None = None  # (T, 4, 4) target conjugates of the current clip

    def reset(self, root_pos: np.ndarray, root_quat_wxyz: np.ndarray) -> None:
        """Start from the default pose, placed at the given root pose."""
        q = self.q_default.copy()
        q[:3] = root_pos
        q[3:7] = root_quat_wxyz
        self.set_q(q)

    def set_frame(self, targets: ClipTargets, t: int) -> None:
        if self._quats is None or self._quats.shape[0] != targets.num_frames:
            rots = np.concatenate([targets.pelvis[:, None], targets.torso[:, None], targets.feet], axis=1)
            self._quats = target_quats(rots)
        self.point_target[:] = targets.points[t]
        self.point_w2[:] = np.square(targets.point_costs[t])[:, None]
        self.rotation_w2[2:] = np.square(targets.foot_costs[t])
        self.rotation_conj[:] = self._quats[t]

    def solve(self, iterations: int, dt: float, fresh_jacobians: bool | None = None) -> np.ndarray:
        """Run `iterations` QP steps; joints move at most `max_joint_speed` · dt per step
        (dt = frame time / iterations).

        With `IKConfig.linearize_per_frame` (and `fresh_jacobians` not True) the task Jacobians
        and the floor / self-collision rows are those of the frame's first iteration: a
        warm-started frame moves little, the task errors are recomputed every iteration (so the
        fixed point is the same), the rows' gaps follow the linear prediction, and the
        linearisation is most of an iteration's cost. A pair that comes within reach during the
        frame's later iterations is bounded from the next frame (and by `RefineIK`).

        Frame 0 too runs under the speed bound: its many iterations from the default pose then
        move in small steps, which the linearised collision rows need (a large first step could
        carry a hand into a thigh).
        """
        step = self.cfg.max_joint_speed * dt
        fresh = not self.cfg.linearize_per_frame if fresh_jacobians is None else fresh_jacobians
        for it in range(iterations):
            self.iterate(step, relinearize=it == 0 or fresh)
        return self.data.qpos.copy()

    def solve_clip(
        self, targets: ClipTargets, fps: float, progress: Callable[[int, int], None] | None = None
    ) -> np.ndarray:
        """(T, nq): frame 0 from the default pose (many iterations), then warm-started frames;
        `progress(done, total)` is called every 25 frames and at the end."""
        cfg = self.cfg
        self._quats = None
        root = targets.points[0, self.roles.index("pelvis")]
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(targets.pelvis[0]).ravel())
        self.reset(root, quat)
        out = np.empty((targets.num_frames, self.model.nq))
        dt = 1.0 / (fps * cfg.iterations)  # the per-frame speed bound split over the iterations
        for t in range(targets.num_frames):
            self.set_frame(targets, t)
            out[t] = self.solve(cfg.first_frame_iterations, dt, True) if t == 0 else self.solve(cfg.iterations, dt)
            if progress is not None and (t % 25 == 24 or t == targets.num_frames - 1):
                progress(t + 1, targets.num_frames)
        return out


@dataclass
class RefineTargets:
    """What `RefineIK` holds each frame to (T frames)."""

    qpos: np.ndarray  # (T, nq) the pose to stay near (the smoothed, grounded clip)
    soles: np.ndarray  # (T, 4, 3) left ankle sole point, left toe, right ankle sole point, right toe
    feet: np.ndarray  # (T, 2, 3, 3) left, right foot (ankle-roll link) rotations

    @property
    def num_frames(self) -> int:
        return int(self.qpos.shape[0])


class RefineIK(TaskQP):
    """The pass after smoothing: per frame, from the smoothed pose, a few iterations that hold the
    sole points and feet to their targets (locked where planted, the smoothed pose's own
    elsewhere) under the floor and self-collision bounds, moving the rest of the body as little
    as they can. Unlike `FrameIK`, the soles too are bounded by the floor: each frame starts
    afresh, so the bound cannot make them chatter."""

    def __init__(self, robot: Robot, cfg: IKConfig | None = None):
        cfg = cfg or IKConfig()
        model = ik_model(robot, cfg.collision_detection)
        foot = [robot.body_id(f"{s}_ankle_roll_link") for s in ("left", "right")]
        cost = np.zeros(model.nv)
        cost[:3] = cfg.refine_root_position_cost
        cost[3:6] = cfg.refine_root_rotation_cost
        for name, dof in zip(robot.joint_names, robot.dof_adr):
            legs = "hip" in name or "knee" in name or "ankle" in name
            cost[dof] = cfg.refine_leg_cost if legs else cfg.refine_upper_body_cost
        super().__init__(
            robot, np.repeat(foot, 2), np.array([ANKLE_SOLE_OFFSET, TOE_OFFSET] * 2), foot, cost, cfg.damping,
            joint_limit_gain=cfg.joint_limit_gain, model=model, soft_rows=ContactBounds(model, cfg),
        )  # fmt: skip
        self.cfg = cfg
        self.point_w2[:] = cfg.refine_sole_cost**2
        self.rotation_w2[:] = cfg.refine_foot_cost**2

    def refine_clip(self, targets: RefineTargets, progress: Callable[[int, int], None] | None = None) -> np.ndarray:
        """(T, nq) refined poses; `progress(done, total)` is called every 25 frames and at the end."""
        cfg = self.cfg
        quats = target_quats(targets.feet)
        out = targets.qpos.copy()
        for t in range(targets.num_frames):
            self.set_q(targets.qpos[t])
            self.reference[:] = targets.qpos[t]
            self.point_target[:] = targets.soles[t]
            self.rotation_conj[:] = quats[t]
            for it in range(cfg.refine_iterations):  # linearised as in `FrameIK.solve`
                self.iterate(cfg.refine_max_step, relinearize=it == 0 or not cfg.linearize_per_frame)
            out[t] = self.data.qpos
            if progress is not None and (t % 25 == 24 or t == targets.num_frames - 1):
                progress(t + 1, targets.num_frames)
        return out
