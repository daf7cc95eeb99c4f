"""Readers for human motion, one module per format: MDM results.npy (`mdm`), HumanML3D joints
(`humanml3d`), BVH mocap (`bvh`), generic joint arrays with a mapping file (`joint_array`).

`load_human` finds the format from the file (`detect_human_format`) and calls its reader; every
reader returns a `HumanMotion` in the robot frame with the same start normalisation
(`common.finish_human`). See docs/human_formats.md.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from gmt_play.motion.errors import MotionFormatError
from gmt_play.motion.formats.safe_npz import HEAD_BYTES, NPY_MAGIC, read_npy_header
from gmt_play.retarget.formats.bvh import detect_bvh_unit, detect_bvh_up, read_bvh
from gmt_play.retarget.formats.common import MDM_FPS, REQUIRED_ROLES, UNITS, ZIP_MAGIC, normalise_start
from gmt_play.retarget.formats.humanml3d import read_humanml3d
from gmt_play.retarget.formats.joint_array import JointMapping, load_mapping, read_joint_array
from gmt_play.retarget.formats.mdm import read_mdm
from gmt_play.retarget.human import HumanMotion

# format -> (its reader, the options the reader takes): what `load_human` dispatches on.
READERS: dict[str, tuple[Callable[..., HumanMotion], tuple[str, ...]]] = {
    "mdm": (read_mdm, ("sample", "repetition", "limits")),
    "humanml3d": (read_humanml3d, ("fps", "limits")),
    "bvh": (read_bvh, ("unit", "up", "canonical", "limits")),
    "joint-array": (read_joint_array, ("mapping", "limits")),
}


def detect_human_format(path: str | Path, has_mapping: bool = False) -> str:
    """'mdm', 'humanml3d', 'bvh' or 'joint-array', from the first bytes, then the extension."""
    path = Path(path)
    with open(path, "rb") as fh:
        head = fh.read(HEAD_BYTES)
    if head.startswith(NPY_MAGIC):
        if read_npy_header(path, head).dtype.hasobject:
            return "mdm"
        return "joint-array" if has_mapping else "humanml3d"
    if head.lstrip(b"\xef\xbb\xbf \t\r\n").startswith(b"HIERARCHY") or path.suffix.lower() == ".bvh":
        return "bvh"
    if head.startswith(ZIP_MAGIC) or path.suffix.lower() in (".npz", ".csv"):
        if not has_mapping:
            raise MotionFormatError(path, "mapping", "a .npz / .csv joint array needs a mapping file (mapping=...)")
        return "joint-array"
    raise MotionFormatError(
        path, None, "not a human motion file (expected MDM/HumanML3D .npy, .bvh, or .npz/.csv with a mapping)"
    )


def load_human(path: str | Path, **options: Any) -> HumanMotion:
    """Read any supported human motion file; `options` go to the chosen reader (see `READERS`)."""
    fmt = detect_human_format(path, options.get("mapping") is not None)
    reader, accepted = READERS[fmt]
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        raise TypeError(f"{path}: option(s) {unknown} do not apply to {fmt} files (accepted: {list(accepted)})")
    return reader(path, **options)


__all__ = [
    "UNITS", "MDM_FPS", "READERS", "REQUIRED_ROLES", "JointMapping",
    "detect_bvh_unit", "detect_bvh_up", "detect_human_format", "load_human", "load_mapping", "normalise_start",
    "read_bvh", "read_humanml3d", "read_joint_array", "read_mdm",
]  # fmt: skip
