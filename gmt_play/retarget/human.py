"""Human motion as the retargeter takes it: joint positions (and orientations when the source has
them) in the robot's world convention — metres, z up, x forward, y to the subject's left.

Every reader converts into this frame and names, through `canonical`, which of its joints play the
roles the retargeter maps onto the G1. Canonical roles (`CANONICAL`):
  pelvis, spine (chest), neck, head,
  left_hip, left_knee, left_ankle, left_foot (toe/ball),
  right_hip, right_knee, right_ankle, right_foot,
  left_shoulder (upper-arm root), left_elbow, left_wrist,
  right_shoulder, right_elbow, right_wrist.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

CANONICAL: tuple[str, ...] = (
    "pelvis", "spine", "neck", "head",
    "left_hip", "left_knee", "left_ankle", "left_foot",
    "right_hip", "right_knee", "right_ankle", "right_foot",
    "left_shoulder", "left_elbow", "left_wrist",
    "right_shoulder", "right_elbow", "right_wrist",
)  # fmt: skip


@dataclass
class HumanMotion:
    fps: float
    joint_names: list[str]
    parents: list[int]  # -1 for the root
    positions: np.ndarray  # (T, J, 3) metres, z up, x forward
    canonical: dict[str, int]  # canonical role -> joint index (every role in CANONICAL that the skeleton has)
    orientations: np.ndarray | None = None  # (T, J, 4) global joint frames, w,x,y,z, when the source has them
    name: str = ""
    source: str = ""
    description: str = ""  # e.g. the text prompt of a text-to-motion sample
    meta: dict = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return int(self.positions.shape[0])

    def joint(self, role: str) -> np.ndarray:
        """(T, 3) positions of a canonical role."""
        return self.positions[:, self.canonical[role]]


# y-up (x = subject's left, z = forward) to the robot's z-up, x-forward frame: (x, y, z)_robot = (z, x, y)_human.
Y_UP_TO_Z_UP = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def y_up_to_z_up(points: np.ndarray) -> np.ndarray:
    return points @ Y_UP_TO_Z_UP.T
