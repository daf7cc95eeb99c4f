"""The paper's reward terms as one vectorised function; returns the total and each weighted term.

One term beyond the paper's table: a joint-limit penalty (mjlab's and legged_gym's), because without
it the policy learned to stand on a foot's edge with the ankle roll pressed past its limit — the limit
constraint is stiffer than the ankle's PD loop (docs/experiments/2026-12-13-default-teacher-run.md)."""

from __future__ import annotations

import numpy as np

from gmt_play import quat
from gmt_train.env.config import RewardConfig


def compute_rewards(cfg: RewardConfig, *, q, qd, ref_q, ref_qd, root_quat, ref_root_quat, height, ref_height,
                    lin_vel, ref_lin_vel, key_sq_err, foot_speed, contact, qdd, action, prev_action,
                    q_soft_limits: np.ndarray | None = None, root_xy: np.ndarray | None = None,
                    ref_root_xy: np.ndarray | None = None):  # fmt: skip
    """Tracking terms are exp(-k·err²) (1 for perfect tracking); penalties are negative weights."""
    r, p, _ = quat.to_euler_xyz(root_quat)
    rr, rp, _ = quat.to_euler_xyz(np.asarray(ref_root_quat, dtype=np.float64))
    v = quat.rotate_inv(quat.yaw_quat(root_quat), lin_vel)
    vr = quat.rotate_inv(quat.yaw_quat(np.asarray(ref_root_quat, dtype=np.float64)), ref_lin_vel)
    terms = {
        "joint_pos": cfg.w_joint_pos * np.exp(-cfg.k_joint_pos * ((ref_q - q) ** 2).sum(axis=1)),
        "joint_vel": cfg.w_joint_vel * np.exp(-cfg.k_joint_vel * ((ref_qd - qd) ** 2).sum(axis=1)),
        "root_pose": cfg.w_root_pose
        * np.exp(-cfg.k_root_pose * ((rr - r) ** 2 + (rp - p) ** 2 + (ref_height - height) ** 2)),
        "root_vel": cfg.w_root_vel * np.exp(-cfg.k_root_vel * ((vr - v) ** 2).sum(axis=1)),
        "key_body": cfg.w_key_body * np.exp(-cfg.k_key_body * key_sq_err),
        "alive": np.full(len(q), cfg.w_alive),
        "foot_slip": cfg.w_foot_slip * (foot_speed * contact).sum(axis=1),
        "joint_vel_pen": cfg.w_joint_vel_pen * (qd**2).sum(axis=1),
        "joint_acc": cfg.w_joint_acc * (qdd**2).sum(axis=1),
        "action_rate": cfg.w_action_rate * ((action - prev_action) ** 2).sum(axis=1),
    }
    if q_soft_limits is not None and cfg.w_joint_limit:
        lo, hi = q_soft_limits[:, 0], q_soft_limits[:, 1]
        terms["joint_limit"] = cfg.w_joint_limit * (np.clip(lo - q, 0, None) + np.clip(q - hi, 0, None)).sum(axis=1)
    if cfg.w_root_path and root_xy is not None:
        # World-frame root path: the local terms above let a walking clip be "tracked" in place.
        terms["root_path"] = cfg.w_root_path * np.exp(-cfg.k_root_path * ((ref_root_xy - root_xy) ** 2).sum(axis=1))
    total = sum(terms.values())
    return total, terms
