"""The one motion type every reader produces and every consumer takes."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from gmt_play import quat
from gmt_play.robot.g1_data import JOINTS_23, JOINTS_29

JOINT_SETS: dict[str, tuple[str, ...]] = {"g1_23dof": JOINTS_23, "g1_29dof": JOINTS_29}
# Index map for 29 -> 23: legs and waist (0-14), shoulders and elbows (15-18, 22-25).
IDX_29_TO_23 = np.array([JOINTS_29.index(j) for j in JOINTS_23])


def joint_set_for(num_joints: int) -> str:
    for name, joints in JOINT_SETS.items():
        if len(joints) == num_joints:
            return name
    raise ValueError(f"{num_joints} joints fit no known joint set (23 for g1_23dof, 29 for g1_29dof)")


@dataclass
class Motion:
    """A reference clip for the G1.

    Root rotation is stored as **w, x, y, z** (MuJoCo's order) in `root_quat_wxyz`; readers of
    x,y,z,w formats convert on the way in. Positions are in metres in a z-up world frame.
    """

    fps: float
    root_pos: np.ndarray  # (T, 3)
    root_quat_wxyz: np.ndarray  # (T, 4) unit quaternions, w first
    joint_pos: np.ndarray  # (T, J) radians, in `joint_names` order
    joint_set: str = "g1_23dof"  # "g1_23dof" or "g1_29dof"
    body_pos: np.ndarray | None = None  # optional (T, B, 3) world positions
    body_names: tuple[str, ...] | None = None
    name: str = ""
    source: str = ""
    description: str = ""
    meta: dict = field(default_factory=dict)  # free-form provenance (format, original fps, ...)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return JOINT_SETS[self.joint_set]

    @property
    def num_frames(self) -> int:
        return int(self.root_pos.shape[0])

    @property
    def dof(self) -> int:
        return int(self.joint_pos.shape[1])

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return (self.num_frames - 1) / self.fps

    def frame_times(self) -> np.ndarray:
        return np.arange(self.num_frames) / self.fps

    def copy(self, **changes) -> Motion:
        return replace(self, **changes)


def to_dof(motion: Motion, dof: int) -> Motion:
    """Convert between joint sets. 29 -> 23 drops the wrists; 23 -> 29 sets wrists to zero."""
    target = joint_set_for(dof)
    if target == motion.joint_set:
        return motion
    if target == "g1_23dof":
        joints = motion.joint_pos[:, IDX_29_TO_23]
    else:
        joints = np.zeros((motion.num_frames, 29), dtype=motion.joint_pos.dtype)
        joints[:, IDX_29_TO_23] = motion.joint_pos
    return motion.copy(joint_pos=joints, joint_set=target, meta={**motion.meta, "converted_from": motion.joint_set})


def sample(motion: Motion, times: np.ndarray) -> Motion:
    """Frames at arbitrary times (clamped to the clip): lerp positions and joints, slerp rotation."""
    phase = np.clip(np.asarray(times, dtype=np.float64) * motion.fps, 0, motion.num_frames - 1)
    f0 = np.floor(phase).astype(np.int64)
    f1 = np.minimum(f0 + 1, motion.num_frames - 1)
    a = (phase - f0)[:, None]
    body = None
    if motion.body_pos is not None:
        body = motion.body_pos[f0] * (1 - a[..., None]) + motion.body_pos[f1] * a[..., None]
    return motion.copy(
        root_pos=motion.root_pos[f0] * (1 - a) + motion.root_pos[f1] * a,
        root_quat_wxyz=quat.slerp(motion.root_quat_wxyz[f0], motion.root_quat_wxyz[f1], a[:, 0]),
        joint_pos=motion.joint_pos[f0] * (1 - a) + motion.joint_pos[f1] * a,
        body_pos=body,
    )


def resample(motion: Motion, fps: float) -> Motion:
    if fps <= 0:
        raise ValueError(f"target fps must be > 0, got {fps}")
    n = int(np.floor(motion.duration * fps + 1e-9)) + 1
    out = sample(motion, np.arange(n) / fps)
    return out.copy(fps=float(fps), meta={**motion.meta, "resampled_from_fps": motion.fps})


def cut(motion: Motion, start: float = 0.0, end: float | None = None) -> Motion:
    """Frames with start <= t <= end (seconds)."""
    t = motion.frame_times()
    end = motion.duration if end is None else end
    keep = np.nonzero((t >= start - 1e-9) & (t <= end + 1e-9))[0]
    if keep.size < 2:
        raise ValueError(f"cut [{start}, {end}] s of {motion.name!r} ({motion.duration:.2f} s) leaves < 2 frames")
    sl = slice(int(keep[0]), int(keep[-1]) + 1)
    return motion.copy(
        root_pos=motion.root_pos[sl],
        root_quat_wxyz=motion.root_quat_wxyz[sl],
        joint_pos=motion.joint_pos[sl],
        body_pos=None if motion.body_pos is None else motion.body_pos[sl],
        name=f"{motion.name}[{start:g}:{end:g}]",
    )


def concatenate(motions: list[Motion], name: str = "concat", align: bool = True) -> Motion:
    """Play clips one after another at the first clip's fps and joint set.

    With `align`, each clip is moved and turned so that it starts where (and facing how) the
    previous one ended, so the root does not jump.
    """
    if not motions:
        raise ValueError("nothing to concatenate")
    first = motions[0]
    parts = [first]
    for m in motions[1:]:
        m = to_dof(m, first.dof)
        if m.fps != first.fps:
            m = resample(m, first.fps)
        if align:
            prev = parts[-1]
            d_yaw = quat.yaw(prev.root_quat_wxyz[-1]) - quat.yaw(m.root_quat_wxyz[0])
            turn = quat.from_euler_xyz(0.0, 0.0, d_yaw)
            offset_xy = m.root_pos[0].copy()
            offset_xy[2] = 0.0
            rel = quat.rotate(np.broadcast_to(turn, (m.num_frames, 4)), m.root_pos - offset_xy)
            target = prev.root_pos[-1].copy()
            target[2] = 0.0
            m = m.copy(
                root_pos=rel + target,
                root_quat_wxyz=quat.mul(np.broadcast_to(turn, m.root_quat_wxyz.shape), m.root_quat_wxyz),
                body_pos=None,
            )
        parts.append(m)
    bodies = [p.body_pos for p in parts if p.body_pos is not None]
    keep_bodies = len(bodies) == len(parts) and all(p.body_names == first.body_names for p in parts)
    return first.copy(
        root_pos=np.concatenate([p.root_pos for p in parts]),
        root_quat_wxyz=np.concatenate([p.root_quat_wxyz for p in parts]),
        joint_pos=np.concatenate([p.joint_pos for p in parts]),
        body_pos=np.concatenate(bodies) if keep_bodies else None,
        body_names=first.body_names if keep_bodies else None,
        name=name,
        source=", ".join(p.name for p in motions),
    )
