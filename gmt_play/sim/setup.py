"""Put a run together from files: policy (+config, spec), robot, reference motion."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, cast

from gmt_play.obs.context import Reference
from gmt_play.policy.load import LoadedPolicy, load_policy
from gmt_play.robot.robot import Robot
from gmt_play.sim.loop import Simulator, build_robot
from gmt_play.sim.options import SimOptions
from gmt_play.sim.reference import LibReference, bake_reference

if TYPE_CHECKING:
    from gmt_play.policy.onnx_policy import OnnxPolicy


@dataclass
class RunSetup:
    loaded: LoadedPolicy
    robot: Robot
    reference: Reference
    motion_name: str


def reference_for(loaded: LoadedPolicy, robot: Robot, motion_path: str | None, fps: float | None = None, motion=None):
    """The motion to track: a file (or Motion), or the one baked into an mjlab policy."""
    if loaded.kind == "mjlab":
        if motion_path is not None or motion is not None:
            raise ValueError(
                f"{loaded.policy.path}: mjlab tracking policies carry their own motion and track only it; drop --motion"
            )
        # an mjlab policy is an ONNX one
        ref = bake_reference(
            cast("OnnxPolicy", loaded.policy), robot, loaded.config.control_dt, loaded.config.extra["body_names"]
        )
        return ref, "baked motion"
    if motion is None:
        if motion_path is None:
            raise ValueError("this policy needs a reference motion: give --motion FILE")
        from gmt_play.motion.io import load_motion

        motion = load_motion(motion_path, fps=fps)
    from gmt_play.motion.library import MotionLib

    return LibReference(MotionLib([motion], robot)), motion.name


def prepare(
    policy: str, motion: str | None = None, config: str | None = None, spec: str | None = None,
    robot_xml: str | None = None, fps: float | None = None,
) -> RunSetup:  # fmt: skip
    loaded = load_policy(policy, config=config, spec=spec)
    robot = build_robot(loaded, robot_xml)
    reference, name = reference_for(loaded, robot, motion, fps)
    return RunSetup(loaded, robot, reference, name)


def make_simulator(setup: RunSetup, options: SimOptions | None = None) -> Simulator:
    return Simulator(setup.loaded, setup.reference, setup.robot, options)
