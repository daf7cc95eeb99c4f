"""Left-right mirroring of G1 motions in the sagittal (x-z) plane, for data augmentation.

The G1 is built mirror-symmetric: each left joint has a right twin whose axis is the reflection of
its own. Reflecting the world across y = 0 maps a rotation about y (pitch, the plane's normal) to
itself and a rotation about x or z (roll, yaw) to its inverse. So the mirrored clip takes each
joint's value from its twin, negated for roll and yaw joints; the root's y is negated and its
quaternion (w, x, y, z) becomes (w, −x, y, −z).
"""

from __future__ import annotations

import numpy as np

from gmt_play.motion.motion import JOINT_SETS, Motion


def _twin(name: str) -> str:
    if name.startswith("left_"):
        return "right_" + name[len("left_") :]
    if name.startswith("right_"):
        return "left_" + name[len("right_") :]
    return name


def _sign(name: str) -> float:
    return -1.0 if ("_roll" in name or "_yaw" in name) else 1.0


def joint_map(joint_set: str) -> tuple[np.ndarray, np.ndarray]:
    """(index, sign): mirrored[:, j] = sign[j] * original[:, index[j]]."""
    names = JOINT_SETS[joint_set]
    index = np.array([names.index(_twin(n)) for n in names])
    sign = np.array([_sign(n) for n in names])
    return index, sign


def mirror_body_names(names: tuple[str, ...]) -> np.ndarray:
    """For body arrays: mirrored[:, b] = reflect(original[:, index[b]])."""
    return np.array([names.index(_twin(n)) if _twin(n) in names else i for i, n in enumerate(names)])


MIRROR_SUFFIX = "~mirror"


def mirror(motion: Motion) -> Motion:
    """The clip reflected across the sagittal plane (y = 0). Applying it twice gives the clip back."""
    index, sign = joint_map(motion.joint_set)
    root = motion.root_pos.copy()
    root[:, 1] *= -1.0
    q = motion.root_quat_wxyz.copy()
    q[:, 1] *= -1.0
    q[:, 3] *= -1.0
    body = None
    if motion.body_pos is not None:
        names = motion.body_names or ()
        body = motion.body_pos[:, mirror_body_names(tuple(names))] if names else motion.body_pos.copy()
        body[..., 1] *= -1.0
    name = motion.name[: -len(MIRROR_SUFFIX)] if motion.name.endswith(MIRROR_SUFFIX) else motion.name + MIRROR_SUFFIX
    return motion.copy(root_pos=root, root_quat_wxyz=q, joint_pos=motion.joint_pos[:, index] * sign, body_pos=body,
                       name=name, meta={**motion.meta, "mirrored": not motion.meta.get("mirrored", False)})  # fmt: skip
