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


def evaluate(policy_fn, motions, env_cfg: EnvConfig, group: str, seconds: float = 10.0) -> dict:
    """Run each clip once; policy_fn(obs_group_tensor) -> action means. Returns runtime metrics."""
    from gmt_train.env.adaptive_sampling import SamplingConfig

    n = len(motions)
    cfg = replace(env_cfg, num_envs=n, randomization=RandomizationConfig.off(), init_noise_joint=0.0,
                  init_noise_root_xy=0.0, episode_s=seconds, sampling=SamplingConfig(adaptive=False, max_len=1e9))  # fmt: skip
    env = TrackingEnv(motions, cfg)
    env.reset_envs(np.arange(n), sub=np.arange(n))  # one env per clip from its start (uncut: sub-clip i = clip i)
    alive = np.ones(n, dtype=bool)
    steps = np.zeros(n, dtype=int)
    errs = {k: [[] for _ in range(n)] for k in ("E_mpkpe", "E_mpjpe", "E_vel", "E_yaw_vel", "global_mpkpe")}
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
        for k in errs:
            for i in np.nonzero(alive)[0]:
                errs[k][i].append(float(getattr(e, k)[i]))
        obs, _, dones, extras = env.step(a)
        d = dones.numpy() & alive
        failed = d & ~extras["time_outs"].numpy()
        steps[alive] += 1
        alive &= ~d
        for i in np.nonzero(failed)[0]:
            steps[i] = -steps[i]  # mark failure
        if not alive.any():
            break
    clips = []
    for i, m in enumerate(motions):
        done = abs(steps[i])
        clips.append({"clip": m.name, "success": float(steps[i] >= 0 and done >= horizon[i] - 1),
                      "completion": min(1.0, done / max(horizon[i], 1)),
                      **{k: float(np.mean(v[i])) if v[i] else float("nan") for k, v in errs.items()}})  # fmt: skip
    agg = {
        k: float(np.nanmean([c[k] for c in clips]))
        for k in ("success", "completion", "E_mpkpe", "E_mpjpe", "E_vel", "E_yaw_vel")
    }
    return {"aggregate": agg, "clips": clips}
