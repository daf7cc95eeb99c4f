"""Reference motions for the loop: a clip of a MotionLib, or the motion baked into an mjlab policy."""

from __future__ import annotations

from dataclasses import fields, replace

import mujoco
import numpy as np

from gmt_play import quat
from gmt_play.motion.library import MotionLib, MotionState
from gmt_play.motion.motion import Motion, to_dof
from gmt_play.policy.onnx_policy import OnnxPolicy
from gmt_play.robot.robot import Robot

_STATE_FIELDS = [f.name for f in fields(MotionState)]
_F64 = np.dtype(np.float64)
# What an mjlab tracking policy returns of its motion at each time_step, besides its actions.
REFERENCE_OUTPUTS = ("joint_pos", "joint_vel", "body_pos_w", "body_quat_w", "body_lin_vel_w", "body_ang_vel_w")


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

    # state(times) answers each time alone and never changes: the loop may query steps ahead at once.
    elementwise = True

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

    elementwise = True  # as LibReference's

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
        # Every frame's state from one query, for the loop's one-time queries: a query computes time
        # by time, so row k is what a query of frame k alone gives (a test compares every frame).
        self._table = self._state(np.arange(n, dtype=np.int64))
        for f in _STATE_FIELDS:  # shared by every query of one time from now on: read only
            getattr(self._table, f).flags.writeable = False
        # frame -> state (views of the table), (body, frame) -> pose: read only (observation terms
        # never write to their inputs)
        self._memo: dict = {}

    def frame(self, times: np.ndarray) -> np.ndarray:
        f = np.rint(np.asarray(times) / self.control_dt).astype(np.int64)
        return np.minimum(np.maximum(f, 0), self.num_frames - 1)  # np.clip, minus its wrapper

    def _one_frame(self, times) -> int | None:
        """`frame(times)[0]` for one float64 time, on floats (round() rounds half to even, as np.rint);
        None for anything else."""
        if type(times) is not np.ndarray or times.shape != (1,) or times.dtype is not _F64:
            return None
        x = times.item() / self.control_dt
        if not -4e18 < x < 4e18:  # beyond int64 (or NaN): the array version's conversion decides
            return None
        k = round(x)
        return 0 if k < 0 else k if k < self.num_frames else self.num_frames - 1

    def state(self, times: np.ndarray) -> MotionState:
        """The state at each time's frame; a query of one time (the loop's, once per step) reads its
        frame's row of the table."""
        k = self._one_frame(times)
        if k is None:
            return self._state(self.frame(times))
        s = self._memo.get(k)
        if s is None:
            t = self._table
            s = self._memo[k] = MotionState(**{f: getattr(t, f)[k : k + 1] for f in _STATE_FIELDS})
        return s

    def _state(self, f: np.ndarray) -> MotionState:
        s = self._lib.query(np.zeros(f.shape, dtype=np.int64), f * self.control_dt, loop=False)
        # The policy was trained on the file's own velocities, not re-derived ones.
        return replace(
            s,
            joint_vel=self.frames["joint_vel"][f],
            root_lin_vel=self.frames["body_lin_vel_w"][f, self._root],
            root_ang_vel=self.frames["body_ang_vel_w"][f, self._root],
        )

    def body_pose(self, body: str, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = self._one_frame(times)
        if k is not None and (body, k) in self._memo:
            return self._memo[body, k]
        if body not in self.body_names:
            raise ValueError(f"baked reference has no body {body!r}; it has {self.body_names}")
        i = self.body_names.index(body)
        f = self.frame(times)
        pose = self.frames["body_pos_w"][f, i], self.frames["body_quat_w"][f, i]
        if k is not None:
            for a in pose:  # kept and shared: read only
                a.flags.writeable = False
            self._memo[body, k] = pose
        return pose

    def body_poses(self, bodies, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        missing = [b for b in bodies if b not in self.body_names]
        if missing:
            raise ValueError(f"baked reference has no bodies {missing}; it has {self.body_names}")
        i = np.array([self.body_names.index(b) for b in bodies], dtype=np.intp)
        f = self.frame(times)[:, None]
        return self.frames["body_pos_w"][f, i], self.frames["body_quat_w"][f, i]


def _baked_frame(policy: OnnxPolicy, step: int) -> list[np.ndarray]:
    zeros = np.zeros(policy.input_size, dtype=np.float32)
    return [o[0] for o in policy.run_outputs(list(REFERENCE_OUTPUTS), zeros, step)]


def baked_length(policy: OnnxPolicy, limit: int = 1 << 22) -> int:
    """Number of motion frames: the file clamps time_step to its last frame, so find where it stops changing."""
    last = _baked_frame(policy, limit)

    def clamped(step: int) -> bool:
        return all(np.array_equal(a, b) for a, b in zip(_baked_frame(policy, step), last))

    lo, hi = 0, limit  # invariant: frame `hi` is the clamped last one
    while lo < hi:
        mid = (lo + hi) // 2
        if clamped(mid):
            hi = mid
        else:
            lo = mid + 1
    return lo + 1


def bake_reference(policy: OnnxPolicy, robot: Robot, control_dt: float, body_names: list[str]) -> BakedReference:
    """The motion an mjlab / BeyondMimic tracking policy carries, read out of the file frame by frame."""
    missing = [o for o in REFERENCE_OUTPUTS if o not in policy.output_names]
    if missing:
        raise ValueError(f"{policy.path}: not an mjlab tracking policy with a baked motion (no outputs {missing})")
    n = baked_length(policy)
    frames = [_baked_frame(policy, k) for k in range(n)]
    stacked = {name: np.stack([f[i] for f in frames]) for i, name in enumerate(REFERENCE_OUTPUTS)}
    return BakedReference(stacked, body_names, control_dt, robot)
