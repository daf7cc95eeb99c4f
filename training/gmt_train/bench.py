"""`gmt-train bench`: environment samples/s against the raw MuJoCo stepping ceiling of the same model,
measured in the same run, for several env counts and 1 or 2 workers."""

from __future__ import annotations

import json
import resource
import time

import mujoco
import numpy as np
import torch

from gmt_train.env.config import EnvConfig


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def raw_ceiling(env, steps: int, threads: int) -> float:
    """Samples/s of the bare batched rollout (same models, states and controls), no env logic."""
    from mujoco import rollout

    base = env.pool.base if hasattr(env, "pool") else None
    n = env.num_envs
    models = [env.pool.variants[k].model for k in env.env_model]
    datas = [mujoco.MjData(base) for _ in range(threads)]
    roller = rollout.Rollout(nthread=threads)
    state = env.state.copy()
    ctrl = np.tile(env.default, (n, env.cfg.decimation, 1))
    out_s = np.zeros((n, env.cfg.decimation, state.shape[1]))
    out_d = np.zeros((n, env.cfg.decimation, base.nsensordata))
    t = time.perf_counter()
    for _ in range(steps):
        roller.rollout(
            models, datas, state, ctrl, nstep=env.cfg.decimation, state=out_s, sensordata=out_d, skip_checks=True
        )
        state[:] = out_s[:, -1]
    return n * steps / (time.perf_counter() - t)


def run(motions, env_counts=(64, 256, 1024), workers=(1, 2), steps: int = 30) -> list[dict]:
    from gmt_train.env.tracking_env import TrackingEnv

    rows = []
    for n in env_counts:
        for w in workers:
            before = _rss_mb()
            env = TrackingEnv(motions, EnvConfig(num_envs=n, threads=w))
            mem = (_rss_mb() - before) / n
            a = torch.zeros(n, 23)
            env.step(a)
            t = time.perf_counter()
            for _ in range(steps):
                env.step(a)
            sps = n * steps / (time.perf_counter() - t)
            ceiling = raw_ceiling(env, steps, w)
            rows.append({"num_envs": n, "workers": w, "samples_per_s": sps, "raw_physics_ceiling": ceiling,
                         "ratio": sps / ceiling, "memory_mb_per_env": max(mem, 0.0)})  # fmt: skip
            print(f"  N={n:5d} workers={w}: {sps:8.0f} samples/s, ceiling {ceiling:8.0f} ({sps / ceiling:.0%}), "
                  f"~{max(mem, 0):.2f} MB/env", flush=True)  # fmt: skip
    for n in env_counts:
        one = next(r for r in rows if r["num_envs"] == n and r["workers"] == 1)
        two = next((r for r in rows if r["num_envs"] == n and r["workers"] == 2), None)
        if two:
            two["scaling_1_to_2"] = two["samples_per_s"] / one["samples_per_s"]
    return rows


def main(args) -> int:
    from gmt_train.data import load_training_motions

    motions = load_training_motions(args.data)
    counts = tuple(int(x) for x in args.envs.split(","))
    rows = run(motions, counts, tuple(int(x) for x in args.workers.split(",")), args.steps)
    if args.json:
        print(json.dumps(rows, indent=2))
    return 0
