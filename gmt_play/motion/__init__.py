"""Motions: the `Motion` type, file formats, the batched `MotionLib`, datasets."""

from gmt_play.motion.errors import MotionFormatError
from gmt_play.motion.io import detect_format, load_motion, save_motion
from gmt_play.motion.motion import JOINT_SETS, Motion, concatenate, cut, resample, sample, to_dof

__all__ = [
    "MotionFormatError", "JOINT_SETS", "Motion", "concatenate", "cut", "resample", "sample", "to_dof",
    "detect_format", "load_motion", "save_motion",
]  # fmt: skip
