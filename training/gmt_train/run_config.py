"""Run configurations (`gmt-train teacher --config C`): the dataclasses a TOML/JSON run config fills.

A file's tables map onto the nested dataclasses (`[env]`, `[env.rewards]`, `[ppo]`, `[net]`, ...);
values are converted by field type (`typed_config`), so a bad one is refused with the file, the
field and the type it should have. Torch-free: the command line reads configs without the learner.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

try:  # Python 3.11+
    import tomllib
except ImportError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from gmt_train.env.config import EnvConfig
from gmt_train.typed_config import from_dict

# Runs go under the current directory (`runs/<name>`, ignored by git) unless a config names a folder.
DEFAULT_OUT_DIR = "runs"


@dataclass
class NetConfig:
    """The networks' shape; `networks.ModelConfig` is this plus the input layout of one run."""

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
    # (networks.ModelConfig). Off by default; a checkpoint resumes only with the setting it was
    # trained with (the actor's output means something else).
    ref_skip: bool = False
    # The width of `gmt-train ablate`'s plain-PPO actor (empty: `hidden`), so the baseline can be an
    # MLP 256-128 while the experts stay 128-64.
    plain_hidden: tuple[int, ...] = ()


@dataclass
class PPOConfig:
    steps_per_env: int = 24
    # 2 passes over each rollout: on 2 CPU cores it learned fastest per wall-clock minute of the
    # settings compared (docs/experiments/2026-12-19-training-speed.md; rsl-rl's 5 spends 60 % of
    # an iteration in the update).
    epochs: int = 2
    minibatches: int = 4
    gamma: float = 0.99
    lam: float = 0.95
    clip: float = 0.2
    value_clip: float = 0.2  # 0 turns value clipping off (plain squared error)
    value_coef: float = 1.0
    entropy_coef: float = 0.005
    lr: float = 1e-3
    desired_kl: float = 0.01
    max_grad_norm: float = 1.0
    # Clip the actor's and the critic's gradients each to max_grad_norm. One joint clip (rsl-rl's) let
    # the critic's gradient (norm 300-2 000 on unscaled returns of ~230) shrink the actor's (norm ~3)
    # by a factor that changed from minibatch to minibatch (measured on the calibration run).
    separate_grad_clip: bool = True
    max_std: float | None = None  # project the action std below this after every step (None: free)
    # A fixed step size for the critic. None: the actor's KL-adaptive one (rsl-rl's single optimizer).
    # Measured on training/runs/refskip: the KL rule held the shared step size at its 1e-5 floor for
    # 95 % of 880 iterations, and the critic's squared error rose to ~700 on returns of ~600.
    critic_lr: float | None = None

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class RunConfig:
    name: str = "teacher"
    data: list[str] = field(default_factory=lambda: ["motions/manifest.toml"])
    holdout: list[str] = field(default_factory=list)  # clip names kept out of training, evaluated apart
    # Each training clip also enters as its left-right mirror image (gmt_play.motion.mirror).
    mirror: bool = False
    fps: float | None = None  # for CSV clips without one in their manifest
    total_samples: int = 20_000_000
    # A teacher checkpoint (another run's teacher_last.pt) this run continues from while it has no
    # checkpoint of its own: weights, optimiser, Adaptive Sampling state and the sample count carry
    # over, so total_samples counts the teacher's samples from its start.
    init_checkpoint: str | None = None
    checkpoint_every: int = 25  # iterations
    eval_every: int = 50
    eval_seconds: float = 10.0
    out_dir: str = DEFAULT_OUT_DIR
    seed: int = 0
    env: EnvConfig = field(default_factory=EnvConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    net: NetConfig = field(default_factory=NetConfig)
    # student (DAgger)
    student_samples: int = 10_000_000
    student_lr: float = 5e-4
    student_epochs: int = 3
    # Torch threads for the update. 0: chosen by measured update time between 1 and env.threads
    # (teacher.ThreadChooser), so a busy core never stalls the update; N > 0 fixes it.
    learner_threads: int = 0

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def run_dir(self) -> Path:
        return Path(self.out_dir) / self.name


def run_config_from_dict(d: dict, source: str) -> RunConfig:
    """A RunConfig from a table (a parsed file, a checkpoint's `run_config`, a config.json as run)."""
    return from_dict(RunConfig, d, source)


def load_run_config(path: str | None, overrides: dict | None = None) -> RunConfig:
    """The config in `path` (TOML, or JSON by suffix; None: the defaults) with top-level `overrides`."""
    d: dict = {}
    if path:
        p = Path(path)
        text = p.read_text()
        try:
            d = json.loads(text) if p.suffix == ".json" else tomllib.loads(text)
        except (json.JSONDecodeError, tomllib.TOMLDecodeError) as err:
            raise ValueError(f"{p}: not valid {'JSON' if p.suffix == '.json' else 'TOML'}: {err}") from err
    for k, v in (overrides or {}).items():
        d[k] = v
    return run_config_from_dict(d, path or "config")
