"""Run one policy over many clips in worker processes; each worker loads the policy once."""

from __future__ import annotations

import multiprocessing as mp
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, replace

import numpy as np

from gmt_play.sim.options import Push, SimOptions


@dataclass
class EvalJob:
    index: int
    motion: str | None  # motion file; None for a policy's baked motion
    options: SimOptions
    label: str = ""  # sweep setting, e.g. "friction=0.3"


@dataclass
class EvalSetup:
    policy: str
    config: str | None = None
    spec: str | None = None
    robot_xml: str | None = None
    fps: float | None = None


@dataclass
class ClipResult:
    index: int
    motion: str
    label: str
    summary: dict
    series: dict = field(default_factory=dict)  # per-step arrays for plots (downsampled)
    error: str = ""  # why the clip could not be loaded or run; "" when it ran (fell or not)


_WORKER: dict = {}


def _init(setup: EvalSetup) -> None:
    from gmt_play.policy.load import load_policy

    loaded = load_policy(setup.policy, setup.config, setup.spec)
    _WORKER.update(setup=setup, loaded=loaded, robot_xml=setup.robot_xml)


def run_job(job: EvalJob) -> ClipResult:
    from gmt_play.sim.loop import Simulator, build_robot
    from gmt_play.sim.outputs import episode_errors, episode_summary
    from gmt_play.sim.setup import reference_for

    setup: EvalSetup = _WORKER["setup"]
    loaded = _WORKER["loaded"]
    robot = build_robot(loaded, setup.robot_xml)  # fresh model: randomisation edits it
    stage = "load"
    try:
        reference, name = reference_for(loaded, robot, job.motion, setup.fps)
        stage = "run"
        sim = Simulator(loaded, reference, robot, job.options)
        ep = sim.run()
    except Exception as err:  # a broken clip is a result, not a crash of the whole evaluation
        name = job.motion or "baked motion"
        summary = {"success": 0.0, "completion": 0.0, "reason": f"error: {err}", "steps": 0}
        return ClipResult(job.index, name, job.label, summary, error=f"could not {stage}: {err}")
    summary = episode_summary(ep, sim)
    series = {}
    if ep.records:
        errs = episode_errors(ep, sim)
        stride = max(1, len(ep.records) // 500)
        series = {
            "time": ep.stack("time")[::stride].tolist(),
            "E_mpkpe": errs.E_mpkpe[::stride].tolist(),
            "E_mpjpe": errs.E_mpjpe[::stride].tolist(),
        }
        if ep.records[0].gating is not None:
            g = ep.stack("gating")
            series["gating"] = g[::stride].tolist()
            # Which expert carries the clip, and how often each one is the strongest (model cards).
            summary["gating_mean"] = g.mean(axis=0).tolist()
            summary["gating_top_share"] = (np.bincount(g.argmax(axis=1), minlength=g.shape[1]) / len(g)).tolist()
    return ClipResult(job.index, name, job.label, summary, series)


def run_jobs(setup: EvalSetup, jobs: list[EvalJob], workers: int = 1, progress=True) -> list[ClipResult]:
    """Run all jobs; workers > 1 uses separate processes (spawned: MuJoCo and onnxruntime are not fork-safe)."""
    results: list[ClipResult] = []
    start = time.perf_counter()

    def report(r: ClipResult) -> None:
        results.append(r)
        if not progress:
            return
        done = len(results)
        el = time.perf_counter() - start
        rate = done / el * 60
        eta = (len(jobs) - done) / max(done / el, 1e-9)
        status = "ok" if r.summary.get("success") else f"FAIL ({r.summary.get('reason')})"
        err = r.summary.get("E_mpkpe", float("nan"))
        label = f" [{r.label}]" if r.label else ""
        print(
            f"[{done}/{len(jobs)}] {r.motion}{label}: {status}, E_mpkpe {err:.1f} mm | "
            f"{rate:.1f} clips/min | ETA {eta:.0f} s",
            file=sys.stderr,
            flush=True,
        )

    if workers <= 1:
        _init(setup)
        for j in jobs:
            report(run_job(j))
    else:
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init, initargs=(setup,)) as ex:
            for fut in as_completed([ex.submit(run_job, j) for j in jobs]):
                report(fut.result())
    return sorted(results, key=lambda r: r.index)


# --- sweeps ------------------------------------------------------------------------------------

SWEEP_KEYS = {"friction", "mass", "delay", "push", "motor"}


def parse_sweep(items: list[str]) -> dict[str, np.ndarray]:
    """`name=start:stop:count` -> values; names: friction, mass, delay, push, motor."""
    out = {}
    for it in items:
        try:
            name, rng = it.split("=", 1)
            start, stop, count = rng.split(":")
            values = np.linspace(float(start), float(stop), int(count))
        except ValueError:
            raise ValueError(f"--sweep {it!r}: expected name=start:stop:count, e.g. friction=0.3:1.2:4") from None
        if name not in SWEEP_KEYS:
            raise ValueError(f"--sweep {it!r}: unknown parameter {name!r}; known: {sorted(SWEEP_KEYS)}")
        out[name] = values
    return out


def apply_setting(options: SimOptions, name: str, value: float) -> SimOptions:
    if name == "friction":
        return replace(options, friction=float(value))
    if name == "mass":
        return replace(options, mass_delta=float(value))
    if name == "delay":
        return replace(options, action_delay=float(value))
    if name == "motor":
        return replace(options, motor_strength=float(value))
    # push: one push of this speed, sideways, 1 s into the clip
    return replace(options, pushes=[Push(time=1.0, velocity=(0.0, float(value), 0.0))] if value > 0 else [])
