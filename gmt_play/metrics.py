"""Tracking metrics (GMT's definitions) per policy step and aggregated over steps and clips.

Per step, over the 9 key bodies and the joints:
  E_mpkpe (mm)     mean L2 distance of key bodies, each relative to its own root and rotated into
                   its own heading (yaw-only) frame;
  E_mpjpe (rad)    mean absolute joint-angle difference;
  E_vel (m/s)      L2 norm of the root linear-velocity difference, each in its own heading frame;
  E_yaw_vel (rad/s) absolute difference of root yaw rates;
  global MPKPE (mm) mean L2 distance of key bodies in the world frame (PHC-style).
A clip fails when the robot falls (pelvis below 0.3 m, or torso tilt beyond 60 deg and beyond the
reference torso's own tilt by 20 deg, so following a bow or a pick-up is no fall) or the mean
key-body error exceeds 0.5 m — measured as E_mpkpe is (root-relative, heading frame) by default,
or in the world frame (`key_body_frame="global"`, stricter: it also counts drift of the whole
body, which a policy without global position input cannot observe); completion is the fraction of
the clip tracked before failure.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from gmt_play import quat

METRIC_KEYS = ("E_mpkpe", "E_mpjpe", "E_vel", "E_yaw_vel", "global_mpkpe")


def local_key_bodies(key_pos: np.ndarray, root_pos: np.ndarray, root_quat: np.ndarray) -> np.ndarray:
    """(..., K, 3) key bodies relative to the root in the root's heading frame."""
    heading = quat.yaw_quat(root_quat)[..., None, :]  # broadcasts over the bodies
    rel = key_pos - root_pos[..., None, :]
    return quat.rotate_inv(heading, rel)


def heading_velocity(lin_vel: np.ndarray, root_quat: np.ndarray) -> np.ndarray:
    return quat.rotate_inv(quat.yaw_quat(root_quat), lin_vel)


@dataclass
class StepErrors:
    """Arrays of shape (S,) — one value per policy step."""

    E_mpkpe: np.ndarray
    E_mpjpe: np.ndarray
    E_vel: np.ndarray
    E_yaw_vel: np.ndarray
    global_mpkpe: np.ndarray


def step_errors(
    robot_key: np.ndarray,
    ref_key: np.ndarray,
    robot_root_pos: np.ndarray,
    ref_root_pos: np.ndarray,
    robot_root_quat: np.ndarray,
    ref_root_quat: np.ndarray,
    robot_joints: np.ndarray,
    ref_joints: np.ndarray,
    robot_lin_vel: np.ndarray,
    ref_lin_vel: np.ndarray,
    robot_yaw_rate: np.ndarray,
    ref_yaw_rate: np.ndarray,
) -> StepErrors:
    """All inputs carry a leading step axis; velocities are world frame, yaw rates in rad/s."""
    return step_errors_by_body(
        robot_key, ref_key, robot_root_pos, ref_root_pos, robot_root_quat, ref_root_quat,
        robot_joints, ref_joints, robot_lin_vel, ref_lin_vel, robot_yaw_rate, ref_yaw_rate,
    )[0]  # fmt: skip


def step_errors_by_body(
    robot_key: np.ndarray,
    ref_key: np.ndarray,
    robot_root_pos: np.ndarray,
    ref_root_pos: np.ndarray,
    robot_root_quat: np.ndarray,
    ref_root_quat: np.ndarray,
    robot_joints: np.ndarray,
    ref_joints: np.ndarray,
    robot_lin_vel: np.ndarray,
    ref_lin_vel: np.ndarray,
    robot_yaw_rate: np.ndarray,
    ref_yaw_rate: np.ndarray,
) -> tuple[StepErrors, np.ndarray, np.ndarray]:
    """step_errors, plus the (S, K) distance of each key body in m that E_mpkpe (root-relative,
    heading frame) and global MPKPE (world) average."""
    local_r = local_key_bodies(robot_key, robot_root_pos, robot_root_quat)
    local_g = local_key_bodies(ref_key, ref_root_pos, ref_root_quat)
    vel_r = heading_velocity(robot_lin_vel, robot_root_quat)
    vel_g = heading_velocity(ref_lin_vel, ref_root_quat)
    local = np.linalg.norm(local_r - local_g, axis=-1)
    world = np.linalg.norm(robot_key - ref_key, axis=-1)
    errors = StepErrors(
        E_mpkpe=local.mean(axis=-1) * 1000.0,
        E_mpjpe=np.abs(robot_joints - ref_joints).mean(axis=-1),
        E_vel=np.linalg.norm(vel_r - vel_g, axis=-1),
        E_yaw_vel=np.abs(np.asarray(robot_yaw_rate) - np.asarray(ref_yaw_rate)),
        global_mpkpe=world.mean(axis=-1) * 1000.0,
    )
    return errors, local, world


@dataclass(frozen=True)
class FailureRule:
    min_pelvis_height: float = 0.3  # m
    max_tilt: float = np.deg2rad(60.0)  # rad, torso tilt from vertical
    # ...and beyond the reference torso's own tilt by this much (rad): where the reference bends over
    # (a bow, picking something up), tilting with it is tracking, not falling.
    tilt_over_reference: float = np.deg2rad(20.0)
    max_key_body_error: float = 0.5  # m, mean key-body distance...
    key_body_frame: str = "local"  # ...as E_mpkpe measures it ("local") or in the world ("global")

    def __post_init__(self):
        if self.key_body_frame not in ("local", "global"):
            raise ValueError(f"failure rule: key_body_frame must be 'local' or 'global', not {self.key_body_frame!r}")


def tilt_angle(body_quat: np.ndarray) -> np.ndarray:
    """Angle between the body's z axis and world up."""
    q = np.asarray(body_quat, dtype=np.float64)
    x, y = q[..., 1], q[..., 2]
    # The world z of the body's z axis: 1 - 2(x² + y²), the (2, 2) entry of its rotation matrix.
    # Rotating (0, 0, 1) by q with quat.rotate rounds to exactly this, at a tenth of the cost.
    up_z = 1.0 - 2.0 * (x * x + y * y)
    return np.arccos(np.minimum(np.maximum(up_z, -1.0), 1.0))


def failure_reason(pelvis_z: float, torso_quat: np.ndarray, key_err_m: float, rule: FailureRule,
                   ref_torso_quat: Callable[[], np.ndarray | None] | None = None) -> str | None:  # fmt: skip
    """Why this step fails the clip, or None. `ref_torso_quat` gives the reference torso's
    orientation now (asked for only when the robot's torso is past max_tilt; None: not known)."""
    if not math.isfinite(pelvis_z):
        return "diverged"
    if pelvis_z < rule.min_pelvis_height:
        return f"fall: pelvis below {rule.min_pelvis_height:.2f} m"
    tilt = float(tilt_angle(torso_quat))
    if tilt > rule.max_tilt:
        ref_q = None if ref_torso_quat is None else ref_torso_quat()
        if ref_q is None:
            return f"fall: torso tilt beyond {np.rad2deg(rule.max_tilt):.0f} deg"
        bound = float(tilt_angle(ref_q)) + rule.tilt_over_reference
        if tilt > bound:
            if bound <= rule.max_tilt:
                return f"fall: torso tilt beyond {np.rad2deg(rule.max_tilt):.0f} deg"
            return (f"fall: torso tilt beyond {np.rad2deg(bound):.0f} deg (the reference's own "
                    f"{np.rad2deg(bound - rule.tilt_over_reference):.0f} + {np.rad2deg(rule.tilt_over_reference):.0f})")  # fmt: skip
    if key_err_m > rule.max_key_body_error:
        return f"tracking: mean key-body error above {rule.max_key_body_error:.2f} m"
    return None


# When a step counts as at a limit (safety_stats' defaults; the playground's run summary uses them too).
TORQUE_LIMIT_TOL = 0.99  # |torque| at or above this share of the joint's limit
JOINT_LIMIT_MARGIN = 0.01  # rad: joint within this of either end of its range


@dataclass
class SafetyStats:
    """What a user checks before hardware."""

    torque_limit_share: float  # share of steps where any joint torque is at its limit
    joint_limit_share: float  # share of steps where any joint is within margin of its range
    foot_slip: float  # mean horizontal speed of feet in contact (m/s)


def safety_stats(
    torques: np.ndarray,
    torque_limits: np.ndarray,
    joints: np.ndarray,
    joint_ranges: np.ndarray,
    foot_speed: np.ndarray,
    foot_contact: np.ndarray,
    torque_tol: float = TORQUE_LIMIT_TOL,
    joint_margin: float = JOINT_LIMIT_MARGIN,
) -> SafetyStats:
    at_torque = np.any(np.abs(torques) >= torque_tol * torque_limits, axis=-1)
    at_joint = np.any(
        (joints <= joint_ranges[:, 0] + joint_margin) | (joints >= joint_ranges[:, 1] - joint_margin), axis=-1
    )
    contact = foot_contact.astype(bool)
    slip = float(foot_speed[contact].mean()) if contact.any() else 0.0
    return SafetyStats(float(at_torque.mean()), float(at_joint.mean()), slip)


def summarize(errors: StepErrors, valid: np.ndarray | None = None) -> dict[str, float]:
    """Mean of each metric over the (valid) steps."""
    out = {}
    for key, values in asdict(errors).items():
        v = np.asarray(values)
        if valid is not None:
            v = v[valid]
        out[key] = float(v.mean()) if v.size else float("nan")
    return out


def aggregate(clips: list[dict[str, float]]) -> dict[str, float]:
    """Mean over clips of each per-clip mean (the paper's reporting)."""
    keys = [k for k in METRIC_KEYS + ("completion", "success") if any(k in c for c in clips)]
    return {k: float(np.nanmean([float(c[k]) for c in clips if k in c])) for k in keys}


def top_percentile_curve(values: np.ndarray, percentiles: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Error at the top-p% of clips (the paper's figure): p from 0 to 100 and the error there."""
    percentiles = np.linspace(0, 100, 101) if percentiles is None else percentiles
    v = np.sort(np.asarray(values))[::-1]
    return percentiles, np.percentile(v, 100 - percentiles) if v.size else np.full_like(percentiles, np.nan)
