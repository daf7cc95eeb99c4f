"""Options of one sim-to-sim run: disturbances, randomisation and the failure rule."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from gmt_play.metrics import FailureRule


@dataclass
class Push:
    time: float  # seconds into the episode
    velocity: tuple[float, float, float]  # m/s added to the pelvis, world frame


@dataclass
class SimOptions:
    duration: float | None = None  # seconds; None: the reference's own length
    action_delay: float = 0.0  # seconds between the policy's output and the actuators seeing it
    friction: float | None = None  # sliding friction of every geom (None: the model's own)
    mass_delta: float = 0.0  # kg added to the pelvis (base mass randomisation)
    motor_strength: float = 1.0  # scale of every PD gain and torque
    pushes: list[Push] = field(default_factory=list)
    random_push: float = 0.0  # m/s: if > 0, a push of this speed in a random horizontal direction...
    random_push_interval: float = 0.0  # ...every this many seconds
    seed: int = 0
    failure: FailureRule = field(default_factory=FailureRule)
    max_qvel: float = 200.0  # rad/s or m/s: beyond this the simulation has diverged
    adjust_height: bool = True  # lift the start pose so that no collision geom is below the floor
    check_tracking: bool = True  # end the episode when key-body error exceeds the failure rule

    def to_dict(self) -> dict:
        return asdict(self)
