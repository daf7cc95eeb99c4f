"""A run of a playground session, step by step, and its summary.

A run starts when the session starts, is reset, starts from a chosen time, switches policy or plays
again after the end or a fall; an automatic restart after a fall stays in the run (the fall is one of
its events). Each simulated step is one row of float32 columns in preallocated chunks (no per-step
Python objects), up to `MAX_ROWS`; past that only the float64 accumulators of the summary go on, so
its means still cover the whole run.

A row's time is the reference time its errors were measured at (the step's start), so a clip played
from 0 has rows at 0, dt, ..., duration - dt. The numbers are those of `gmt-play eval` for a clip:
errors as `step_errors` computes them (per body too), completion as `Episode.completion`, the limit shares as
`safety_stats`.
"""

from __future__ import annotations

import io
import json
import math
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from typing import cast

import numpy as np

from gmt_play.metrics import JOINT_LIMIT_MARGIN, METRIC_KEYS, TORQUE_LIMIT_TOL, step_errors_by_body
from gmt_play.sim.loop import StepRecord

MAX_ROWS = 180_000  # one hour of steps at 50 Hz
CHUNK_ROWS = 3_000  # one minute at 50 Hz per allocation
FIXED_COLUMNS = ("step", "motion", "clip_time", "motion_time", *METRIC_KEYS, "max_torque_ratio")
_NUM_FORMAT = "%.7g"  # float32 carries about 7 significant digits


def planned_steps(seconds: float, control_dt: float) -> int:
    """Policy steps in `seconds` of reference: Simulator.run's rule for a clip."""
    return int(np.floor(seconds / control_dt + 1e-9))


@dataclass
class StepMetrics:
    """What one simulated step measured."""

    errors: np.ndarray  # (5,) in METRIC_KEYS order
    local_mm: np.ndarray  # (K,) key-body error in the heading frame (what E_mpkpe averages)
    global_mm: np.ndarray  # (K,) key-body error in the world (what global_mpkpe averages)
    torque_ratio: np.ndarray  # (J,) |torque| / torque limit, in the policy's joint order
    gating: np.ndarray | None
    at_torque_limit: bool
    at_joint_limit: bool
    foot_speed: np.ndarray  # (2,) horizontal foot speed...
    foot_contact: np.ndarray  # (2,) ...and whether the foot is in contact (foot slip)

    def error_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in zip(METRIC_KEYS, self.errors)}


def step_metrics(rec: StepRecord, qadr: np.ndarray, tau_max: np.ndarray, joint_range: np.ndarray) -> StepMetrics:
    qpos = rec.qpos[None]
    e, local, world = step_errors_by_body(
        rec.key_body[None], rec.ref_key_body[None], qpos[:, :3], rec.ref_root_pos[None],
        qpos[:, 3:7], rec.ref_root_quat[None], qpos[:, qadr], rec.ref_dof_pos[None],
        rec.root_lin_vel[None], rec.ref_lin_vel[None], np.array([rec.yaw_rate]), np.array([rec.ref_yaw_rate]),
    )  # fmt: skip
    torque = np.abs(rec.torque)
    joints = rec.qpos[qadr]
    low, high = joint_range[:, 0] + JOINT_LIMIT_MARGIN, joint_range[:, 1] - JOINT_LIMIT_MARGIN
    return StepMetrics(
        errors=np.array([getattr(e, k)[0] for k in METRIC_KEYS], dtype=np.float64),
        local_mm=local[0] * 1000.0,
        global_mm=world[0] * 1000.0,
        torque_ratio=torque / np.maximum(tau_max, 1e-9),
        gating=None if rec.gating is None else np.asarray(rec.gating, dtype=np.float64),
        # safety_stats' tests, on one step
        at_torque_limit=bool(np.any(torque >= TORQUE_LIMIT_TOL * tau_max)),
        at_joint_limit=bool(np.any((joints <= low) | (joints >= high))),
        foot_speed=np.asarray(rec.foot_speed, dtype=np.float64),
        foot_contact=np.asarray(rec.foot_contact, dtype=bool),
    )


@dataclass(frozen=True)
class RunInfo:
    mode: str  # "sim" or "kinematic"
    policy: str | None
    joint_names: tuple[str, ...]  # torque columns, in the policy's joint order
    key_body_names: tuple[str, ...]
    control_dt: float
    start_motion_time: float = 0.0
    start_clip_time: float = 0.0


def _finite(x) -> float | None:
    """A JSON-safe number: None for NaN and inf."""
    x = float(x)
    return x if math.isfinite(x) else None


def _csv_text(s: str) -> str:
    return '"' + s.replace('"', '""') + '"' if any(c in s for c in ',"\r\n') else s


@dataclass
class _Table:
    """A consistent copy of the stored rows (taken under the lock, formatted outside it)."""

    columns: list[str]
    data: np.ndarray  # (n, len(columns) - 1) float32: every column but "fall"
    motions: list[str]
    falls: dict[int, str]  # row -> reason


class RunLog:
    def __init__(self, info: RunInfo, max_rows: int = MAX_ROWS, chunk_rows: int = CHUNK_ROWS):
        self.info = info
        self.max_rows, self.chunk_rows = int(max_rows), int(chunk_rows)
        self.motions: list[str] = []
        self.planned_steps = 0
        self.steps = 0
        self.falls: list[dict] = []
        self.truncated = False
        self._motion = 0
        # Steps up to and including the first failure, and the plan then: what eval's episode would
        # have ended with (a later switch or restart does not change how far the run got).
        self._tracked: int | None = None
        self._tracked_plan = 0
        self._fall_rows: dict[int, str] = {}
        self._chunks: list[np.ndarray] = []
        self._rows = 0
        self._gates = 0
        self._lock = threading.Lock()
        j, k = len(info.joint_names), len(info.key_body_names)
        self._err_sum, self._err_max = np.zeros(len(METRIC_KEYS)), np.full(len(METRIC_KEYS), -np.inf)
        self._local_sum, self._global_sum = np.zeros(k), np.zeros(k)
        self._ratio_max = np.zeros(j)
        self._torque_limit_steps = self._joint_limit_steps = 0
        self._slip_sum, self._contacts = 0.0, 0
        self._gate_sum = self._gate_top = None

    # -- recording ---------------------------------------------------------------------------------

    def begin_motion(self, name: str, steps: int) -> None:
        """The run plays `name` from now on, for `steps` policy steps (its planned length)."""
        with self._lock:
            if name not in self.motions:
                self.motions.append(name)
            self._motion = self.motions.index(name)
            self.planned_steps = self.steps + max(int(steps), 0)

    def columns(self) -> list[str]:
        j = [f"torque_ratio/{n}" for n in self.info.joint_names]
        local = [f"local_mm/{n}" for n in self.info.key_body_names]
        glob = [f"global_mm/{n}" for n in self.info.key_body_names]
        return [*FIXED_COLUMNS, *j, *[f"gate_{i}" for i in range(self._gates)], *local, *glob, "fall"]

    def record(self, step: int, motion_time: float, clip_time: float, m: StepMetrics, fall: str | None = None) -> None:
        with self._lock:
            if self.steps == 0 and m.gating is not None:
                self._gates = len(m.gating)
                self._gate_sum, self._gate_top = np.zeros(self._gates), np.zeros(self._gates, dtype=np.int64)
            self.steps += 1
            self._err_sum += m.errors
            np.maximum(self._err_max, m.errors, out=self._err_max)
            self._local_sum += m.local_mm
            self._global_sum += m.global_mm
            np.maximum(self._ratio_max, m.torque_ratio, out=self._ratio_max)
            self._torque_limit_steps += m.at_torque_limit
            self._joint_limit_steps += m.at_joint_limit
            self._slip_sum += float(m.foot_speed[m.foot_contact].sum())
            self._contacts += int(m.foot_contact.sum())
            if self._gate_sum is not None and m.gating is not None:
                self._gate_sum += m.gating
                cast(np.ndarray, self._gate_top)[int(np.argmax(m.gating))] += 1  # set with _gate_sum
            row = self._store(step, motion_time, clip_time, m)
            if fall is not None:
                if self._tracked is None:
                    self._tracked, self._tracked_plan = self.steps, self.planned_steps
                self.falls.append({"step": step, "time": _finite(motion_time), "clip_time": _finite(clip_time),
                                   "motion": self.motions[self._motion] if self.motions else None, "reason": fall})  # fmt: skip
                if row is not None:
                    self._fall_rows[row] = fall

    def _store(self, step: int, motion_time: float, clip_time: float, m: StepMetrics) -> int | None:
        if self._rows >= self.max_rows:
            self.truncated = True
            return None
        if self._rows == len(self._chunks) * self.chunk_rows:
            width = len(self.columns()) - 1
            self._chunks.append(np.empty((min(self.chunk_rows, self.max_rows - self._rows), width), np.float32))
        chunk, i = self._chunks[-1], self._rows - (len(self._chunks) - 1) * self.chunk_rows
        gates = m.gating if m.gating is not None and self._gates else np.zeros(self._gates)
        chunk[i] = np.concatenate(([step, self._motion, clip_time, motion_time], m.errors, [m.torque_ratio.max()],
                                   m.torque_ratio, gates, m.local_mm, m.global_mm))  # fmt: skip
        self._rows += 1
        return self._rows - 1

    # -- summary -------------------------------------------------------------------------------------

    def summary(self) -> dict:
        """JSON-safe numbers of the whole run (None where a number is undefined or not finite)."""
        with self._lock:
            n = self.steps
            info = self.info
            mean = (lambda s: _finite(s / n)) if n else (lambda s: None)  # noqa: E731
            tracked, plan = (n, self.planned_steps) if self._tracked is None else (self._tracked, self._tracked_plan)
            errors = {k: {"mean": mean(self._err_sum[i]), "max": _finite(self._err_max[i]) if n else None}
                      for i, k in enumerate(METRIC_KEYS)}  # fmt: skip
            per_body = {b: {"local_mm": mean(self._local_sum[i]), "global_mm": mean(self._global_sum[i])}
                        for i, b in enumerate(info.key_body_names)}  # fmt: skip
            out = {
                "mode": info.mode,
                "policy": info.policy,
                "motions": list(self.motions),
                "start": {"motion_time": _finite(info.start_motion_time), "clip_time": _finite(info.start_clip_time)},
                "control_dt": info.control_dt,
                "steps": n,
                "seconds": n * info.control_dt,
                "planned_steps": self.planned_steps,
                # Episode.completion: steps tracked until the first failure over the planned steps
                "completion": min(1.0, tracked / max(plan, 1)) if n else 0.0,
                "success": (0.0 if self.falls else 1.0) if n else None,
                "falls": [dict(f) for f in self.falls],
                "errors": errors,
                "per_body": per_body if n else {},
                "peak_torque_ratio": {j: _finite(r) for j, r in zip(info.joint_names, self._ratio_max)} if n else {},
                "max_torque_ratio": _finite(self._ratio_max.max()) if n and self._ratio_max.size else None,
                "torque_limit_share": mean(self._torque_limit_steps),
                "joint_limit_share": mean(self._joint_limit_steps),
                "foot_slip": _finite(self._slip_sum / self._contacts) if self._contacts else (0.0 if n else None),
                "stored_steps": self._rows,
                "truncated": self.truncated,
            }
            if self._gate_sum is not None:
                out["gating_mean"] = [_finite(g / n) for g in self._gate_sum]
                out["gating_top_share"] = [float(c / n) for c in cast(np.ndarray, self._gate_top)]
            return out

    # -- exports -------------------------------------------------------------------------------------

    def _table(self) -> _Table:
        with self._lock:
            width = len(self.columns()) - 1
            data = np.concatenate(self._chunks)[: self._rows] if self._chunks else np.empty((0, width), np.float32)
            return _Table(self.columns(), data, list(self.motions), dict(self._fall_rows))

    def rows(self) -> list[dict]:
        """The stored steps as dicts (column name -> value); prefer write_csv for long runs."""
        t = self._table()
        out = []
        for i, values in enumerate(t.data.tolist()):
            row = dict(zip(t.columns, values))
            row["step"] = int(values[0])
            row["motion"] = t.motions[int(values[1])] if t.motions else None
            row["fall"] = t.falls.get(i)
            out.append(row)
        return out

    def _lines(self, t: _Table, text, null: str, nan: str) -> Iterator[str]:
        """One formatted row per stored step; `text` quotes a string cell, `null` is an empty one."""
        fmt = ",".join(["%d", "%s", *[_NUM_FORMAT] * (t.data.shape[1] - 2), "%s"])
        names = [text(m) for m in t.motions] or [null]
        finite = cast(np.ndarray, np.isfinite(t.data).all(axis=1))  # (n,): one per row
        for i, values in enumerate(t.data.tolist()):
            fall = text(t.falls[i]) if i in t.falls else null
            if finite[i]:
                yield fmt % (values[0], names[int(values[1])], *values[2:], fall)
            else:  # NaN or inf somewhere (a diverged step): written cell by cell
                cells = [nan if not math.isfinite(v) else _NUM_FORMAT % v for v in values[2:]]
                step = str(int(values[0])) if math.isfinite(values[0]) else nan
                yield ",".join([step, names[int(values[1])], *cells, fall])

    def write_csv(self, f) -> None:
        t = self._table()
        f.write(",".join(t.columns) + "\n")
        for line in self._lines(t, _csv_text, "", "nan"):
            f.write(line + "\n")

    def csv_text(self) -> str:
        buf = io.StringIO()
        self.write_csv(buf)
        return buf.getvalue()

    def json_text(self, summary: dict | None = None) -> str:
        """{"summary": ..., "columns": [...], "rows": [[...], ...]}: the rows as in the CSV, null for
        an empty fall cell and for numbers that are not finite (strict JSON)."""
        t = self._table()
        head = json.dumps({"summary": self.summary() if summary is None else summary, "columns": t.columns},
                          allow_nan=False)  # fmt: skip
        rows = ",\n".join(f"[{line}]" for line in self._lines(t, json.dumps, "null", "null"))
        return head[:-1] + ', "rows": [\n' + rows + "\n]}"
