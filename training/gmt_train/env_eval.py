"""Periodic evaluation on held-out clips with the runtime's metrics (deterministic actions, no
randomisation, every clip from its first frame)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from gmt_play import quat
from gmt_play.metrics import step_errors
from gmt_train.env.config import EnvConfig, RandomizationConfig
from gmt_train.env.tracking_env import TrackingEnv


def evaluate(policy_fn, motions, env_cfg: EnvConfig, group: str, seconds: float = 10.0, rollouts: int = 1,
             seed: int = 0) -> dict:  # fmt: skip
    """Run each clip from its start; policy_fn(obs_group_tensor) -> action means. Returns runtime metrics.

    rollouts=1: one clean rollout per clip (no start noise): "completed from the first frame". rollouts=K>1: K rollouts per clip from starts perturbed by the training env's
    reference-state-init noise (joints, root x-y; `seed`), because one rollout per clip makes
    completion a coarse number (a 1 M-sample continuation of one run moved walk_stand from 41 % to
    100 % and J_Dance18_TikTok from 100 % to 42 %). Per clip, completion and success are then means
    over the K rollouts and errors means over every tracked frame.
    """
    from gmt_train.env.adaptive_sampling import SamplingConfig

    n = len(motions)
    noise = {} if rollouts > 1 else {"init_noise_joint": 0.0, "init_noise_root_xy": 0.0}
    cfg = replace(env_cfg, num_envs=n * rollouts, randomization=RandomizationConfig.off(), episode_s=seconds,
                  sampling=SamplingConfig(adaptive=False, max_len=1e9), seed=seed, **noise)  # fmt: skip
    env = TrackingEnv(motions, cfg)
    clip = np.tile(np.arange(n), rollouts)
    env.reset_envs(np.arange(n * rollouts), sub=clip)  # uncut: sub-clip i = clip i, from its start
    alive = np.ones(n * rollouts, dtype=bool)
    steps = np.zeros(n * rollouts, dtype=int)
    failed = np.zeros(n * rollouts, dtype=bool)
    names = ("E_mpkpe", "E_mpjpe", "E_vel", "E_yaw_vel", "global_mpkpe")
    sums = {k: np.zeros(n * rollouts) for k in names}  # summed over the frames each env tracked
    horizon = (env.t_end - env.t0) / cfg.control_dt
    obs = env.get_observations()
    for _ in range(int(np.ceil(horizon.max()))):
        with torch.no_grad():
            a = policy_fn(obs[group])
        ref = env._reference()
        q = env.qpos
        e = step_errors(env.key_bodies(), ref.key_body_pos, q[:, :3], ref.root_pos, q[:, 3:7], ref.root_quat_wxyz,
                        q[:, env.qadr], ref.joint_pos, env.qvel[:, :3], ref.root_lin_vel,
                        quat.rotate(q[:, 3:7], env.qvel[:, 3:6])[:, 2],
                        quat.rotate_inv(quat.yaw_quat(ref.root_quat_wxyz), ref.root_ang_vel)[:, 2])  # fmt: skip
        for k in names:
            sums[k] += np.where(alive, getattr(e, k), 0.0)
        obs, _, dones, extras = env.step(a)
        d = dones.numpy() & alive
        failed |= d & ~extras["time_outs"].numpy()
        steps[alive] += 1
        alive &= ~d
        if not alive.any():
            break
    completion = np.minimum(1.0, steps / np.maximum(horizon, 1))
    success = ~failed & (steps >= horizon - 1)
    clips = []
    for i, m in enumerate(motions):
        mine = clip == i
        frames = steps[mine].sum()
        clips.append({"clip": m.name, "success": float(success[mine].mean()), "completion": float(completion[mine].mean()),
                      **{k: float(v[mine].sum() / frames) if frames else float("nan") for k, v in sums.items()}})  # fmt: skip
    if rollouts > 1:
        for c in clips:
            c["rollouts"] = rollouts
    agg = {
        k: float(np.nanmean([c[k] for c in clips]))
        for k in ("success", "completion", "E_mpkpe", "E_mpjpe", "E_vel", "E_yaw_vel")
    }
    return {"aggregate": agg, "clips": clips}
