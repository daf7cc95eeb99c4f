"""Human motion files made from a G1 clip: the robot's own body points laid out as SMPL's 22 joints.

For tests, benchmarks and demos of the human-motion path (HumanML3D joints, MDM results.npy) when
no human data is at hand; retargeting such a file should give back (nearly) the clip it came from.
"""

from __future__ import annotations

import io

import numpy as np

from gmt_play.motion.motion import Motion
from gmt_play.retarget.human import Y_UP_TO_Z_UP
from gmt_play.retarget.ik import fk_points
from gmt_play.retarget.quality import motion_qpos
from gmt_play.retarget.skeletons import SMPL22

_ROLES = ["pelvis", "spine", "neck", "head"] + [
    f"{s}_{j}" for s in ("left", "right") for j in ("hip", "knee", "ankle", "foot", "shoulder", "elbow", "wrist")
]
# SMPL joints the robot has no point for: (a, b, w) = (1 - w)·a + w·b of points it has.
_BETWEEN = {
    "spine1": ("pelvis", "spine", 1 / 3),
    "spine2": ("pelvis", "spine", 2 / 3),
    "spine3": ("spine", "spine", 0.0),
    "left_collar": ("neck", "left_shoulder", 0.5),
    "right_collar": ("neck", "right_shoulder", 0.5),
}


def resample(motion: Motion, fps: float) -> Motion:
    """Nearest-frame resampling (enough for test data; the retargeter interpolates properly)."""
    n = max(int(round(motion.duration * fps)) + 1, 1)
    idx = np.minimum(np.round(np.arange(n) * motion.fps / fps).astype(int), motion.num_frames - 1)
    return motion.copy(fps=float(fps), root_pos=motion.root_pos[idx], root_quat_wxyz=motion.root_quat_wxyz[idx],
                       joint_pos=motion.joint_pos[idx], body_pos=None, body_names=None)  # fmt: skip


def smpl22_joints(motion: Motion) -> np.ndarray:
    """(T, 22, 3) z-up joint positions in SMPL22 order from the robot's forward kinematics."""
    from gmt_play.retarget.retarget import retarget_robot

    robot = retarget_robot(motion.joint_set)
    pts = fk_points(robot, motion_qpos(robot, motion), _ROLES)
    by_role = {r: pts[:, k] for k, r in enumerate(_ROLES)}
    joints = []
    for name in SMPL22.joint_names:
        if name in _BETWEEN:
            a, b, w = _BETWEEN[name]
            joints.append((1 - w) * by_role[a] + w * by_role[b])
        else:
            joints.append(by_role[name])
    return np.stack(joints, axis=1)


def humanml3d_bytes(motion: Motion) -> bytes:
    """A HumanML3D `new_joints` file (.npy, (T, 22, 3), y up) at the clip's own frame rate."""
    buf = io.BytesIO()
    np.save(buf, (smpl22_joints(motion) @ Y_UP_TO_Z_UP).astype(np.float32))  # z up -> y up
    return buf.getvalue()


def mdm_results_bytes(motion: Motion, text: str = "a person moves") -> bytes:
    """An MDM results.npy (one sample, one repetition; 20 fps, y up) as MDM's sampler writes it."""
    clip = resample(motion, 20.0)
    joints = (smpl22_joints(clip) @ Y_UP_TO_Z_UP).astype(np.float32)  # (T, 22, 3)
    results = {
        "motion": joints.transpose(1, 2, 0)[None],  # (1, 22, 3, T)
        "text": [text],
        "lengths": np.array([clip.num_frames]),
        "num_samples": 1,
        "num_repetitions": 1,
    }
    buf = io.BytesIO()
    np.save(buf, np.array(results, dtype=object), allow_pickle=True)
    return buf.getvalue()
