"""Keyframe-to-motion synthesis: smooth targets plus per-frame whole-body IK on the built-in G1.

A clip is a `ClipSpec`: where the feet stand and when they step, the pelvis height and
orientation, a centre-of-mass (CoM) offset, optional hand positions and joint-space posture
offsets. Each is a `Track` of keyframes blended with minimum-jerk curves, plus optional smooth
`Oscillation`s for the periodic parts (breathing, waving, circling). `synthesize` turns the spec
into per-frame targets, solves IK frame by frame (warm-started from the previous frame) and
returns a 23-DoF `Motion`; `assess` measures what the shipped-motion checks care about.

IK tasks per frame (all solved together as one weighted least-squares QP with joint limits, by
the shared `motion.ik.TaskQP`, iterated to convergence):
  * both feet: the ankle-roll body origins' positions and the bodies' orientations, highest
    weight; stance feet are flat with the sole on z = 0, swing feet follow a lift-and-place curve;
  * pelvis: its orientation, plus its origin's world-frame height (and x/y in "pelvis" balance
    mode) as a point task with a cost per world axis;
  * balance, "com" mode: the CoM on x/y only, following the support path (over the stance
    foot, between the feet in double support), so quasi-static clips are statically balanced;
    "pelvis" mode (walking): frame 0 is solved like that, then the pelvis follows the
    same path, shifted by its frame-0 offset from the CoM. Holding the CoM exactly on a smooth
    path makes the pelvis surge and stall as the swing leg's mass moves forward; a walking
    pelvis should move smoothly, and the CoM then stays within a centimetre or two of the path;
  * hands: positions of the `key_*_hand` sites, when the spec has them;
  * posture: a regulariser toward the GMT default pose plus the spec's offsets (resolves the
    remaining redundancy: waist, arms, knee direction);
  * joint limits with a small margin keep every joint inside its range.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np

from gmt_play import quat
from gmt_play.motion.ik import TaskQP, posture_costs
from gmt_play.motion.kinematics import SOLE_DEPTH, collision_geoms, geom_bottoms
from gmt_play.motion.motion import Motion
from gmt_play.motion.smoothing import gaussian_smooth, minimum_jerk
from gmt_play.robot.mjcf import ModelOptions
from gmt_play.robot.presets import get_preset
from gmt_play.robot.robot import Robot, load_robot

FEET = ("left", "right")
FOOT_BODIES = {"left": "left_ankle_roll_link", "right": "right_ankle_roll_link"}
# Where the CoM goes over a foot, ahead of the ankle-roll origin: inside the sole (-6..13.5 cm),
# a little behind its middle, like a standing human's centre of pressure.
COM_AHEAD_OF_ANKLE = 0.03


def _ramp_envelope(t: np.ndarray, start: float, end: float, ramp: float) -> np.ndarray:
    """1 inside [start, end], fading in and out over `ramp` seconds with minimum-jerk edges."""
    if ramp <= 0:
        return ((t >= start) & (t <= end)).astype(np.float64)
    return minimum_jerk((t - start) / ramp) * minimum_jerk((end - t) / ramp)


@dataclass(frozen=True)
class Oscillation:
    """amplitude · sin(2π·freq·(t - start) + phase), faded in/out so it starts and stops smoothly."""

    amplitude: tuple[float, ...]
    freq: float  # Hz
    phase: float = 0.0  # rad
    start: float = 0.0
    end: float = math.inf
    ramp: float = 0.5  # seconds of fade at each end


@dataclass(frozen=True)
class Track:
    """A vector signal over time: keyframes blended by minimum jerk, plus oscillations.

    Before the first key and after the last the value is held. Minimum-jerk blending stops at
    every key (zero velocity), which is what pose-to-pose motion wants; periodic motion comes
    from the oscillations instead, so it does not stutter.
    """

    keys: tuple[tuple[float, tuple[float, ...]], ...]
    oscillations: tuple[Oscillation, ...] = ()

    @property
    def dim(self) -> int:
        return len(self.keys[0][1])

    def __call__(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)
        times = np.array([k[0] for k in self.keys])
        values = np.array([k[1] for k in self.keys], dtype=np.float64)
        if np.any(np.diff(times) <= 0):
            raise ValueError(f"track key times must increase, got {times.tolist()}")
        if len(times) == 1:
            out = np.broadcast_to(values[0], (t.size, values.shape[1])).copy()
        else:
            i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
            s = minimum_jerk((t - times[i]) / (times[i + 1] - times[i]))
            out = values[i] + s[:, None] * (values[i + 1] - values[i])
        for osc in self.oscillations:
            wave = np.sin(2 * np.pi * osc.freq * (t - osc.start) + osc.phase)
            env = _ramp_envelope(t, osc.start, osc.end, osc.ramp)
            out += (wave * env)[:, None] * np.asarray(osc.amplitude, dtype=np.float64)
        return out


def constant(*value: float) -> Track:
    return Track(keys=((0.0, tuple(value)),))


@dataclass(frozen=True)
class FootPose:
    """Where a flat foot stands: ankle-roll origin x, y (world) and heading."""

    x: float
    y: float
    yaw: float = 0.0

    def array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.yaw])


@dataclass(frozen=True)
class Step:
    """One foot lifts at `start`, lands flat at `to` at `end`."""

    foot: str  # "left" or "right"
    start: float
    end: float
    to: FootPose
    height: float = 0.08  # peak sole clearance, m


@dataclass(frozen=True)
class HandTarget:
    site: str  # "key_left_hand" or "key_right_hand"
    track: Track  # world position (3,)
    cost: float = 30.0
    # (1,) cost multiplier in [0, 1]: lets a hand task fade in once the posture keys have brought
    # the arm near its target (joint-space raises follow natural arcs; a straight hand path does not).
    weight: Track | None = None


@dataclass(frozen=True)
class ClipSpec:
    name: str
    description: str
    duration: float  # seconds
    feet: tuple[FootPose, FootPose]  # left, right at t = 0
    pelvis_height: Track  # (1,) world z of the pelvis origin
    steps: tuple[Step, ...] = ()
    pelvis_rpy: Track = field(default_factory=lambda: constant(0.0, 0.0, 0.0))  # yaw is added to the feet's heading
    com_offset: Track = field(default_factory=lambda: constant(0.0, 0.0))  # world x/y added to the support point
    hands: tuple[HandTarget, ...] = ()
    posture: Track | None = None  # (23,) offsets from the GMT default pose
    com_inset: float = 0.07  # single support: CoM this far inside the stance foot's centre (toward the midline)
    com_smoothing: float = 0.08  # σ (s) of the Gaussian that rounds the support path into a CoM path
    weight_shift: float = 0.5  # seconds to move the CoM onto the first stance foot before the first lift
    balance: str = "com"  # which point follows the support path: "com" or "pelvis" (see module doc)
    fps: float = 50.0


@dataclass(frozen=True)
class IKConfig:
    foot_position_cost: float = 200.0
    foot_orientation_cost: float = 60.0
    pelvis_height_cost: float = 40.0
    pelvis_xy_cost: float = 40.0  # "pelvis" balance mode
    pelvis_orientation_cost: float = 10.0
    com_cost: float = 40.0
    posture_leg_cost: float = 0.05
    posture_waist_cost: float = 2.0
    posture_arm_cost: float = 0.5
    damping: float = 1e-4
    limit_margin: float = 0.01  # rad kept away from every joint limit
    joint_limit_gain: float = 0.95  # share of the way to a (margin-reduced) limit one iteration may go
    iterations: int = 30  # per frame, warm-started
    first_frame_iterations: int = 300
    tolerance: float = 1e-7  # stop a frame's iterations when the largest update is below this


@dataclass
class Targets:
    """Per-frame targets for every task, from a ClipSpec."""

    times: np.ndarray  # (T,)
    foot_pos: np.ndarray  # (T, 2, 3) ankle-roll origins, left then right
    foot_yaw: np.ndarray  # (T, 2)
    stance: np.ndarray  # (T, 2) bool: the foot is planted
    pelvis_z: np.ndarray  # (T,)
    pelvis_quat: np.ndarray  # (T, 4) wxyz
    com_xy: np.ndarray  # (T, 2) support path: for the CoM, or the pelvis (shifted) in "pelvis" mode
    heading: np.ndarray  # (T,) pelvis yaw from the feet, before the spec's yaw offset
    balance: str
    hands: dict[str, np.ndarray]  # site -> (T, 3)
    hand_costs: dict[str, np.ndarray]  # site -> (T,) position cost
    posture: np.ndarray  # (T, J) joint targets


def _rot2(yaw: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate 2-D vectors v (..., 2) by yaw (...)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


def foot_trajectory(start: FootPose, steps: Sequence[Step], times: np.ndarray, lift_delay: float = 0.15):
    """(pos (T,3), yaw (T,), stance (T,)) of one foot: held between steps, lift-and-place during them.

    Horizontal motion waits `lift_delay` of the swing at each end, so the foot leaves and reaches
    the ground vertically instead of scuffing; height is a raised cosine with zero vertical speed
    at lift-off and touch-down.
    """
    pose = start.array()
    xy_yaw = np.broadcast_to(pose, (times.size, 3)).copy()
    lift = np.zeros(times.size)
    stance = np.ones(times.size, dtype=bool)
    for step in sorted(steps, key=lambda s: s.start):
        target = step.to.array()
        s = np.clip((times - step.start) / (step.end - step.start), 0.0, 1.0)
        blend = minimum_jerk((s - lift_delay) / (1.0 - 2.0 * lift_delay))
        after = times >= step.start
        xy_yaw[after] = pose + blend[after, None] * (target - pose)
        lift += step.height * 0.5 * (1.0 - np.cos(2.0 * np.pi * s))
        stance &= ~((times > step.start) & (times < step.end))
        pose = target
    pos = np.column_stack([xy_yaw[:, :2], SOLE_DEPTH + lift])
    return pos, xy_yaw[:, 2], stance


def support_path(
    foot_pos: np.ndarray, foot_yaw: np.ndarray, stance: np.ndarray, inset: float, shift_frames: int
) -> np.ndarray:
    """(T, 2) where the CoM should be before smoothing, like a walking pattern's ZMP reference.

    Single support: over the stance foot, `inset` inside its centre. Double support between two
    single supports: moving from one to the next (weight transfer). Standing before the first
    (after the last) step: between the feet, shifting over `shift_frames` onto the first stance
    foot before it lifts (back to the middle after the last landing).
    """
    n = foot_pos.shape[0]
    centre = foot_pos[:, :, :2] + _rot2(foot_yaw, np.array([COM_AHEAD_OF_ANKLE, 0.0]))
    # Inward is -y in the left foot's frame and +y in the right foot's.
    inward = _rot2(foot_yaw, np.array([[0.0, -inset], [0.0, inset]]))
    single = centre + inward
    mid = centre.mean(axis=1)
    out = mid.copy()
    only = [stance[:, 0] & ~stance[:, 1], stance[:, 1] & ~stance[:, 0]]
    for i in range(2):
        out[only[i]] = single[only[i], i]
    double = ~(only[0] | only[1])
    runs = np.flatnonzero(np.diff(np.concatenate([[0], double.astype(np.int8), [0]]))).reshape(-1, 2)
    for i0, i1 in runs:
        before = out[i0 - 1] if i0 > 0 else None
        after = out[i1] if i1 < n else None
        if before is not None and after is not None:
            s = minimum_jerk(np.arange(1, i1 - i0 + 1) / (i1 - i0 + 1))
            out[i0:i1] = before + s[:, None] * (after - before)
        elif after is not None:
            k = min(i1 - i0, shift_frames)
            s = minimum_jerk(np.arange(1, k + 1) / (k + 1))
            out[i1 - k : i1] = mid[i1 - k : i1] + s[:, None] * (after - mid[i1 - k : i1])
        elif before is not None:
            k = min(i1 - i0, shift_frames)
            s = minimum_jerk(np.arange(1, k + 1) / (k + 1))
            out[i0 : i0 + k] = before + s[:, None] * (mid[i0 : i0 + k] - before)
    return out


def build_targets(robot: Robot, spec: ClipSpec) -> Targets:
    n = int(round(spec.duration * spec.fps)) + 1
    times = np.arange(n) / spec.fps
    feet = [
        foot_trajectory(spec.feet[i], [s for s in spec.steps if s.foot == side], times) for i, side in enumerate(FEET)
    ]
    foot_pos = np.stack([f[0] for f in feet], axis=1)
    foot_yaw = np.stack([f[1] for f in feet], axis=1)
    stance = np.stack([f[2] for f in feet], axis=1)
    if not np.all(stance.any(axis=1)):
        raise ValueError(f"{spec.name}: some frames have both feet in the air (the clips keep one foot down)")
    if spec.balance not in ("com", "pelvis"):
        raise ValueError(f"{spec.name}: balance must be 'com' or 'pelvis', got {spec.balance!r}")
    sigma = spec.com_smoothing * spec.fps
    com_xy = gaussian_smooth(
        support_path(foot_pos, foot_yaw, stance, spec.com_inset, round(spec.weight_shift * spec.fps)), sigma
    ) + spec.com_offset(times)
    # The pelvis faces where the feet face (smoothed like the CoM, so it turns ahead of the steps).
    heading = gaussian_smooth(foot_yaw.mean(axis=1), sigma)
    rpy = spec.pelvis_rpy(times)
    pelvis_quat = quat.from_euler_xyz(rpy[:, 0], rpy[:, 1], heading + rpy[:, 2])

    preset = get_preset("gmt")
    default = preset.array("default_pos", robot.joint_names)
    offsets = spec.posture(times) if spec.posture is not None else np.zeros((n, robot.nj))
    lo, hi = robot.joint_ranges.T
    return Targets(
        times=times,
        foot_pos=foot_pos,
        foot_yaw=foot_yaw,
        stance=stance,
        pelvis_z=spec.pelvis_height(times)[:, 0],
        pelvis_quat=pelvis_quat,
        com_xy=com_xy,
        heading=heading,
        balance=spec.balance,
        hands={h.site: h.track(times) for h in spec.hands},
        hand_costs={
            h.site: h.cost * (np.clip(h.weight(times)[:, 0], 0.0, 1.0) if h.weight is not None else np.ones(n))
            for h in spec.hands
        },
        posture=np.clip(default + offsets, lo, hi),
    )


def solve_ik(robot: Robot, targets: Targets, cfg: IKConfig) -> np.ndarray:
    """(T, nq) configurations, one differential-IK solve to convergence per frame."""
    model = robot.model
    feet = [robot.body_id(FOOT_BODIES[side]) for side in FEET]
    pelvis = robot.body_id("pelvis")
    sites = [model.site(site).id for site in targets.hands]
    # Points: the feet's and the pelvis's origins, then the hand sites; rotations: feet, pelvis.
    qp = TaskQP(
        robot,
        [*feet, pelvis, *model.site_bodyid[sites]],
        np.concatenate([np.zeros((3, 3)), model.site_pos[sites]]),
        [*feet, pelvis],
        posture_costs(robot, cfg.posture_leg_cost, cfg.posture_waist_cost, cfg.posture_arm_cost),
        cfg.damping,
        com=True,
        joint_limit_gain=cfg.joint_limit_gain,
        limit_margin=cfg.limit_margin,
    )
    qp.point_w2[:2] = cfg.foot_position_cost**2
    qp.point_w2[2] = (0.0, 0.0, cfg.pelvis_height_cost**2)
    qp.rotation_w2[:2] = cfg.foot_orientation_cost**2
    qp.rotation_w2[2] = cfg.pelvis_orientation_cost**2
    qp.com_w2[:] = (cfg.com_cost**2, cfg.com_cost**2, 0.0)

    q0 = model.key_qpos[model.key("home").id].copy()  # GMT default pose
    q0[:2] = targets.com_xy[0]
    q0[2] = targets.pelvis_z[0]
    q0[3:7] = targets.pelvis_quat[0]
    qp.set_q(q0)
    qp.reference[:] = q0
    rotations = np.empty((3, 4))
    pelvis_offset = np.zeros(2)  # "pelvis" mode: pelvis minus CoM at frame 0, in the heading frame
    out = np.empty((targets.times.size, model.nq))
    for t in range(targets.times.size):
        qp.point_target[:2] = targets.foot_pos[t]
        shifted = targets.com_xy[t] + _rot2(targets.heading[t], pelvis_offset)
        qp.point_target[2] = (*shifted, targets.pelvis_z[t])
        for i, site in enumerate(targets.hands):
            qp.point_target[3 + i] = targets.hands[site][t]
            qp.point_w2[3 + i] = targets.hand_costs[site][t] ** 2
        rotations[:2] = quat.from_euler_xyz(0.0, 0.0, targets.foot_yaw[t])
        rotations[2] = targets.pelvis_quat[t]
        qp.set_rotation_targets(rotations)
        qp.com_target[:2] = targets.com_xy[t]
        qp.reference[robot.qpos_adr] = targets.posture[t]
        for _ in range(cfg.first_frame_iterations if t == 0 else cfg.iterations):
            if np.max(np.abs(qp.iterate())) < cfg.tolerance:
                break
        out[t] = qp.data.qpos
        if t == 0 and targets.balance == "pelvis":
            # From here on the pelvis carries the path; the CoM task is switched off.
            world = qp.data.xpos[pelvis, :2] - qp.data.subtree_com[pelvis, :2]
            pelvis_offset = _rot2(-targets.heading[0], world)
            qp.point_w2[2] = cfg.pelvis_xy_cost**2, cfg.pelvis_xy_cost**2, cfg.pelvis_height_cost**2
            qp.com_w2[:] = 0.0
    return out


@dataclass
class Kinematics:
    """What the checks need from forward kinematics, per frame."""

    lowest: np.ndarray  # (T,) lowest collision point of the whole robot
    sole_min: np.ndarray  # (T, 2) lowest point of each foot
    sole_max: np.ndarray  # (T, 2) highest sole-capsule bottom of each foot (flatness = max - min)
    foot_xy: np.ndarray  # (T, 2, 2) ankle-roll origins
    com: np.ndarray  # (T, 3)


def forward(robot: Robot, qpos: np.ndarray) -> Kinematics:
    model = robot.model
    data = mujoco.MjData(model)
    foot_ids = [model.body(FOOT_BODIES[s]).id for s in FEET]
    all_geoms = collision_geoms(model)
    foot_geoms = [collision_geoms(model, [b]) for b in foot_ids]
    n = qpos.shape[0]
    lowest, sole_min, sole_max = np.empty(n), np.empty((n, 2)), np.empty((n, 2))
    foot_xy, com = np.empty((n, 2, 2)), np.empty((n, 3))
    for t in range(n):  # mj_kinematics is per state; a few µs a frame
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        lowest[t] = geom_bottoms(model, data, all_geoms).min()
        for i, geoms in enumerate(foot_geoms):
            z = geom_bottoms(model, data, geoms)
            sole_min[t, i], sole_max[t, i] = z.min(), z.max()
        foot_xy[t] = data.xpos[foot_ids, :2]
        com[t] = data.subtree_com[1]
    return Kinematics(lowest, sole_min, sole_max, foot_xy, com)


def snap_to_ground(robot: Robot, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shift each frame vertically so its lowest collision point is exactly on z = 0.

    The IK leaves sub-millimetre residuals on the stance foot height; every clip keeps a foot
    on the ground in every frame, so the lowest point belongs on the floor. Returns the new
    configurations and the per-frame shift (reported, so a badly converged clip shows up).
    """
    shift = -forward(robot, qpos).lowest
    out = qpos.copy()
    out[:, 2] += shift
    return out, shift


def synthesize(spec: ClipSpec, robot: Robot | None = None, cfg: IKConfig | None = None) -> tuple[Motion, Targets]:
    """The spec as a 23-DoF Motion (plus the targets it was solved for, for `assess`)."""
    robot = robot or synth_robot()
    cfg = cfg or IKConfig()
    targets = build_targets(robot, spec)
    qpos, shift = snap_to_ground(robot, solve_ik(robot, targets, cfg))
    root_quat = quat.normalize(qpos[:, 3:7])
    motion = Motion(
        fps=spec.fps,
        root_pos=qpos[:, :3].copy(),
        root_quat_wxyz=root_quat,
        joint_pos=qpos[:, robot.qpos_adr].copy(),
        joint_set=robot.variant,
        name=spec.name,
        source="gmt-play tools/make_motions.py (keyframes + IK)",
        description=spec.description,
        meta={
            "generator": "gmt_play.motion.synth",
            "robot": "built-in g1_23dof",
            "licence": "Apache-2.0",
            "max_ground_snap_m": float(np.max(np.abs(shift))),
        },
    )
    return motion, targets


def synth_robot() -> Robot:
    """The built-in 23-DoF G1 without actuators (kinematics only)."""
    return load_robot("g1_23dof", options=ModelOptions(variant="g1_23dof", actuators="none"))


def default_feet(robot: Robot) -> tuple[FootPose, FootPose]:
    """Foot placement of the GMT default pose, rounded to the millimetre."""
    model = robot.model
    data = mujoco.MjData(model)
    data.qpos[:] = model.key_qpos[model.key("home").id]
    mujoco.mj_kinematics(model, data)
    xy = [np.round(data.xpos[model.body(FOOT_BODIES[s]).id, :2], 3) for s in FEET]
    return FootPose(float(xy[0][0]), float(xy[0][1])), FootPose(float(xy[1][0]), float(xy[1][1]))


def default_site(robot: Robot, site: str, pelvis_height: float, offsets: Sequence[float] | None = None) -> np.ndarray:
    """World position of a site in the default pose (plus joint `offsets`), pelvis at `pelvis_height`.

    Hand keyframes start from here, so a hand task agrees with the posture it starts from.
    """
    model = robot.model
    data = mujoco.MjData(model)
    data.qpos[:] = model.key_qpos[model.key("home").id]
    data.qpos[2] = pelvis_height
    if offsets is not None:
        data.qpos[robot.qpos_adr] += np.asarray(offsets)
    mujoco.mj_kinematics(model, data)
    return data.site_xpos[model.site(site).id].copy()


@dataclass(frozen=True)
class Quality:
    name: str
    duration: float
    min_lowest_mm: float  # lowest collision point over the clip (penetration if < 0)
    max_lowest_mm: float  # highest per-frame lowest point (floating if large)
    max_stance_sole_mm: float  # stance feet: highest sole bottom (a planted foot is at 0)
    max_stance_tilt_mm: float  # stance feet: sole height spread (0 = flat)
    max_slip_cm_s: float  # stance feet: fastest horizontal motion
    joint_margin_deg: float  # closest approach to any joint limit (negative = violated)
    max_joint_speed: float  # rad/s, spikes would mean IK flips
    max_com_error_cm: float  # CoM vs the support path (balance)
    max_snap_mm: float  # largest ground-snap correction (large = the IK did not converge)


def assess(robot: Robot, motion: Motion, targets: Targets | None = None) -> Quality:
    """Measure a clip. Stance comes from the targets when given, else from sole height (< 1 cm)."""
    qpos = np.empty((motion.num_frames, robot.model.nq))
    qpos[:, :3] = motion.root_pos
    qpos[:, 3:7] = motion.root_quat_wxyz
    qpos[:, robot.qpos_adr] = motion.joint_pos
    kin = forward(robot, qpos)
    stance = targets.stance if targets is not None else kin.sole_min < 0.01
    speed = np.linalg.norm(np.diff(kin.foot_xy, axis=0), axis=-1) * motion.fps  # (T-1, 2)
    planted = stance[1:] & stance[:-1]
    lo, hi = robot.joint_ranges.T
    margin = np.minimum(motion.joint_pos - lo, hi - motion.joint_pos).min()
    joint_speed = np.abs(np.diff(motion.joint_pos, axis=0)).max() * motion.fps
    com_err = np.linalg.norm(kin.com[:, :2] - targets.com_xy, axis=1).max() if targets is not None else math.nan
    return Quality(
        name=motion.name,
        duration=motion.duration,
        min_lowest_mm=1e3 * float(kin.lowest.min()),
        max_lowest_mm=1e3 * float(kin.lowest.max()),
        max_stance_sole_mm=1e3 * float(kin.sole_min[stance].max()),
        max_stance_tilt_mm=1e3 * float((kin.sole_max - kin.sole_min)[stance].max()),
        max_slip_cm_s=1e2 * float(speed[planted].max()) if planted.any() else 0.0,
        joint_margin_deg=math.degrees(float(margin)),
        max_joint_speed=float(joint_speed),
        max_com_error_cm=1e2 * float(com_err),
        max_snap_mm=1e3 * float(motion.meta.get("max_ground_snap_m", math.nan)),
    )


@dataclass(frozen=True)
class Thresholds:
    min_lowest_mm: float = -1.0
    max_stance_sole_mm: float = 5.0
    max_stance_tilt_mm: float = 5.0
    max_slip_cm_s: float = 1.0
    min_joint_margin_deg: float = 0.0
    max_joint_speed: float = 10.0
    max_snap_mm: float = 3.0
    min_duration: float = 4.0
    max_duration: float = 10.0


def problems(q: Quality, th: Thresholds | None = None) -> list[str]:
    """Human-readable failures of one clip; empty when it passes."""
    th = th or Thresholds()
    checks = [
        (q.min_lowest_mm >= th.min_lowest_mm, f"penetrates the floor ({q.min_lowest_mm:.2f} mm)"),
        (q.max_stance_sole_mm <= th.max_stance_sole_mm, f"stance sole lifts to {q.max_stance_sole_mm:.2f} mm"),
        (q.max_stance_tilt_mm <= th.max_stance_tilt_mm, f"stance foot not flat ({q.max_stance_tilt_mm:.2f} mm)"),
        (q.max_slip_cm_s <= th.max_slip_cm_s, f"stance foot slips {q.max_slip_cm_s:.2f} cm/s"),
        (q.joint_margin_deg >= th.min_joint_margin_deg, f"joint limit exceeded ({q.joint_margin_deg:.3f} deg)"),
        (q.max_joint_speed <= th.max_joint_speed, f"joint speed {q.max_joint_speed:.1f} rad/s"),
        (not q.max_snap_mm > th.max_snap_mm, f"IK residual: ground snap {q.max_snap_mm:.2f} mm"),
        (th.min_duration <= q.duration <= th.max_duration, f"duration {q.duration:.2f} s"),
    ]
    return [f"{q.name}: {msg}" for ok, msg in checks if not ok]
