"""Episode outputs: per-step metrics, the debugging dump (.npz) and a rerun recording (.rrd)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from gmt_play.metrics import StepErrors, safety_stats, step_errors, summarize
from gmt_play.sim.loop import Episode, Simulator


def episode_errors(ep: Episode, sim: Simulator) -> StepErrors:
    qpos = ep.stack("qpos")
    return step_errors(
        robot_key=ep.stack("key_body"),
        ref_key=ep.stack("ref_key_body"),
        robot_root_pos=qpos[:, :3],
        ref_root_pos=ep.stack("ref_root_pos"),
        robot_root_quat=qpos[:, 3:7],
        ref_root_quat=ep.stack("ref_root_quat"),
        robot_joints=qpos[:, sim.qadr],
        ref_joints=ep.stack("ref_dof_pos"),
        robot_lin_vel=ep.stack("root_lin_vel"),
        ref_lin_vel=ep.stack("ref_lin_vel"),
        robot_yaw_rate=ep.stack("yaw_rate"),
        ref_yaw_rate=ep.stack("ref_yaw_rate"),
    )


def episode_summary(ep: Episode, sim: Simulator) -> dict:
    """Per-clip numbers: metric means, success, completion, reason, pre-hardware checks."""
    if not ep.records:
        return {"success": 0.0, "completion": 0.0, "reason": ep.reason, "steps": 0}
    errs = episode_errors(ep, sim)
    safety = safety_stats(
        ep.stack("torque"), sim.tau_max, ep.stack("qpos")[:, sim.qadr], sim.jrange,
        ep.stack("foot_speed"), ep.stack("foot_contact"),
    )  # fmt: skip
    out: dict[str, Any] = summarize(errs)  # the metric means, then other kinds of value
    out.update(
        success=0.0 if ep.failed else 1.0,
        completion=ep.completion,
        reason=ep.reason,
        steps=len(ep.records),
        torque_limit_share=safety.torque_limit_share,
        joint_limit_share=safety.joint_limit_share,
        foot_slip=safety.foot_slip,
    )
    return out


def write_dump(ep: Episode, sim: Simulator, path: str | Path) -> Path:
    """One row per policy step, exactly the arrays `gmt-play play --dump` documents."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        np.savez(
            f,
            time=ep.stack("time"),
            motion_time=ep.stack("motion_time"),
            qpos=ep.stack("qpos"),
            qvel=ep.stack("qvel"),
            imu_quat=ep.stack("imu_quat"),
            imu_gyro=ep.stack("imu_gyro"),
            obs=ep.stack("obs"),
            action=ep.stack("action"),
            ref_dof_pos=ep.stack("ref_dof_pos"),
            joint_names=np.array(sim.cfg.joint_names),
        )
    return path


def write_recording(ep: Episode, sim: Simulator, path: str | Path, name: str = "gmt-play") -> Path:
    """Rerun recording: robot and reference key bodies and roots, errors, gating, torques over time.

    Sent as columns (one call per entity for the whole episode): logging step by step took ~8 ms a
    step, 23 s for a minute at 50 Hz.
    """
    import rerun as rr

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(application_id="gmt-play", recording_id=name)
    rec.save(str(path))
    if not ep.records:
        rec.flush()
        return path
    errs = episode_errors(ep, sim)
    n = len(ep.records)
    times = [rr.TimeColumn("step", sequence=np.arange(n)), rr.TimeColumn("time", duration=ep.stack("time"))]

    def send(entity: str, columns) -> None:
        rr.send_columns(entity, indexes=times, columns=columns, recording=rec)

    for who, key, color in (("robot", "key_body", [230, 120, 30]), ("reference", "ref_key_body", [80, 160, 255])):
        pts = ep.stack(key)  # (n, K, 3)
        k = pts.shape[1]
        send(
            f"world/{who}/key_bodies",
            rr.Points3D.columns(positions=pts.reshape(-1, 3), radii=np.full(n * k, 0.03, np.float32),
                                colors=np.tile(np.array(color, np.uint8), (n * k, 1))).partition([k] * n),
        )  # fmt: skip
    qpos = ep.stack("qpos")
    ref_quat = ep.stack("ref_root_quat")
    for who, pos, wxyz in (("robot", qpos[:, :3], qpos[:, 3:7]), ("reference", ep.stack("ref_root_pos"), ref_quat)):
        send(f"world/{who}/root", rr.Transform3D.columns(translation=pos, quaternion=np.c_[wxyz[:, 1:], wxyz[:, :1]]))
    for key in ("E_mpkpe", "E_mpjpe", "E_vel", "E_yaw_vel", "global_mpkpe"):
        send(f"errors/{key}", rr.Scalars.columns(scalars=np.asarray(getattr(errs, key), np.float64)))
    if ep.records[0].gating is not None:
        gates = ep.stack("gating")
        for k in range(gates.shape[1]):
            send(f"gating/expert_{k}", rr.Scalars.columns(scalars=gates[:, k].astype(np.float64)))
    torque = ep.stack("torque")
    for j, joint in enumerate(sim.cfg.joint_names):
        send(f"torque/{joint}", rr.Scalars.columns(scalars=torque[:, j].astype(np.float64)))
    rec.flush()
    return path
