"""Motion library benchmarks: batched MotionLib query (4096 envs x 20 future frames) and CSV loading.

Runs on one core (affinity + single-threaded BLAS) and prints a table. Each timing is compared with
a baseline measured in the same run:
  * query vs `memory floor`: one row gather of the same bytes the query must read (np.take), the
    least any gather-and-blend query can cost on this machine;
  * query vs `per-env loop`: the same reference states via `motion.sample` one environment at a
    time, the obvious unvectorised implementation.
Usage: python benchmarks/bench_motion.py [--envs 4096] [--horizon 20] [--json]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
GOAL_MS = 2.0


def timeit(fn, repeats: int) -> tuple[float, float]:
    fn()  # warm up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times) * 1e3), float(np.min(times) * 1e3)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--envs", type=int, default=4096)
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

    from gmt_play.motion import sample
    from gmt_play.motion.io import load_motion
    from gmt_play.motion.library import MotionLib
    from gmt_play.robot import load_robot

    results: dict[str, float | int | str] = {}
    csv_dir = SHARED / "data" / "motions" / "g1_moves" / "csv"
    files = sorted(csv_dir.glob("*.csv"))
    if files:
        t = time.perf_counter()
        motions = [load_motion(f, fps=60.0) for f in files]
        results["csv_load_s"] = time.perf_counter() - t
        results["csv_clips"] = len(motions)
        results["csv_frames"] = int(sum(m.num_frames for m in motions))
    else:  # no reference data: a synthetic library of the same size class
        from gmt_play.motion.motion import Motion

        rng = np.random.default_rng(0)
        motions = [
            Motion(
                60.0,
                rng.normal(size=(1800, 3)),
                np.tile([1.0, 0, 0, 0], (1800, 1)),
                rng.normal(size=(1800, 29)),
                "g1_29dof",
            )
            for _ in range(50)
        ]
        results["csv_load_s"] = float("nan")
    robot = load_robot("g1_23dof")
    t = time.perf_counter()
    lib = MotionLib(motions, robot)
    results["motionlib_build_s"] = time.perf_counter() - t

    rng = np.random.default_rng(0)
    n, h = args.envs, args.horizon
    ids = rng.integers(0, lib.num_clips, n)
    t0 = lib.sample_times(rng, ids)
    times = t0[:, None] + 0.02 * np.arange(1, h + 1)
    q_med, q_min = timeit(lambda: lib.query(ids, times), args.repeats)
    r_med, _ = timeit(lambda: lib.query(ids, times, reuse=True), args.repeats)
    s_med, _ = timeit(lambda: lib.query(ids, t0), args.repeats)

    # Memory floor: gather the same rows the query reads (two frames of the blended block, one of
    # velocities and two quaternions), nothing else.
    i0, i1, _ = lib.frame_index(ids, times)
    i0, i1 = i0.ravel(), i1.ravel()

    def floor() -> None:
        lib._blend.take(i0, axis=0)
        lib._blend.take(i1, axis=0)
        lib._vel.take(i0, axis=0)
        lib.root_quat.take(i0, axis=0)
        lib.root_quat.take(i1, axis=0)

    f_med, _ = timeit(floor, args.repeats)

    # Per-environment loop baseline on a subset, scaled to the full batch.
    sub = min(n, 256)

    def loop() -> None:
        for e in range(sub):
            sample(lib.motions[ids[e]], times[e] % lib.durations[ids[e]])

    l_med, _ = timeit(loop, 3)
    l_full = l_med * n / sub
    results.update(
        envs=n,
        horizon=h,
        query_ms=q_med,
        query_min_ms=q_min,
        query_reuse_ms=r_med,
        query_ms_per_1k_states=q_med / (n * h) * 1e3,
        single_frame_query_ms=s_med,
        memory_floor_ms=f_med,
        query_over_floor=q_med / f_med,
        per_env_loop_ms=l_full,
        speedup_vs_loop=l_full / q_med,
        goal_ms=GOAL_MS,
        goal_met=str(min(q_med, r_med) <= GOAL_MS),
    )
    if args.json:
        print(json.dumps(results, indent=2))
        return
    print(f"MotionLib benchmark (1 core), {lib.num_clips} clips, {lib._blend.shape[0]} frames")
    if files:
        print(
            f"  load {results['csv_clips']} g1-moves CSV clips ({results['csv_frames']} frames): {results['csv_load_s']:.2f} s"
        )
    print(f"  build MotionLib (velocities + key-body FK): {results['motionlib_build_s']:.2f} s")
    print(f"  query {n} envs x {h} future frames: {q_med:.2f} ms median ({q_min:.2f} min); goal <= {GOAL_MS} ms")
    print(f"    with reused output buffers (training loop): {r_med:.2f} ms")
    print(f"    memory floor (same gathers, no blending): {f_med:.2f} ms -> query is {q_med / f_med:.2f}x the floor")
    print(
        f"    per-env python loop (same states):        {l_full:.1f} ms -> vectorised is {l_full / q_med:.0f}x faster"
    )
    print(f"  query {n} envs x 1 frame: {s_med:.3f} ms")


if __name__ == "__main__":
    main()
