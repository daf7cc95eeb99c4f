"""HumanML3D `new_joints/*.npy`: SMPL joint positions, metres, y up, 20 fps."""

from __future__ import annotations

from pathlib import Path

from gmt_play.motion.errors import MotionFormatError
from gmt_play.motion.validate import DEFAULT_LIMITS, Limits
from gmt_play.retarget.formats.common import MDM_FPS, finish_human, float_array, load_numeric_npy
from gmt_play.retarget.human import HumanMotion, y_up_to_z_up
from gmt_play.retarget.skeletons import SMPL22


def read_humanml3d(path: str | Path, fps: float = MDM_FPS, limits: Limits = DEFAULT_LIMITS) -> HumanMotion:
    """HumanML3D `new_joints/*.npy`: (T, 22, 3) SMPL joint positions, metres, y up, 20 fps."""
    arr = float_array(path, "array", load_numeric_npy(path, "array", limits), "(T, 22, 3)")
    if arr.ndim != 3 or arr.shape[1:] != (22, 3) or arr.shape[0] < 1:
        hint = (
            " (that is new_joint_vecs features; use the new_joints file)"
            if arr.ndim == 2 and arr.shape[1] == 263
            else ""
        )
        raise MotionFormatError(path, "array", f"expected shape (T, 22, 3) SMPL joint positions, got {arr.shape}{hint}")
    meta = {"format": "humanml3d", "up": "y", "unit_m": 1.0, "unit_source": "format (metres)", "skeleton": SMPL22.name}
    return finish_human(
        path, y_up_to_z_up(arr), list(SMPL22.joint_names), list(SMPL22.parents), SMPL22.canonical_indices(),
        float(fps), meta, limits=limits,
    )  # fmt: skip
