"""Run configurations (`gmt-train teacher --config C`): nested dataclasses from TOML/JSON."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

try:  # Python 3.11+
    import tomllib
except ImportError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from gmt_train.env.adaptive_sampling import SamplingConfig
from gmt_train.env.config import EnvConfig, ObsConfig, RandomizationConfig, RewardConfig
from gmt_train.ppo import PPOConfig


@dataclass
class NetConfig:
    experts: int = 4
    moe: bool = True
    hidden: tuple[int, ...] = (128, 64)
    gate_hidden: tuple[int, ...] = (32,)
    critic_hidden: tuple[int, ...] = (256, 128)
    latent: int = 128
    conv_channels: int = 32
    # The critic reads the same input as the actor, with its own encoder over the window. False for
    # checkpoints made without a critic encoder (the default run), so that they resume.
    critic_window: bool = True
    # The actor's mean = the reference's next joint positions as an action + a learned correction
    # (models.ModelConfig.ref_skip). Off by default; a checkpoint resumes only with the setting it
    # was trained with (the actor's output means something else).
    ref_skip: bool = False
    # The width of `gmt-train ablate`'s plain-PPO actor (empty: `hidden`), so the baseline can be an
    # MLP 256-128 while the experts stay 128-64.
    plain_hidden: tuple[int, ...] = ()


@dataclass
class RunConfig:
    name: str = "teacher"
    data: list[str] = field(default_factory=lambda: ["motions/manifest.toml"])
    holdout: list[str] = field(default_factory=list)  # clip names kept out of training, evaluated apart
    # Each training clip also enters as its left-right mirror image (gmt_play.motion.mirror).
    mirror: bool = False
    fps: float | None = None  # for CSV clips without one in their manifest
    total_samples: int = 20_000_000
    checkpoint_every: int = 25  # iterations
    eval_every: int = 50
    eval_seconds: float = 10.0
    out_dir: str = "runs"
    seed: int = 0
    env: EnvConfig = field(default_factory=EnvConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    net: NetConfig = field(default_factory=NetConfig)
    # student (DAgger)
    student_samples: int = 10_000_000
    student_lr: float = 5e-4
    student_epochs: int = 3
    # Torch threads for the update. 0: chosen by measured update time between 1 and env.threads
    # (train.ThreadChooser), so a busy core never stalls the update; N > 0 fixes it.
    learner_threads: int = 0

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def run_dir(self) -> Path:
        return Path(self.out_dir) / self.name


_NESTED = {"env": EnvConfig, "ppo": PPOConfig, "net": NetConfig, "obs": ObsConfig, "rewards": RewardConfig,
           "randomization": RandomizationConfig, "sampling": SamplingConfig}  # fmt: skip


def _build(cls, d: dict, where: str):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - set(fields))
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; known: {sorted(fields)}")
    kw = {}
    for k, v in d.items():
        if k in _NESTED and isinstance(v, dict):
            kw[k] = _build(_NESTED[k], v, f"{where}.{k}")
        elif isinstance(v, list) and k in ("hidden", "gate_hidden", "critic_hidden", "plain_hidden", "terrain_height", "gravity_range",
                                           "friction_range", "base_mass_range", "base_com_range", "push_velocity",
                                           "motor_strength_range", "action_delay_range"):  # fmt: skip
            kw[k] = tuple(v)
        else:
            kw[k] = v
    return cls(**kw)


def load_run_config(path: str | None, overrides: dict | None = None) -> RunConfig:
    d: dict = {}
    if path:
        p = Path(path)
        text = p.read_text()
        d = json.loads(text) if p.suffix == ".json" else tomllib.loads(text)
    for k, v in (overrides or {}).items():
        d[k] = v
    return _build(RunConfig, d, path or "config")
