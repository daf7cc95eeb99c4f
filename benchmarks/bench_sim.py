"""Sim-to-sim benchmark: the loop against raw physics + bare inference of the same policy, in one run.

For each policy (a GMT-official-sized ONNX MLP made here, 1 kHz physics / 50 Hz control, and mjlab's
B_Fence1 from ../shared when present, 200 Hz / 50 Hz) one untimed episode records what the loop did
(the start state, the controls it set, the observations it fed the policy). Then, window after
window and alternating which goes first:
  loop  `Simulator.reset()` and `steps` x (`Simulator.step()` + `Simulator.check()`), what `run()`
        does per step: sensing, reference sampling, observation, policy, actions, physics, record,
        failure check
  raw   the same start state, then per step: the recorded controls, `mj_step(nstep=decimation)` and
        one bare `session.run` on the recorded observation (the same outputs the loop asks for)
Raw replays the loop's own trajectory: it must end in the same state, bit for bit, and every bare
inference must return the loop's actions, or the benchmark stops. The machine is shared, so each
side's time is its minimum over windows (noise only adds); the ratio is loop / raw (goal: <= 1.2 at
1 kHz, <= 1.5 at 200 Hz), with the median of the per-window ratios beside it. Windows are timed in
process CPU time (both sides are single-threaded; on a shared machine the wall clock also counts
waits for a core), with the wall-clock minima reported beside.

A last instrumented pass times the loop's parts by wrapping them (exclusive time, so nested calls
are not counted twice; the wrappers add ~0.3 us a call; the fastest window's parts are reported):
IMU, sensing (joints, bodies, key bodies, the observation context), reference sampling,
observation building, inference, action map and PD/torque, physics, step record, per-step metrics
(foot speed and contact, yaw rate), failure check, and the rest of `step` as "other Python".

Eval throughput: `run_jobs` over the same clips with 1 and 2 worker processes (skip: --no-eval).
Usage: python benchmarks/bench_sim.py [--steps 100] [--repeats 21] [--json] [--no-eval] [--no-parts]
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
GOALS = {0.001: 1.2, 0.005: 1.5}  # loop / (raw physics + bare inference), by physics step
# Windows are timed in process CPU time: on a shared machine the wall clock also counts the time the
# process waits for a core, which has nothing to do with either side (both are single-threaded).
clock = time.process_time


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


# --- the loop's parts, timed by wrapping -----------------------------------------------------------


class PartTimer:
    """Exclusive wall time per bucket: a wrapped call's time, less that of wrapped calls inside it."""

    def __init__(self):
        self.total: dict[str, float] = {}
        self._stack: list[float] = []  # time spent in wrapped children, per open call
        self._undo: list = []

    def wrap(self, owner, attr: str, bucket: str) -> None:
        inner = getattr(owner, attr)
        stack, total, clock = self._stack, self.total, time.perf_counter
        total.setdefault(bucket, 0.0)

        def timed(*args, **kwargs):
            stack.append(0.0)
            t = clock()
            try:
                return inner(*args, **kwargs)
            finally:
                spent = clock() - t
                total[bucket] += spent - stack.pop()
                if stack:
                    stack[-1] += spent

        had = attr in vars(owner) if hasattr(owner, "__dict__") else True
        self._undo.append((owner, attr, inner, had))
        setattr(owner, attr, timed)

    def restore(self) -> None:
        for owner, attr, inner, had in reversed(self._undo):
            if had:
                setattr(owner, attr, inner)
            else:
                delattr(owner, attr)
        self._undo.clear()


def _wrap_parts(sim, timer: PartTimer) -> None:
    from gmt_play.obs.context import ObsContext

    timer.wrap(sim.imu, "read", "IMU")
    for name in ("_context", "context"):
        if hasattr(sim, name):
            timer.wrap(sim, name, "sensing (joints, bodies, key bodies, context)")
    for name in ("state", "body_pose", "body_poses", "state_frame"):
        if hasattr(sim.reference, name):
            timer.wrap(sim.reference, name, "reference sampling")
    timer.wrap(ObsContext, "prefetch", "reference sampling")
    timer.wrap(sim.builder, "build", "observation building")
    timer.wrap(sim.builder, "commit", "observation building")
    if sim.normalizer is not None:
        timer.wrap(sim, "normalizer", "observation building")
    timer.wrap(sim.loaded, "policy", "inference (in the loop)")
    timer.wrap(sim, "actions", "action map, PD/torque")
    timer.wrap(sim, "_physics_steps", "action map, PD/torque")
    timer.wrap(mujoco, "mj_step", "physics (in the loop)")
    for name in ("_record", "_make_record"):
        if hasattr(sim, name):
            timer.wrap(sim, name, "step record")
    for name in ("_foot_state", "_step_metrics"):
        if hasattr(sim, name):
            timer.wrap(sim, name, "per-step metrics")
    timer.wrap(sim, "_maybe_push", "other Python")
    timer.wrap(sim, "check", "failure check")


# --- one policy --------------------------------------------------------------------------------


def _bare(policy):
    """The policy's ONNX session and, per step, what a bare call needs (the loop's outputs)."""
    session = policy.session
    names = [policy.action_name] + ([policy.gating_name] if policy.gating_name else [])
    return session, names


def bench_policy(path: Path, steps: int, repeats: int, parts: bool = True) -> dict:
    from gmt_play.motion.library import MotionLib
    from gmt_play.policy.load import load_policy
    from gmt_play.sim.loop import Simulator, build_robot
    from gmt_play.sim.reference import LibReference
    from gmt_play.sim.setup import reference_for

    loaded = load_policy(path)
    robot = build_robot(loaded)
    if loaded.kind == "mjlab":
        ref, _ = reference_for(loaded, robot, None)
    else:
        ref = LibReference(MotionLib([_standing(robot)], robot))
    sim = Simulator(loaded, ref, robot)  # default options: the tracking check runs, as in eval
    m, d = robot.model, sim.data
    dec, cfg = loaded.config.decimation, loaded.config
    if not sim.position_mode or sim._delay:
        raise SystemExit("the raw replay holds one control per policy step: needs position actuators and no delay")
    session, names = _bare(loaded.policy)
    obs_name, time_name = loaded.policy.obs_name, loaded.policy.time_input

    # The untimed episode: what the loop did, to replay.
    sim.reset()
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    start = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, start, spec)
    ctrls, feeds, actions = [], [], []
    for _ in range(steps):
        rec = sim.step()
        sim.check(rec)
        ctrls.append(d.ctrl.copy())
        x = rec.obs if sim.normalizer is None else sim.normalizer(rec.obs)
        feed = {obs_name: np.asarray(x, dtype=np.float32)[None].copy()}
        if time_name:
            feed[time_name] = np.full((1, 1), int(round(rec.motion_time / sim.control_dt)), dtype=np.float32)
        feeds.append(feed)
        actions.append(rec.action)
    end = d.qpos.copy()
    for feed, a in zip(feeds, actions):
        if not np.array_equal(session.run(names, feed)[0][0], a):
            raise SystemExit(f"{path.name}: a bare inference on the recorded observation differs from the loop's")

    def loop_window() -> tuple[float, float]:
        sim.reset()
        step, check = sim.step, sim.check
        c, t = clock(), time.perf_counter()
        for _ in range(steps):
            check(step())
        return clock() - c, time.perf_counter() - t

    def raw_window() -> tuple[float, float]:
        mujoco.mj_setState(m, d, start, spec)
        ctrl, mj_step, run = d.ctrl, mujoco.mj_step, session.run
        c, t = clock(), time.perf_counter()
        for u, feed in zip(ctrls, feeds):
            ctrl[:] = u
            mj_step(m, d, nstep=dec)
            run(names, feed)
        return clock() - c, time.perf_counter() - t

    def physics_window() -> tuple[float, float]:
        mujoco.mj_setState(m, d, start, spec)
        ctrl, mj_step = d.ctrl, mujoco.mj_step
        c, t = clock(), time.perf_counter()
        for u in ctrls:
            ctrl[:] = u
            mj_step(m, d, nstep=dec)
        return clock() - c, time.perf_counter() - t

    loop_t, raw_t, phys_t = [], [], []
    loop_window(), raw_window()  # warm caches
    for r in range(repeats):
        if r % 2:
            raw_t.append(raw_window())
            loop_t.append(loop_window())
        else:
            loop_t.append(loop_window())
            raw_t.append(raw_window())
        if not np.array_equal(d.qpos, end):
            raise SystemExit(f"{path.name}: the replay left the loop's trajectory")
        phys_t.append(physics_window())
    loop_t, raw_t, phys_t = np.array(loop_t), np.array(raw_t), np.array(phys_t)  # (windows, [cpu, wall])
    lat = []
    for _ in range(max(3, 1000 // steps)):
        for feed in feeds:
            t = time.perf_counter()
            session.run(names, feed)
            lat.append(time.perf_counter() - t)
    lat = np.array(lat)  # wall clock, back to back (warm caches: below its cost inside a loop)

    loop, raw, phys = loop_t[:, 0].min() / steps, raw_t[:, 0].min() / steps, phys_t[:, 0].min() / steps
    ratios = loop_t[:, 0] / raw_t[:, 0]
    wall_loop, wall_raw = loop_t[:, 1].min() / steps, raw_t[:, 1].min() / steps
    goal = GOALS.get(round(cfg.physics_dt, 6))
    out = {
        "policy": path.name,
        "physics_hz": round(1.0 / cfg.physics_dt),
        "control_hz": round(1.0 / cfg.control_dt),
        "decimation": dec,
        "steps_per_window": steps,
        "windows": repeats,
        "raw_physics_ms_per_control_step": phys * 1e3,
        "bare_inference_ms": (raw - phys) * 1e3,
        "bare_inference_p50_ms": float(np.median(lat)) * 1e3,
        "bare_inference_p99_ms": float(np.percentile(lat, 99)) * 1e3,
        "raw_ms_per_control_step": raw * 1e3,
        "loop_ms_per_control_step": loop * 1e3,
        "ratio_loop_over_raw": loop / raw,
        "ratio_median_of_windows": float(np.median(ratios)),
        "goal_ratio": goal,
        "goal_met": None if goal is None else bool(loop / raw <= goal),
        "loop_overhead_ms": (loop - raw) * 1e3,
        "real_time_factor": cfg.control_dt / loop,
        "clock": "process CPU time (time.process_time); wall-clock figures beside",
        "wall_raw_ms_per_control_step": wall_raw * 1e3,
        "wall_loop_ms_per_control_step": wall_loop * 1e3,
        "wall_ratio_loop_over_raw": wall_loop / wall_raw,
        "wall_ratio_median_of_windows": float(np.median(loop_t[:, 1] / raw_t[:, 1])),
    }
    if parts:
        out["breakdown_us_per_step"] = _breakdown(sim, steps, repeats)
    return out


def _breakdown(sim, steps: int, repeats: int) -> dict:
    """Exclusive time of each part of the loop per step (us), from the fastest of several
    instrumented windows (one window's parts, so that they add up to its total)."""
    best: dict[str, float] = {}
    for _ in range(max(3, repeats // 2)):
        sim.reset()
        timer = PartTimer()
        _wrap_parts(sim, timer)
        try:
            t = time.perf_counter()
            for _ in range(steps):
                sim.check(sim.step())
            total = time.perf_counter() - t
        finally:
            timer.restore()
        window = {k: v / steps * 1e6 for k, v in timer.total.items()}
        window["other Python"] = window.get("other Python", 0.0) + (total - sum(timer.total.values())) / steps * 1e6
        window["total (instrumented)"] = total / steps * 1e6
        if not best or window["total (instrumented)"] < best["total (instrumented)"]:
            best = window
    return best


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


def _table(results: list[dict]) -> str:
    lines = [
        "| policy | physics | raw physics | bare inference | raw total | loop | loop / raw (median) | goal |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        goal = "–" if r["goal_ratio"] is None else f"<= {r['goal_ratio']:g} ({'met' if r['goal_met'] else 'not met'})"
        lines.append(
            f"| {r['policy']} | {r['physics_hz']} Hz x {r['decimation']} | {r['raw_physics_ms_per_control_step']:.3f} ms "
            f"| {r['bare_inference_ms']:.3f} ms | {r['raw_ms_per_control_step']:.3f} ms | "
            f"{r['loop_ms_per_control_step']:.3f} ms ({r['real_time_factor']:.0f}x real time) | "
            f"{r['ratio_loop_over_raw']:.2f}x ({r['ratio_median_of_windows']:.2f}x) | {goal} |"
        )
    for r in results:
        parts = r.get("breakdown_us_per_step")
        if not parts:
            continue
        lines += ["", f"{r['policy']}: the loop's parts, us per control step (instrumented pass)"]
        for k, v in sorted(parts.items(), key=lambda kv: -kv[1]):
            lines.append(f"  {k:48s} {v:8.1f}")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=100, help="control steps per timed window")
    ap.add_argument("--repeats", type=int, default=21, help="timed windows per side")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--no-eval", action="store_true", help="skip the eval throughput part")
    ap.add_argument("--no-parts", action="store_true", help="skip the instrumented breakdown")
    args = ap.parse_args()
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        paths = [_gmt_sized_onnx(Path(tmp))] + ([MJLAB] if MJLAB.exists() else [])
        for p in paths:
            results.append(bench_policy(p, args.steps, args.repeats, parts=not args.no_parts))
    ev = bench_eval(MJLAB, clips=6, seconds=10.0) if MJLAB.exists() and not args.no_eval else {}
    if args.json:
        print(json.dumps({"policies": results, "eval": ev}, indent=2))
        return
    print(_table(results))
    if ev:
        print(
            f"\neval throughput ({ev['eval_clip_seconds']:g} s clips): 1 worker {ev['clips_per_min_1_workers']:.1f} "
            f"clips/min, 2 workers {ev['clips_per_min_2_workers']:.1f} clips/min"
        )


if __name__ == "__main__":
    main()
