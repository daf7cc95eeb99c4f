"""Reference motions for the loop: a clip of a MotionLib, or the motion baked into an mjlab policy."""

from __future__ import annotations

from dataclasses import replace

import mujoco
import numpy as np

from gmt_play import quat
from gmt_play.motion.library import MotionLib, MotionState
from gmt_play.motion.motion import Motion, to_dof
from gmt_play.robot.robot import Robot


def body_tables(robot: Robot, motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """World positions (T, nbody, 3) and quaternions (T, nbody, 4) of every body, frame by frame."""
    motion = to_dof(motion, robot.nj)
    data = mujoco.MjData(robot.model)
    pos = np.empty((motion.num_frames, robot.model.nbody, 3))
    rot = np.empty((motion.num_frames, robot.model.nbody, 4))
    for t in range(motion.num_frames):  # mj_kinematics is per state; ~5 µs a frame
        robot.set_qpos(data, motion.root_pos[t], motion.root_quat_wxyz[t], motion.joint_pos[t])
        mujoco.mj_kinematics(robot.model, data)
        pos[t], rot[t] = data.xpos, data.xquat
    return pos, rot


class LibReference:
    """One clip of a MotionLib. GMT convention: time wraps modulo the clip length.

    Body poses (for the anchor and body terms) come from forward kinematics of the clip's frames on
    the library's robot, computed on first use and blended like the key bodies: positions linearly,
    orientations by slerp, between the two frames around each time.
    """

    def __init__(self, lib: MotionLib, clip: int = 0, loop: bool = True):
        self.lib, self.clip, self.loop = lib, clip, loop
        self.duration = float(lib.durations[clip])
        self.motion = lib.motions[clip]
        self._bodies: tuple[np.ndarray, np.ndarray] | None = None

    def state(self, times: np.ndarray) -> MotionState:
        times = np.asarray(times, dtype=np.float64)
        return self.lib.query(np.full(times.shape, self.clip), times, loop=self.loop)

    def body_poses(self, bodies, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World positions (H, B, 3) and quaternions (H, B, 4, wxyz) of named bodies at `times` (H,)."""
        model = self.lib.robot.model
        ids = []
        for b in bodies:
            i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b)
            if i < 0:
                raise ValueError(f"the reference's robot model has no body {b!r}")
            ids.append(i)
        if self._bodies is None:
            self._bodies = body_tables(self.lib.robot, self.motion)
        times = np.asarray(times, dtype=np.float64)
        i0, i1, a = self.lib.frame_index(np.full(times.shape, self.clip), times, loop=self.loop)
        base = self.lib.start[self.clip]
        pos, rot = self._bodies
        ids = np.array(ids, dtype=np.intp)
        f0, f1 = (i0 - base)[:, None], (i1 - base)[:, None]  # (H, 1) frames x (B,) bodies
        w = np.broadcast_to(a.astype(np.float64)[:, None], (len(a), len(ids)))
        p0 = pos[f0, ids]
        p = p0 + w[..., None] * (pos[f1, ids] - p0)
        return p, quat.slerp(rot[f0, ids], rot[f1, ids], w)

    def body_pose(self, body: str, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p, q = self.body_poses((body,), times)
        return p[:, 0], q[:, 0]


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

    def body_poses(self, bodies, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        missing = [b for b in bodies if b not in self.body_names]
        if missing:
            raise ValueError(f"baked reference has no bodies {missing}; it has {self.body_names}")
        i = np.array([self.body_names.index(b) for b in bodies], dtype=np.intp)
        f = self.frame(times)[:, None]
        return self.frames["body_pos_w"][f, i], self.frames["body_quat_w"][f, i]
