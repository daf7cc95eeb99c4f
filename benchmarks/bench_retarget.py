"""Retargeting speed: frames/s of `retarget()` for the 23-DoF G1 on one core, self-collision
avoidance on and off side by side.

Clips: a synthetic human (the G1's own body points from FK of the shipped `walk_forward` clip,
relabelled as a human skeleton, 342 frames at 50 fps) and, when the readers and ../shared are
there, the real MDM output (sample 0, repetition 0) and the CMU BVH clip 131_01. For each:
  * `retarget`: the whole `retarget()` call with the defaults (self-collision bounds on);
  * `no collision`: the same with `IKConfig.avoid_self_collision=False`;
  * `IK only` / `refine only`: `FrameIK.solve_clip` and `RefineIK.refine_clip` on prepared
    targets (no reading, scaling, smoothing, grounding or quality report);
  * `iteration`: one QP iteration of `FrameIK` from a converged frame in the middle of the clip.
Times are the best of `--repeats` calls after a warm-up, on one core (affinity to the core that
was idle longest just before, single-threaded BLAS), measured as the process's CPU time: on a
shared machine wall time also counts the time other processes hold the core (`--wall` reports
wall time instead). The goal is >= 500 frames/s
for `retarget()` with collision avoidance on.
Usage: python benchmarks/bench_retarget.py [--repeats 3] [--json] [--wall]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
GOAL_FPS = 500.0


def best_of(fn: Callable[[], object], repeats: int, clock: Callable[[], float]) -> float:
    """Shortest time of `repeats` calls (after one warm-up), seconds."""
    fn()
    times = []
    for _ in range(repeats):
        t = clock()
        fn()
        times.append(clock() - t)
    return min(times)


def quietest_core(cores: list[int], seconds: float = 0.5) -> int:
    """The core among `cores` that was idle longest over `seconds` (/proc/stat), else the first:
    a shared machine's other jobs tend to stay on the core they run on."""

    def idle() -> dict[int, int]:
        out = {}
        with open("/proc/stat") as f:
            for line in f:
                name, *fields = line.split()
                if name.startswith("cpu") and name[3:].isdigit():
                    out[int(name[3:])] = int(fields[3]) + int(fields[4])  # idle + iowait ticks
        return out

    try:
        before = idle()
        time.sleep(seconds)
        after = idle()
    except OSError:
        return cores[0]
    return max(cores, key=lambda c: after.get(c, 0) - before.get(c, 0))


def synthetic_human():
    from gmt_play.motion.formats.native import read_native
    from gmt_play.retarget.human import CANONICAL, HumanMotion
    from gmt_play.retarget.ik import fk_points
    from gmt_play.retarget.quality import motion_qpos
    from gmt_play.retarget.retarget import retarget_robot

    path = REPO / "motions" / "walk_forward.npz"
    motion = read_native(path, np.load(path, allow_pickle=False))
    robot = retarget_robot("g1_23dof")
    roles = list(CANONICAL)
    pos = fk_points(robot, motion_qpos(robot, motion), roles)
    return HumanMotion(
        fps=motion.fps, joint_names=roles, parents=[-1] * len(roles), positions=pos,
        canonical={r: i for i, r in enumerate(roles)}, name="synthetic walk (G1 FK)",
    )  # fmt: skip


def real_humans() -> list:
    try:
        from gmt_play.retarget.formats import load_human
    except ImportError:
        print("(readers not available: real clips skipped)", file=sys.stderr)
        return []
    paths = [SHARED / "data/human/mdm/toolbox_results.npy", SHARED / "data/human/bvh_cmu/131_01.bvh"]
    out = []
    for path in paths:
        if path.exists():
            out.append(load_human(path))
        else:
            print(f"({path} absent: skipped)", file=sys.stderr)
    return out


def bench_clip(human, repeats: int, clock: Callable[[], float]) -> dict:
    from gmt_play.retarget.ik import FrameIK, RefineIK
    from gmt_play.retarget.retarget import (
        RetargetConfig,
        ground_root,
        lock_feet,
        prepare,
        retarget,
        retarget_robot,
        smooth_qpos,
    )

    cfg = RetargetConfig()
    robot = retarget_robot("g1_23dof")
    full = best_of(lambda: retarget(human, dof=23, fps=50.0, config=cfg), repeats, clock)
    _, report = retarget(human, dof=23, fps=50.0, config=cfg)
    frames = report.frames
    no_coll_cfg = dataclasses.replace(cfg, ik=dataclasses.replace(cfg.ik, avoid_self_collision=False))
    no_coll = best_of(lambda: retarget(human, dof=23, fps=50.0, config=no_coll_cfg), repeats, clock)
    _, no_coll_report = retarget(human, dof=23, fps=50.0, config=no_coll_cfg)
    prep = prepare(human, robot, 50.0, cfg)
    ik_only = best_of(lambda: FrameIK(robot, prep.scaled.roles, cfg.ik).solve_clip(prep.targets, 50.0), repeats, clock)
    qpos = FrameIK(robot, prep.scaled.roles, cfg.ik).solve_clip(prep.targets, 50.0)
    smoothed, _ = ground_root(robot, smooth_qpos(robot, qpos, cfg.smoothing * 50.0), prep.contacts.support, 4.0)
    locks = lock_feet(robot, smoothed, prep.contacts, 50.0, cfg.contact)
    refine_only = best_of(lambda: RefineIK(robot, cfg.ik).refine_clip(locks), repeats, clock)

    # One QP iteration, from a converged frame in the middle of the clip (state restored each time).
    ik = FrameIK(robot, prep.scaled.roles, cfg.ik)
    mid = frames // 2
    ik.set_frame(prep.targets, mid)
    dt = 1.0 / (50.0 * cfg.ik.iterations)
    n = 300
    t = clock()
    for _ in range(n):
        ik.set_q(qpos[mid])
        ik.solve(1, dt)
    per_iter = (clock() - t) / n

    def quality(r) -> dict:
        q = r.to_dict()
        keys = ("position_error_mean_mm", "foot_skating_mean_cm_s", "penetration_mm", "max_limit_violation",
                "self_collision_frames", "jerk_mean")  # fmt: skip
        return {**{k: q[k] for k in keys}, **q["extra"]}

    return {
        "clip": human.name,
        "frames": frames,
        "retarget_fps": frames / full,
        "retarget_no_collision_fps": frames / no_coll,
        "ik_only_fps": frames / ik_only,
        "refine_only_fps": frames / refine_only,
        "iteration_us": per_iter * 1e6,
        "iterations": cfg.ik.iterations,
        "refine_iterations": cfg.ik.refine_iterations,
        "quality": quality(report),
        "quality_no_collision": quality(no_coll_report),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--wall", action="store_true", help="wall time instead of the process's CPU time")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        core = quietest_core(sorted(os.sched_getaffinity(0)))
        os.sched_setaffinity(0, {core})
        print(f"(pinned to core {core})", file=sys.stderr)
    clock = time.perf_counter if args.wall else time.process_time
    rows = [bench_clip(h, args.repeats, clock) for h in [synthetic_human(), *real_humans()]]
    summary = {
        "clock": "wall" if args.wall else "cpu (process time, one core)",
        "goal_fps": GOAL_FPS,
        "slowest_retarget_fps": min(r["retarget_fps"] for r in rows),
        "slowest_retarget_no_collision_fps": min(r["retarget_no_collision_fps"] for r in rows),
    }
    if args.json:
        print(json.dumps({"summary": summary, "clips": rows}, indent=2))
        return
    print(
        f"retarget() on one core ({summary['clock']}), 23-DoF G1, 50 fps output, {rows[0]['iterations']} IK "
        f"iterations/frame + {rows[0]['refine_iterations']} refine"
    )
    head = f"{'clip':30s} {'frames':>6s} {'retarget':>9s} {'no coll.':>9s} {'IK only':>9s} {'refine':>9s} {'iteration':>9s}"
    print(head + "\n" + "-" * len(head))
    for r in rows:
        print(
            f"{r['clip'][:30]:30s} {r['frames']:6d} {r['retarget_fps']:7.0f}/s {r['retarget_no_collision_fps']:7.0f}/s "
            f"{r['ik_only_fps']:7.0f}/s {r['refine_only_fps']:7.0f}/s {r['iteration_us']:7.0f}us"
        )
    worst = summary["slowest_retarget_fps"]
    print(
        f"\nslowest retarget(): {worst:.0f} frames/s (goal >= {GOAL_FPS:.0f}): {'ok' if worst >= GOAL_FPS else 'BELOW'}"
    )
    for r in rows:
        print(f"  {r['clip'][:30]:30s} {r['quality']}")


if __name__ == "__main__":
    main()
