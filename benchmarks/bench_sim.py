"""Sim-to-sim benchmarks: loop speed vs raw MuJoCo stepping + inference, inference latency, eval throughput.

For each policy (mjlab's B_Fence1 from ../shared when present, and a GMT-official-sized ONNX MLP made
here) it measures in the same run:
  raw physics   mj_step x decimation on the same model with fixed controls (per control step)
  inference     one policy call, p50 / p99
  loop          Simulator.step(): observation, policy, PD/actuators, physics, bookkeeping
and reports the loop's overhead over raw physics + inference (goal <= 20 %), and the real-time factor.
Eval throughput: `run_jobs` over the same clips with 1 and 2 worker processes.
Usage: python benchmarks/bench_sim.py [--steps 500] [--json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

REPO = Path(__file__).resolve().parents[1]
MJLAB = REPO.parent / "shared" / "data" / "policies" / "mjlab_B_Fence1" / "B_Fence1.onnx"


def _gmt_sized_onnx(folder: Path) -> Path:
    """An ONNX MLP with the released GMT student's input/output sizes and gmt-play metadata."""
    import torch

    from gmt_play.obs import GMT_OFFICIAL
    from gmt_play.policy.config import from_preset
    from gmt_play.policy.metadata import write_metadata

    torch.manual_seed(0)
    net = torch.nn.Sequential(
        torch.nn.Linear(2154, 512), torch.nn.ELU(), torch.nn.Linear(512, 256), torch.nn.ELU(), torch.nn.Linear(256, 23)
    )
    with torch.no_grad():
        net[-1].weight.mul_(0.0)  # zero actions: the robot holds its pose (it may still tip over slowly)
        net[-1].bias.zero_()
    path = folder / "gmt_sized.onnx"
    torch.onnx.export(net, torch.zeros(1, 2154), str(path), input_names=["obs"], output_names=["actions"], dynamo=False)
    write_metadata(path, from_preset("gmt", "gmt-official"), GMT_OFFICIAL)
    return path


def _standing(robot):
    from gmt_play.motion import Motion
    from gmt_play.robot import get_preset

    n = 601
    d = get_preset("gmt").array("default_pos")
    return Motion(
        50.0, np.tile([0, 0, 0.79], (n, 1)), np.tile([1.0, 0, 0, 0], (n, 1)), np.tile(d, (n, 1)), name="stand"
    )


def bench_policy(path: Path, steps: int) -> dict:
    from gmt_play.motion.library import MotionLib
    from gmt_play.policy.load import load_policy
    from gmt_play.sim.loop import Simulator, build_robot
    from gmt_play.sim.options import SimOptions
    from gmt_play.sim.reference import LibReference
    from gmt_play.sim.setup import reference_for

    loaded = load_policy(path)
    robot = build_robot(loaded)
    if loaded.kind == "mjlab":
        ref, _ = reference_for(loaded, robot, None)
    else:
        ref = LibReference(MotionLib([_standing(robot)], robot))
    sim = Simulator(loaded, ref, robot, SimOptions(check_tracking=False))

    obs = sim.builder.build(sim.context())
    lat = []
    for i in range(max(steps, 200)):
        t = time.perf_counter()
        loaded.policy(obs, time_step=i % 100)
        lat.append(time.perf_counter() - t)
    lat = np.array(lat)

    # The loop, recording the controls it sets, from a saved start state...
    m, d = robot.model, sim.data
    sim.reset()
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    start = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, start, spec)
    ctrls = []
    dec = loaded.config.decimation
    t = time.perf_counter()
    for _ in range(steps):
        sim.step()
        ctrls.append(d.ctrl.copy())
    loop = (time.perf_counter() - t) / steps
    # ...then raw MuJoCo stepping of exactly that trajectory: same start, same controls.
    mujoco.mj_setState(m, d, start, spec)
    t = time.perf_counter()
    for c in ctrls:
        d.ctrl[:] = c
        for _ in range(dec):
            mujoco.mj_step(m, d)
    raw = (time.perf_counter() - t) / steps
    inf = float(np.median(lat))
    return {
        "policy": path.name,
        "physics_dt": loaded.config.physics_dt,
        "decimation": dec,
        "raw_physics_ms_per_control_step": raw * 1e3,
        "inference_p50_ms": inf * 1e3,
        "inference_p99_ms": float(np.percentile(lat, 99)) * 1e3,
        "loop_ms_per_control_step": loop * 1e3,
        "loop_overhead_vs_raw_plus_inference": loop / (raw + inf) - 1.0,
        "real_time_factor": loaded.config.control_dt / loop,
        "raw_physics_real_time_factor": loaded.config.control_dt / raw,
    }


def bench_eval(path: Path, clips: int, seconds: float) -> dict:
    from gmt_play.evaluation.runner import EvalJob, EvalSetup, run_jobs
    from gmt_play.sim.options import SimOptions

    out = {}
    for workers in (1, 2):
        jobs = [EvalJob(i, None, SimOptions(duration=seconds)) for i in range(clips)]
        t = time.perf_counter()
        run_jobs(EvalSetup(str(path)), jobs, workers=workers, progress=False)
        out[f"clips_per_min_{workers}_workers"] = clips / (time.perf_counter() - t) * 60
    out["eval_clip_seconds"] = seconds
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        paths = [_gmt_sized_onnx(Path(tmp))] + ([MJLAB] if MJLAB.exists() else [])
        for p in paths:
            results.append(bench_policy(p, args.steps))
        ev = bench_eval(MJLAB, clips=6, seconds=10.0) if MJLAB.exists() else {}
    if args.json:
        print(json.dumps({"policies": results, "eval": ev}, indent=2))
        return
    for r in results:
        print(f"{r['policy']} (physics {r['physics_dt'] * 1e3:g} ms x {r['decimation']}):")
        print(
            f"  raw MuJoCo stepping:   {r['raw_physics_ms_per_control_step']:.3f} ms / control step ({r['raw_physics_real_time_factor']:.1f}x real time)"
        )
        print(f"  policy inference:      p50 {r['inference_p50_ms']:.3f} ms, p99 {r['inference_p99_ms']:.3f} ms")
        print(
            f"  full loop:             {r['loop_ms_per_control_step']:.3f} ms / control step ({r['real_time_factor']:.1f}x real time)"
        )
        print(
            f"  loop overhead over raw physics + inference: {r['loop_overhead_vs_raw_plus_inference']:+.0%} (goal <= +20%)"
        )
    if ev:
        print(
            f"eval throughput ({ev['eval_clip_seconds']:g} s clips): 1 worker {ev['clips_per_min_1_workers']:.1f} clips/min, "
            f"2 workers {ev['clips_per_min_2_workers']:.1f} clips/min"
        )


if __name__ == "__main__":
    main()
