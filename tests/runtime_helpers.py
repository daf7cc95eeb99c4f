"""Small policies and motions for runtime tests (no files needed)."""

from __future__ import annotations

import numpy as np

from gmt_play import quat
from gmt_play.motion import Motion
from gmt_play.policy.base import PolicyOutput
from gmt_play.robot import get_preset


class FnPolicy:
    """A policy from a function of (obs, step)."""

    def __init__(self, fn, input_size: int, path: str = "<test policy>"):
        self.fn, self.input_size, self.path, self.metadata = fn, input_size, path, {}

    def __call__(self, obs, time_step=None):
        return PolicyOutput(actions=np.asarray(self.fn(obs, time_step), dtype=np.float32))


def walking_motion(seconds: float = 4.0, speed: float = 0.6, fps: float = 30.0) -> Motion:
    """The default pose gliding forward with a gentle turn and arm swing: a moving reference."""
    t = np.arange(int(seconds * fps) + 1) / fps
    default = get_preset("gmt").array("default_pos")
    joints = np.tile(default, (t.size, 1))
    joints[:, 15] += 0.3 * np.sin(2 * np.pi * t)  # left shoulder pitch
    joints[:, 19] -= 0.3 * np.sin(2 * np.pi * t)
    yaw = 0.2 * t
    return Motion(
        fps=fps,
        root_pos=np.stack([speed * t, 0.05 * t, np.full_like(t, 0.79)], axis=1),
        root_quat_wxyz=quat.from_euler_xyz(0.02 * np.sin(t), 0.05 + 0 * t, yaw),
        joint_pos=joints,
        name="glide",
    )
