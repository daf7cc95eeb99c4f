"""`gmt-train bench`: environment samples/s against the raw MuJoCo stepping ceiling of the same model,
measured in the same run, for several env counts and 1 or 2 workers."""

from __future__ import annotations

import json
import resource
import sys
import time

import numpy as np

from gmt_train.env.config import EnvConfig


def _rss_mb() -> float:
    """Current resident memory (not the peak, which only grows), from /proc when available."""
    try:
        pages = int(open("/proc/self/statm").read().split()[1])
        return pages * resource.getpagesize() / 2**20
    except OSError:  # pragma: no cover - not Linux
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def raw_ceiling(env, steps: int, threads: int) -> float:
    """Samples/s of the bare batched rollout (same models, states and controls), no env logic."""
    import mujoco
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


def run(motions, env_counts=(64, 256, 1024), workers=(1, 2), steps: int = 30, backend: str = "threads") -> list[dict]:
    """`threads`: one process, MuJoCo rollout threads = workers. `ray`: Ray shards (processes), one
    core each; the ceiling is then the bare rollout with as many threads, in this process."""
    import torch

    from gmt_train.env.sharded_env import ShardedEnv
    from gmt_train.env.tracking_env import TrackingEnv

    rows = []
    for n in env_counts:
        for w in workers:
            import gc

            gc.collect()
            before = _rss_mb()
            local = TrackingEnv(motions, EnvConfig(num_envs=n, threads=w))
            local.step(torch.zeros(n, 23))  # buffers touched once
            mem = (_rss_mb() - before) / n
            env = (
                local if backend == "threads" else ShardedEnv(motions, EnvConfig(num_envs=n), workers=w, backend="ray")
            )
            a = torch.zeros(n, 23)
            env.step(a)
            t = time.perf_counter()
            for _ in range(steps):
                env.step(a)
            sps = n * steps / (time.perf_counter() - t)
            if env is not local:
                env.close()
            ceiling = raw_ceiling(local, steps, w)
            rows.append({"num_envs": n, "workers": w, "backend": backend, "samples_per_s": sps,
                         "raw_physics_ceiling": ceiling, "ratio": sps / ceiling, "memory_mb_per_env": max(mem, 0.0)})  # fmt: skip
            print(f"  N={n:5d} workers={w}: {sps:8.0f} samples/s, ceiling {ceiling:8.0f} ({sps / ceiling:.0%}), "
                  f"~{max(mem, 0):.2f} MB/env", file=sys.stderr, flush=True)  # fmt: skip
    for n in env_counts:
        one = next(r for r in rows if r["num_envs"] == n and r["workers"] == 1)
        two = next((r for r in rows if r["num_envs"] == n and r["workers"] == 2), None)
        if two:
            two["scaling_1_to_2"] = two["samples_per_s"] / one["samples_per_s"]
    return rows


def register(sub) -> None:
    b = sub.add_parser("bench", help="environment samples/s vs the raw MuJoCo ceiling")
    b.add_argument("--data", nargs="*", default=None, help="dataset folders/manifests (default: shipped motions)")
    b.add_argument("--envs", default="64,256,1024")
    b.add_argument("--workers", default="1,2", help="rollout threads (processes with Ray: see docs/training.md)")
    b.add_argument("--steps", type=int, default=30)
    b.add_argument("--backend", choices=["threads", "ray"], default="threads")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=main)


def main(args) -> int:
    from gmt_train.training_data import load_training_motions

    motions = load_training_motions(args.data)
    counts = tuple(int(x) for x in args.envs.split(","))
    # Progress goes to stderr so that `--json` leaves pure JSON on stdout.
    print(f"gmt-train bench: {len(motions)} clips, backend {args.backend}", file=sys.stderr, flush=True)
    rows = run(motions, counts, tuple(int(x) for x in args.workers.split(",")), args.steps, args.backend)
    if args.json:
        print(json.dumps(rows, indent=2))
    return 0
