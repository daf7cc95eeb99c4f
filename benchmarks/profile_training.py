"""Where one training iteration's wall time goes, for the teacher (PPO) and the student (DAgger).

Runs a few iterations of `train_teacher` / `train_student` at the run config's defaults (shipped
motions, 256 envs × 24 steps) under py-spy (sampling profiler, all of the main thread's time
including waits on MuJoCo's rollout threads), then attributes each sample to one category by the
innermost frame that names one. Evaluation and checkpointing run once each in the profile and are
reported per event and amortised over their default intervals (`eval_every`, `checkpoint_every`).

    python benchmarks/profile_training.py [--stage teacher|student|both] [--iterations 6] [--envs N] [--json]

Needs py-spy (`pip install py-spy`). Tables go to stderr, `--json` prints pure JSON on stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "training"))

# A sample's context is its outermost matching frame (evaluation and checkpoint run whole
# environments and networks of their own; the update calls the same modules as collection); inside
# the update and the environment step, the innermost matching frame names the part.
CONTEXTS: list[tuple[str, tuple[str, ...]]] = [
    ("evaluation", ("evaluate (gmt_train/env_eval.py",)),
    ("checkpoint", ("save (gmt_train/teacher.py",)),
    ("update", ("update (gmt_train/ppo.py", "_fit (gmt_train/student.py")),
    ("env", ("step (gmt_train/env/tracking_env.py", "get_observations (gmt_train/env/tracking_env.py")),
    (
        "policy/critic forward (collection)",
        (
            "act (gmt_train/ppo.py",
            "(gmt_train/networks.py",
            "mean (gmt_train/ppo.py",
            "value (gmt_train/ppo.py",
        ),
    ),
    ("logging", ("(gmt_train/run_log.py",)),
    ("rollout storage, GAE, loop", ("train_teacher (gmt_train/teacher.py", "train_student (gmt_train/student.py")),
]
PARTS = {
    "update": [
        ("update: backward", ("backward (torch/",)),
        ("update: optimiser", ("step (torch/optim/", "clip_gradients (", "project_std (", "clip_grad_norm_")),
        ("update: forward, losses", ("",)),
    ],
    "env": [
        ("physics (mujoco.rollout)", ("(mujoco/rollout.py",)),
        ("reference sampling", ("query (gmt_play/motion/library.py", "_reference (gmt_train/env/tracking_env.py")),
        ("adaptive sampling", ("(gmt_train/env/adaptive_sampling.py",)),
        ("logging", ("_log (gmt_train/env/tracking_env.py",)),
        ("resets", ("reset_envs (", "_refresh_sensors (")),
        ("observation building", ("_observations (gmt_train/env/tracking_env.py", "(gmt_train/env/observations.py")),
        ("rewards, terminations", ("",)),
    ],
}


def categorise(stack: str) -> str:
    frames = stack.split(";")
    context = next((name for name, keys in CONTEXTS if any(k in f for f in frames for k in keys)), None)
    if context is None:
        return "start-up, other"
    if context not in PARTS:
        return context
    for frame in reversed(frames):  # innermost first
        for name, keys in PARTS[context][:-1]:
            if any(k in frame for k in keys):
                return name
    return PARTS[context][-1][0]


def _worker(stage: str, iterations: int, out: str, envs: int | None = None) -> None:
    """The profiled process: a fresh run, one evaluation and one checkpoint included."""
    from gmt_train.run_config import run_config_from_dict
    from gmt_train.teacher import train_teacher

    base: dict = {"name": "profile", "out_dir": out, "total_samples": 10**9, "holdout": ["wave"]}
    if envs:
        base["env"] = {"num_envs": envs}
    if stage == "teacher":
        cfg = run_config_from_dict({**base, "eval_every": iterations, "checkpoint_every": iterations}, "profile")
        train_teacher(cfg, resume=False, max_iterations=iterations, quiet=True)
    else:
        from gmt_train.student import train_student

        cfg = run_config_from_dict({**base, "eval_every": 0, "checkpoint_every": 10**6}, "profile")
        train_teacher(cfg, resume=False, max_iterations=1, quiet=True)  # an untrained teacher labels as fast
        cfg = run_config_from_dict({**base, "eval_every": iterations, "checkpoint_every": iterations,
                                 "student_samples": 10**9}, "profile")  # fmt: skip
        train_student(cfg, Path(out) / "profile" / "teacher_last.pt", resume=False, max_iterations=iterations,
                      quiet=True)  # fmt: skip


def profile(stage: str, iterations: int, rate: int, envs: int | None = None) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        raw = Path(tmp) / "raw.txt"
        cmd = ["py-spy", "record", "--idle", "--format", "raw", "-r", str(rate), "-o", str(raw), "--",
               sys.executable, __file__, "--worker", stage, "--iterations", str(iterations), "--out", tmp,
               *(["--envs", str(envs)] if envs else [])]  # fmt: skip
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                       env={**os.environ, "PYTHONPATH": str(REPO / "training")})  # fmt: skip
        counts: Counter[str] = Counter()
        for line in raw.read_text().splitlines():
            stack, _, n = line.rpartition(" ")
            if "MainThread" not in stack.split(";")[0] and "process" in stack.split(";")[0]:
                continue  # other threads (tensorboard's writer); the main thread is the critical path
            counts[categorise(stack)] += int(n)
    seconds = {k: v / rate for k, v in counts.items()}
    # Evaluation and checkpoint ran once each here; at the default intervals they run once per
    # eval_every / checkpoint_every iterations.
    from gmt_train.run_config import RunConfig

    d = RunConfig()
    per_event = {"evaluation": seconds.pop("evaluation", 0.0), "checkpoint": seconds.pop("checkpoint", 0.0)}
    seconds.pop("start-up, other", None)
    loop = sum(seconds.values())
    per_iter = {k: v / iterations for k, v in seconds.items()}
    per_iter["evaluation (amortised)"] = per_event["evaluation"] / d.eval_every
    per_iter["checkpoint (amortised)"] = per_event["checkpoint"] / d.checkpoint_every
    total = sum(per_iter.values())
    return {"stage": stage, "iterations": iterations, "loop_s": loop, "per_event_s": per_event,
            "seconds_per_iteration": total,
            "categories": {k: {"s_per_iteration": v, "share": v / total} for k, v in
                           sorted(per_iter.items(), key=lambda kv: -kv[1])}}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--stage", choices=["teacher", "student", "both"], default="both")
    ap.add_argument("--iterations", type=int, default=6)
    ap.add_argument("--rate", type=int, default=100, help="py-spy samples per second")
    ap.add_argument("--envs", type=int, default=None, help="environments (default: the run config's, 256)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--out", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        _worker(args.worker, args.iterations, args.out, args.envs)
        return
    stages = ["teacher", "student"] if args.stage == "both" else [args.stage]
    results = []
    for s in stages:
        print(f"profiling {s}: {args.iterations} iterations under py-spy ...", file=sys.stderr, flush=True)
        results.append(profile(s, args.iterations, args.rate, args.envs))
    for r in results:
        print(f"\n{r['stage']}: {r['seconds_per_iteration']:.2f} s per iteration "
              f"(evaluation {r['per_event_s']['evaluation']:.1f} s per event, checkpoint "
              f"{r['per_event_s']['checkpoint']:.2f} s per event)", file=sys.stderr)  # fmt: skip
        print("| part | s / iteration | share |\n|---|---|---|", file=sys.stderr)
        for k, v in r["categories"].items():
            print(f"| {k} | {v['s_per_iteration']:.3f} | {v['share']:.1%} |", file=sys.stderr)
    if args.json:
        print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
