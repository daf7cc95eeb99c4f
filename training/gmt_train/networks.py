"""Networks: the convolutional motion encoder, the Motion Mixture-of-Experts actor, the critic.

Input layout (teacher or student): [base (proprio + privileged or history), next frame g (59),
future window (W × 59)]. The window is encoded by a 1-D convolution over time to a 128-d latent z_t;
the actor and critic see [base, g_t, z_t]. The MoE actor: a gating network and n experts read the
same input; the action mean is Σ p_i·a_i; actions are drawn from a Gaussian around it with a learned,
state-independent standard deviation (one per joint). Exported policies output (mean, gating).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import torch
from torch import nn

from gmt_train import typed_config
from gmt_train.run_config import NetConfig

FRAME = 59


@dataclass(kw_only=True)
class ModelConfig(NetConfig):
    """A run's NetConfig plus what the run's observations and actions fix: the input layout, the
    action count and the reference-skip constants. Checkpoints store it flat (`model_config`)."""

    base_dim: int
    next_frame: bool = True
    window: int = 20  # frames in the future window (0: none)
    num_actions: int = 23
    init_std: float = 0.8
    # With `ref_skip` the action mean is the reference's next joint positions expressed as an action,
    # (q_ref − default)/action_scale, plus the network's output (a learned correction, initialised
    # near zero): the untrained policy already asks the PD loop for the reference pose. The policy's
    # inputs and outputs are unchanged (the skip reads q_ref from the raw observation).
    default_pos: tuple[float, ...] = ()
    action_scale: float = 0.5

    @classmethod
    def for_inputs(cls, net: NetConfig, **layout) -> ModelConfig:
        """The networks `net` describes, for the input layout (and action constants) in `layout`."""
        return cls(**{f.name: getattr(net, f.name) for f in fields(NetConfig)}, **layout)

    @property
    def obs_dim(self) -> int:
        return self.base_dim + FRAME * (int(self.next_frame) + self.window)

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict, source: str = "model_config") -> ModelConfig:
        """From a checkpoint's `model_config` (keys added since a checkpoint was made keep their defaults)."""
        return typed_config.from_dict(ModelConfig, d, source)


def mlp(sizes: list[int], act=nn.ELU, last_act: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or last_act:
            layers.append(act())
    return nn.Sequential(*layers)


class MotionEncoder(nn.Module):
    """1-D convolution over the future window (time is the convolution axis) to a latent vector."""

    def __init__(self, frames: int, latent: int, channels: int = 32):
        super().__init__()
        self.frames = frames
        # Two strided convolutions: cheap enough for CPU training (~0.1 M multiply-adds a sample).
        self.conv = nn.Sequential(
            nn.Conv1d(FRAME, channels, kernel_size=3, stride=2, padding=1), nn.ELU(),
            nn.Conv1d(channels, channels, kernel_size=3, stride=2, padding=1), nn.ELU(),
        )  # fmt: skip
        with torch.no_grad():
            n = self.conv(torch.zeros(1, FRAME, frames)).numel()
        self.head = nn.Sequential(nn.Linear(n, latent), nn.ELU())

    def forward(self, window: torch.Tensor) -> torch.Tensor:
        x = window.reshape(window.shape[0], self.frames, FRAME).transpose(1, 2)
        return self.head(self.conv(x).flatten(1))


class Trunk(nn.Module):
    """Splits the flat input and returns [base, g_t, z_t] (the features every head reads)."""

    def __init__(self, cfg: ModelConfig, use_window: bool = True):
        super().__init__()
        self.cfg = cfg
        self.encoder = MotionEncoder(cfg.window, cfg.latent, cfg.conv_channels) if cfg.window and use_window else None
        self.out_dim = cfg.base_dim + FRAME * int(cfg.next_frame) + (cfg.latent if self.encoder else 0)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        c = self.cfg
        split = c.base_dim + FRAME * int(c.next_frame)
        head = obs[:, :split]
        if self.encoder is None:
            return head
        return torch.cat([head, self.encoder(obs[:, split:])], dim=1)


class MoEActor(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.trunk = Trunk(cfg)
        d = self.trunk.out_dim
        if cfg.moe:
            self.gate = mlp([d, *cfg.gate_hidden, cfg.experts])
            self.experts = nn.ModuleList(mlp([d, *cfg.hidden, cfg.num_actions]) for _ in range(cfg.experts))
        else:
            self.net = mlp([d, *matched_hidden(cfg, d), cfg.num_actions])
        self.log_std = nn.Parameter(torch.full((cfg.num_actions,), float(torch.log(torch.tensor(cfg.init_std)))))
        if cfg.ref_skip:
            if len(cfg.default_pos) != cfg.num_actions:
                raise ValueError(
                    f"ref_skip needs default_pos with {cfg.num_actions} values, got {len(cfg.default_pos)}"
                )
            self.register_buffer("skip_default", torch.tensor(cfg.default_pos, dtype=torch.float32))
            with torch.no_grad():  # start as "track the reference": the corrections begin near zero
                for head in self.experts if cfg.moe else [self.net]:
                    head[-1].weight.mul_(0.01)
                    head[-1].bias.zero_()

    def forward(self, obs: torch.Tensor, raw: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(action mean, gating weights) from the normalised observation (and the raw one, for
        `ref_skip`); gating is all ones for the MLP variant (one 'expert')."""
        x = self.trunk(obs)
        if not self.cfg.moe:
            mean, p = self.net(x), torch.ones(obs.shape[0], 1, dtype=obs.dtype)
        else:
            p = torch.softmax(self.gate(x), dim=-1)
            a = torch.stack([e(x) for e in self.experts], dim=1)  # (B, n, A)
            mean = (p.unsqueeze(-1) * a).sum(dim=1)
        if self.cfg.ref_skip:
            if raw is None:
                raise ValueError("an actor with ref_skip needs the raw observation as well")
            j = self.cfg.base_dim  # the first target frame's joint positions (g_t, or the window's first)
            mean = mean + (raw[:, j : j + self.cfg.num_actions] - self.skip_default) / self.cfg.action_scale
        return mean, p


def matched_hidden(cfg: ModelConfig, d: int) -> list[int]:
    """Hidden sizes for the --no-moe MLP so that its parameter count matches the MoE's."""
    moe_params = sum(p.numel() for p in mlp([d, *cfg.gate_hidden, cfg.experts]).parameters()) + cfg.experts * sum(
        p.numel() for p in mlp([d, *cfg.hidden, cfg.num_actions]).parameters()
    )
    scale = 1.0
    for _ in range(60):  # widen the MoE expert shape until the MLP has as many parameters
        sizes = [max(8, int(h * scale)) for h in cfg.hidden]
        n = sum(p.numel() for p in mlp([d, *sizes, cfg.num_actions]).parameters())
        if n >= moe_params:
            return sizes
        scale *= 1.05
    return sizes


class Critic(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.trunk = Trunk(cfg, use_window=cfg.critic_window)
        self.net = mlp([self.trunk.out_dim, *cfg.critic_hidden, 1])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(self.trunk(obs)).squeeze(-1)


class RunningNorm(nn.Module):
    """Observation normalisation with running mean/variance (part of the exported policy)."""

    def __init__(self, dim: int, clip: float = 10.0):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.tensor(1e-4))
        self.clip = clip

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        b_mean, b_var, b = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        delta = b_mean - self.mean
        total = self.count + b
        self.mean += delta * b / total
        self.var = (self.var * self.count + b_var * b + delta**2 * self.count * b / total) / total
        self.count = total

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.clamp((x - self.mean) / torch.sqrt(self.var + 1e-8), -self.clip, self.clip)


class ExportedPolicy(nn.Module):
    """What goes into ONNX: raw observation in, (action mean, gating weights) out."""

    def __init__(self, norm: RunningNorm, actor: MoEActor):
        super().__init__()
        self.norm, self.actor = norm, actor

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.actor(self.norm(obs), obs)


class Student(nn.Module):
    """The DAgger student: its observation normaliser and MoE actor (what `gmt-train export` ships)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.norm = RunningNorm(cfg.obs_dim)
        self.actor = MoEActor(cfg)

    def forward(self, obs: torch.Tensor, normed: torch.Tensor | None = None):
        return self.actor(self.norm(obs) if normed is None else normed, obs)
