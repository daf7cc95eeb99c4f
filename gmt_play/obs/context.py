"""What observation terms read: the robot's sensed state, its history and the reference motion."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from functools import lru_cache
from typing import Protocol, cast

import numpy as np

from gmt_play.motion.library import MotionState

_STATE_FIELDS = [f.name for f in fields(MotionState)]


class Reference(Protocol):
    """A reference motion the policy tracks, sampled at arbitrary times (seconds).

    Optional: `loop` (time wraps modulo the duration; otherwise it is clamped to the clip),
    `body_poses(bodies, times)`, all named bodies in one query ((H, B, 3), (H, B, 4)); without it
    `body_pose` is asked body by body; and `elementwise = True` when `state` answers each time alone,
    bit for bit as a query of that time by itself would, and never changes (a clip, not a live
    stream): the loop then queries many steps ahead in one call.
    """

    @property
    def duration(self) -> float: ...  # read-only: a plain attribute or a property both satisfy it

    def state(self, times: np.ndarray) -> MotionState: ...

    def body_pose(self, body: str, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World position (H, 3) and quaternion (H, 4, wxyz) of a named body; optional."""
        ...


class _BodyPosesReference(Reference, Protocol):
    """A reference with the optional all-bodies query (see Reference)."""

    def body_poses(self, bodies: tuple[str, ...], times: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


@lru_cache(maxsize=256)
def _positions(names: tuple[str, ...], wanted: tuple[str, ...]) -> np.ndarray:
    """Index of each wanted name in `names` (cached: specs ask the same few lists every step)."""
    missing = [n for n in wanted if n not in names]
    if missing:
        raise ValueError(f"joints {missing} are not among the observation joints {list(names)}")
    return np.array([names.index(n) for n in wanted], dtype=np.intp)


def prefetch_union(offset_tuples) -> tuple[int, ...]:
    """The offsets one `prefetch` query covers: every offset of the tuples, sorted."""
    return _prefetch_plan(tuple(o for o in dict.fromkeys(offset_tuples) if o))[0]


@lru_cache(maxsize=256)
def _prefetch_plan(wanted: tuple[tuple[int, ...], ...]) -> tuple[tuple[int, ...], list]:
    """The union of the offsets, and where each tuple's rows sit in a query over it (cached: a spec
    asks the same tuples every step)."""
    union = tuple(sorted(set().union(*wanted)))
    row = {o: i for i, o in enumerate(union)}
    picks = []
    for offsets in wanted:
        rows = [row[o] for o in offsets]
        first = rows[0]
        # Consecutive rows (the usual sorted offsets) as a slice: views, no copies.
        pick = slice(first, first + len(rows)) if rows == list(range(first, first + len(rows))) else rows
        picks.append((offsets, pick))
    return union, picks


@dataclass
class ObsContext:
    """Filled by the simulation loop once per policy step, before the observation is built."""

    step: int  # policy step counter since reset
    control_dt: float  # seconds per policy step
    joint_pos: np.ndarray  # (J,) in observation joint order
    joint_vel: np.ndarray  # (J,)
    default_pos: np.ndarray  # (J,)
    imu_quat: np.ndarray  # (4,) w,x,y,z, world orientation of the pelvis IMU
    imu_gyro: np.ndarray  # (3,) pelvis frame
    imu_lin_vel: np.ndarray  # (3,) pelvis frame (velocimeter)
    last_action: np.ndarray  # (A,) previous raw policy output
    root_pos: np.ndarray  # (3,) pelvis world position (privileged)
    root_quat: np.ndarray  # (4,)
    root_lin_vel: np.ndarray  # (3,) world
    body_pose: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # robot bodies, world
    key_body_pos: np.ndarray | None = None  # (K, 3) robot key bodies, world
    reference: Reference | None = None
    motion_time: float | None = None  # reference time of this step (defaults to step * dt)
    joint_names: tuple[str, ...] = ()  # names of the joint_pos entries (for terms' `joints` param)
    # Reference joint column of each observed joint (the reference is in the robot's joint order);
    # None when the observation uses that order.
    ref_joint_index: np.ndarray | None = None
    _ref_cache: dict = field(default_factory=dict, repr=False)

    @property
    def time(self) -> float:
        return self.step * self.control_dt if self.motion_time is None else self.motion_time

    def _reference(self) -> Reference:
        if self.reference is None:
            raise ValueError("this observation needs a reference motion, and none is loaded")
        return self.reference

    def _times(self, offsets: tuple[int, ...]) -> np.ndarray:
        """time + control_dt * offsets (float64), on floats: the same two operations per entry. Kept
        per step: the state and the body poses of the same offsets ask for the same times."""
        key = ("times", offsets)
        times = self._ref_cache.get(key)
        if times is None:
            t = self.motion_time  # self.time, without the property's call
            t, dt = float(self.step * self.control_dt if t is None else t), float(self.control_dt)
            if len(offsets) == 1:  # the usual single offset, without a comprehension's call
                times = np.array([t + dt * float(offsets[0])])
            else:
                times = np.array([t + dt * float(o) for o in offsets], dtype=np.float64)
            self._ref_cache[key] = times
        return times

    def ref_state(self, offsets: tuple[int, ...]) -> MotionState:
        """Reference at time + dt*k for each offset k (policy steps), cached per step."""
        s = self._ref_cache.get(offsets)
        if s is None:
            ref = self.reference if self.reference is not None else self._reference()  # (the latter raises)
            s = self._ref_cache[offsets] = ref.state(self._times(offsets))
        return s

    def prefetch(self, offset_tuples: list[tuple[int, ...]], state: MotionState | None = None, row: int = 0) -> None:
        """Fill the `ref_state` cache for several offset tuples with a single reference query.

        A reference is sampled time by time, so one query over all the offsets gives each tuple
        exactly the states of its own query; a query costs mostly per call, not per time. `state`:
        a query the caller already has, holding this step's `prefetch_union(offset_tuples)` from
        `row` on.
        """
        wanted = [o for o in dict.fromkeys(offset_tuples) if o and o not in self._ref_cache]
        if self.reference is None or len(wanted) < 2:
            return  # nothing to share: ref_state queries on demand
        union, picks = _prefetch_plan(tuple(wanted))
        if state is None:
            state, row = self.reference.state(self.time + self.control_dt * np.asarray(union, dtype=np.float64)), 0
        for offsets, pick in picks:
            if row:
                pick = slice(pick.start + row, pick.stop + row) if type(pick) is slice else [r + row for r in pick]
            self._ref_cache[offsets] = MotionState(**{f: getattr(state, f)[pick] for f in _STATE_FIELDS})

    def ref_body_pose(self, body: str, offsets: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        key = ("body", body, offsets)
        pose = self._ref_cache.get(key)
        if pose is None:
            ref = self.reference if self.reference is not None else self._reference()
            times = self._ref_cache.get(("times", offsets))  # _times' own cache, without its call
            pose = self._ref_cache[key] = ref.body_pose(body, self._times(offsets) if times is None else times)
        return pose

    def ref_body_poses(self, bodies: Sequence[str], offsets: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        """Reference world positions (H, B, 3) and quaternions (H, B, 4) of named bodies."""
        bodies = tuple(bodies)
        key = ("bodies", bodies, offsets)
        if key not in self._ref_cache:
            ref = self._reference()
            if hasattr(ref, "body_poses"):
                self._ref_cache[key] = cast(_BodyPosesReference, ref).body_poses(bodies, self._times(offsets))
            else:
                poses = [self.ref_body_pose(b, offsets) for b in bodies]
                self._ref_cache[key] = (np.stack([p for p, _ in poses], 1), np.stack([q for _, q in poses], 1))
        return self._ref_cache[key]

    def reference_duration(self) -> float:
        return float(self._reference().duration)

    def ref_clip_times(self, offsets: tuple[int, ...]) -> np.ndarray:
        """(H,) times into the clip as the reference samples it: wrapped when it loops, else clamped."""
        ref = self._reference()
        t, duration = self._times(offsets), float(ref.duration)
        if duration <= 0:
            return np.zeros_like(t)
        return np.mod(t, duration) if getattr(ref, "loop", False) else np.minimum(np.maximum(t, 0.0), duration)

    def ref_phase(self, offsets: tuple[int, ...]) -> np.ndarray:
        duration = self.reference_duration()
        return self.ref_clip_times(offsets) / duration if duration > 0 else np.zeros(len(offsets))

    def robot_body(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World position (3,) and quaternion (4,) of a robot body the loop provided."""
        try:
            return self.body_pose[name]
        except KeyError:
            raise ValueError(f"robot body {name!r} is not available (provided: {sorted(self.body_pose)})") from None

    def robot_bodies(self, names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
        """World positions (B, 3) and quaternions (B, 4) of robot bodies, cached per step."""
        names = tuple(names)
        key = ("robot", names)
        if key not in self._ref_cache:
            poses = [self.robot_body(n) for n in names]
            self._ref_cache[key] = (np.stack([p for p, _ in poses]), np.stack([q for _, q in poses]))
        return self._ref_cache[key]

    def joint_index(self, joints: Sequence[str]) -> np.ndarray:
        """Where each named joint sits in joint_pos / joint_vel."""
        if not self.joint_names:
            raise ValueError("a term selects joints by name, but the context carries no joint names")
        return _positions(tuple(self.joint_names), tuple(joints))

    def ref_joint_cols(self, joints: Sequence[str] | None) -> np.ndarray | None:
        """Reference joint columns for the observed joints (or the named ones); None: all, as they are."""
        if not joints:
            return self.ref_joint_index
        i = self.joint_index(joints)
        return i if self.ref_joint_index is None else self.ref_joint_index[i]
