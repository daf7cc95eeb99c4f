"""Retargeting speed: frames/s of `retarget()` for the 23-DoF G1 on one core.

Clips: a synthetic human (the G1's own body points from FK of the shipped `walk_forward` clip,
relabelled as a human skeleton, 342 frames at 50 fps) and, when the readers and ../shared are
there, the real MDM output (sample 0) and the CMU BVH clip. Each is compared with baselines
measured in the same run:
  * `IK only`: `FrameIK.solve_clip` on the prepared targets (no target preparation, smoothing,
    grounding or quality report): what the per-frame solver alone costs;
  * `no collision limit`: the whole retarget() with the arm-vs-trunk collision avoidance off;
  * `solve_ik`: the raw time of one mink `solve_ik` + integrate iteration (the solver's floor:
    frames/s can be at most 1 / (iterations x this)).
Runs on one core (affinity + single-threaded BLAS). The goal is >= 500 frames/s for retarget().
Usage: python benchmarks/bench_retarget.py [--repeats 3] [--json]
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
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
GOAL_FPS = 500.0


def best_of(fn, repeats: int) -> float:
    """Shortest wall time of `repeats` calls (after one warm-up), seconds."""
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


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
        from gmt_play.retarget.readers import load_human
    except ImportError:
        print("(readers not available: real clips skipped)", file=sys.stderr)
        return []
    paths = [SHARED / "data/human/mdm/toolbox_results.npy", SHARED / "data/human/bvh_cmu/scaled_131_01.bvh"]
    out = []
    for path in paths:
        if path.exists():
            out.append(load_human(path))
        else:
            print(f"({path} absent: skipped)", file=sys.stderr)
    return out


def bench_clip(human, repeats: int) -> dict:
    import mink

    from gmt_play.retarget.ik import FrameIK
    from gmt_play.retarget.retarget import RetargetConfig, prepare, retarget, retarget_robot

    cfg = RetargetConfig()
    robot = retarget_robot("g1_23dof")
    full = best_of(lambda: retarget(human, dof=23, fps=50.0, config=cfg), repeats)
    _, report = retarget(human, dof=23, fps=50.0, config=cfg)
    frames = report.frames
    no_coll_cfg = dataclasses.replace(cfg, ik=dataclasses.replace(cfg.ik, avoid_self_collision=False))
    no_coll = best_of(lambda: retarget(human, dof=23, fps=50.0, config=no_coll_cfg), repeats)
    prep = prepare(human, robot, 50.0, cfg)
    ik_only = best_of(lambda: FrameIK(robot, prep.scaled.roles, cfg.ik).solve_clip(prep.targets, 50.0), repeats)

    # One solver iteration, from a converged frame in the middle of the clip.
    ik = FrameIK(robot, prep.scaled.roles, cfg.ik)
    qpos = ik.solve_clip(prep.targets, 50.0)
    mid = frames // 2
    ik.configuration.update(qpos[mid])
    ik.set_frame(prep.targets, mid)
    dt = 1.0 / (50.0 * cfg.ik.iterations)
    n = 300
    t = time.perf_counter()
    for _ in range(n):
        v = mink.solve_ik(ik.configuration, ik.tasks, dt, cfg.ik.solver, damping=cfg.ik.damping, limits=ik.limits)
        ik.configuration.integrate_inplace(v * 0.0, dt)  # keep the state: time the solve + integrate path
    per_iter = (time.perf_counter() - t) / n
    return {
        "clip": human.name,
        "frames": frames,
        "retarget_fps": frames / full,
        "retarget_no_collision_fps": frames / no_coll,
        "ik_only_fps": frames / ik_only,
        "solve_ik_us": per_iter * 1e6,
        "solver_bound_fps": 1.0 / (per_iter * cfg.ik.iterations),
        "iterations": cfg.ik.iterations,
        "quality": {
            k: report.to_dict()[k]
            for k in (
                "position_error_mean_mm", "foot_skating_mean_cm_s", "penetration_mm", "joint_limit_hits",
                "self_collision_frames", "jerk_mean",
            )
        },
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    rows = [bench_clip(h, args.repeats) for h in [synthetic_human(), *real_humans()]]
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(f"retarget() on one core, 23-DoF G1, 50 fps output, {rows[0]['iterations']} IK iterations/frame")
    head = (
        f"{'clip':34s} {'frames':>6s} {'retarget':>9s} {'no coll.':>9s} {'IK only':>9s} {'solve_ik':>9s} {'bound':>8s}"
    )
    print(head + "\n" + "-" * len(head))
    for r in rows:
        print(
            f"{r['clip'][:34]:34s} {r['frames']:6d} {r['retarget_fps']:7.0f}/s {r['retarget_no_collision_fps']:7.0f}/s "
            f"{r['ik_only_fps']:7.0f}/s {r['solve_ik_us']:7.0f}us {r['solver_bound_fps']:6.0f}/s"
        )
    worst = min(r["retarget_fps"] for r in rows)
    print(
        f"\nslowest retarget(): {worst:.0f} frames/s (goal >= {GOAL_FPS:.0f}): {'ok' if worst >= GOAL_FPS else 'BELOW'}"
    )
    for r in rows:
        print(f"  {r['clip'][:34]:34s} {r['quality']}")


if __name__ == "__main__":
    main()
