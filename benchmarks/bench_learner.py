"""Learner benchmark: PPO update time per iteration and its share of wall time, end-to-end training
samples/s, against the environment alone (same envs, zero actions, no learning) in the same run.
Usage: python benchmarks/bench_learner.py [--envs 256] [--iterations 6] [--json]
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
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    import torch
    from gmt_train.env.tracking_env import TrackingEnv
    from gmt_train.run_config import load_run_config
    from gmt_train.train import split_data, train_teacher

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
        t = time.perf_counter()
        train_teacher(cfg, resume=False, max_iterations=args.iterations, quiet=True)
        wall = time.perf_counter() - t
        rows = list(csv.DictReader(open(cfg.run_dir / "progress.csv")))[1:]  # the first carries start-up
    upd = statistics.median(float(r["time/update_s"]) for r in rows)
    share = statistics.median(float(r["time/update_share"]) for r in rows)
    coll = statistics.median(float(r["time/collect_s"]) for r in rows)
    per_iter = args.envs * cfg.ppo.steps_per_env
    out = {"num_envs": args.envs, "samples_per_iteration": per_iter, "update_s_per_iteration": upd,
           "update_share_of_wall": share, "collect_s_per_iteration": coll,
           "training_samples_per_s": per_iter / (upd + coll), "env_only_samples_per_s": env_only,
           "wall_s_incl_startup": wall, "device": "cuda" if torch.cuda.is_available() else "cpu"}  # fmt: skip
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(
        f"learner ({out['device']}, {args.envs} envs x {cfg.ppo.steps_per_env} steps = {per_iter} samples/iteration):"
    )
    print(f"  PPO update {upd:.2f} s/iteration = {share:.0%} of wall time; collection {coll:.2f} s")
    print(
        f"  end-to-end training {out['training_samples_per_s']:.0f} samples/s; environment alone {env_only:.0f} samples/s"
    )


if __name__ == "__main__":
    main()
