"""Human motion (joint positions) to a G1 `Motion`: scale per bone, plant the feet, IK, smooth, ground.

Pipeline of `retarget(human, dof, fps, config)`:
  1. check the input (`validate_human`: ValueErrors that name the field), resample it to the
     output frame rate (positions linearly, orientations by slerp) and smooth the positions a
     little (zero-phase Gaussian: linear resampling leaves kinks, mocap carries noise);
  2. scale to the G1 per bone (`scale_to_robot`): walking the canonical tree from the pelvis
     (`ik.ROLE_PARENT`), target_child = target_parent + (human_child - human_parent) * robot_len /
     human_len, so every bone keeps the human's direction and gets the robot's length. Human
     lengths are the clip's own means; robot lengths come from FK of the built-in model at the
     GMT default pose (points in `ik.ROLE_POINTS`). The bones across the body (pelvis -> hip,
     neck -> shoulder) scale their width and their drop separately. The pelvis path is scaled
     by the legs' length ratio, so strides fit the robot's legs;
  3. contacts (`Contacts.detect`), on the human's own joints: each foot point (ankle, toe) is
     planted while it is low and slow, with hysteresis; then `ground` shifts every target so
     the planted points stand on z = 0;
  4. `plant_feet`: the body is lowered where a planted ankle would be out of reach, free feet
     that would skim the floor are lifted (`lift_to_clearance`), and each planted point's target
     is held where its contact started, on the floor, blended in and out so nothing jumps;
  5. orientation targets: pelvis and torso from the hip and shoulder lines (aligned source
     orientations when the source has them), flat feet while planted;
  6. per-frame IK (`ik.FrameIK`): warm-started, a fixed few iterations per frame, with joint,
     speed, floor and self-collision bounds (`IKConfig.self_collision_pairs`);
  7. zero-phase Gaussian smoothing of the joint and root trajectories, re-clipped to the limits;
  8. root height (`ground_root`): the supporting foot's lowest collision point put on the floor
     (the shift interpolated through flight phases and smoothed), and no geom below z = 0;
  9. planted feet locked (`lock_feet`, `ik.RefineIK`): from the smoothed clip, each planted
     sole point held where its contact put it (position and yaw, blended in and out), soles
     that slide over the floor lifted, the floor and self-collision bounds restored; the
     correction is smoothed over about a frame (`smooth_correction`) and the root raised
     wherever a geom would still be below the floor (`floor_guard`);
 10. the quality report (`quality.assess`), with what the source brings beside it: its own
     foot skating and the frames in which its scaled pose penetrates itself
     (`collision.source_self_collision`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from functools import lru_cache
from typing import cast

import mujoco
import numpy as np

from gmt_play import quat
from gmt_play.motion.motion import Motion, joint_set_for
from gmt_play.motion.smoothing import gaussian_smooth, minimum_jerk
from gmt_play.retarget.collision import SourceBodyConfig, source_self_collision
from gmt_play.retarget.human import CANONICAL, HumanMotion
from gmt_play.retarget.ik import (
    REQUIRED_ROLES,
    ROLE_PARENT,
    SOLE_HEIGHT,
    ClipTargets,
    FrameIK,
    IKConfig,
    RefineIK,
    RefineTargets,
    default_qpos,
    fk_points,
    role_parent,
    sole_geoms,
)
from gmt_play.retarget.quality import QualityReport, assess, clip_kinematics, sole_points, source_skating
from gmt_play.robot.mjcf import ModelOptions
from gmt_play.robot.robot import Robot, load_robot

MIN_FRAMES = 4  # the jerk metric and the smoothing need a few frames; fewer is no motion
SIDES = ("left", "right")


@dataclass(frozen=True)
class ContactConfig:
    """Foot contacts: detection on the human's joints (human units), holding on the targets."""

    height_on: float = 0.02  # m above the point's resting height: contact may start below this
    height_off: float = 0.03  # ... and ends above this (hysteresis)
    speed_on: float = 0.30  # m/s horizontal: contact may start below this
    speed_off: float = 0.45  # ... and ends above this
    min_frames: int = 3  # shorter contacts are dropped (noise)
    swing_clearance: float = 0.015  # m: a fast free foot keeps its sole this far above the floor
    blend: float = 0.1  # s over which a held target blends in before and out after a contact
    ground_percentile: float = 5.0  # robust "lowest" of the feet over the clip, for the floor level
    max_drop: float = 0.15  # m, the most the body is lowered to reach a planted foot
    max_leg_extension: float = 0.97  # share of the full leg length a planted leg may stretch to first
    drop_smoothing: float = 0.05  # s, σ of the Gaussian on that drop
    # After smoothing (`lock_feet`): a free foot moving faster than this (m/s) is lifted off the
    # floor (`swing_clearance`, ramping up to twice this speed).
    slide_speed: float = 0.05
    lift_smoothing: float = 0.04  # s, σ of the Gaussian on that lift (it applies to soles not locked)
    lift_softness: float = 0.002  # m, width of the soft maximum that joins the lift to the sole's height
    lock_blend: float = 0.1  # s over which a lock blends in before and out after a contact


@dataclass(frozen=True)
class RetargetConfig:
    ik: IKConfig = field(default_factory=IKConfig)
    contact: ContactConfig = field(default_factory=ContactConfig)
    hold_contacts: bool = True
    use_source_orientations: bool = True  # align the source's pelvis / chest frames when it has them
    # σ of the zero-phase Gaussian on the resampled human positions: at least `input_smoothing`
    # seconds and `input_smoothing_frames` source frame periods (linear resampling of a 20 fps
    # clip leaves a kink at every source frame; mocap carries marker noise).
    input_smoothing: float = 0.03
    input_smoothing_frames: float = 0.5
    smoothing: float = 0.03  # s, σ of the zero-phase Gaussian on joints and root (0: off)
    ground_smoothing: float = 0.08  # s, σ of the Gaussian on the root-height correction
    # After smoothing: planted soles locked, free sliding feet lifted, floor and self-collision
    # bounds restored (`RefineIK`). Off: the smoothed clip as it is.
    refine: bool = True
    refine_smoothing: float = 0.02  # s, σ of the Gaussian on the refinement's correction (`smooth_correction`)
    self_collision_check: bool = True  # count self-collision frames in the quality report
    source_body: SourceBodyConfig = field(default_factory=SourceBodyConfig)  # the source's own self-collision test

    def to_dict(self) -> dict:
        return asdict(self)


# --- input checks and resampling -------------------------------------------------------------


def present_roles(human: HumanMotion) -> list[str]:
    """Canonical roles the skeleton has, in canonical-tree order (parents first)."""
    return [r for r in ROLE_PARENT if r in human.canonical]


def validate_human(human: HumanMotion) -> None:
    """Raise a ValueError naming the field for anything the retargeter cannot use."""
    pos = np.asarray(human.positions)
    if pos.ndim != 3 or pos.shape[2] != 3:
        raise ValueError(f"HumanMotion.positions: expected shape (T, J, 3), got {pos.shape}")
    frames, joints = pos.shape[:2]
    if not (isinstance(human.fps, int | float) and math.isfinite(human.fps) and human.fps > 0):
        raise ValueError(f"HumanMotion.fps: must be a positive number, got {human.fps!r}")
    if len(human.joint_names) != joints:
        raise ValueError(f"HumanMotion.joint_names: {len(human.joint_names)} names for {joints} joints")
    if len(human.parents) != joints:
        raise ValueError(f"HumanMotion.parents: {len(human.parents)} entries for {joints} joints")
    if frames < MIN_FRAMES:
        raise ValueError(f"HumanMotion.positions: {frames} frame(s); retargeting needs at least {MIN_FRAMES}")
    missing = [r for r in REQUIRED_ROLES if r not in human.canonical]
    if missing:
        raise ValueError(
            f"HumanMotion.canonical: missing roles {missing} (required: {list(REQUIRED_ROLES)}; "
            f"optional: {[r for r in CANONICAL if r not in REQUIRED_ROLES]})"
        )
    for role, index in human.canonical.items():
        if role in ROLE_PARENT and not (isinstance(index, int | np.integer) and 0 <= index < joints):
            raise ValueError(f"HumanMotion.canonical[{role!r}]: joint index {index!r} is not in 0..{joints - 1}")
    roles = present_roles(human)
    mapped = pos[:, [human.canonical[r] for r in roles]]
    bad = cast(np.ndarray, ~np.isfinite(mapped).all(axis=2))  # (T, K)
    if bad.any():
        frames_bad = np.flatnonzero(bad.any(axis=1))
        roles_bad = [roles[k] for k in np.flatnonzero(bad.any(axis=0))]
        raise ValueError(
            f"HumanMotion.positions: NaN/inf for roles {roles_bad} in {frames_bad.size} frame(s), "
            f"first {frames_bad[:5].tolist()}"
        )
    if human.orientations is not None:
        ori = np.asarray(human.orientations)
        if ori.shape != (frames, joints, 4):
            raise ValueError(f"HumanMotion.orientations: expected shape {(frames, joints, 4)}, got {ori.shape}")
        used = [human.canonical[r] for r in ("pelvis", "spine") if r in human.canonical]
        if not np.isfinite(ori[:, used]).all():
            raise ValueError("HumanMotion.orientations: NaN/inf in the pelvis or spine orientations")


def resample_human(human: HumanMotion, fps: float) -> HumanMotion:
    """The clip at `fps`: positions linearly interpolated, orientations slerped."""
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: must be a positive number, got {fps!r}")
    if abs(fps - human.fps) < 1e-9:
        return human
    duration = (human.num_frames - 1) / human.fps
    n = int(math.floor(duration * fps + 1e-9)) + 1
    phase = np.arange(n) / fps * human.fps
    f0 = np.minimum(np.floor(phase).astype(np.int64), human.num_frames - 1)
    f1 = np.minimum(f0 + 1, human.num_frames - 1)
    a = phase - f0
    pos = human.positions[f0] * (1 - a)[:, None, None] + human.positions[f1] * a[:, None, None]
    ori = None
    if human.orientations is not None:
        q0 = quat.normalize(np.asarray(human.orientations[f0], dtype=np.float64))
        q1 = quat.normalize(np.asarray(human.orientations[f1], dtype=np.float64))
        ori = quat.slerp(q0, q1, np.broadcast_to(a[:, None], q0.shape[:-1]))
    return HumanMotion(
        fps=float(fps), joint_names=list(human.joint_names), parents=list(human.parents), positions=pos,
        canonical=dict(human.canonical), orientations=ori, name=human.name, source=human.source,
        description=human.description, meta={**human.meta, "resampled_from_fps": human.fps},
    )  # fmt: skip


def smooth_human(human: HumanMotion, sigma_s: float, source_frames: float) -> HumanMotion:
    """Positions through a zero-phase Gaussian of σ = max(`sigma_s`, `source_frames` source frame periods)."""
    source_fps = float(human.meta.get("resampled_from_fps", human.fps))
    sigma = max(sigma_s * human.fps, source_frames * human.fps / source_fps)
    if sigma <= 0:
        return human
    pos = gaussian_smooth(np.asarray(human.positions, dtype=np.float64), sigma)
    return replace(human, positions=pos)


# --- scaling and grounding -------------------------------------------------------------------

# Bones that cross the body (pelvis -> hip, neck -> shoulder) and the left-right line they lie
# across. Their width and their drop are scaled separately: the G1's hips and shoulders are
# wide for its height, and a single length ratio would push a wide robot hip far down (or a
# narrow one up) along the human bone's direction, shifting the whole limb below it.
GIRDLES: dict[str, tuple[str, str]] = {
    **{f"{s}_hip": ("left_hip", "right_hip") for s in SIDES},
    **{f"{s}_shoulder": ("left_shoulder", "right_shoulder") for s in SIDES},
}


@dataclass
class Scaled:
    roles: list[str]
    targets: np.ndarray  # (T, K, 3) robot-proportioned positions of `roles`
    scales: dict[str, float]  # bone (child role; "<role>.width" / "<role>.drop" for girdles) -> robot / human length
    human_lengths: dict[str, float]  # the same keys: the clip's mean length, m
    robot_lengths: dict[str, float]  # ... the G1's, at the GMT default pose
    root_scale: float  # pelvis path scale (the legs' length ratio)
    ground_offset: float = 0.0  # m added to every target's z


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _across(v: np.ndarray, line: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """v split into its part along the unit `line` and the rest."""
    along = np.sum(v * line, axis=-1, keepdims=True) * line
    return along, v - along


def scale_to_robot(human: HumanMotion, robot: Robot) -> Scaled:
    """Robot-proportioned targets: the canonical tree walked from the pelvis, each bone with the
    human's direction and the robot's length (girdle bones: width and drop separately)."""
    roles = present_roles(human)
    index = {r: k for k, r in enumerate(roles)}
    pos = np.asarray(human.positions, dtype=np.float64)[:, [human.canonical[r] for r in roles]]
    rob = fk_points(robot, default_qpos(robot)[None], roles)[0]
    scales, human_len, robot_len = {}, {}, {}
    out = np.empty_like(pos)
    start = pos[0, 0].copy()
    start[2] = 0.0

    def ratio(key: str, human_mean: float, robot_value: float) -> float:
        if human_mean < 1e-4:
            raise ValueError(f"HumanMotion.canonical: bone {key} has zero length (do two roles name the same joint?)")
        human_len[key], robot_len[key] = human_mean, robot_value
        scales[key] = robot_value / human_mean
        return scales[key]

    bones = []
    for role in roles[1:]:
        k, p = index[role], index[cast(str, role_parent(role, roles))]  # only the root has no parent
        v = pos[:, k] - pos[:, p]
        v_robot = rob[k] - rob[p]
        name = f"{roles[p]}->{role}"
        if role in GIRDLES:
            left, right = (index[r] for r in GIRDLES[role])
            width, drop = _across(v, _unit(pos[:, left] - pos[:, right]))
            width_r, drop_r = _across(v_robot, _unit(rob[left] - rob[right]))
            drop_mean = float(np.linalg.norm(drop, axis=1).mean())
            if drop_mean > 1e-3:  # a human girdle with no drop at all: fall back to one ratio
                s_w = ratio(
                    f"{name}.width", float(np.linalg.norm(width, axis=1).mean()), float(np.linalg.norm(width_r))
                )
                s_d = ratio(f"{name}.drop", drop_mean, float(np.linalg.norm(drop_r)))
                bones.append((k, p, width * s_w + drop * s_d))
                continue
        s = ratio(name, float(np.linalg.norm(v, axis=1).mean()), float(np.linalg.norm(v_robot)))
        bones.append((k, p, v * s))
    legs = [f"{s}_{a}->{s}_{b}" for s in SIDES for a, b in (("hip", "knee"), ("knee", "ankle"))]
    root_scale = sum(robot_len[b] for b in legs) / sum(human_len[b] for b in legs)
    out[:, 0] = start + (pos[:, 0] - start) * root_scale  # about the start, so the clip starts in place
    for k, p, bone in bones:  # parents come first in `roles`
        out[:, k] = out[:, p] + bone
    return Scaled(roles, out, scales, human_len, robot_len, root_scale)


def foot_points(roles: list[str]) -> list[tuple[str, str, int]]:
    """(side, point kind "ankle"/"foot", index in roles) of every mapped foot point."""
    return [
        (s, kind, roles.index(f"{s}_{kind}")) for s in SIDES for kind in ("ankle", "foot") if f"{s}_{kind}" in roles
    ]


def ground(scaled: Scaled, contacts: dict[str, np.ndarray], percentile: float) -> None:
    """Shift every target vertically so the feet stand on z = 0.

    A flat robot foot has its ankle point SOLE_DEPTH above the floor and its toe point on it, so
    each point's z minus that height is where the sole would be. The floor is the median of that
    over the planted samples; with no contact at all (a jump, a hang), a low percentile of the
    per-frame lowest sole height.
    """
    pts = foot_points(scaled.roles)
    soles = np.stack([scaled.targets[:, k, 2] - SOLE_HEIGHT[kind] for _, kind, k in pts], axis=1)
    planted = np.stack([contacts[f"{side}_{kind}"] for side, kind, _ in pts], axis=1)
    if planted.any():
        floor = float(np.median(soles[planted]))
    else:
        floor = float(np.percentile(soles.min(axis=1), percentile))
    scaled.targets[:, :, 2] -= floor
    scaled.ground_offset = -floor


# --- contacts ----------------------------------------------------------------------------------


def hysteresis(on: np.ndarray, stay: np.ndarray) -> np.ndarray:
    """Contact starts where `on`, continues while `stay` (a superset of on)."""
    out = np.zeros(on.shape, dtype=bool)
    state = False
    for t in range(on.size):  # sequential by nature; a few hundred steps
        state = bool(on[t]) if not state else bool(stay[t])
        out[t] = state
    return out


def runs(mask: np.ndarray) -> np.ndarray:
    """(R, 2) start, end (exclusive) of the True runs."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return edges.reshape(-1, 2)


def detect_contacts(track: np.ndarray, rest: float, fps: float, cfg: ContactConfig) -> np.ndarray:
    """(T,) bool: the point (track (T, 3)) is planted: low (above `rest`) and slow, with hysteresis."""
    height = track[:, 2] - rest
    speed = np.linalg.norm(np.gradient(track[:, :2], axis=0), axis=1) * fps
    contact = hysteresis(
        (height < cfg.height_on) & (speed < cfg.speed_on), (height < cfg.height_off) & (speed < cfg.speed_off)
    )
    for a, b in runs(contact):
        if b - a < cfg.min_frames:
            contact[a:b] = False
    return contact


def blend_runs(
    track: np.ndarray, contact: np.ndarray, held: np.ndarray, blend_frames: int
) -> tuple[np.ndarray, np.ndarray]:
    """(the track with each contact run r replaced by `held[r]`, the hold's weight per frame).

    The correction (held minus free value) is faded in before and out after each run over
    `blend_frames` with a minimum-jerk ramp, so the result stays smooth; where fades overlap the
    larger weight wins. `track` (T, D), `held` (R, D) for the R runs of `contact`.
    """
    n = track.shape[0]
    offset = np.zeros_like(track)
    weight = np.zeros(n)
    ramp = minimum_jerk(1.0 - np.arange(1, blend_frames + 1) / (blend_frames + 1))
    for (a, b), value in zip(runs(contact), held):
        offset[a:b] = value - track[a:b]
        weight[a:b] = 1.0
        for edge, direction in ((a, -1), (b - 1, 1)):
            for k, w in enumerate(ramp, start=1):
                t = edge + direction * k
                if not 0 <= t < n:
                    break
                if w > weight[t]:
                    weight[t] = w
                    offset[t] = w * offset[edge]
    return track + offset, weight


def hold(track: np.ndarray, contact: np.ndarray, floor_z: float, blend_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(the track with each contact run held still on the floor, the hold's weight per frame).

    The held position is the run's first x, y (where the contact starts) at the floor height
    `floor_z`. (The run's median, where a sliding source foot settles on average, was tried:
    it moves the arriving foot further while it is already near the floor.) Blended in and out
    as `blend_runs` does.
    """
    held = [np.array([track[a, 0], track[a, 1], floor_z]) for a, _ in runs(contact)]
    return blend_runs(track, contact, np.array(held).reshape(-1, 3), blend_frames)


@dataclass
class Contacts:
    points: dict[str, np.ndarray]  # "left_ankle", "left_foot", ... -> (T,) bool: planted
    rest: dict[str, float]  # "ankle" / "foot" -> the human point's resting height, m
    support: np.ndarray  # (T, 2) bool: left, right foot has a planted point

    @classmethod
    def detect(cls, human: HumanMotion, cfg: ContactConfig) -> Contacts:
        """Contacts detected on the human's own joints.

        On the source, not on the scaled targets: scaling re-stacks every bone from the pelvis,
        so a planted human foot can float or sink a few cm in target space. Each kind of point
        (ankle, toe) rests at a low percentile of its height over both feet: the skeleton's own
        floor clearance (and one foot that never touches down is not taken as resting where it
        hovers).
        """
        points, rest = {}, {}
        for kind in ("ankle", "foot"):
            sides = [s for s in SIDES if f"{s}_{kind}" in human.canonical]
            if not sides:
                continue
            tracks = {s: human.positions[:, human.canonical[f"{s}_{kind}"]] for s in sides}
            lowest = np.minimum.reduce([t[:, 2] for t in tracks.values()])
            rest[kind] = float(np.percentile(lowest, cfg.ground_percentile))
            for side, track in tracks.items():
                points[f"{side}_{kind}"] = detect_contacts(track, rest[kind], human.fps, cfg)
        support = np.stack(
            [np.logical_or.reduce([c for n, c in points.items() if n.startswith(side)]) for side in SIDES], axis=1
        )
        return cls(points, rest, support)


def lift_to_clearance(scaled: Scaled, human: HumanMotion, contacts: Contacts, fps: float, cfg: ContactConfig) -> None:
    """Raise foot targets that would skim the floor.

    Every foot point stays at least as high above the floor as the human's is above its rest
    (times the legs' scale): the re-stacked chain can leave a swing foot lower than the human's.
    A free (not planted) point that moves fast also keeps `swing_clearance` above its flat-foot
    height, ramping in between `speed_on` and twice that: a robot cannot slide a loaded foot
    along the floor, and a source foot that skims or slides (pivots, shuffles, mocap noise)
    would otherwise drag the robot's sole across it.
    """
    for side, kind, k in foot_points(scaled.roles):
        name = f"{side}_{kind}"
        human_z = human.positions[:, human.canonical[name], 2]
        clearance = np.maximum(human_z - contacts.rest[kind], 0.0) * scaled.root_scale + SOLE_HEIGHT[kind]
        speed = np.linalg.norm(np.gradient(scaled.targets[:, k, :2], axis=0), axis=1) * fps
        fast = minimum_jerk((speed - cfg.speed_on) / cfg.speed_on) * ~contacts.points[name]
        clearance = np.maximum(clearance, SOLE_HEIGHT[kind] + cfg.swing_clearance * fast)
        scaled.targets[:, k, 2] = np.maximum(scaled.targets[:, k, 2], clearance)


def sliding_min(x: np.ndarray, half: int) -> np.ndarray:
    padded = np.pad(x, half, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1)
    return windows.min(axis=1)


def reach_drop(scaled: Scaled, held: np.ndarray, contacts: Contacts, fps: float, cfg: ContactConfig) -> np.ndarray:
    """(T,) how far (<= 0) to lower the body so that every planted ankle is within reach.

    A planted ankle held where its contact started, on the floor, can be farther from its hip
    than the re-stacked chain put it (the human foot slid, or the chain floated above the
    floor). The leg may straighten up to `max_leg_extension` of its full length (or keep the
    chain's length when that is longer); with that length L the hip may be at most
    held_z + sqrt(L² - d²) high, d the horizontal hip-to-ankle distance. The per-frame drop is
    widened by a sliding minimum and then smoothed, so it is smooth and still deep enough.
    """
    idx = {r: k for k, r in enumerate(scaled.roles)}
    drop = np.zeros(scaled.targets.shape[0])
    for side in SIDES:
        k = idx[f"{side}_ankle"]
        planted = contacts.points[f"{side}_ankle"]
        if not planted.any():
            continue
        full = scaled.robot_lengths[f"{side}_hip->{side}_knee"] + scaled.robot_lengths[f"{side}_knee->{side}_ankle"]
        hip = scaled.targets[:, idx[f"{side}_hip"]]
        length = np.maximum(np.linalg.norm(scaled.targets[:, k] - hip, axis=1), cfg.max_leg_extension * full)
        d = np.linalg.norm(held[:, k, :2] - hip[:, :2], axis=1)
        highest = held[:, k, 2] + np.sqrt(np.maximum(length**2 - d**2, 0.0))
        need = np.minimum(highest - hip[:, 2], 0.0)
        drop = np.where(planted, np.minimum(drop, need), drop)
    drop = np.maximum(drop, -cfg.max_drop)
    sigma = cfg.drop_smoothing * fps
    half = int(math.ceil(2 * sigma))
    return gaussian_smooth(sliding_min(drop, half), sigma) if half > 0 else drop


def plant_feet(
    scaled: Scaled, human: HumanMotion, contacts: Contacts, fps: float, cfg: ContactConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Lower the body where a held foot would be out of reach, lift skimming free feet
    (`lift_to_clearance`), and hold the planted targets.

    Returns (the per-frame drop that was applied (<= 0), the hold weight (T, K) of every target)."""
    blend = max(1, round(cfg.blend * fps))
    pts = foot_points(scaled.roles)

    def held(targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        out, weight = targets.copy(), np.zeros(targets.shape[:2])
        for side, kind, k in pts:
            out[:, k], weight[:, k] = hold(targets[:, k], contacts.points[f"{side}_{kind}"], SOLE_HEIGHT[kind], blend)
        return out, weight

    drop = reach_drop(scaled, held(scaled.targets)[0], contacts, fps, cfg)
    scaled.targets[:, :, 2] += drop[:, None]
    lift_to_clearance(scaled, human, contacts, fps, cfg)  # after the drop, which lowers the free feet too
    scaled.targets[:], weight = held(scaled.targets)  # planted points back on the floor, the rest lowered
    return drop, weight


# --- orientation targets -----------------------------------------------------------------------


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def frame_from_axes(y: np.ndarray, z_hint: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations with columns x, y, z: y along `y`, z the part of `z_hint` normal to y."""
    y = _normalize(y)
    z = _normalize(z_hint - np.sum(z_hint * y, axis=-1, keepdims=True) * y)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=-1)


def nearest_rotation(m: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def orientation_targets(
    human: HumanMotion, scaled: Scaled, use_source: bool
) -> tuple[np.ndarray, np.ndarray, dict[str, str]]:
    """(pelvis (T,3,3), torso (T,3,3), where each came from).

    Pelvis: y along the hip line (right -> left), z the world up made normal to it: yaw and roll
    (the pelvis pitch is left to the position tasks, its cost is 0 by default). Torso: y along
    the shoulder line, z along the chest (spine -> neck, or the nearest present points), which
    matches the G1's torso frame for the robot points chosen in `ik.ROLE_POINTS`.
    With source orientations, the source frame is used, turned by the constant offset that best
    aligns it with the derived frame over the clip (conventions differ per skeleton, the offset
    absorbs that).
    """
    tgt = scaled.targets
    idx = {r: k for k, r in enumerate(scaled.roles)}
    up = np.broadcast_to(np.array([0.0, 0.0, 1.0]), tgt[:, 0].shape)
    pelvis = frame_from_axes(tgt[:, idx["left_hip"]] - tgt[:, idx["right_hip"]], up)
    low = next((r for r in ("spine", "pelvis") if r in idx), "pelvis")
    high = next((r for r in ("neck", "head") if r in idx), None)
    chest = tgt[:, idx[high]] - tgt[:, idx[low]] if high is not None else up
    torso = frame_from_axes(tgt[:, idx["left_shoulder"]] - tgt[:, idx["right_shoulder"]], chest)
    sources = {"pelvis": "hip line", "torso": "shoulder line + chest axis"}
    if use_source and human.orientations is not None:
        for name, role in (("pelvis", "pelvis"), ("torso", "spine")):
            if role not in human.canonical:
                continue
            src = quat.to_matrix(quat.normalize(np.asarray(human.orientations[:, human.canonical[role]], float)))
            derived = pelvis if name == "pelvis" else torso
            offset = nearest_rotation(np.einsum("tji,tjk->ik", src, derived))  # mean of src^T derived
            aligned = src @ offset
            if name == "pelvis":
                pelvis = aligned
            else:
                torso = aligned
            sources[name] = f"source orientation of {role!r}, aligned to the {sources[name]}"
    return pelvis, torso, sources


def foot_targets(scaled: Scaled, held: np.ndarray, cfg: IKConfig) -> tuple[np.ndarray, np.ndarray]:
    """(rotations (T, 2, 3, 3), costs (T, 2, 3)) of the feet.

    A foot is flat while both its points are planted (the smaller of their hold weights), and
    faces from its ankle to its toe target; free feet are left to the points.
    """
    idx = {r: k for k, r in enumerate(scaled.roles)}
    n = scaled.targets.shape[0]
    rots, costs = np.zeros((n, 2, 3, 3)), np.zeros((n, 2, 3))
    for i, side in enumerate(SIDES):
        ankle = idx[f"{side}_ankle"]
        toe = idx.get(f"{side}_foot")
        if toe is None:  # no toe: flat while the ankle is planted, facing where the hips face
            forward = np.cross(scaled.targets[:, idx["left_hip"]] - scaled.targets[:, idx["right_hip"]], [0, 0, 1.0])
            weight = held[:, ankle]
        else:
            forward = scaled.targets[:, toe] - scaled.targets[:, ankle]
            weight = np.minimum(held[:, ankle], held[:, toe])
        yaw = np.arctan2(forward[:, 1], forward[:, 0])
        c, s_ = np.cos(yaw), np.sin(yaw)
        rots[:, i] = np.stack(
            [np.stack([c, -s_, 0 * c], -1), np.stack([s_, c, 0 * c], -1), np.tile([0, 0, 1.0], (n, 1))], 1
        )
        costs[:, i] = weight[:, None] * np.array([cfg.foot_flat_cost, cfg.foot_flat_cost, cfg.foot_yaw_cost])
    return rots, costs


# --- IK over the clip, smoothing, root height --------------------------------------------------


def continuous_quats(q: np.ndarray) -> np.ndarray:
    """Flip signs so consecutive quaternions are in the same hemisphere (needed before averaging)."""
    q = q.copy()
    flips = np.cumsum(np.sum(q[1:] * q[:-1], axis=1) < 0) % 2 == 1
    q[1:][flips] *= -1
    return q


def smooth_qpos(robot: Robot, qpos: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Zero-phase (centred) Gaussian over root position, root quaternion and joints, then the
    joints clipped back into their ranges. Centred means no lag; edge padding keeps the ends."""
    out = qpos.copy()
    if sigma_frames > 0:
        out[:, :3] = gaussian_smooth(qpos[:, :3], sigma_frames)
        out[:, 3:7] = quat.normalize(gaussian_smooth(continuous_quats(qpos[:, 3:7]), sigma_frames))
        out[:, 7:] = gaussian_smooth(qpos[:, 7:], sigma_frames)
    lo, hi = robot.joint_ranges.T
    out[:, robot.qpos_adr] = np.clip(out[:, robot.qpos_adr], lo, hi)
    return out


def smooth_correction(robot: Robot, reference: np.ndarray, corrected: np.ndarray, sigma_frames: float) -> np.ndarray:
    """`reference` plus the correction (`corrected` minus `reference`, in the tangent space)
    through a zero-phase Gaussian, then the joints clipped to their ranges.

    The refinement's corrections sit where contacts start and end (the smoothing had spread the
    swing into the stance's first and last frames) and change within a frame or two; a
    Gaussian of about one frame takes back most of the jerk that adds and leaves the locks
    within a few mm/s (see docs/retargeting.md)."""
    if sigma_frames <= 0:
        return corrected
    model = robot.model
    delta = np.empty((reference.shape[0], model.nv))
    for t in range(reference.shape[0]):
        mujoco.mj_differentiatePos(model, delta[t], 1.0, reference[t], corrected[t])
    delta = gaussian_smooth(delta, sigma_frames)
    out = reference.copy()
    for t in range(reference.shape[0]):
        mujoco.mj_integratePos(model, out[t], delta[t], 1.0)
    lo, hi = robot.joint_ranges.T
    out[:, robot.qpos_adr] = np.clip(out[:, robot.qpos_adr], lo, hi)
    return out


def lowest_points(robot: Robot, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lowest collision point of the robot (T,), of each foot (T, 2)) per frame."""
    fk = clip_kinematics(robot, qpos)
    return fk.lowest(), np.stack([fk.lowest(g) for g in sole_geoms(robot)], axis=1)


def ground_root(
    robot: Robot, qpos: np.ndarray, support: np.ndarray, sigma_frames: float
) -> tuple[np.ndarray, np.ndarray]:
    """Root heights with the supporting foot on the floor and nothing below it; returns (qpos, shift)."""
    lowest, foot = lowest_points(robot, qpos)
    n = qpos.shape[0]
    supported = support.any(axis=1)
    if supported.any():
        need = -np.min(np.where(support, foot, np.inf), axis=1)
        frames = np.flatnonzero(supported)
        shift = np.interp(np.arange(n), frames, need[frames])  # held through flight phases
        shift = gaussian_smooth(shift, sigma_frames) if sigma_frames > 0 else shift
    else:
        shift = np.zeros(n)
    shift = np.maximum(shift, -lowest)  # no geom below the floor, whatever the smoothing did
    out = qpos.copy()
    out[:, 2] += shift
    return out, shift


# --- planted feet and bounds after smoothing ---------------------------------------------------


def sole_contacts(contacts: Contacts) -> np.ndarray:
    """(T, 4) bool: left ankle sole point, left toe, right ankle sole point, right toe planted
    (`quality.sole_points` order; without a toe role the toe point follows its ankle)."""
    return np.stack(
        [contacts.points.get(f"{s}_{k}", contacts.points[f"{s}_ankle"]) for s in SIDES for k in ("ankle", "foot")],
        axis=1,
    )


def foot_frames(robot: Robot, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sole points (T, 4, 3) in `quality.sole_points` order, foot quaternions (T, 2, 4)) per frame."""
    fk = clip_kinematics(robot, qpos)
    feet = [robot.body_id(f"{s}_ankle_roll_link") for s in SIDES]
    return sole_points(robot, qpos, fk), fk.body_quat[:, feet]


def lock_feet(robot: Robot, qpos: np.ndarray, contacts: Contacts, fps: float, cfg: ContactConfig) -> RefineTargets:
    """Sole points and feet for the pass after smoothing: planted sole points locked in the world,
    planted feet at a locked yaw, soles that move fast near the floor lifted off it.

    The IK holds planted targets softly, and the smoothing after it moves the stance leg a few
    mm; this pins the result. Each contact run's lock is where the smoothed clip put the point
    (median over the run), so the lock removes drift without moving the foot; the yaw lock is
    the run's mean yaw of a foot with both points planted. Locks blend in before and out after
    each run over `lock_blend` seconds (minimum-jerk), as the targets' holds do. Outside the
    locks every target is the smoothed clip's own point, so the pass holds each sole where it
    was unless there is something to correct, and nothing switches on or off between frames.
    """
    blend = max(1, round(cfg.lock_blend * fps))
    soles, quats = foot_frames(robot, qpos)
    planted = sole_contacts(contacts)
    targets, weight = np.empty_like(soles), np.zeros(planted.shape)
    for p in range(4):
        held = [np.median(soles[a:b, p], axis=0) for a, b in runs(planted[:, p])]
        targets[:, p], weight[:, p] = blend_runs(soles[:, p], planted[:, p], np.array(held).reshape(-1, 3), blend)
    # While a lock blends in or out it moves the sole along the floor only: pulled down to the
    # lock's height as well, a sole taking off would stay low while it catches up with the clip.
    targets[:, :, 2] = np.where(weight < 1.0, np.maximum(targets[:, :, 2], soles[:, :, 2]), targets[:, :, 2])
    # A sole that is not locked and moves faster than `slide_speed` is lifted `swing_clearance`
    # off the floor (ramping up to twice that speed): a sole sliding on the floor is what skating
    # measures, a robot cannot slide a loaded foot, and a source contact that starts late or
    # ends early (a sliding foot, a fast take-off) would otherwise drag the blend along the
    # floor. The lift is smoothed in time and joined to the sole's height by a soft maximum: a
    # hard max() puts a kink in the sole's path, which the legs turn into jerk.
    speed = np.linalg.norm(np.gradient(targets[:, :, :2], axis=0), axis=2) * fps
    lift = cfg.swing_clearance * minimum_jerk((speed - cfg.slide_speed) / cfg.slide_speed)
    lift = gaussian_smooth(np.where(weight < 1.0, lift, 0.0), cfg.lift_smoothing * fps)
    z = targets[:, :, 2]
    soft = cfg.lift_softness * np.logaddexp(0.0, (lift - z) / cfg.lift_softness)
    targets[:, :, 2] = np.maximum(z + np.where(lift > 1e-4, soft, 0.0), 0.0)  # never inside the floor
    roll, pitch, yaw = quat.to_euler_xyz(quats)  # (T, 2) each
    yaw = np.unwrap(yaw, axis=0)
    feet = np.empty(quats.shape[:2] + (3, 3))
    for i in range(2):
        flat = planted[:, 2 * i] & planted[:, 2 * i + 1]
        held = [[yaw[a:b, i].mean()] for a, b in runs(flat)]
        yaw_t, _ = blend_runs(yaw[:, i : i + 1], flat, np.array(held).reshape(-1, 1), blend)
        # Roll and pitch stay the smoothed clip's: the two locked sole points already put a
        # planted foot flat on the floor, and flattening it again over the short blend jerks the ankle.
        feet[:, i] = quat.to_matrix(quat.from_euler_xyz(roll[:, i], pitch[:, i], yaw_t[:, 0]))
    return RefineTargets(qpos=qpos, soles=targets, feet=feet)


def floor_guard(robot: Robot, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Root raised in every frame with a geom below z = 0, by that depth; returns (qpos, raise)."""
    lowest, _ = lowest_points(robot, qpos)
    lift = np.maximum(-lowest, 0.0)
    out = qpos.copy()
    out[:, 2] += lift
    return out, lift


@lru_cache(maxsize=4)
def retarget_robot(variant: str) -> Robot:
    """The built-in G1 without actuators (kinematics only), cached per variant. Self-collision is
    on only for its contype / conaffinity bits, which the IK's collision bounds filter pairs by."""
    return load_robot(variant, options=ModelOptions(variant=variant, actuators="none", self_collision=True))


@dataclass
class Prepared:
    """Everything before the IK loop: the resampled source, the targets and how they came about."""

    source: HumanMotion  # resampled to the output fps and smoothed
    scaled: Scaled
    contacts: Contacts
    targets: ClipTargets
    drop: np.ndarray  # (T,) body lowering applied to reach planted feet (<= 0)
    orientation_sources: dict[str, str]


def prepare(human: HumanMotion, robot: Robot, fps: float, cfg: RetargetConfig) -> Prepared:
    """Steps 1-5 of the module docstring: the per-frame IK targets of a validated human clip."""
    src = smooth_human(resample_human(human, float(fps)), cfg.input_smoothing, cfg.input_smoothing_frames)
    scaled = scale_to_robot(src, robot)
    contacts = Contacts.detect(src, cfg.contact)
    ground(scaled, contacts.points, cfg.contact.ground_percentile)
    drop, held = np.zeros(src.num_frames), np.zeros(scaled.targets.shape[:2])
    if cfg.hold_contacts:
        drop, held = plant_feet(scaled, src, contacts, src.fps, cfg.contact)
    else:
        lift_to_clearance(scaled, src, contacts, src.fps, cfg.contact)
    pelvis, torso, sources = orientation_targets(src, scaled, cfg.use_source_orientations)
    feet, foot_costs = foot_targets(scaled, held, cfg.ik)
    # Planted points weigh more (up to `contact_cost_boost` times), fading with the hold.
    base = np.array([cfg.ik.cost_of(r) for r in scaled.roles])
    targets = ClipTargets(
        points=scaled.targets, point_costs=base * (1.0 + (cfg.ik.contact_cost_boost - 1.0) * held),
        pelvis=pelvis, torso=torso, feet=feet, foot_costs=foot_costs,
    )  # fmt: skip
    return Prepared(src, scaled, contacts, targets, drop, sources)


Progress = Callable[[str, float], None]
"""`progress(phase, fraction)`: what a long retarget is doing, fraction 0-1 of the whole job."""


def retarget(
    human: HumanMotion,
    dof: int = 23,
    fps: float = 50.0,
    config: RetargetConfig | None = None,
    progress: Progress | None = None,
) -> tuple[Motion, QualityReport]:
    """Retarget a human clip to the G1 (23 or 29 DoF) at `fps`; see the module docstring."""
    t_start = time.perf_counter()
    report_progress = progress or (lambda phase, fraction: None)
    report_progress("preparing", 0.0)
    cfg = config or RetargetConfig()
    if dof not in (23, 29):
        raise ValueError(f"dof: must be 23 or 29, got {dof!r}")
    validate_human(human)
    variant = joint_set_for(dof)
    robot = retarget_robot(variant)
    prep = prepare(human, robot, fps, cfg)
    src, scaled = prep.source, prep.scaled

    t_ik = time.perf_counter()
    ik = FrameIK(robot, scaled.roles, cfg.ik)
    # The IK passes are most of the time (see benchmarks/bench_retarget.py): the first spans
    # 5-70 % of the job, the refinement after smoothing 70-85 %.
    start, split, end = 0.05, 0.70 if cfg.refine else 0.85, 0.85
    report_progress("solving IK", start)
    qpos = ik.solve_clip(
        prep.targets, src.fps, lambda done, total: report_progress("solving IK", start + (split - start) * done / total)
    )
    ik_seconds = time.perf_counter() - t_ik
    qpos = smooth_qpos(robot, qpos, cfg.smoothing * src.fps)
    qpos, shift = ground_root(robot, qpos, prep.contacts.support, cfg.ground_smoothing * src.fps)
    refine = None
    if cfg.refine:
        t_refine = time.perf_counter()
        refine = RefineIK(robot, cfg.ik)
        refined = refine.refine_clip(
            lock_feet(robot, qpos, prep.contacts, src.fps, cfg.contact),
            lambda done, total: report_progress("holding feet", split + (end - split) * done / total),
        )
        qpos = smooth_correction(robot, qpos, refined, cfg.refine_smoothing * src.fps)
        ik_seconds += time.perf_counter() - t_refine
    qpos, lift = floor_guard(robot, qpos)

    motion = Motion(
        fps=src.fps,
        root_pos=qpos[:, :3].copy(),
        root_quat_wxyz=quat.normalize(qpos[:, 3:7]),
        joint_pos=qpos[:, robot.qpos_adr].copy(),
        joint_set=variant,
        name=human.name,
        source=human.source,
        description=human.description,
    )
    report_progress("checking quality", 0.85)
    report = assess(
        robot, motion, scaled.roles, scaled.targets, self_collision=cfg.self_collision_check, ik_seconds=ik_seconds
    )
    feet = [
        (f"{side}_{kind}", kind) for side in SIDES for kind in ("ankle", "foot") if f"{side}_{kind}" in src.canonical
    ]
    report.extra["source_foot_skating_cm_s"] = round(
        source_skating(
            src.positions[:, [src.canonical[r] for r, _ in feet]], np.array([prep.contacts.rest[k] for _, k in feet]),
            scaled.root_scale, src.fps,
        ),
        3,
    )  # fmt: skip
    source_collides, source_pairs = source_self_collision(scaled.roles, scaled.targets, cfg.source_body)
    report.extra["source_self_collision_frames"] = int(source_collides.sum())
    report.seconds = time.perf_counter() - t_start
    motion.meta = {
        "generator": "gmt_play.retarget",
        "robot": f"built-in {variant}",
        "human": {
            "fps": human.fps, "frames": human.num_frames, "joints": len(human.joint_names),
            "roles": scaled.roles, "meta": human.meta,
        },
        "scales": {r: round(s, 6) for r, s in scaled.scales.items()},
        "human_bone_lengths_m": {r: round(v, 6) for r, v in scaled.human_lengths.items()},
        "robot_bone_lengths_m": {r: round(v, 6) for r, v in scaled.robot_lengths.items()},
        "root_scale": round(scaled.root_scale, 6),
        "ground_offset_m": round(scaled.ground_offset, 6),
        "contact_fraction": {k: round(float(v.mean()), 4) for k, v in prep.contacts.points.items()},
        "max_root_shift_m": round(float(np.max(np.abs(shift))), 6),
        "max_reach_drop_m": round(float(-np.min(prep.drop)), 6),
        "orientation_targets": prep.orientation_sources,
        "ik_fallbacks": ik.fallbacks + (refine.fallbacks if refine else 0),
        "ik_relaxed_iterations": ik.relaxed + (refine.relaxed if refine else 0),
        "max_floor_guard_lift_m": round(float(np.max(lift)), 6),
        "source_self_collision_pairs": source_pairs,
        "config": cfg.to_dict(),
        "quality": report.to_dict(),
    }  # fmt: skip
    return motion, report
