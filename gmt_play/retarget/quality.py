"""What a retargeted clip is checked for: tracking, foot skating, floor penetration, joint limits,
self-collision and smoothness (`QualityReport`, `assess`).

Definitions:
  * position error: distance between each mapped robot point (FK of the output) and its target
    (the scaled, grounded, contact-held human point), mean and max over points and frames, mm;
  * foot skating: horizontal speed of the two sole points the retargeter plants, under the
    ankle and under the ball of the foot (`ik.ANKLE_SOLE_OFFSET`, `ik.TOE_OFFSET`), over the
    frame pairs in which that point is within `CONTACT_HEIGHT` of the floor in both frames,
    cm/s (mean over those samples, and max);
  * penetration: depth of the lowest collision geom (group 3) below z = 0 over the clip, mm (0
    when nothing goes below the floor);
  * joint-limit hits: (frame, joint) pairs within `LIMIT_TOL` of a limit, and frames with any;
    `max_limit_violation` (rad) is how far the worst joint is outside its range (<= 0: none);
  * self-collision frames: frames with a contact between two robot geoms on the same robot
    built with self-collision on (`ModelOptions(self_collision=True)`: adjacent links and the
    pairs that touch at rest excluded, as in the model);
  * jerk: mean |d³q/dt³| over frames and joints, rad/s³ (finite differences).
What the source brings, in `extra` (set by `retarget`): `source_foot_skating_cm_s`, the skating
measure on the human's own foot joints (`source_skating`), and `source_self_collision_frames`,
the frames in which the scaled source pose puts a limb inside the body
(`collision.source_self_collision`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from functools import lru_cache

import mujoco
import numpy as np

from gmt_play.motion.kinematics import collision_geoms
from gmt_play.motion.motion import Motion
from gmt_play.retarget.ik import ANKLE_SOLE_OFFSET, TOE_OFFSET, point_ids
from gmt_play.robot.mjcf import ModelOptions
from gmt_play.robot.robot import Robot, load_robot

CONTACT_HEIGHT = 0.01  # m: a sole point this close to the floor counts as touching it
LIMIT_TOL = 1e-3  # rad: a joint this close to a limit counts as at the limit


@dataclass
class QualityReport:
    name: str
    frames: int
    fps: float
    dof: int
    position_error_mean_mm: float
    position_error_max_mm: float
    position_error_by_role_mm: dict[str, float]
    foot_skating_mean_cm_s: float
    foot_skating_max_cm_s: float
    foot_contact_fraction: float  # share of (frame, sole point) samples touching the floor
    penetration_mm: float
    joint_limit_hits: int
    joint_limit_hit_frames: int
    max_limit_violation: float
    self_collision_frames: int  # -1 when not checked
    jerk_mean: float  # rad/s³
    ik_seconds: float = float("nan")
    seconds: float = float("nan")  # the whole retarget() call
    extra: dict = field(default_factory=dict)

    @property
    def ik_frames_per_s(self) -> float:
        return self.frames / self.ik_seconds if self.ik_seconds > 0 else float("nan")

    def to_dict(self) -> dict:
        out = asdict(self)
        out["ik_frames_per_s"] = self.ik_frames_per_s
        out["frames_per_s"] = self.frames / self.seconds if self.seconds > 0 else float("nan")
        return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in out.items()}


def motion_qpos(robot: Robot, motion: Motion) -> np.ndarray:
    q = np.zeros((motion.num_frames, robot.model.nq))
    q[:, :3] = motion.root_pos
    q[:, 3:7] = motion.root_quat_wxyz
    q[:, robot.qpos_adr] = motion.joint_pos
    return q


@dataclass
class ClipKinematics:
    """Forward kinematics of every frame of a clip, from one pass (`clip_kinematics`)."""

    body_pos: np.ndarray  # (T, nbody, 3)
    body_rot: np.ndarray  # (T, nbody, 3, 3)
    body_quat: np.ndarray  # (T, nbody, 4) w, x, y, z
    geom_bottom: np.ndarray  # (T, G) lowest z of each collision geom (`geoms`)
    geoms: np.ndarray  # (G,) the robot's collision geoms

    def points(self, bodies: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """(T, K, 3) world positions of body-frame points (K bodies, (K, 3) offsets)."""
        return self.body_pos[:, bodies] + np.einsum("tkij,kj->tki", self.body_rot[:, bodies], offsets)

    def lowest(self, geoms: np.ndarray | None = None) -> np.ndarray:
        """(T,) lowest z of `geoms` (default: all collision geoms)."""
        cols = slice(None) if geoms is None else np.searchsorted(self.geoms, geoms)
        return self.geom_bottom[:, cols].min(axis=1)


def clip_kinematics(robot: Robot, qpos: np.ndarray) -> ClipKinematics:
    """One `mj_kinematics` per frame, everything else vectorised over the clip afterwards."""
    model = robot.model
    data = mujoco.MjData(model)
    n = qpos.shape[0]
    geoms = collision_geoms(model)
    pos, rot, quat = np.empty((n, model.nbody, 3)), np.empty((n, model.nbody, 9)), np.empty((n, model.nbody, 4))
    gz, gaxis = np.empty((n, model.ngeom)), np.empty((n, model.ngeom))
    for t in range(n):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        pos[t], rot[t], quat[t] = data.xpos, data.xmat, data.xquat
        gz[t], gaxis[t] = data.geom_xpos[:, 2], data.geom_xmat[:, 8]
    # Lowest point: a capsule's lower end (its axis is the geom's z), any other geom's bounding
    # sphere, as `kinematics.geom_bottoms` computes it frame by frame.
    capsule = model.geom_type[geoms] == int(mujoco.mjtGeom.mjGEOM_CAPSULE)
    half = np.where(capsule, model.geom_size[geoms, 1], 0.0)
    bottom = gz[:, geoms] - np.abs(gaxis[:, geoms]) * half - model.geom_size[geoms, 0]
    return ClipKinematics(pos, rot.reshape(n, -1, 3, 3), quat, bottom, geoms)


SOLE_BODIES = tuple(f"{s}_ankle_roll_link" for s in ("left", "right") for _ in range(2))
SOLE_OFFSETS = np.array([ANKLE_SOLE_OFFSET, TOE_OFFSET] * 2, dtype=np.float64)


def sole_points(robot: Robot, qpos: np.ndarray, fk: ClipKinematics | None = None) -> np.ndarray:
    """(T, 4, 3): left ankle sole point, left toe, right ankle sole point, right toe."""
    fk = fk or clip_kinematics(robot, qpos)
    return fk.points(np.array([robot.body_id(b) for b in SOLE_BODIES]), SOLE_OFFSETS)


def skating(soles: np.ndarray, fps: float) -> tuple[float, float, float]:
    """(mean, max) horizontal speed in cm/s of sole points touching the floor, and the touch share."""
    touching = soles[:, :, 2] < CONTACT_HEIGHT  # (T, P)
    pairs = touching[1:] & touching[:-1]
    speed = np.linalg.norm(np.diff(soles[:, :, :2], axis=0), axis=-1) * fps
    if not pairs.any():
        return 0.0, 0.0, float(touching.mean())
    return 100.0 * float(speed[pairs].mean()), 100.0 * float(speed[pairs].max()), float(touching.mean())


def source_skating(human_feet: np.ndarray, rest: np.ndarray, scale: float, fps: float) -> float:
    """The same skating measure on the human's own foot joints (T, P, 3), each height taken above
    its resting height `rest` (P,) and speeds times the legs' `scale`: what the source brings,
    for comparison (generated and captured clips slide their feet too)."""
    soles = np.asarray(human_feet, dtype=np.float64) * np.array([scale, scale, 1.0])
    soles[:, :, 2] = human_feet[:, :, 2] - rest
    return skating(soles, fps)[0]


@lru_cache(maxsize=4)
def self_collision_model(variant: str) -> mujoco.MjModel:
    opts = ModelOptions(variant=variant, actuators="none", self_collision=True, floor=False)
    return load_robot(variant, options=opts).model


def self_collision_frames(variant: str, qpos: np.ndarray) -> int:
    """Frames in which two robot geoms touch (the model has no floor, so every contact counts)."""
    model = self_collision_model(variant)
    data = mujoco.MjData(model)
    count = 0
    for t in range(qpos.shape[0]):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        mujoco.mj_collision(model, data)  # the contacts mj_forward would find, without the dynamics
        if data.ncon and np.any(data.contact.dist[: data.ncon] < 0):
            count += 1
    return count


def jerk(joint_pos: np.ndarray, fps: float) -> float:
    if joint_pos.shape[0] < 4:
        return 0.0
    return float(np.abs(np.diff(joint_pos, n=3, axis=0)).mean() * fps**3)


def assess(
    robot: Robot,
    motion: Motion,
    roles: Sequence[str],
    targets: np.ndarray,
    self_collision: bool = True,
    ik_seconds: float = float("nan"),
) -> QualityReport:
    """Measure a retargeted clip against the targets it was solved for (targets (T, K, 3), `roles` order)."""
    qpos = motion_qpos(robot, motion)
    fk = clip_kinematics(robot, qpos)  # one FK pass for every measure
    points = fk.points(*point_ids(robot, roles))
    soles = sole_points(robot, qpos, fk)
    lowest = float(fk.lowest().min())
    err = np.linalg.norm(points - targets, axis=-1)  # (T, K)
    skate_mean, skate_max, touch = skating(soles, motion.fps)
    lo, hi = robot.joint_ranges.T
    q = motion.joint_pos
    at_limit = (q <= lo + LIMIT_TOL) | (q >= hi - LIMIT_TOL)
    violation = float(np.max(np.maximum(lo - q, q - hi)))
    return QualityReport(
        name=motion.name,
        frames=motion.num_frames,
        fps=motion.fps,
        dof=motion.dof,
        position_error_mean_mm=1e3 * float(err.mean()),
        position_error_max_mm=1e3 * float(err.max()),
        position_error_by_role_mm={r: round(1e3 * float(err[:, k].mean()), 2) for k, r in enumerate(roles)},
        foot_skating_mean_cm_s=skate_mean,
        foot_skating_max_cm_s=skate_max,
        foot_contact_fraction=touch,
        penetration_mm=1e3 * max(0.0, -lowest),
        joint_limit_hits=int(at_limit.sum()),
        joint_limit_hit_frames=int(at_limit.any(axis=1).sum()),
        max_limit_violation=violation,
        self_collision_frames=self_collision_frames(motion.joint_set, qpos) if self_collision else -1,
        jerk_mean=jerk(q, motion.fps),
        ik_seconds=ik_seconds,
    )
