"""What every human-motion reader shares: the robot frame, the start normalisation, units, checks.

Every reader (`mdm`, `humanml3d`, `bvh`, `joint_array`) returns a `HumanMotion` in the robot
frame (metres, z up, x forward, y to the subject's left) through `finish_human`, which applies
the same start normalisation, so that a clip means the same thing whatever file it came from:
  - the subject faces +x at frame 0. Facing is the horizontal direction `left x up`, where `left`
    is the hips' axis right_hip -> left_hip (the shoulders' when the hips give none);
  - the pelvis starts at x = y = 0. Height is left alone: putting the feet on the floor needs
    ground contact, which is the retargeter's job.
The yaw (radians, about +z) and the xy shift that were applied are in `meta["facing_yaw_applied"]`
and `meta["xy_shift_applied"]`. See docs/human_formats.md.

Safety: MDM's results.npy is a pickle. It is never given to `np.load(allow_pickle=True)`: the
.npy header is parsed as a literal (not code; format 1.0, 2.0 or 3.0), and the payload is
unpickled by `gmt_play.motion.formats.safe_pickle`, which admits dicts, lists, numbers, strings
and numpy arrays, refuses any other global before it is called, and bounds what it builds. Every
other array is loaded with `allow_pickle=False`, after its header's shape has been checked against
`Limits` (frames, array bytes, and that the file holds exactly what the header declares); .npz
members go through `safe_npz.SafeNpz`; BVH and CSV rows are counted before they are parsed.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from gmt_play import quat
from gmt_play.motion.errors import MotionFormatError
from gmt_play.motion.formats.safe_npz import check_npy_header, read_npy_header
from gmt_play.motion.validate import DEFAULT_LIMITS, Limits, check_file_size, check_frames
from gmt_play.retarget.human import CANONICAL, HumanMotion

# Metres per file unit. "cmu": the CMU ASF files' `length 0.45` (1/0.45 inch per unit).
UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu": 0.0254 / 0.45}
MDM_FPS = 20.0  # MDM and HumanML3D resample everything to 20 fps
# Roles the start normalisation needs (facing from the hips, shift from the pelvis).
REQUIRED_ROLES: tuple[str, ...] = ("pelvis", "left_hip", "right_hip")
ZIP_MAGIC = b"PK\x03\x04"


# --- the shared start normalisation -------------------------------------------------------------


def _facing_axis(positions: np.ndarray, canonical: dict[str, int]) -> tuple[np.ndarray | None, str]:
    """Horizontal right -> left axis at frame 0, and which joints gave it."""
    for left, right, label in (("left_hip", "right_hip", "hips"), ("left_shoulder", "right_shoulder", "shoulders")):
        if left in canonical and right in canonical:
            axis = positions[0, canonical[left]] - positions[0, canonical[right]]
            axis[2] = 0.0
            if np.linalg.norm(axis) > 1e-6:  # a lying subject can have its hips one above the other
                return axis, label
    return None, "none"


def normalise_start(
    positions: np.ndarray, orientations: np.ndarray | None, canonical: dict[str, int]
) -> tuple[np.ndarray, np.ndarray | None, dict[str, Any]]:
    """Rotate about z so the subject faces +x at frame 0 and shift so the pelvis starts at x=y=0."""
    axis, source = _facing_axis(positions, canonical)
    # facing = left x up = (left_y, -left_x, 0); the yaw that takes it to +x is minus its heading.
    yaw = -float(np.arctan2(-axis[0], axis[1])) if axis is not None else 0.0
    c, s = np.cos(yaw), np.sin(yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out = positions @ rz.T
    shift = out[0, canonical["pelvis"], :2].copy()
    out[..., :2] -= shift
    if orientations is not None:
        q_yaw = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
        orientations = quat.mul(q_yaw, orientations)
    meta = {"facing_yaw_applied": yaw, "facing_from": source, "xy_shift_applied": shift.tolist()}
    return out, orientations, meta


def finish_human(
    path: str | Path,
    positions: np.ndarray,
    joint_names: list[str],
    parents: list[int],
    canonical: dict[str, int],
    fps: float,
    meta: dict[str, Any],
    orientations: np.ndarray | None = None,
    name: str | None = None,
    description: str = "",
    limits: Limits = DEFAULT_LIMITS,
) -> HumanMotion:
    """Checks every reader shares, then the start normalisation. `positions` are z-up metres."""
    check_frames(path, "positions", len(positions), limits)
    bad = ~np.isfinite(positions)
    if bad.any():
        frame = int(np.nonzero(bad.reshape(len(positions), -1).any(axis=1))[0][0])
        raise MotionFormatError(path, "positions", f"expected finite numbers, found nan/inf at frame {frame}")
    if not (np.isfinite(fps) and 0 < fps <= DEFAULT_LIMITS.max_fps):
        raise MotionFormatError(path, "fps", f"expected a frame rate in (0, {DEFAULT_LIMITS.max_fps}], got {fps}")
    missing = [r for r in REQUIRED_ROLES if r not in canonical]
    if missing:
        raise MotionFormatError(path, "canonical", f"roles {missing} are needed (to find facing and the start)")
    positions, orientations, norm = normalise_start(positions, orientations, canonical)
    return HumanMotion(
        fps=float(fps),
        joint_names=list(joint_names),
        parents=[int(p) for p in parents],
        positions=positions,
        canonical=dict(canonical),
        orientations=orientations,
        name=name if name is not None else Path(path).stem,
        source=str(path),
        description=description,
        meta={**meta, **norm},
    )


# --- checked numeric arrays --------------------------------------------------------------------


def load_numeric_npy(path: str | Path, field: str, limits: Limits) -> np.ndarray:
    """A numeric .npy whose header (shape: frames first) is checked against `limits` before loading."""
    size = check_file_size(path, limits)
    header = read_npy_header(path)
    if header.dtype.hasobject:
        raise MotionFormatError(
            path, field, "object array (a pickle); expected plain numbers (MDM's results.npy is read by read_mdm)"
        )
    check_npy_header(path, field, header, limits, time_axis=True, stored_bytes=size)
    try:
        return np.load(path, allow_pickle=False)
    except Exception as err:  # noqa: BLE001 - truncated / corrupt data
        raise MotionFormatError(path, field, f"unreadable array ({type(err).__name__}: {err})") from None


def float_array(path: str | Path, field: str, value: Any, shape: str) -> np.ndarray:
    if not isinstance(value, np.ndarray) or value.dtype.kind not in "iuf":
        kind = value.dtype if isinstance(value, np.ndarray) else type(value).__name__
        raise MotionFormatError(path, field, f"expected a numeric array {shape}, got {kind}")
    return value.astype(np.float64)


# --- units and roles ---------------------------------------------------------------------------


def unit_value(where: str | Path, field: str, unit: float | str) -> float:
    """Metres per file unit from a name in `UNITS` or a positive number."""
    if isinstance(unit, str):
        if unit.lower() not in UNITS:
            raise MotionFormatError(
                where, field, f"unknown unit '{unit}' (expected one of {list(UNITS)} or metres per unit)"
            )
        return UNITS[unit.lower()]
    value = float(unit)
    if not (np.isfinite(value) and value > 0):
        raise MotionFormatError(where, field, f"expected metres per file unit > 0, got {unit}")
    return value


def roles_to_indices(where: str | Path, field: str, roles: Any, names: list[str] | tuple[str, ...]) -> dict[str, int]:
    """{role: joint name} (a mapping file's, or given to a reader) as {role: joint index}, checked."""
    if not isinstance(roles, Mapping):
        raise MotionFormatError(where, field, f"expected a table {{role: joint name}}, got {type(roles).__name__}")
    index = {n: i for i, n in enumerate(names)}
    out: dict[str, int] = {}
    for role, joint in roles.items():
        if role not in CANONICAL:
            raise MotionFormatError(where, f"{field}.{role}", f"unknown role (expected one of {list(CANONICAL)})")
        if joint not in index:
            raise MotionFormatError(where, f"{field}.{role}", f"joint {joint!r} is not in joint_names")
        out[role] = index[joint]
    missing = [r for r in REQUIRED_ROLES if r not in out]
    if missing:
        raise MotionFormatError(where, field, f"missing roles {missing} (needed to find facing and the start)")
    return out
