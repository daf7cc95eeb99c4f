"""GMT / GMR motion pickle (`.pkl`): a dict of numpy arrays.

Keys:
  fps             float or int (GMT: ~30, one clip at 60; GMR: 30 or more)
  root_pos        (T,3)  metres, z up
  root_rot        (T,4)  quaternion **x, y, z, w** (converted to w,x,y,z on read); not always unit
                         length in real files, normalised by `validate_motion`
  dof_pos         (T,23) GMT's 23-DoF order, or (T,29) GMR's 29-DoF order
  local_body_pos  (T,B,3) optional: body positions relative to the root position and rotated into
                         the root frame (full root rotation); GMT stores B = 38
  link_body_list  list of B body names, optional (required with local_body_pos)

On read, `local_body_pos` becomes world-frame `Motion.body_pos = root_pos + R(root) · local` with
`body_names = link_body_list`; the writer does the inverse. Files are always read with the
restricted unpickler (`safe_pickle`), never with `pickle.load`.
"""

from __future__ import annotations

import pickle
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from gmt_play import quat
from gmt_play.motion.errors import MotionFormatError
from gmt_play.motion.formats.safe_pickle import safe_load
from gmt_play.motion.motion import JOINT_SETS, Motion
from gmt_play.motion.validate import DEFAULT_LIMITS, Limits, to_float_array, to_fps, validate_motion

REQUIRED = ("fps", "root_pos", "root_rot", "dof_pos")
OPTIONAL = ("local_body_pos", "link_body_list")
PROTOCOL = 4  # what GMT's own files use; readable by every Python 3 that numpy 2 supports


def _joint_set(n: int) -> str:
    # Unknown counts become "" here and are reported (with every other problem) by the validator.
    return next((name for name, j in JOINT_SETS.items() if len(j) == n), "")


def _unit(q: np.ndarray) -> np.ndarray:
    """Normalise for the body-frame conversion only; zero/NaN rows are left for the validator."""
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(norm > 1e-9, q / np.where(norm > 1e-9, norm, 1.0), q)


def motion_from_dict(
    d, path: str | Path, name: str | None = None, validate: bool = True, limits: Limits = DEFAULT_LIMITS
) -> Motion:
    """Build a Motion from an already-unpickled GMT/GMR dict."""
    if not isinstance(d, Mapping):
        raise MotionFormatError(path, None, f"expected a dict with keys {list(REQUIRED)}, got {type(d).__name__}")
    missing = [k for k in REQUIRED if k not in d]
    if missing:
        raise MotionFormatError(
            path, missing[0], f"missing (a GMT/GMR pickle needs {list(REQUIRED)}; found {sorted(map(str, d))})"
        )
    fps = to_fps(path, "fps", d["fps"])
    root_pos = to_float_array(path, "root_pos", d["root_pos"], 2, "(T, 3)")
    root_rot = to_float_array(path, "root_rot", d["root_rot"], 2, "(T, 4) x,y,z,w")
    if root_rot.shape[1] != 4:
        raise MotionFormatError(path, "root_rot", f"expected shape (T, 4) x,y,z,w, got {root_rot.shape}")
    dof = to_float_array(path, "dof_pos", d["dof_pos"], 2, "(T, 23|29)")
    q_wxyz = quat.xyzw_to_wxyz(root_rot)

    body_pos = body_names = None
    if "local_body_pos" in d:
        local = to_float_array(path, "local_body_pos", d["local_body_pos"], 3, "(T, B, 3)")
        # The world-frame conversion needs consistent shapes now, before the validator runs.
        if root_pos.shape[1] != 3:
            raise MotionFormatError(path, "root_pos", f"expected shape (T, 3), got {root_pos.shape}")
        if root_rot.shape[0] != root_pos.shape[0]:
            raise MotionFormatError(
                path, "root_rot", f"has {root_rot.shape[0]} frames but root_pos has {root_pos.shape[0]}"
            )
        if local.shape[2] != 3 or local.shape[0] != root_pos.shape[0]:
            raise MotionFormatError(
                path,
                "local_body_pos",
                f"expected shape (T, B, 3) with T = {root_pos.shape[0]} (root_pos frames), got {local.shape}",
            )
        names = d.get("link_body_list")
        if names is None or isinstance(names, (str, bytes)) or len(names) != local.shape[1]:
            got = None if names is None else (len(names) if not isinstance(names, (str, bytes)) else "a string")
            raise MotionFormatError(
                path, "link_body_list", f"expected {local.shape[1]} body names (one per local_body_pos body), got {got}"
            )
        body_names = tuple(str(n) for n in names)
        # local is in the root frame (full rotation), relative to the root position.
        body_pos = root_pos[:, None, :] + quat.rotate(_unit(q_wxyz)[:, None, :], local)

    extra = sorted(str(k) for k in d if k not in REQUIRED + OPTIONAL)
    motion = Motion(
        fps=fps,
        root_pos=root_pos,
        root_quat_wxyz=q_wxyz,
        joint_pos=dof,
        joint_set=_joint_set(dof.shape[1]),
        body_pos=body_pos,
        body_names=body_names,
        name=name if name is not None else Path(path).stem,
        source=str(path),
        meta={
            "format": "gmt-pickle",
            "file_quat_order": "xyzw",
            "fps_source": "file",
            **({"extra_keys": extra} if extra else {}),
        },
    )
    return validate_motion(motion, path, limits) if validate else motion


def read_gmt_pickle(
    path: str | Path, name: str | None = None, validate: bool = True, limits: Limits = DEFAULT_LIMITS
) -> Motion:
    """Read a GMT (23-DoF) or GMR (29-DoF) pickle through the restricted unpickler."""
    return motion_from_dict(safe_load(path, limits), path, name, validate, limits)


def motion_to_dict(motion: Motion) -> dict:
    """The GMT/GMR dict for `motion` (float64 arrays, root_rot x,y,z,w)."""
    d = {
        "fps": float(motion.fps),
        "root_pos": np.asarray(motion.root_pos, dtype=np.float64),
        "root_rot": quat.wxyz_to_xyzw(np.asarray(motion.root_quat_wxyz, dtype=np.float64)),
        "dof_pos": np.asarray(motion.joint_pos, dtype=np.float64),
    }
    if motion.body_pos is not None:
        q = np.asarray(motion.root_quat_wxyz, dtype=np.float64)[:, None, :]
        d["local_body_pos"] = quat.rotate_inv(q, np.asarray(motion.body_pos) - d["root_pos"][:, None, :])
        d["link_body_list"] = list(motion.body_names or (f"body_{i}" for i in range(motion.body_pos.shape[1])))
    return d


def write_gmt_pickle(motion: Motion, path: str | Path) -> Path:
    """Write `motion` as a GMT/GMR pickle (23 or 29 joints, as the motion has them)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        pickle.dump(motion_to_dict(motion), f, protocol=PROTOCOL)
    return path
