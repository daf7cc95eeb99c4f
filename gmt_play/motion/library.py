"""MotionLib: many clips packed into flat arrays, answering batched queries at arbitrary times.

Every per-frame quantity (root pose, joints, GMT-style velocities, key-body positions by forward
kinematics) is computed once at load, so a query is a gather of two neighbouring frames and a blend:
no Python loop over environments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gmt_play import quat
from gmt_play.motion.kinematics import body_positions
from gmt_play.motion.motion import Motion, to_dof
from gmt_play.robot.robot import Robot

SMOOTH_WINDOW = 19  # GMT: each velocity channel smoothed by a 19-sample moving average


def smooth(x: np.ndarray, window: int = SMOOTH_WINDOW) -> np.ndarray:
    """Moving average along axis 0, zero-padded, same length (GMT's convention)."""
    if window <= 1:
        return x
    kernel = np.ones(window) / window
    flat = x.reshape(x.shape[0], -1)
    out = np.stack([np.convolve(flat[:, i], kernel, mode="same") for i in range(flat.shape[1])], axis=1)
    return out.reshape(x.shape)


def finite_difference(x: np.ndarray, fps: float) -> np.ndarray:
    """(x[t+1] - x[t]) * fps, the last frame repeating the one before."""
    d = np.diff(x, axis=0) * fps
    return np.concatenate([d, d[-1:]], axis=0)


def reference_velocities(motion: Motion, window: int = SMOOTH_WINDOW) -> dict[str, np.ndarray]:
    """GMT-style root linear/angular (world frame) and joint velocities of one clip."""
    ang = quat.angular_velocity(motion.root_quat_wxyz, motion.fps)
    ang = np.concatenate([ang, ang[-1:]], axis=0)
    return {
        "root_lin_vel": smooth(finite_difference(motion.root_pos, motion.fps), window),
        "root_ang_vel": smooth(ang, window),
        "joint_vel": smooth(finite_difference(motion.joint_pos, motion.fps), window),
    }


@dataclass
class MotionState:
    """A batch of reference states; leading dims are the query's (N,) or (N, H)."""

    root_pos: np.ndarray  # (..., 3) world
    root_quat_wxyz: np.ndarray  # (..., 4)
    joint_pos: np.ndarray  # (..., J)
    root_lin_vel: np.ndarray  # (..., 3) world
    root_ang_vel: np.ndarray  # (..., 3) world
    joint_vel: np.ndarray  # (..., J)
    key_body_pos: np.ndarray  # (..., K, 3) world

    def key_body_pos_local(self) -> np.ndarray:
        """Key bodies relative to the root, rotated into the root's heading (yaw-only) frame."""
        heading = quat.yaw_quat(self.root_quat_wxyz)[..., None, :]  # broadcasts over the bodies
        rel = self.key_body_pos - self.root_pos[..., None, :]
        return quat.rotate_inv(heading, rel)


class MotionLib:
    """Clips packed frame after frame. Query with clip ids and times (seconds)."""

    def __init__(self, motions: list[Motion], robot: Robot, dtype: type[np.floating] = np.float32,
                 smooth_window: int = SMOOTH_WINDOW):  # fmt: skip
        if not motions:
            raise ValueError("MotionLib needs at least one motion")
        self.robot = robot
        self.motions = [to_dof(m, robot.nj) for m in motions]
        self.names = [m.name for m in self.motions]
        self.num_frames = np.array([m.num_frames for m in self.motions], dtype=np.int64)
        self.fps = np.array([m.fps for m in self.motions], dtype=np.float64)
        self.durations = (self.num_frames - 1) / self.fps
        self.start = np.concatenate([[0], np.cumsum(self.num_frames)[:-1]]).astype(np.int64)
        vel = [reference_velocities(m, smooth_window) for m in self.motions]

        def cat(fn):
            return np.concatenate([fn(m, v) for m, v in zip(self.motions, vel)]).astype(dtype)

        nj, nk = robot.nj, len(robot.key_body_ids)
        # Two packed row-major blocks so a query is two row gathers: quantities that are blended
        # between neighbouring frames, and velocities, which are taken from the earlier frame.
        self._blend = cat(
            lambda m, v: np.concatenate(
                [m.root_pos, m.joint_pos, body_positions(robot, m).reshape(m.num_frames, -1)], axis=1
            )
        )
        self._vel = cat(lambda m, v: np.concatenate([v["root_lin_vel"], v["root_ang_vel"], v["joint_vel"]], axis=1))
        self.root_quat = cat(lambda m, v: m.root_quat_wxyz)
        self._nj, self._nk = nj, nk
        self._work: tuple[np.ndarray, ...] | None = None
        self.dtype = dtype

    # Views into the packed blocks, per quantity (frames x dims).
    @property
    def root_pos(self) -> np.ndarray:
        return self._blend[:, :3]

    @property
    def joint_pos(self) -> np.ndarray:
        return self._blend[:, 3 : 3 + self._nj]

    @property
    def key_body_pos(self) -> np.ndarray:
        return self._blend[:, 3 + self._nj :].reshape(-1, self._nk, 3)

    @property
    def root_lin_vel(self) -> np.ndarray:
        return self._vel[:, :3]

    @property
    def root_ang_vel(self) -> np.ndarray:
        return self._vel[:, 3:6]

    @property
    def joint_vel(self) -> np.ndarray:
        return self._vel[:, 6:]

    @property
    def num_clips(self) -> int:
        return len(self.motions)

    def frame_index(self, clip_ids: np.ndarray, times: np.ndarray, loop: bool = True):
        """Global indices of the two neighbouring frames and the blend weight for each query."""
        clip_ids = np.asarray(clip_ids, dtype=np.int64)
        times = np.asarray(times, dtype=np.float64)
        if times.ndim == 2 and clip_ids.ndim == 1:
            clip_ids = clip_ids[:, None]
        dur = self.durations[clip_ids]
        times = np.mod(times, dur) if loop else np.minimum(np.maximum(times, 0.0), dur)  # np.clip, minus its wrapper
        phase = times * self.fps[clip_ids]
        f0 = np.floor(phase).astype(np.int64)
        last = self.num_frames[clip_ids] - 1
        f0 = np.minimum(f0, last)
        f1 = np.minimum(f0 + 1, last)
        alpha = (phase - f0).astype(self.dtype)
        base = self.start[clip_ids]
        return base + f0, base + f1, alpha

    def query(self, clip_ids, times, loop: bool = True, reuse: bool = False) -> MotionState:
        """Reference state at `times` (N,) or (N, H) for clips `clip_ids` (N,).

        Positions and joints are blended linearly between neighbouring frames, the root rotation
        is slerped, velocities come from the earlier frame (GMT's convention).
        With `reuse`, the result lives in buffers owned by the library and is overwritten by the
        next `reuse` query: it skips allocating (and page-faulting) tens of MB per call.
        """
        i0, i1, a = self.frame_index(clip_ids, times, loop)
        shape = i0.shape
        i0, i1, a = i0.ravel(), i1.ravel(), a.ravel()
        n = i0.size
        if reuse:
            if self._work is None or self._work[0].shape[0] != n:
                self._work = tuple(
                    np.empty((n, arr.shape[1]), self.dtype) for arr in (self._blend, self._blend, self._vel)
                )
            x, x1, v = self._work
        else:
            x, x1, v = (np.empty((n, arr.shape[1]), self.dtype) for arr in (self._blend, self._blend, self._vel))
        # mode="clip" lets numpy write straight into `out` (mode="raise" buffers a copy first);
        # indices are in range by construction.
        self._blend.take(i0, axis=0, out=x, mode="clip")
        self._blend.take(i1, axis=0, out=x1, mode="clip")
        np.subtract(x1, x, out=x1)  # x + a * (x1 - x), in place
        np.multiply(x1, a[:, None], out=x1)
        np.add(x, x1, out=x)
        self._vel.take(i0, axis=0, out=v, mode="clip")
        q = quat.slerp(self.root_quat.take(i0, axis=0), self.root_quat.take(i1, axis=0), a)
        nj, nk = self._nj, self._nk
        return MotionState(
            root_pos=x[:, :3].reshape(shape + (3,)),
            root_quat_wxyz=q.reshape(shape + (4,)),
            joint_pos=x[:, 3 : 3 + nj].reshape(shape + (nj,)),
            root_lin_vel=v[:, :3].reshape(shape + (3,)),
            root_ang_vel=v[:, 3:6].reshape(shape + (3,)),
            joint_vel=v[:, 6:].reshape(shape + (nj,)),
            key_body_pos=x[:, 3 + nj :].reshape(shape + (nk, 3)),
        )

    def sample_times(self, rng: np.random.Generator, clip_ids: np.ndarray) -> np.ndarray:
        return rng.uniform(0.0, 1.0, size=np.shape(clip_ids)) * self.durations[clip_ids]
