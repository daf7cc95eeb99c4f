"""Named control presets: default pose, PD gains, torque limits and armature per joint.

`gmt` reproduces GMT's sim-to-sim constants (23-DoF, 1 kHz physics, PD torques computed every
physics step). `mjlab` reproduces mjlab's G1 tracking setup (29-DoF, 200 Hz, gains derived from
reflected rotor inertia: kp = armature·ω², kd = 2ζ·armature·ω, ω = 2π·10 Hz, ζ = 2).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import TypeVar

import numpy as np

from gmt_play.robot.g1_data import JOINTS_23, JOINTS_29


@dataclass(frozen=True)
class ControlPreset:
    name: str
    variant: str  # the robot variant the preset was defined for
    joint_names: tuple[str, ...]
    default_pos: tuple[float, ...]
    kp: tuple[float, ...]
    kd: tuple[float, ...]
    torque_limit: tuple[float, ...]
    armature: tuple[float, ...]
    action_scale: tuple[float, ...]
    action_clip: float | None
    physics_dt: float
    decimation: int
    actuator: str  # "motor" (PD torques computed by the loop) or "position" (MuJoCo PD actuators)
    passive_damping: float = 0.0
    frictionloss: float = 0.0
    integrator: str = "implicitfast"
    self_collision: bool = False
    foot_friction: float = 1.0
    solver: str = "Newton"
    iterations: int = 10
    ls_iterations: int = 20
    notes: str = field(default="", compare=False)

    @property
    def control_dt(self) -> float:
        return self.physics_dt * self.decimation

    def array(self, key: str, joint_names: tuple[str, ...] | None = None) -> np.ndarray:
        """One per-joint field as an array, optionally re-ordered / sub-selected by joint name."""
        values = dict(zip(self.joint_names, getattr(self, key)))
        names = joint_names or self.joint_names
        missing = [n for n in names if n not in values]
        if missing:
            raise KeyError(f"preset {self.name!r} has no {key} for joints {missing}")
        return np.array([values[n] for n in names], dtype=np.float64)

    def to_dict(self) -> dict:
        return asdict(self)


_T = TypeVar("_T")


def _per_side(
    leg: Sequence[_T], waist: Sequence[_T], arm_l: Sequence[_T], arm_r: Sequence[_T], wrist: Sequence[_T] = ()
) -> tuple[_T, ...]:
    return tuple(leg) + tuple(leg) + tuple(waist) + tuple(arm_l) + tuple(wrist) + tuple(arm_r) + tuple(wrist)


# GMT sim-to-sim constants (23-DoF action order).
GMT = ControlPreset(
    name="gmt",
    variant="g1_23dof",
    joint_names=JOINTS_23,
    default_pos=_per_side([-0.2, 0, 0, 0.4, -0.2, 0], [0, 0, 0], [0, 0.4, 0, 1.2], [0, -0.4, 0, 1.2]),
    kp=_per_side([100, 100, 100, 150, 40, 40], [150, 150, 150], [40] * 4, [40] * 4),
    kd=_per_side([2, 2, 2, 4, 2, 2], [4, 4, 4], [5] * 4, [5] * 4),
    torque_limit=_per_side([88, 139, 88, 139, 50, 50], [88, 50, 50], [25] * 4, [25] * 4),
    armature=_per_side(
        [0.0103, 0.0251, 0.0103, 0.0251, 0.003597, 0.003597],
        [0.0103, 0.0103, 0.0],
        [0.003597] * 4,
        [0.003597] * 4,
    ),
    action_scale=(0.5,) * 23,
    action_clip=10.0,
    physics_dt=0.001,
    decimation=20,
    actuator="motor",
    passive_damping=2.0,
    frictionloss=0.2,
    integrator="Euler",
    solver="PGS",
    iterations=50,
    notes="GMT release sim2sim: torque = kp(target-q) - kd*qdot at 1 kHz, clipped; policy at 50 Hz.",
)


def _planetary(i0: float, i1: float, i2: float, g1: float, g2: float) -> float:
    return i0 * (g1 * g2) ** 2 + i1 * g2**2 + i2


# Reflected rotor inertia of Unitree's actuators (mjlab's two-stage planetary formula).
ARMATURE_5020 = _planetary(0.139e-4, 0.017e-4, 0.169e-4, 1 + 46 / 18, 1 + 56 / 16)
ARMATURE_7520_14 = _planetary(0.489e-4, 0.098e-4, 0.533e-4, 4.5, 1 + 48 / 22)
ARMATURE_7520_22 = _planetary(0.489e-4, 0.109e-4, 0.738e-4, 4.5, 5.0)
# The 4010 wrist motor is a single-stage unit; mjlab uses its measured reflected inertia directly.
ARMATURE_4010 = 0.00425
_OMEGA = 2 * math.pi * 10.0
_ZETA = 2.0


def _motor(kind: str) -> tuple[float, float]:
    """(armature, effort limit) of a motor kind; '2x5020' is the ankle / waist-roll-pitch linkage."""
    return {
        "5020": (ARMATURE_5020, 25.0),
        "7520_14": (ARMATURE_7520_14, 88.0),
        "7520_22": (ARMATURE_7520_22, 139.0),
        "4010": (ARMATURE_4010, 5.0),
        "2x5020": (2 * ARMATURE_5020, 50.0),
    }[kind]


_MJLAB_MOTORS = _per_side(
    ["7520_14", "7520_22", "7520_14", "7520_22", "2x5020", "2x5020"],
    ["7520_14", "2x5020", "2x5020"],
    ["5020"] * 4,
    ["5020"] * 4,
    wrist=["5020", "4010", "4010"],
)
_mjlab_arm = tuple(_motor(m)[0] for m in _MJLAB_MOTORS)
_mjlab_kp = tuple(a * _OMEGA**2 for a in _mjlab_arm)

MJLAB = ControlPreset(
    name="mjlab",
    variant="g1_29dof",
    joint_names=JOINTS_29,
    default_pos=_per_side(
        [-0.312, 0, 0, 0.669, -0.363, 0], [0, 0, 0], [0.2, 0.2, 0, 0.6], [0.2, -0.2, 0, 0.6], wrist=[0, 0, 0]
    ),
    kp=_mjlab_kp,
    kd=tuple(2 * _ZETA * a * _OMEGA for a in _mjlab_arm),
    torque_limit=tuple(_motor(m)[1] for m in _MJLAB_MOTORS),
    armature=_mjlab_arm,
    action_scale=tuple(0.25 * e / k for e, k in zip((_motor(m)[1] for m in _MJLAB_MOTORS), _mjlab_kp)),
    action_clip=None,
    physics_dt=0.005,
    decimation=4,
    actuator="position",
    integrator="implicitfast",
    self_collision=True,
    foot_friction=0.6,
    notes="mjlab G1: position actuators, armature from motor formulas, action scale 0.25*effort/kp.",
)

PRESETS: dict[str, ControlPreset] = {p.name: p for p in (GMT, MJLAB)}


def get_preset(name: str) -> ControlPreset:
    try:
        return PRESETS[name]
    except KeyError:
        raise KeyError(f"unknown control preset {name!r}; known: {sorted(PRESETS)}") from None
