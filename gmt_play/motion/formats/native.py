"""gmt-play's own motion file: an uncompressed-pickle-free `.npz` (loaded with allow_pickle=False).

Arrays:
  format          str   "gmt-play-motion"
  version         int   1
  fps             float frames per second
  root_pos        (T,3) float metres, z up
  root_quat_wxyz  (T,4) float w,x,y,z
  joint_pos       (T,J) float radians, J = 23 (g1_23dof) or 29 (g1_29dof)
  joint_names     (J,)  str   must equal the joint set's names, in order
  optional: body_pos (T,B,3), body_names (B,), name, source, description (str), meta_json (str)
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gmt_play.motion.errors import MotionFormatError
from gmt_play.motion.motion import JOINT_SETS, Motion, joint_set_for

FORMAT_TAG = "gmt-play-motion"
VERSION = 1
# Names are turned into Python strings one by one: bound the count first (real files: 23-38).
MAX_NAMES = 10_000


def write_native(motion: Motion, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {
        "format": np.array(FORMAT_TAG),
        "version": np.array(VERSION),
        "fps": np.array(float(motion.fps)),
        "root_pos": np.asarray(motion.root_pos, dtype=np.float64),
        "root_quat_wxyz": np.asarray(motion.root_quat_wxyz, dtype=np.float64),
        "joint_pos": np.asarray(motion.joint_pos, dtype=np.float64),
        "joint_names": np.array(motion.joint_names),
        "name": np.array(motion.name),
        "source": np.array(motion.source),
        "description": np.array(motion.description),
        "meta_json": np.array(json.dumps(motion.meta, default=str)),
    }
    if motion.body_pos is not None:
        arrays["body_pos"] = np.asarray(motion.body_pos, dtype=np.float64)
        arrays["body_names"] = np.array(motion.body_names)
    with open(path, "wb") as f:  # np.savez on a handle keeps the exact file name (no .npz appended)
        np.savez(f, **arrays)
    return path


def is_native(keys) -> bool:
    return "format" in keys and "root_quat_wxyz" in keys


def _names(path: str | Path, field: str, arr: np.ndarray) -> tuple[str, ...]:
    if arr.ndim != 1 or arr.size > MAX_NAMES:
        raise MotionFormatError(path, field, f"expected a list of at most {MAX_NAMES} names, got shape {arr.shape}")
    return tuple(str(n) for n in arr)


def read_native(path: str | Path, npz) -> Motion:
    """Parse an already-opened npz (`safe_npz.SafeNpz`, or numpy's NpzFile) in the native layout."""
    tag = str(npz["format"])
    if tag != FORMAT_TAG:
        raise MotionFormatError(path, "format", f"expected {FORMAT_TAG!r}, got {tag!r}")
    version = int(npz["version"]) if "version" in npz else 0
    if version > VERSION:
        raise MotionFormatError(path, "version", f"expected <= {VERSION}, got {version} (newer gmt-play?)")
    for key in ("fps", "root_pos", "root_quat_wxyz", "joint_pos"):
        if key not in npz:
            raise MotionFormatError(path, key, "missing")
    joint_pos = np.asarray(npz["joint_pos"], dtype=np.float64)
    if joint_pos.ndim != 2:
        raise MotionFormatError(path, "joint_pos", f"expected shape (T, 23|29), got {joint_pos.shape}")
    try:
        joint_set = joint_set_for(joint_pos.shape[1])
    except ValueError as err:
        raise MotionFormatError(path, "joint_pos", str(err)) from None
    if "joint_names" in npz:
        names = _names(path, "joint_names", npz["joint_names"])
        if names != JOINT_SETS[joint_set]:
            raise MotionFormatError(
                path, "joint_names", f"expected the {joint_set} order {list(JOINT_SETS[joint_set])}"
            )
    body_pos = np.asarray(npz["body_pos"], dtype=np.float64) if "body_pos" in npz else None
    body_names = _names(path, "body_names", npz["body_names"]) if "body_names" in npz else None
    meta = json.loads(str(npz["meta_json"])) if "meta_json" in npz else {}
    return Motion(
        fps=float(npz["fps"]),
        root_pos=np.asarray(npz["root_pos"], dtype=np.float64),
        root_quat_wxyz=np.asarray(npz["root_quat_wxyz"], dtype=np.float64),
        joint_pos=joint_pos,
        joint_set=joint_set,
        body_pos=body_pos,
        body_names=body_names,
        name=str(npz["name"]) if "name" in npz else Path(path).stem,
        source=str(npz["source"]) if "source" in npz else str(path),
        description=str(npz["description"]) if "description" in npz else "",
        meta={**meta, "format": "gmt-play-npz"},
    )
