"""mjlab / BeyondMimic tracking policies carry their motion: read it out of the file, frame by frame."""

from __future__ import annotations

import numpy as np

from gmt_play.policy.onnx_policy import OnnxPolicy
from gmt_play.robot.robot import Robot
from gmt_play.sim.reference import BakedReference

REFERENCE_OUTPUTS = ("joint_pos", "joint_vel", "body_pos_w", "body_quat_w", "body_lin_vel_w", "body_ang_vel_w")


def _frame(policy: OnnxPolicy, step: int) -> list[np.ndarray]:
    zeros = np.zeros(policy.input_size, dtype=np.float32)
    return [o[0] for o in policy.run_outputs(list(REFERENCE_OUTPUTS), zeros, step)]


def baked_length(policy: OnnxPolicy, limit: int = 1 << 22) -> int:
    """Number of motion frames: the file clamps time_step to its last frame, so find where it stops changing."""
    last = _frame(policy, limit)

    def clamped(step: int) -> bool:
        return all(np.array_equal(a, b) for a, b in zip(_frame(policy, step), last))

    lo, hi = 0, limit  # invariant: frame `hi` is the clamped last one
    while lo < hi:
        mid = (lo + hi) // 2
        if clamped(mid):
            hi = mid
        else:
            lo = mid + 1
    return lo + 1


def bake_reference(policy: OnnxPolicy, robot: Robot, control_dt: float, body_names: list[str]) -> BakedReference:
    missing = [o for o in REFERENCE_OUTPUTS if o not in policy.output_names]
    if missing:
        raise ValueError(f"{policy.path}: not an mjlab tracking policy with a baked motion (no outputs {missing})")
    n = baked_length(policy)
    frames = [_frame(policy, k) for k in range(n)]
    stacked = {name: np.stack([f[i] for f in frames]) for i, name in enumerate(REFERENCE_OUTPUTS)}
    return BakedReference(stacked, body_names, control_dt, robot)
