"""Reference motions for the loop: a clip of a MotionLib, or the motion baked into an mjlab policy."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from gmt_play import quat
from gmt_play.motion.library import MotionLib, MotionState
from gmt_play.motion.motion import Motion
from gmt_play.robot.robot import Robot


class LibReference:
    """One clip of a MotionLib. GMT convention: time wraps modulo the clip length."""

    def __init__(self, lib: MotionLib, clip: int = 0, loop: bool = True):
        self.lib, self.clip, self.loop = lib, clip, loop
        self.duration = float(lib.durations[clip])
        self.motion = lib.motions[clip]

    def state(self, times: np.ndarray) -> MotionState:
        times = np.asarray(times, dtype=np.float64)
        return self.lib.query(np.full(times.shape, self.clip), times, loop=self.loop)

    def body_pose(self, body: str, times: np.ndarray):
        raise ValueError(f"this reference has no pose for body {body!r} (only mjlab policies with baked motions do)")


class BakedReference:
    """The motion inside an mjlab/BeyondMimic ONNX file, one frame per policy step, clamped at the end."""

    def __init__(self, frames: dict[str, np.ndarray], body_names: list[str], control_dt: float, robot: Robot):
        self.frames = {k: np.asarray(v, dtype=np.float64) for k, v in frames.items()}
        self.body_names = list(body_names)
        self.control_dt = control_dt
        n = self.frames["joint_pos"].shape[0]
        self.num_frames = n
        self.duration = (n - 1) * control_dt
        root = self.body_names.index("pelvis") if "pelvis" in self.body_names else 0
        self.motion = Motion(
            fps=1.0 / control_dt,
            root_pos=self.frames["body_pos_w"][:, root],
            root_quat_wxyz=quat.normalize(self.frames["body_quat_w"][:, root]),
            joint_pos=self.frames["joint_pos"],
            joint_set="g1_29dof" if self.frames["joint_pos"].shape[1] == 29 else "g1_23dof",
            name="baked",
            source="policy",
        )
        self._lib = MotionLib([self.motion], robot, dtype=np.float64)
        self._root = root

    def frame(self, times: np.ndarray) -> np.ndarray:
        return np.clip(np.rint(np.asarray(times) / self.control_dt).astype(np.int64), 0, self.num_frames - 1)

    def state(self, times: np.ndarray) -> MotionState:
        f = self.frame(times)
        s = self._lib.query(np.zeros(f.shape, dtype=np.int64), f * self.control_dt, loop=False)
        # The policy was trained on the file's own velocities, not re-derived ones.
        return replace(
            s,
            joint_vel=self.frames["joint_vel"][f],
            root_lin_vel=self.frames["body_lin_vel_w"][f, self._root],
            root_ang_vel=self.frames["body_ang_vel_w"][f, self._root],
        )

    def body_pose(self, body: str, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if body not in self.body_names:
            raise ValueError(f"baked reference has no body {body!r}; it has {self.body_names}")
        i = self.body_names.index(body)
        f = self.frame(times)
        return self.frames["body_pos_w"][f, i], self.frames["body_quat_w"][f, i]
