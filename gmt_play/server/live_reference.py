"""A reference the user can steer while it plays: switch clips with a blend, queue clips, turn the
heading, and mix slider values into the arm joints (teleop-style).

Time is the session's motion time (seconds since the session started tracking). The reference is a
list of segments; each plays one clip from its own start, moved and turned so that it begins where
the robot stood when it was switched to, and blends from the robot's pose over `blend` seconds.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field, replace
from typing import cast

import mujoco
import numpy as np

from gmt_play import quat
from gmt_play.motion.library import MotionLib, MotionState
from gmt_play.motion.motion import Motion
from gmt_play.robot.robot import Robot

ARM_JOINT_KEYS = ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow")


@dataclass
class Segment:
    start: float  # session motion time at which this segment begins
    clip: int  # index into the library
    yaw: float = 0.0  # turn applied to the clip (radians), about its first root position
    shift: np.ndarray = field(default_factory=lambda: np.zeros(3))  # added after turning (z = 0)
    blend: float = 0.0  # seconds of blending from `from_state`
    from_state: MotionState | None = None  # robot pose captured at the switch (single frame)


class LiveReference:
    """Implements the `Reference` protocol for the simulator, plus live edits (thread-safe)."""

    def __init__(self, motions: list[Motion], robot: Robot, loop: bool = True):
        self.robot = robot
        # The library's own dtype (float32), as `gmt-play eval` and training sample clips: a float64
        # library moves the reference by float32 rounding, which is enough to change the numbers.
        self.lib = MotionLib(motions, robot)
        self.loop = loop
        self.heading = 0.0  # extra yaw on top of every segment (radians)
        self.override: dict[int, float] = {}  # joint index -> target angle
        self.override_weight = 0.0
        self.queue: list[int] = []
        self._segment = Segment(0.0, 0)  # one at a time: a switch starts a new one
        self._lock = threading.RLock()
        self._data = mujoco.MjData(robot.model)
        names = robot.joint_names
        self.arm_joints = [i for i, n in enumerate(names) if any(k in n for k in ARM_JOINT_KEYS)]

    # -- the Reference protocol --------------------------------------------------------------

    @property
    def segment(self) -> Segment:
        return self._segment

    @property
    def duration(self) -> float:
        """Until the end of the current clip (after which the queue, or a loop, continues)."""
        s = self.segment
        return s.start + float(self.lib.durations[s.clip])

    def clip_time(self, t: float) -> float:
        s = self.segment
        d = float(self.lib.durations[s.clip])
        local = t - s.start
        return local % d if self.loop and d > 0 else min(max(local, 0.0), d)

    def time_at_clip_time(self, clip_t: float, around: float) -> float:
        """The session time showing clip time `clip_t` in the pass of the current clip that contains
        `around` (so scrubbing works after a looping clip has wrapped)."""
        s = self.segment
        d = float(self.lib.durations[s.clip])
        clip_t = float(np.clip(clip_t, 0.0, d))
        passes = np.floor(max(around - s.start, 0.0) / d) if self.loop and d > 0 else 0.0
        return s.start + passes * d + clip_t

    def state(self, times: np.ndarray, wrap: bool | None = None) -> MotionState:
        """The reference at session times; past the end of the clip it wraps (`wrap`, default: when
        looping) or holds the last frame."""
        with self._lock:
            times = np.asarray(times, dtype=np.float64)
            seg = self.segment
            local = times - seg.start
            st = self.lib.query(np.full(times.shape, seg.clip), local, loop=self.loop if wrap is None else wrap)
            st = self._place(st, seg)
            if seg.from_state is not None and seg.blend > 0:
                st = self._blend(st, seg, local)
            if self.override and self.override_weight > 0:
                st = self._apply_override(st)
            return st

    def body_pose(self, body: str, times: np.ndarray):
        raise ValueError(f"the playground reference has no pose for body {body!r}")

    def policy_view(self) -> PolicyView:
        """What the simulator (the policy's observation) reads; see PolicyView."""
        return PolicyView(self)

    # -- edits -----------------------------------------------------------------------------------

    def switch(self, clip: int, now: float, robot_state: MotionState | None, blend: float = 1.0) -> None:
        """Play `clip` from now on, starting where the robot is, blending from its pose."""
        with self._lock:
            first = self.lib.query(np.array([clip]), np.array([0.0]), loop=False)
            if robot_state is None:
                robot_state = self.state(np.array([now]))
            yaw = float(quat.yaw(robot_state.root_quat_wxyz[0]) - quat.yaw(first.root_quat_wxyz[0]))
            turned = quat.rotate(quat.from_euler_xyz(0.0, 0.0, yaw), first.root_pos[0])
            shift = robot_state.root_pos[0] - turned
            shift[2] = 0.0
            self._segment = Segment(now, clip, yaw, shift, blend, robot_state)

    def add_motion(self, motion: Motion) -> int:
        """Append a clip to the library (for switching to it); returns its index."""
        with self._lock:
            self.lib = MotionLib([*self.lib.motions, motion], self.robot)
            return self.lib.num_clips - 1

    def set_heading(self, degrees: float) -> None:
        with self._lock:
            self.heading = np.deg2rad(float(degrees))

    def set_override(self, joints: dict[int, float], weight: float) -> None:
        with self._lock:
            self.override = {int(k): float(v) for k, v in joints.items()}
            self.override_weight = float(np.clip(weight, 0.0, 1.0))

    def restart(self, clip: int | None = None) -> None:
        """Back to a single segment at time 0 (used by reset and 'start here')."""
        with self._lock:
            self._segment = Segment(0.0, self.segment.clip if clip is None else clip)

    # -- internals ---------------------------------------------------------------------------------

    def _place(self, st: MotionState, seg: Segment) -> MotionState:
        """Turn the clip by the segment's yaw plus the heading offset about its starting point,
        then move that point to where the segment starts: p' = R(yaw)(p - p0) + target."""
        yaw = seg.yaw + self.heading
        if yaw == 0.0 and not np.any(seg.shift):
            return st
        origin = self.lib.root_pos[self.lib.start[seg.clip]].astype(np.float64).copy()
        origin[2] = 0.0
        target = quat.rotate(quat.from_euler_xyz(0.0, 0.0, seg.yaw), origin) + seg.shift
        target[2] = 0.0
        q = quat.from_euler_xyz(0.0, 0.0, yaw)
        qb = np.broadcast_to(q, st.root_pos.shape[:-1] + (4,))
        qk = np.broadcast_to(q, st.key_body_pos.shape[:-1] + (4,))
        return replace(
            st,
            root_pos=quat.rotate(qb, st.root_pos - origin) + target,
            root_quat_wxyz=quat.mul(qb, st.root_quat_wxyz),
            root_lin_vel=quat.rotate(qb, st.root_lin_vel),
            root_ang_vel=quat.rotate(qb, st.root_ang_vel),
            key_body_pos=quat.rotate(qk, st.key_body_pos - origin) + target,
        )

    def _blend(self, st: MotionState, seg: Segment, local: np.ndarray) -> MotionState:
        w = np.clip(local / seg.blend, 0.0, 1.0)
        w = w * w * (3 - 2 * w)  # smoothstep: no velocity jump at either end
        a = w[..., None]
        f = cast(MotionState, seg.from_state)  # a blending segment has one
        rq = quat.slerp(np.broadcast_to(f.root_quat_wxyz[0], st.root_quat_wxyz.shape), st.root_quat_wxyz, w)
        return replace(
            st,
            root_pos=(1 - a) * f.root_pos[0] + a * st.root_pos,
            root_quat_wxyz=rq,
            joint_pos=(1 - a) * f.joint_pos[0] + a * st.joint_pos,
            key_body_pos=(1 - a[..., None]) * f.key_body_pos[0] + a[..., None] * st.key_body_pos,
        )

    def _apply_override(self, st: MotionState) -> MotionState:
        w = self.override_weight
        joints = st.joint_pos.copy()
        for j, v in self.override.items():
            joints[..., j] = (1 - w) * joints[..., j] + w * v
        # Key bodies follow the edited joints: forward kinematics of each returned frame.
        flat_j = joints.reshape(-1, joints.shape[-1])
        root_p = st.root_pos.reshape(-1, 3)
        root_q = st.root_quat_wxyz.reshape(-1, 4)
        keys = np.empty((flat_j.shape[0], len(self.robot.key_body_ids), 3))
        for i in range(flat_j.shape[0]):
            self.robot.set_qpos(self._data, root_p[i], root_q[i], flat_j[i])
            mujoco.mj_kinematics(self.robot.model, self._data)
            keys[i] = self.robot.key_body_positions(self._data)
        return replace(st, joint_pos=joints, key_body_pos=keys.reshape(st.key_body_pos.shape))


class PolicyView:
    """The live reference as the policy reads it: its look-ahead past the end of a clip wraps to
    the clip's start whether or not the playground loops, as `gmt-play eval` reads a clip
    (`LibReference`, time modulo the clip length). Holding the last frame instead changes what the
    policy sees over the last seconds of every non-looping clip (its future window: 2 s for
    gmt-play's spec), so the same policy would score differently here and in `gmt-play eval`.
    What is drawn (the ghost) and blended from still holds the last frame."""

    def __init__(self, live: LiveReference):
        self.live = live

    @property
    def duration(self) -> float:
        return self.live.duration

    def state(self, times: np.ndarray) -> MotionState:
        return self.live.state(times, wrap=True)

    def body_pose(self, body: str, times: np.ndarray):
        return self.live.body_pose(body, times)
