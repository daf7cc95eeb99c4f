"""Per-frame whole-body IK on the built-in G1 for retargeting (mink + daqp).

Which robot point each canonical human role maps to (`ROLE_POINTS`), the canonical skeleton tree
used for per-bone scaling (`ROLE_PARENT`), and `FrameIK`: one mink `Configuration`, one set of
tasks and limits built once per clip, then re-targeted and solved a fixed few iterations per
frame from the previous frame's solution (warm start).

Tasks, all in one weighted least-squares QP per iteration:
  * `PointsTask`: every mapped point at once (one task, one stacked 3K x nv Jacobian): cheaper
    than one mink `FrameTask` per body, which would also compute SE(3) logs we do not need;
  * `OrientationTask` on the pelvis, the torso and the feet (per-axis costs in the body frame, so
    the pelvis can be held in yaw and roll while its pitch is left to the points, and a planted
    foot held flat);
  * mink `PostureTask` toward the GMT default pose (regulariser for what the points leave free:
    arm twist when an arm is straight, the 29-DoF wrists).
Limits: mink `ConfigurationLimit` (joint ranges) and `VelocityLimit` (joint speed), `FloorLimit`
(no geom below the floor) and mink's `CollisionAvoidanceLimit` for forearms vs trunk and thighs.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import mink
import mujoco
import numpy as np

from gmt_play.motion.synth import SOLE_DEPTH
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


def world_points(data: mujoco.MjData, bodies: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(K, 3) world positions of body-frame points after mj_kinematics."""
    rot = data.xmat[bodies].reshape(-1, 3, 3)
    return data.xpos[bodies] + np.einsum("kij,kj->ki", rot, offsets)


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
    max_joint_speed: float = 20.0  # rad/s, a guard against IK flips (not a motor model)
    avoid_self_collision: bool = True  # forearms / hands vs pelvis, torso, thighs (`arm_collision_limit`)
    collision_margin: float = 0.005  # m kept between those geoms
    collision_detection: float = 0.03  # m: pairs closer than this are constrained
    collision_gain: float = 0.85
    nominal_fps: float = 50.0  # the frame rate the collision gain is scaled for
    solver: str = "daqp"

    def cost_of(self, role: str) -> float:
        return self.point_costs.get(role.removeprefix("left_").removeprefix("right_"), 0.0)


class PointsTask(mink.Task):
    """World positions of K body-frame points, stacked into one 3K-row task.

    Error and Jacobian come from one pass (`compute_qp_residual`), with preallocated buffers:
    the per-iteration cost is K `mj_jac` calls and a few vector operations.
    """

    def __init__(self, model: mujoco.MjModel, bodies: np.ndarray, offsets: np.ndarray, costs: np.ndarray):
        k = len(bodies)
        super().__init__(cost=np.repeat(np.asarray(costs, dtype=np.float64), 3), gain=1.0, lm_damping=0.0)
        self.k = 3 * k
        self.bodies = bodies
        self.offsets = offsets
        self.target = np.zeros((k, 3))
        self._jac = np.zeros((3 * k, model.nv))

    def set_target(self, points: np.ndarray) -> None:
        self.target[:] = points

    def _points(self, configuration: mink.Configuration) -> np.ndarray:
        return world_points(configuration.data, self.bodies, self.offsets)

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        return (self._points(configuration) - self.target).ravel()

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        return self._jacobian(configuration, self._points(configuration))

    def _jacobian(self, configuration: mink.Configuration, points: np.ndarray) -> np.ndarray:
        model, data = configuration.model, configuration.data
        for i, body in enumerate(self.bodies):
            mujoco.mj_jac(model, data, self._jac[3 * i : 3 * i + 3], None, points[i], int(body))
        return self._jac

    def compute_qp_residual(self, configuration: mink.Configuration):
        points = self._points(configuration)
        error = (points - self.target).ravel()
        return self._weighted_residual(error, self._jacobian(configuration, points))


class OrientationTask(mink.Task):
    """One body's orientation; error = log(R_target^T R_body), a body-frame rotation vector.

    The Jacobian is R_body^T times the angular Jacobian (the log's own Jacobian is ~identity for
    the small errors a warm-started frame has), so costs act per body axis (roll, pitch, yaw).
    """

    k: int = 3

    def __init__(self, model: mujoco.MjModel, body: str, cost: Sequence[float]):
        super().__init__(cost=np.asarray(cost, dtype=np.float64).copy(), gain=1.0, lm_damping=0.0)
        self.body_id = model.body(body).id
        self.target_mat = np.eye(3)
        self._jacr = np.zeros((3, model.nv))

    def set_target(self, rot: np.ndarray) -> None:
        self.target_mat[:] = rot

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        rot = configuration.data.xmat[self.body_id].reshape(3, 3)
        return rotation_log(self.target_mat.T @ rot)

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        model, data = configuration.model, configuration.data
        mujoco.mj_jacBody(model, data, None, self._jacr, self.body_id)
        return data.xmat[self.body_id].reshape(3, 3).T @ self._jacr


def rotation_log(r: np.ndarray) -> np.ndarray:
    """Rotation vector of a 3x3 rotation matrix (axis * angle)."""
    cos = min(max((r[0, 0] + r[1, 1] + r[2, 2] - 1.0) * 0.5, -1.0), 1.0)
    angle = np.arccos(cos)
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    s = np.sin(angle)
    if s < 1e-6:
        if cos > 0:  # ~identity: log ≈ vee(R - R^T) / 2
            return 0.5 * w
        # ~pi: axis from the diagonal (rare: a target turned away by half a turn)
        axis = np.sqrt(np.maximum((np.diag(r) + 1.0) * 0.5, 0.0))
        i = int(np.argmax(axis))
        axis = (r[:, i] + (np.arange(3) == i)) / (2.0 * axis[i] + 1e-12)
        return angle * axis / np.linalg.norm(axis)
    return (0.5 * angle / s) * w


def collision_geoms(model: mujoco.MjModel) -> np.ndarray:
    """The robot's collision geoms (group 3, not the world's floor)."""
    return np.flatnonzero((model.geom_group == 3) & (model.geom_bodyid > 0))


def geom_lowest_points(model: mujoco.MjModel, data: mujoco.MjData, geoms: np.ndarray) -> np.ndarray:
    """(G, 3) the lowest point of each geom: capsules exactly, anything else by its bounding sphere
    (the same rule as `kinematics.lowest_geom_z`)."""
    pos = data.geom_xpos[geoms]
    radius = model.geom_size[geoms, 0]
    axis = data.geom_xmat[geoms].reshape(-1, 3, 3)[:, :, 2] * model.geom_size[geoms, 1][:, None]
    capsule = model.geom_type[geoms] == mujoco.mjtGeom.mjGEOM_CAPSULE
    end = np.where((axis[:, 2] > 0)[:, None], -axis, axis)  # the end that points down
    out = pos + np.where(capsule[:, None], end, 0.0)
    out[:, 2] -= radius
    return out


class FloorLimit(mink.Limit):
    """No collision geom below the floor (z = 0): for every geom whose lowest point is within
    `detection` of it, the linearised lowest point stays above it, -J_z Δq <= gain (z - margin).

    Cheaper than mink's `CollisionAvoidanceLimit` against a floor geom (one vectorised lowest
    point per geom, a Jacobian only for the few near the floor), and it keeps a kneeling or
    crawling source's knees and hands on the floor instead of in it.
    """

    def __init__(
        self, model: mujoco.MjModel, geoms: np.ndarray, margin: float = 0.0, detection: float = 0.03, gain: float = 0.85
    ):
        self.model = model
        self.geoms = np.asarray(geoms)
        self.bodies = model.geom_bodyid[self.geoms]
        self.margin, self.detection, self.gain = margin, detection, gain
        self._jac = np.zeros((3, model.nv))

    def compute_qp_inequalities(self, configuration: mink.Configuration, dt: float) -> mink.Constraint:
        del dt  # a position bound
        model, data = self.model, configuration.data
        low = geom_lowest_points(model, data, self.geoms)
        near = np.flatnonzero(low[:, 2] < self.detection)
        if near.size == 0:
            return mink.Constraint()
        rows = np.empty((near.size, model.nv))
        for row, i in enumerate(near):
            mujoco.mj_jac(model, data, self._jac, None, low[i], int(self.bodies[i]))
            rows[row] = -self._jac[2]
        return mink.Constraint(G=rows, h=self.gain * (low[near, 2] - self.margin))


def _posture_cost(robot: Robot, cfg: IKConfig) -> np.ndarray:
    cost = np.zeros(robot.model.nv)
    for name, dof in zip(robot.joint_names, robot.dof_adr):
        if "hip" in name or "knee" in name or "ankle" in name:
            cost[dof] = cfg.posture_leg_cost
        elif "waist" in name:
            cost[dof] = cfg.posture_waist_cost
        elif "wrist" in name:
            cost[dof] = cfg.posture_wrist_cost
        else:
            cost[dof] = cfg.posture_arm_cost
    return cost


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


def arm_collision_limit(robot: Robot, cfg: IKConfig) -> mink.CollisionAvoidanceLimit:
    """Forearms and hands kept off the pelvis, torso and thighs (mink's collision avoidance).

    The G1's hips are wide for its height, so a human hand hanging beside the thigh lands in
    the robot's hip capsule. Only these pairs: the rest of the robot rarely meets itself in
    human motion, and each pair costs a distance query per iteration. The model must be built
    with self-collision on (`ModelOptions(self_collision=True)`): mink skips pairs whose
    contype / conaffinity bits cannot collide.
    """
    model = robot.model

    def geoms(*bodies: str) -> list[int]:
        ids = [robot.body_id(b) for b in bodies]
        return [int(g) for g in np.flatnonzero((model.geom_group == 3) & np.isin(model.geom_bodyid, ids))]

    sides = ("left", "right")
    arms = geoms(*(f"{s}_{b}" for s in sides for b in ("elbow_link", "wrist_pitch_link", "wrist_yaw_link")))
    trunk = geoms(
        "pelvis", "torso_link", *(f"{s}_{b}" for s in sides for b in ("hip_roll_link", "hip_yaw_link", "knee_link"))
    )
    # mink's bound is gain * (distance - minimum) / dt on a displacement (v * dt): a gain of
    # `collision_gain * dt` makes it the usual "close at most this share of the gap per step".
    dt = 1.0 / (cfg.nominal_fps * cfg.iterations)
    return mink.CollisionAvoidanceLimit(
        model, [(arms, trunk)], gain=cfg.collision_gain * dt,
        minimum_distance_from_collisions=cfg.collision_margin, collision_detection_distance=cfg.collision_detection,
    )  # fmt: skip


class FrameIK:
    """Reusable per-frame IK: build once, then `set_frame(...)` and `solve(...)` each frame, each
    solve starting from the previous frame's solution."""

    def __init__(self, robot: Robot, roles: Sequence[str], cfg: IKConfig | None = None):
        self.robot = robot
        self.cfg = cfg = cfg or IKConfig()
        self.roles = tuple(roles)
        model = robot.model
        self.configuration = mink.Configuration(model)
        bodies, offsets = point_ids(robot, self.roles)
        self.points = PointsTask(model, bodies, offsets, np.array([cfg.cost_of(r) for r in self.roles]))
        self.pelvis = OrientationTask(model, "pelvis", cfg.pelvis_orientation_cost)
        self.torso = OrientationTask(model, "torso_link", cfg.torso_orientation_cost)
        self.feet = [OrientationTask(model, f"{s}_ankle_roll_link", (0.0, 0.0, 0.0)) for s in ("left", "right")]
        self.posture = mink.PostureTask(model, cost=_posture_cost(robot, cfg))
        self.q_default = default_qpos(robot)
        self.posture.set_target(self.q_default)
        self.tasks: list[mink.Task] = [self.points, self.pelvis, self.torso, *self.feet, self.posture]
        self.joint_limit = mink.ConfigurationLimit(model)
        speed = {name: cfg.max_joint_speed for name in robot.joint_names}
        # The soles are left out: their targets put them on the floor already, and a floor
        # bound active on a planted sole every iteration makes the ankles chatter.
        feet = [robot.body_id(f"{s}_ankle_roll_link") for s in ("left", "right")]
        geoms = collision_geoms(model)
        self.floor = FloorLimit(model, geoms[~np.isin(model.geom_bodyid[geoms], feet)])
        self.limits: list[mink.Limit] = [self.joint_limit, mink.VelocityLimit(model, speed), self.floor]
        if cfg.avoid_self_collision:
            self.limits.append(arm_collision_limit(robot, cfg))
        self.fallbacks = 0  # iterations solved without the floor / collision bounds (infeasible QP)

    def reset(self, root_pos: np.ndarray, root_quat_wxyz: np.ndarray) -> None:
        """Start from the default pose, placed at the given root pose."""
        q = self.q_default.copy()
        q[:3] = root_pos
        q[3:7] = root_quat_wxyz
        self.configuration.update(q)

    def set_frame(self, targets: ClipTargets, t: int) -> None:
        self.points.set_target(targets.points[t])
        self.points.cost.reshape(-1, 3)[:] = targets.point_costs[t][:, None]
        self.pelvis.set_target(targets.pelvis[t])
        self.torso.set_target(targets.torso[t])
        for i, task in enumerate(self.feet):
            task.set_target(targets.feet[t, i])
            task.cost[:] = targets.foot_costs[t, i]

    def solve(self, iterations: int, dt: float) -> np.ndarray:
        """Run `iterations` QP steps; the per-step speed bound is dt long (dt = frame time / iterations).

        Frame 0 too runs under the speed bound: its many iterations from the default pose then
        move in small steps, which the linearised collision bounds need (a large first step could
        carry a hand into a thigh, and the collision limit only stops pairs from getting deeper).
        """
        conf, cfg = self.configuration, self.cfg
        for _ in range(iterations):
            try:
                v = mink.solve_ik(conf, self.tasks, dt, cfg.solver, damping=cfg.damping, limits=self.limits)
            except mink.NoSolutionFound:
                # The floor and collision bounds together can be infeasible for a step (a hand
                # wedged between thigh and floor): take it under the joint bounds alone.
                self.fallbacks += 1
                v = mink.solve_ik(conf, self.tasks, dt, cfg.solver, damping=cfg.damping, limits=self.limits[:2])
            conf.integrate_inplace(v, dt)
        return conf.q.copy()

    def solve_clip(
        self, targets: ClipTargets, fps: float, progress: Callable[[int, int], None] | None = None
    ) -> np.ndarray:
        """(T, nq): frame 0 from the default pose (many iterations), then warm-started frames;
        `progress(done, total)` is called every 25 frames and at the end."""
        cfg = self.cfg
        root = targets.points[0, self.roles.index("pelvis")]
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(targets.pelvis[0]).ravel())
        self.reset(root, quat)
        out = np.empty((targets.num_frames, self.robot.model.nq))
        dt = 1.0 / (fps * cfg.iterations)  # the per-frame speed bound split over the iterations
        for t in range(targets.num_frames):
            self.set_frame(targets, t)
            out[t] = self.solve(cfg.first_frame_iterations if t == 0 else cfg.iterations, dt)
            if progress is not None and (t % 25 == 24 or t == targets.num_frames - 1):
                progress(t + 1, targets.num_frames)
        return out
