"""What observation terms read: the robot's sensed state, its history and the reference motion."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Protocol

import numpy as np

from gmt_play.motion.library import MotionState

_STATE_FIELDS = [f.name for f in fields(MotionState)]


class Reference(Protocol):
    """A reference motion the policy tracks, sampled at arbitrary times (seconds)."""

    duration: float

    def state(self, times: np.ndarray) -> MotionState: ...

    def body_pose(self, body: str, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World position (H, 3) and quaternion (H, 4, wxyz) of a named body; optional."""
        ...


@dataclass
class ObsContext:
    """Filled by the simulation loop once per policy step, before the observation is built."""

    step: int  # policy step counter since reset
    control_dt: float  # seconds per policy step
    joint_pos: np.ndarray  # (J,) in policy joint order
    joint_vel: np.ndarray  # (J,)
    default_pos: np.ndarray  # (J,)
    imu_quat: np.ndarray  # (4,) w,x,y,z, world orientation of the pelvis IMU
    imu_gyro: np.ndarray  # (3,) pelvis frame
    imu_lin_vel: np.ndarray  # (3,) pelvis frame (velocimeter)
    last_action: np.ndarray  # (A,) previous raw policy output
    root_pos: np.ndarray  # (3,) pelvis world position (privileged)
    root_quat: np.ndarray  # (4,)
    root_lin_vel: np.ndarray  # (3,) world
    body_pose: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # robot bodies
    key_body_pos: np.ndarray | None = None  # (K, 3) robot key bodies, world
    reference: Reference | None = None
    motion_time: float | None = None  # reference time of this step (defaults to step * dt)
    _ref_cache: dict = field(default_factory=dict, repr=False)

    @property
    def time(self) -> float:
        return self.step * self.control_dt if self.motion_time is None else self.motion_time

    def ref_state(self, offsets: tuple[int, ...]) -> MotionState:
        """Reference at time + dt*k for each offset k (policy steps), cached per step."""
        if self.reference is None:
            raise ValueError("this observation needs a reference motion, and none is loaded")
        if offsets not in self._ref_cache:
            times = self.time + self.control_dt * np.asarray(offsets, dtype=np.float64)
            self._ref_cache[offsets] = self.reference.state(times)
        return self._ref_cache[offsets]

    def prefetch(self, offset_tuples: list[tuple[int, ...]]) -> None:
        """Fill the `ref_state` cache for several offset tuples with a single reference query.

        A reference is sampled time by time, so one query over all the offsets gives each tuple
        exactly the states of its own query; a query costs mostly per call, not per time.
        """
        wanted = [o for o in dict.fromkeys(offset_tuples) if o and o not in self._ref_cache]
        if self.reference is None or len(wanted) < 2:
            return  # nothing to share: ref_state queries on demand
        union = sorted(set().union(*wanted))
        state = self.reference.state(self.time + self.control_dt * np.asarray(union, dtype=np.float64))
        row = {o: i for i, o in enumerate(union)}
        for offsets in wanted:
            rows = [row[o] for o in offsets]
            first = rows[0]
            # Consecutive rows (the usual sorted offsets) as a slice: views, no copies.
            pick = slice(first, first + len(rows)) if rows == list(range(first, first + len(rows))) else rows
            self._ref_cache[offsets] = MotionState(**{f: getattr(state, f)[pick] for f in _STATE_FIELDS})

    def ref_body_pose(self, body: str, offsets: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        key = ("body", body, offsets)
        if key not in self._ref_cache:
            times = self.time + self.control_dt * np.asarray(offsets, dtype=np.float64)
            self._ref_cache[key] = self.reference.body_pose(body, times)
        return self._ref_cache[key]
