"""The Unitree G1: built-in MJCF (23- and 29-DoF), control presets, loaded-model helpers."""

from gmt_play.robot.g1_data import JOINTS_23, JOINTS_29, KEY_BODY_NAMES
from gmt_play.robot.mjcf import VARIANTS, ModelOptions, build_mjcf
from gmt_play.robot.presets import PRESETS, ControlPreset, get_preset
from gmt_play.robot.robot import Robot, RobotModelError, load_robot, robot_info, wrap_model

__all__ = [
    "JOINTS_23", "JOINTS_29", "KEY_BODY_NAMES", "VARIANTS", "ModelOptions", "build_mjcf", "PRESETS",
    "ControlPreset", "get_preset", "Robot", "RobotModelError", "load_robot", "robot_info", "wrap_model",
]  # fmt: skip
