"""A/B comparison in a playground session: a second policy (B) tracks the same motion as the
session's own (A) in a simulation of its own, stepped in lockstep with A's in the same thread.

B has its own reference, built from A's clips and settings: a motion switch starts each clip where
that robot stands and blends from that robot's pose, as a switch does for A alone. Everything the
user does (play, seek, speed, pushes, motion switches, steering) reaches both at the same step, so
the comparison stays fair; with the same policy on both sides the two runs are bit-identical.

Each side stops where it falls (its run ends there, as `gmt-play eval`'s episode does) while the
other goes on; the session stops once neither runs.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast

import numpy as np

from gmt_play.robot.robot import Robot
from gmt_play.server.live_reference import LiveReference
from gmt_play.server.run_log import RunInfo, RunLog, StepMetrics, planned_steps
from gmt_play.sim.loop import Simulator, StepRecord
from gmt_play.sim.options import SimOptions

if TYPE_CHECKING:
    from gmt_play.policy.load import LoadedPolicy
    from gmt_play.server.catalog import PolicyEntry

DEFAULT_OFFSET_M = 1.0  # B stands this far to the side of A in the view (both shown)
MAX_OFFSET_M = 5.0
HISTORY_STEPS = 3000  # B's step records kept: 60 s at 50 Hz, as the session keeps A's


@dataclass
class Side:
    """A side's own status in A/B mode: "running", "failed" (fell, or its policy raised) or "finished"."""

    status: str = "running"
    reason: str | None = None
    fault: bool = False  # stopped by an exception (its policy raised), not by a fall

    @property
    def running(self) -> bool:
        return self.status == "running"

    def public(self) -> dict:
        return {"status": self.status, "reason": self.reason}


@dataclass
class Contender:
    """B: its policy (loaded, guarded), robot, reference, simulation and run."""

    entry: PolicyEntry
    loaded: LoadedPolicy
    robot: Robot
    side: Side = field(default_factory=Side)
    # None until attach() and start_run(): a session keeps only a contender it has attached and
    # started, so everything past construction reads them set.
    reference: LiveReference = cast("LiveReference", None)
    sim: Simulator = cast("Simulator", None)
    run: RunLog = cast("RunLog", None)
    records: collections.deque = field(default_factory=lambda: collections.deque(maxlen=HISTORY_STEPS))
    steps: int = 0  # simulated steps of B since the comparison began

    @property
    def control_dt(self) -> float:
        return float(self.loaded.config.control_dt)

    def attach(self, a_reference: LiveReference) -> None:
        """A reference on A's clips and settings (loop, heading, arm override), at the start of A's
        current clip, and a simulation on it. Raises before anything is kept."""
        ref = LiveReference(list(a_reference.lib.motions), self.robot, loop=a_reference.loop)
        ref.restart(a_reference.segment.clip)
        ref.heading = a_reference.heading
        names = a_reference.robot.joint_names
        ref.set_override(
            {self.robot.joint_names.index(names[j]): v for j, v in a_reference.override.items()
             if names[j] in self.robot.joint_names},
            a_reference.override_weight,
        )  # fmt: skip
        sim = Simulator(self.loaded, ref.policy_view(), self.robot, SimOptions())
        self.reference, self.sim = ref, sim

    def start_run(self, start_time: float, motion: str, clip_duration: float) -> None:
        ref = self.reference
        clip_t = ref.clip_time(start_time)
        info = RunInfo(mode="sim", policy=self.entry.name, joint_names=tuple(self.sim.cfg.joint_names),
                       key_body_names=tuple(self.robot.key_body_names), control_dt=self.control_dt,
                       start_motion_time=float(start_time), start_clip_time=clip_t)  # fmt: skip
        run = RunLog(info)
        run.begin_motion(motion, planned_steps(clip_duration - clip_t, self.control_dt))
        self.run = run

    def reset(self, start_time: float) -> None:
        self.side = Side()
        self.sim.reset(start_time=start_time)

    def record(self, step: int, rec: StepRecord, m: StepMetrics, fall: str | None) -> None:
        self.steps += 1
        self.records.append(rec)
        self.run.record(step, rec.motion_time, self.reference.clip_time(rec.motion_time), m, fall)
        if fall is not None:
            self.side = Side("failed", fall)

    def summary(self) -> dict:
        return {**self.run.summary(), "status": self.side.status, "reason": self.side.reason}


def metrics_message(m: StepMetrics | None) -> dict:
    """A step's errors, gating and torque ratios as the stream carries them (rounded); None without a step."""
    if m is None:
        return {"errors": None, "gating": None, "torque_ratio": None}
    return {
        "errors": {k: round(v, 5) for k, v in m.error_dict().items()},
        "gating": None if m.gating is None else [round(float(g), 4) for g in m.gating],
        "torque_ratio": [round(float(r), 3) for r in m.torque_ratio],
    }


def offset_value(value: float) -> float:
    """B's sideways offset in the view (m), checked."""
    v = float(value)
    if not np.isfinite(v) or not 0.0 <= v <= MAX_OFFSET_M:
        raise ValueError(f"ab_view: offset must be 0 to {MAX_OFFSET_M:g} m, got {value!r}")
    return v
