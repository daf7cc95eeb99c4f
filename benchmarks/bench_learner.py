"""Learner benchmark: for the teacher (PPO) and the student (DAgger), end-to-end training samples/s,
the update's time per iteration and share of wall time, against the environment alone (same envs,
zero actions, no learning) measured in the same run.

Each `--learner-threads` value is one training run per stage (torch threads during the update; 0 is
the default, chosen by measured update time). `--busy` adds a second process spinning on one core,
to check that the update does not stall when the machine is shared.

    python benchmarks/bench_learner.py [--stage teacher|student|both] [--envs 256] [--iterations 6]
        [--learner-threads 0,1,2] [--busy] [--config C] [--json]

Tables go to stderr; `--json` prints pure JSON on stdout: a list of rows, one per stage and thread
setting, each with "stage".
"""

from __future__ import annotations

import argparse
import csv
import json
import multiprocessing as mp
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "training"))
# What `gmt-train` sets before torch is imported (gmt_train/cli.py): idle OpenMP threads sleep instead
# of spinning on the cores MuJoCo's rollout threads need; an explicit OMP_WAIT_POLICY wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def _spin(seconds: float) -> None:
    end = time.time() + seconds
    while time.time() < end:
        pass


def env_alone(cfg, steps: int) -> float:
    import torch
    from gmt_train.env.tracking_env import TrackingEnv
    from gmt_train.teacher import split_data

    env = TrackingEnv(split_data(cfg)[0], cfg.env)
    zeros = torch.zeros(cfg.env.num_envs, 23)
    env.step(zeros)
    t = time.perf_counter()
    for _ in range(steps):
        env.step(zeros)
    return cfg.env.num_envs * steps / (time.perf_counter() - t)


def train_rows(stage: str, cfg, iterations: int, threads: int) -> dict:
    """One short training run of `stage`; medians over its iterations after the first."""
    from gmt_train.run_config import run_config_from_dict
    from gmt_train.student import train_student
    from gmt_train.teacher import train_teacher

    cfg = run_config_from_dict({**cfg.to_dict(), "name": f"bench_{stage}_t{threads}", "learner_threads": threads},
                 "bench")  # fmt: skip
    if stage == "teacher":
        train_teacher(cfg, resume=False, max_iterations=iterations, quiet=True)
        log = cfg.run_dir / "progress.csv"
    else:  # an untrained teacher labels as fast as a trained one
        train_teacher(cfg, resume=False, max_iterations=1, quiet=True)
        train_student(cfg, cfg.run_dir / "teacher_last.pt", resume=False, max_iterations=iterations, quiet=True)
        log = cfg.run_dir / "student" / "progress.csv"
    rows = list(csv.DictReader(open(log)))[1:]  # the first carries start-up
    med = {k: statistics.median(float(r[k]) for r in rows)
           for k in ("time/update_s", "time/collect_s", "time/update_share", "time/update_threads")}  # fmt: skip
    per_iter = cfg.env.num_envs * cfg.ppo.steps_per_env
    return {"stage": stage, "num_envs": cfg.env.num_envs, "steps_per_env": cfg.ppo.steps_per_env,
            "learner_threads": threads, "update_threads_used": med["time/update_threads"],
            "samples_per_iteration": per_iter, "update_s_per_iteration": med["time/update_s"],
            "collect_s_per_iteration": med["time/collect_s"], "update_share_of_wall": med["time/update_share"],
            "training_samples_per_s": per_iter / (med["time/update_s"] + med["time/collect_s"])}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--stage", choices=["teacher", "student", "both"], default="both")
    ap.add_argument("--config", default=None, help="run config (default: the run config's defaults)")
    ap.add_argument("--envs", type=int, default=None, help="override env.num_envs")
    ap.add_argument("--iterations", type=int, default=6)
    ap.add_argument("--learner-threads", default="0")
    ap.add_argument("--busy", action="store_true", help="a second process spins on one core meanwhile")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    import torch
    from gmt_train.run_config import load_run_config

    with tempfile.TemporaryDirectory() as tmp:
        over = {"name": "bench", "out_dir": tmp, "total_samples": 10**9, "student_samples": 10**9, "eval_every": 0,
                "checkpoint_every": 10**6}  # fmt: skip
        if args.config is None:
            over["data"] = [str(REPO / "motions" / "manifest.toml")]
        cfg = load_run_config(args.config, over)
        if args.envs:
            from dataclasses import replace

            cfg = replace(cfg, env=replace(cfg.env, num_envs=args.envs))
        busy = None
        if args.busy:
            busy = mp.get_context("spawn").Process(target=_spin, args=(10**6,), daemon=True)
            busy.start()
        try:
            env_only = env_alone(cfg, cfg.ppo.steps_per_env * 2)
            stages = ["teacher", "student"] if args.stage == "both" else [args.stage]
            results = []
            for stage in stages:
                for n in args.learner_threads.split(","):
                    row = train_rows(stage, cfg, args.iterations, int(n))
                    row.update(env_only_samples_per_s=env_only, busy_core=args.busy,
                               training_over_env=row["training_samples_per_s"] / env_only,
                               device="cuda" if torch.cuda.is_available() else "cpu")  # fmt: skip
                    results.append(row)
                    _print(row)
        finally:
            if busy is not None:
                busy.terminate()
    if args.json:
        print(json.dumps(results, indent=2))


def _print(r: dict) -> None:
    threads = "auto" if r["learner_threads"] == 0 else r["learner_threads"]
    print(f"{r['stage']} ({r['device']}, update threads {threads} -> {r['update_threads_used']:g}, "
          f"{r['num_envs']} envs x {r['steps_per_env']} steps{', a busy core' if r['busy_core'] else ''}):\n"
          f"  update {r['update_s_per_iteration']:.2f} s/iteration = {r['update_share_of_wall']:.0%} of wall; "
          f"collection {r['collect_s_per_iteration']:.2f} s\n"
          f"  end-to-end {r['training_samples_per_s']:.0f} samples/s = {r['training_over_env']:.0%} of the "
          f"environment alone ({r['env_only_samples_per_s']:.0f} samples/s)", file=sys.stderr, flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
