"""Hardware-readiness metrics of one run (`gmt-play check`): torque, joint-velocity and joint-position
margins per joint against the G1's limits, smoothness, foot slip, contact forces and base tilt.

Each metric is a small function of plain arrays (tests feed them hand-made trajectories);
`analyse_clip` applies them to one episode and its PhysicsProbe, in the simulator's joint order.
"""

from __future__ import annotations

import re

import numpy as np

from gmt_play.metrics import TORQUE_LIMIT_TOL, tilt_angle

# Joint velocity limits of the G1's motors in rad/s (Unitree's G1 description, as mjlab's
# ElectricActuator constants: 7520-14 32, 7520-22 20, 5020 37, 4010 22; the ankles and the waist
# roll/pitch linkages are driven by 5020 pairs). The robot model carries no velocity limits.
_VELOCITY_LIMITS = (
    (r"_hip_(pitch|yaw)_joint$|^waist_yaw_joint$", 32.0),
    (r"_hip_roll_joint$|_knee_joint$", 20.0),
    (r"_ankle_(pitch|roll)_joint$|^waist_(roll|pitch)_joint$", 37.0),
    (r"_shoulder_(pitch|roll|yaw)_joint$|_elbow_joint$|_wrist_roll_joint$", 37.0),
    (r"_wrist_(pitch|yaw)_joint$", 22.0),
)
JOINT_LIMIT_NEAR = 0.01  # rad: a joint this close to an end of its range counts as at the limit
SERIES_POINTS = 500  # points kept of each per-step series for plots


def velocity_limit(joint: str) -> float:
    """The G1 motor velocity limit of a joint (rad/s); NaN for a joint the table does not know."""
    for pattern, limit in _VELOCITY_LIMITS:
        if re.search(pattern, joint):
            return limit
    return float("nan")


def torque_stats(torque: np.ndarray, limit: np.ndarray, tol: float = TORQUE_LIMIT_TOL) -> tuple[np.ndarray, np.ndarray]:
    """(peak |torque| / limit, share of samples with |torque| >= tol * limit), per joint.
    torque (N, J) in N·m, limit (J,) in N·m."""
    a = np.abs(np.asarray(torque, dtype=np.float64))
    lim = np.asarray(limit, dtype=np.float64)
    if a.size == 0:
        return np.full(lim.shape, np.nan), np.full(lim.shape, np.nan)
    return a.max(axis=0) / lim, (a >= tol * lim).mean(axis=0)


def velocity_ratio(qvel: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """Peak |joint velocity| / the motor's velocity limit, per joint. qvel (N, J) rad/s."""
    v = np.abs(np.asarray(qvel, dtype=np.float64))
    if v.size == 0:
        return np.full(np.shape(limit), np.nan)
    return v.max(axis=0) / np.asarray(limit, dtype=np.float64)


def position_margin(q: np.ndarray, ranges: np.ndarray, near: float = JOINT_LIMIT_NEAR) -> tuple[np.ndarray, np.ndarray]:
    """(smallest distance to either end of the range over the run, in rad, negative beyond it; share of
    samples within `near` of an end), per joint. q (S, J), ranges (J, 2)."""
    q = np.asarray(q, dtype=np.float64)
    lo, hi = np.asarray(ranges, dtype=np.float64).T
    if q.size == 0:
        return np.full(lo.shape, np.nan), np.full(lo.shape, np.nan)
    margin = np.minimum(q - lo, hi - q)
    return margin.min(axis=0), (margin <= near).mean(axis=0)


def action_rate(target: np.ndarray, dt: float) -> np.ndarray:
    """Mean |change of the command between policy steps| / dt, per joint (rad/s for PD targets)."""
    t = np.asarray(target, dtype=np.float64)
    if len(t) < 2:
        return np.full(t.shape[1:], np.nan)
    return np.abs(np.diff(t, axis=0)).mean(axis=0) / dt


def joint_jerk(qvel: np.ndarray, dt: float) -> np.ndarray:
    """Root mean square jerk per joint (rad/s³): the second difference of the joint velocity over dt²,
    at the policy's control rate."""
    v = np.asarray(qvel, dtype=np.float64)
    if len(v) < 3:
        return np.full(v.shape[1:], np.nan)
    jerk = (v[2:] - 2.0 * v[1:-1] + v[:-2]) / (dt * dt)
    return np.sqrt((jerk * jerk).mean(axis=0))


def foot_slip(speed: np.ndarray, contact: np.ndarray) -> tuple[float, np.ndarray]:
    """(mean horizontal foot speed over all in-contact samples of both feet, the same per foot) in m/s;
    0 where a foot never touches. speed and contact (S, 2)."""
    s = np.asarray(speed, dtype=np.float64)
    c = np.asarray(contact, dtype=bool)
    pooled = float(s[c].mean()) if c.any() else 0.0
    per_foot = np.array([float(s[c[:, k], k].mean()) if c[:, k].any() else 0.0 for k in range(s.shape[1])])
    return pooled, per_foot


def contact_force_peak(force: np.ndarray, weight: float) -> np.ndarray:
    """Peak contact force on each foot in body weights. force (N, 2) in N, weight in N."""
    f = np.asarray(force, dtype=np.float64)
    if f.size == 0:
        return np.full(f.shape[1:] or (2,), np.nan)
    return f.max(axis=0) / weight


def tilt_excess(robot_quat: np.ndarray, ref_quat: np.ndarray) -> tuple[float, float]:
    """(largest base tilt from vertical, largest tilt beyond the reference's at the same step), degrees.
    Quaternions (S, 4) w,x,y,z of the pelvis."""
    if len(robot_quat) == 0:
        return float("nan"), float("nan")
    robot = np.rad2deg(tilt_angle(robot_quat))
    ref = np.rad2deg(tilt_angle(ref_quat))
    return float(robot.max()), float((robot - ref).max())


def joint_torque_limits(sim) -> np.ndarray:
    """The motor torque limit of each joint in the simulator's joint order: the model's joint actuator
    force range where it has one, else the policy config's torque limit."""
    m = sim.model
    out = np.asarray(sim.tau_max, dtype=np.float64).copy()
    for k, name in enumerate(sim.cfg.joint_names):
        j = m.joint(name).id
        if m.jnt_actfrclimited[j]:
            out[k] = float(np.abs(m.jnt_actfrcrange[j]).max())
    return out


def downsample_max(x: np.ndarray, points: int = SERIES_POINTS) -> tuple[np.ndarray, int]:
    """(every window's maximum, the window length in samples): short peaks stay visible in a plot."""
    n = len(x)
    if n <= points:
        return x, 1
    w = int(np.ceil(n / points))
    pad = (-n) % w
    padded = np.concatenate([x, np.full((pad, *x.shape[1:]), -np.inf)])
    return padded.reshape(-1, w, *x.shape[1:]).max(axis=1), w


def analyse_clip(ep, sim, probe) -> dict:
    """Every readiness metric of one episode. `probe` is the run's PhysicsProbe (runner.py)."""
    names = list(sim.cfg.joint_names)
    if not ep.records:
        return {"joint_names": names, "values": {}, "per_joint": {}, "feet": {}, "series": {}}
    dt = float(sim.control_dt)
    phys = probe.arrays()
    limits = joint_torque_limits(sim)
    vlim = np.array([velocity_limit(n) for n in names])
    peak, at_limit = torque_stats(phys["torque"], limits)
    vratio = velocity_ratio(phys["qvel"], vlim)
    qpos = ep.stack("qpos")
    margin, near = position_margin(qpos[:, sim.qadr], sim.jrange)
    targets = ep.stack("target")
    rate = action_rate(targets, dt)
    jerk = joint_jerk(ep.stack("qvel")[:, sim.vadr], dt)
    slip, slip_feet = foot_slip(ep.stack("foot_speed"), ep.stack("foot_contact"))
    weight = float(sim.model.body_mass.sum() * np.linalg.norm(sim.model.opt.gravity))
    force_peak = contact_force_peak(phys["foot_force"], weight)
    tilt_max, excess = tilt_excess(qpos[:, 3:7], ep.stack("ref_root_quat"))
    robot_tilt = np.rad2deg(tilt_angle(qpos[:, 3:7])) - np.rad2deg(tilt_angle(ep.stack("ref_root_quat")))
    force_dt = probe.physics_dt if probe.force_per_physics_step else dt
    force_series, window = downsample_max(phys["foot_force"] / weight)
    stride = max(1, len(ep.records) // SERIES_POINTS)

    def worst(values: np.ndarray, fn=np.nanmax) -> float:
        return float(fn(values)) if np.isfinite(values).any() else float("nan")

    return {
        "joint_names": names,
        "values": {
            "torque_peak": worst(peak),
            "torque_limit_time": worst(at_limit),
            "joint_velocity": worst(vratio),
            "joint_position_margin": worst(margin, np.nanmin),
            "joint_limit_time": worst(near),
            "action_rate": worst(rate),
            "jerk": worst(jerk),
            "foot_slip": slip,
            "contact_force_peak": worst(force_peak),
            "base_tilt_max": tilt_max,
            "base_tilt_excess": excess,
        },
        "per_joint": {
            "torque_limit": limits.tolist(),
            "torque_peak": peak.tolist(),
            "torque_limit_time": at_limit.tolist(),
            "velocity_limit": vlim.tolist(),
            "joint_velocity": vratio.tolist(),
            "joint_position_margin": margin.tolist(),
            "joint_limit_time": near.tolist(),
            "action_rate": rate.tolist(),
            "jerk": jerk.tolist(),
        },
        "feet": {"foot_slip": slip_feet.tolist(), "contact_force_peak": force_peak.tolist()},
        "sampling": {
            "physics_dt": probe.physics_dt,
            "control_dt": dt,
            "contact_force_dt": force_dt,
            "physics_steps": len(phys["torque"]),
            "body_weight_N": weight,
        },
        "series": {
            "time": ep.stack("time")[::stride].tolist(),
            "tilt_excess": robot_tilt[::stride].tolist(),
            "foot_force_time": (np.arange(len(force_series)) * window * force_dt).tolist(),
            "foot_force": force_series.tolist(),
        },
    }
