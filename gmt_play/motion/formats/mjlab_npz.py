"""mjlab / BeyondMimic motion `.npz` (read only).

Arrays:
  fps             (1,)      frames per second (an array of one)
  joint_pos       (T,29)    radians, Unitree 29-DoF order (23 also accepted)
  joint_vel       (T,29)    rad/s            (not kept: gmt-play derives velocities itself)
  body_pos_w      (T,B,3)   world positions
  body_quat_w     (T,B,4)   world orientations, **w, x, y, z**
  body_lin_vel_w, body_ang_vel_w (T,B,3)     (not kept)
  body_names      (B,)      optional; real mjlab files do not store it

Body 0 is the pelvis, so it gives the root pose. Body order is the simulator's: for mjlab's G1
(B = 30) it is MuJoCo's depth-first order, which is exactly `gmt_play.robot.g1_data.LINKS`; those
names are used and `meta["body_names_source"]` says they were inferred. For any other B without
`body_names` the bodies are named `body_0`, `body_1`, ... and the meta says so.

No writer: an mjlab file needs every body's pose and velocity from forward kinematics, which is
the training pipeline's job; save as the native `.npz` instead.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gmt_play.motion.errors import MotionFormatError
from gmt_play.motion.motion import JOINT_SETS, Motion
from gmt_play.motion.validate import DEFAULT_LIMITS, Limits, to_float_array, to_fps, validate_motion
from gmt_play.robot.g1_data import LINKS

REQUIRED = ("joint_pos", "body_pos_w", "body_quat_w")
MJLAB_G1_BODIES: tuple[str, ...] = tuple(link.name for link in LINKS)


def is_mjlab(keys) -> bool:
    return all(k in keys for k in REQUIRED)


def read_mjlab_npz(
    path: str | Path,
    npz,
    fps: float | None = None,
    name: str | None = None,
    validate: bool = True,
    limits: Limits = DEFAULT_LIMITS,
) -> Motion:
    """Parse an already-opened npz (`safe_npz.SafeNpz`, or numpy's NpzFile) in mjlab's layout.

    `fps` is used only when the file has no `fps` array.
    """
    keys = set(npz.files)
    for key in REQUIRED:
        if key not in keys:
            raise MotionFormatError(path, key, f"missing (an mjlab npz needs {list(REQUIRED)}; found {sorted(keys)})")
    if "fps" in keys:
        fps_value, fps_source = to_fps(path, "fps", npz["fps"]), "file"
    elif fps is not None:
        fps_value, fps_source = float(fps), "argument"
    else:
        raise MotionFormatError(path, "fps", "missing from the file; give it with --fps N (fps=N in Python)")

    joints = to_float_array(path, "joint_pos", npz["joint_pos"], 2, "(T, 29)")
    body_pos = to_float_array(path, "body_pos_w", npz["body_pos_w"], 3, "(T, B, 3)")
    body_quat = to_float_array(path, "body_quat_w", npz["body_quat_w"], 3, "(T, B, 4) w,x,y,z")
    if body_pos.shape[1] < 1 or body_pos.shape[2] != 3:
        raise MotionFormatError(
            path, "body_pos_w", f"expected shape (T, B, 3) with B >= 1 (body 0 = pelvis), got {body_pos.shape}"
        )
    if body_quat.shape[1] < 1 or body_quat.shape[2] != 4:
        raise MotionFormatError(
            path, "body_quat_w", f"expected shape (T, B, 4) w,x,y,z with B >= 1, got {body_quat.shape}"
        )
    nb = body_pos.shape[1]
    if "body_names" in keys:
        raw_names = np.asarray(npz["body_names"]).reshape(-1)
        if raw_names.size != nb:  # checked before turning each into a string: the array may be huge
            raise MotionFormatError(
                path, "body_names", f"expected {nb} names (one per body_pos_w body), got {raw_names.size}"
            )
        names = tuple(str(n) for n in raw_names)
        names_source = "file"
    elif nb == len(MJLAB_G1_BODIES):
        names, names_source = MJLAB_G1_BODIES, "inferred: mjlab G1 depth-first body order"
    else:
        names, names_source = tuple(f"body_{i}" for i in range(nb)), f"unknown: {nb} bodies, not mjlab's G1 (30)"
    joint_set = next((n for n, j in JOINT_SETS.items() if len(j) == joints.shape[1]), "")
    motion = Motion(
        fps=fps_value,
        root_pos=body_pos[:, 0],
        root_quat_wxyz=body_quat[:, 0],
        joint_pos=joints,
        joint_set=joint_set,
        body_pos=body_pos,
        body_names=names,
        name=name if name is not None else Path(path).stem,
        source=str(path),
        meta={
            "format": "mjlab-npz",
            "file_quat_order": "wxyz",
            "fps_source": fps_source,
            "body_names_source": names_source,
            "dropped_keys": sorted(keys - set(REQUIRED) - {"fps", "body_names"}),
        },
    )
    return validate_motion(motion, path, limits) if validate else motion
