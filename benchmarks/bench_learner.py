"""Learner benchmark: PPO update time per iteration and its share of wall time, end-to-end training
samples/s, against the environment alone (same envs, zero actions, no learning) in the same run.
Each `--learner-threads` value is one training run (torch threads during the update; collection is
the same). Usage: python benchmarks/bench_learner.py [--envs 256] [--iterations 6] [--learner-threads 1,2] [--json]
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "training"))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--envs", type=int, default=256)
    ap.add_argument("--iterations", type=int, default=6)
    ap.add_argument("--learner-threads", default="1,2")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    import torch
    from gmt_train.env.tracking_env import TrackingEnv
    from gmt_train.run_config import load_run_config
    from gmt_train.train import split_data

    with tempfile.TemporaryDirectory() as tmp:
        cfg = load_run_config(None, {"name": "bench", "out_dir": tmp, "data": [str(REPO / "motions" / "manifest.toml")],
                                     "total_samples": 10**9, "eval_every": 0, "checkpoint_every": 10**6,
                                     "env": {"num_envs": args.envs}})  # fmt: skip
        env = TrackingEnv(split_data(cfg)[0], cfg.env)
        zeros = torch.zeros(args.envs, 23)
        env.step(zeros)
        steps = cfg.ppo.steps_per_env * 2
        t = time.perf_counter()
        for _ in range(steps):
            env.step(zeros)
        env_only = args.envs * steps / (time.perf_counter() - t)
        del env
        results = [_train(cfg, args, int(n), env_only) for n in args.learner_threads.split(",")]
    if args.json:
        print(json.dumps(results, indent=2))
        return
    for out in results:
        print(f"learner ({out['device']}, {out['learner_threads']} update threads, {args.envs} envs x "
              f"{cfg.ppo.steps_per_env} steps = {out['samples_per_iteration']} samples/iteration):")  # fmt: skip
        print(f"  PPO update {out['update_s_per_iteration']:.2f} s/iteration = {out['update_share_of_wall']:.0%} of wall "
              f"time; collection {out['collect_s_per_iteration']:.2f} s")  # fmt: skip
        print(
            f"  end-to-end training {out['training_samples_per_s']:.0f} samples/s; environment alone {env_only:.0f} samples/s"
        )


def _train(cfg, args, threads: int, env_only: float) -> dict:
    import torch
    from gmt_train.run_config import RunConfig, _build
    from gmt_train.train import train_teacher

    cfg = _build(RunConfig, {**cfg.to_dict(), "name": f"bench_t{threads}", "learner_threads": threads}, "bench")
    t = time.perf_counter()
    train_teacher(cfg, resume=False, max_iterations=args.iterations, quiet=True)
    wall = time.perf_counter() - t
    rows = list(csv.DictReader(open(cfg.run_dir / "progress.csv")))[1:]  # the first carries start-up
    upd = statistics.median(float(r["time/update_s"]) for r in rows)
    share = statistics.median(float(r["time/update_share"]) for r in rows)
    coll = statistics.median(float(r["time/collect_s"]) for r in rows)
    per_iter = args.envs * cfg.ppo.steps_per_env
    return {"num_envs": args.envs, "learner_threads": threads, "samples_per_iteration": per_iter,
            "update_s_per_iteration": upd, "update_share_of_wall": share, "collect_s_per_iteration": coll,
            "training_samples_per_s": per_iter / (upd + coll), "env_only_samples_per_s": env_only,
            "wall_s_incl_startup": wall, "device": "cuda" if torch.cuda.is_available() else "cpu"}  # fmt: skip


if __name__ == "__main__":
    main()
