"""Plain dataclass configs for the training environment: printable, saveable, diffable."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field

from gmt_train.env.adaptive_sampling import SamplingConfig


@dataclass
class ObsConfig:
    """Motion-target input: the next frame g_t and/or a future window (policy steps ahead).

    The paper's ablations are configurations: next frame only (window_steps = 0); 0.5, 1 or 2 s
    windows with the next frame (window_steps = 25, 50, 100); 2 s window without it (next_frame = False)."""

    next_frame: bool = True
    window_steps: int = 100  # 2 s at 50 Hz
    window_stride: int = 5  # every 5th future frame enters the window (20 frames for 2 s)
    history: int = 20  # student proprio history length

    def window_offsets(self) -> list[int]:
        return list(range(1, self.window_steps + 1, self.window_stride)) if self.window_steps > 0 else []


@dataclass
class RewardConfig:
    """Weights and exp(-k·err²) sharpness of the paper's reward terms (values chosen here)."""

    w_joint_pos: float = 0.6
    k_joint_pos: float = 0.5  # on the squared L2 norm over 23 joints (rad²)
    w_joint_vel: float = 0.1
    k_joint_vel: float = 0.005
    w_root_pose: float = 0.5
    k_root_pose: float = 10.0  # on ‖roll/pitch diff‖² + (height diff)²
    w_root_vel: float = 0.5
    k_root_vel: float = 1.0
    w_key_body: float = 1.0
    k_key_body: float = 10.0  # on the mean squared key-body distance (m²), local frames
    w_alive: float = 1.0
    w_foot_slip: float = -0.1
    w_joint_vel_pen: float = -1e-4
    w_joint_acc: float = -2.5e-7
    w_action_rate: float = -0.01
    # Not in the paper's table (0 turns it off): rad beyond the soft limits, the joint range shrunk
    # about its middle to `joint_limit_soft` of its width (mjlab's weight and factor).
    w_joint_limit: float = -10.0
    joint_limit_soft: float = 0.9
    # Not in the paper (0 turns it off): the root's world-frame x-y position against the reference's,
    # exp(-k·‖Δxy‖²), so that walking clips travel instead of being tracked in place.
    w_root_path: float = 0.0
    k_root_path: float = 4.0  # on m²: 0.5 m off the path keeps exp(-1) of the term


@dataclass
class RandomizationConfig:
    """The paper's domain randomisation table; every row can be switched off."""

    terrain: bool = True
    terrain_height: tuple[float, float] = (0.0, 0.02)
    gravity: bool = True
    gravity_range: tuple[float, float] = (-0.1, 0.1)  # added to each gravity component (m/s²)
    friction: bool = True
    friction_range: tuple[float, float] = (0.1, 2.0)
    base_mass: bool = True
    base_mass_range: tuple[float, float] = (-3.0, 3.0)
    base_com: bool = True
    base_com_range: tuple[float, float] = (-0.05, 0.05)
    push: bool = True
    push_velocity: tuple[float, float] = (0.0, 1.0)
    push_interval_s: float = 8.0
    motor_strength: bool = True
    motor_strength_range: tuple[float, float] = (0.8, 1.2)
    action_delay: bool = True
    action_delay_range: tuple[float, float] = (0.0, 0.02)
    model_pool: int = 32  # randomised model variants; each reset draws one

    @staticmethod
    def off() -> RandomizationConfig:
        return RandomizationConfig(
            terrain=False, gravity=False, friction=False, base_mass=False, base_com=False, push=False,
            motor_strength=False, action_delay=False, model_pool=1,
        )  # fmt: skip


@dataclass
class EnvConfig:
    num_envs: int = 256
    physics_dt: float = 0.005  # 200 Hz: 2.5x cheaper than the paper's 500 Hz, stable with implicitfast
    decimation: int = 4  # 50 Hz control
    episode_s: float = 10.0
    threads: int = 2  # MuJoCo rollout threads
    seed: int = 0
    init_noise_joint: float = 0.05  # rad, on reference-state initialisation
    init_noise_root_xy: float = 0.02  # m
    fall_height: float = 0.3
    fall_tilt_deg: float = 60.0
    # A torso tilt past fall_tilt_deg is a fall only beyond the reference torso's own tilt plus this
    # many degrees (the runtime's FailureRule.tilt_over_reference), so clips that bend over train;
    # None: past fall_tilt_deg is a fall whatever the reference does.
    fall_tilt_over_reference_deg: float | None = None
    # End an episode when the root is this far (m, world x-y) from the reference's root; 0: never.
    max_root_drift: float = 0.0
    obs: ObsConfig = field(default_factory=ObsConfig)
    rewards: RewardConfig = field(default_factory=RewardConfig)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)

    @property
    def control_dt(self) -> float:
        return self.physics_dt * self.decimation

    def to_dict(self) -> dict:
        return asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)
