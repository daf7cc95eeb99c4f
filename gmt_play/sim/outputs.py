"""Episode outputs: per-step metrics, the debugging dump (.npz) and a rerun recording (.rrd)."""

from __future__ import annotations

from pathlib import Path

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
    out = summarize(errs)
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
    """Rerun recording: robot and reference key bodies and roots, errors, gating, torques over time."""
    import rerun as rr

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(application_id="gmt-play", recording_id=name)
    rec.save(str(path))
    errs = episode_errors(ep, sim)
    names = list(sim.cfg.joint_names)
    for i, r in enumerate(ep.records):
        rec.set_time("step", sequence=i)
        rec.set_time("time", duration=r.time)
        rec.log("world/robot/key_bodies", rr.Points3D(r.key_body, radii=0.03, colors=[[230, 120, 30]]))
        rec.log("world/reference/key_bodies", rr.Points3D(r.ref_key_body, radii=0.03, colors=[[80, 160, 255]]))
        rec.log(
            "world/robot/root",
            rr.Transform3D(translation=r.qpos[:3], quaternion=rr.Quaternion(xyzw=np.r_[r.qpos[4:7], r.qpos[3]])),
        )
        rec.log(
            "world/reference/root",
            rr.Transform3D(
                translation=r.ref_root_pos,
                quaternion=rr.Quaternion(xyzw=np.r_[r.ref_root_quat[1:], r.ref_root_quat[0]]),
            ),
        )
        for key in ("E_mpkpe", "E_mpjpe", "E_vel", "E_yaw_vel", "global_mpkpe"):
            rec.log(f"errors/{key}", rr.Scalars([float(getattr(errs, key)[i])]))
        if r.gating is not None:
            for k, g in enumerate(r.gating):
                rec.log(f"gating/expert_{k}", rr.Scalars([float(g)]))
        for j, n in enumerate(names):
            rec.log(f"torque/{n}", rr.Scalars([float(r.torque[j])]))
    rec.flush()
    return path
