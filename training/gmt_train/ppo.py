"""A compact PPO (rsl-rl's recipe): GAE, clipped surrogate, clipped value loss, entropy bonus,
adaptive learning rate from the KL divergence, observation normalisation.

Written here rather than taken from rsl-rl-lib because the actor is a Mixture-of-Experts with a
convolutional encoder whose gating weights must be exported as a second output; rsl-rl 5's model
classes have no place for either.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from gmt_train.networks import Critic, ModelConfig, MoEActor, RunningNorm
from gmt_train.run_config import PPOConfig


class ActorCritic(nn.Module):
    def __init__(self, actor_cfg: ModelConfig, critic_cfg: ModelConfig):
        super().__init__()
        self.actor_norm = RunningNorm(actor_cfg.obs_dim)
        self.critic_norm = RunningNorm(critic_cfg.obs_dim)
        self.actor = MoEActor(actor_cfg)
        self.critic = Critic(critic_cfg)

    def dist(self, obs: torch.Tensor, normed: torch.Tensor | None = None):
        """The action distribution; `normed` is `actor_norm(obs)` when the caller has it already."""
        mean, gate = self.actor(self.actor_norm(obs) if normed is None else normed, obs)
        return torch.distributions.Normal(mean, self.actor.log_std.exp().expand_as(mean)), gate

    def mean(self, obs: torch.Tensor) -> torch.Tensor:
        """The deterministic action (evaluation, labels for the student)."""
        return self.actor(self.actor_norm(obs), obs)[0]

    def value(self, obs: torch.Tensor, normed: bool = False) -> torch.Tensor:
        return self.critic(obs if normed else self.critic_norm(obs))


class PPO:
    def __init__(self, model: ActorCritic, cfg: PPOConfig):
        self.model, self.cfg = model, cfg
        # Two parameter groups, actor then critic (model.parameters()' order), so the KL rule can steer
        # the actor's step size alone.
        self.n_actor = len(list(model.actor.parameters()))
        self.opt = torch.optim.Adam(
            [{"params": list(model.actor.parameters())}, {"params": list(model.critic.parameters())}], lr=cfg.lr
        )
        self.set_lr(cfg.lr)

    def set_lr(self, lr: float) -> None:
        self.lr = lr
        actor, critic = self.opt.param_groups
        actor["lr"] = lr
        critic["lr"] = self.cfg.critic_lr if self.cfg.critic_lr is not None else lr

    def load_optimizer(self, state: dict, lr: float) -> None:
        """Restore the optimizer; a checkpoint with one parameter group (rsl-rl's single optimizer over
        actor then critic parameters, in the same order) is split into the two groups."""
        state = dict(state)
        if len(state["param_groups"]) == 1:
            g = state["param_groups"][0]
            state["param_groups"] = [
                dict(g, params=g["params"][: self.n_actor]),
                dict(g, params=g["params"][self.n_actor :]),
            ]
        self.opt.load_state_dict(state)
        self.set_lr(lr)

    @torch.no_grad()
    def project_std(self) -> None:
        """Projected gradient step on the action std: gradients still flow (it can shrink freely),
        only values above `max_std` are pulled back — unlike clamping inside the distribution,
        which would freeze a std stuck above the cap."""
        if self.cfg.max_std is not None:
            self.model.actor.log_std.clamp_(max=math.log(self.cfg.max_std))

    @torch.no_grad()
    def act(self, obs: torch.Tensor, critic_obs: torch.Tensor):
        d, gate = self.model.dist(obs)
        a = d.sample()
        return a, d.log_prob(a).sum(-1), self.model.value(critic_obs), d.mean, d.stddev, gate

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        c = self.cfg
        n = batch["obs"].shape[0]
        mb = n // c.minibatches
        stats = {"loss/surrogate": 0.0, "loss/value": 0.0, "loss/entropy": 0.0, "kl": 0.0, "grad/actor": 0.0,
                 "grad/critic": 0.0}  # fmt: skip
        count = 0
        # The normalisers do not move during the update: normalise the batch once, not once per
        # minibatch and epoch (element-wise, so the values are bit-for-bit the same; ~12 % of the update).
        with torch.no_grad():
            normed = self.model.actor_norm(batch["obs"])
            critic_normed = self.model.critic_norm(batch["critic_obs"])
        for _ in range(c.epochs):
            perm = torch.randperm(n)
            for i in range(c.minibatches):
                idx = perm[i * mb : (i + 1) * mb]
                d, _ = self.model.dist(batch["obs"][idx], normed[idx])
                logp = d.log_prob(batch["actions"][idx]).sum(-1)
                # KL between the rollout's Gaussians and the current ones, for the adaptive step size.
                with torch.no_grad():
                    old_mu, old_std = batch["mu"][idx], batch["std"][idx]
                    kl = (
                        (
                            torch.log(d.stddev / old_std)
                            + (old_std**2 + (old_mu - d.mean) ** 2) / (2 * d.stddev**2)
                            - 0.5
                        )
                        .sum(-1)
                        .mean()
                    )
                    if kl > 2 * c.desired_kl:
                        self.set_lr(max(1e-5, self.lr / 1.5))
                    elif kl < c.desired_kl / 2:
                        self.set_lr(min(1e-2, self.lr * 1.5))
                ratio = torch.exp(logp - batch["logp"][idx])
                adv = batch["adv"][idx]
                surrogate = -torch.min(ratio * adv, torch.clamp(ratio, 1 - c.clip, 1 + c.clip) * adv).mean()
                v = self.model.value(critic_normed[idx], normed=True)
                v_old, ret = batch["values"][idx], batch["returns"][idx]
                if c.value_clip:
                    v_clipped = v_old + torch.clamp(v - v_old, -c.value_clip, c.value_clip)
                    value_loss = torch.max((v - ret) ** 2, (v_clipped - ret) ** 2).mean()
                else:
                    value_loss = ((v - ret) ** 2).mean()
                entropy = d.entropy().sum(-1).mean()
                loss = surrogate + c.value_coef * value_loss - c.entropy_coef * entropy
                self.opt.zero_grad()
                loss.backward()
                g_actor, g_critic = clip_gradients(self.model, c.max_grad_norm, c.separate_grad_clip)
                self.opt.step()
                self.project_std()
                stats["loss/surrogate"] += surrogate.item()
                stats["loss/value"] += value_loss.item()
                stats["loss/entropy"] += entropy.item()
                stats["kl"] += float(kl)
                stats["grad/actor"] += g_actor
                stats["grad/critic"] += g_critic
                count += 1
        out = {k: v / count for k, v in stats.items()}
        out["lr"] = self.lr
        out["lr_critic"] = self.opt.param_groups[1]["lr"]
        return out


def clip_gradients(model: ActorCritic, max_norm: float, separate: bool = True) -> tuple[float, float]:
    """Clip gradient norms (actor and critic apart, or jointly); returns their norms before clipping."""
    actor = [p for p in model.actor.parameters() if p.grad is not None]
    critic = [p for p in model.critic.parameters() if p.grad is not None]
    if not separate:
        norms = tuple(float(nn.utils.get_total_norm([p.grad for p in ps])) if ps else 0.0 for ps in (actor, critic))
        nn.utils.clip_grad_norm_(model.parameters(), max_norm)
        return norms
    return float(nn.utils.clip_grad_norm_(actor, max_norm)), float(nn.utils.clip_grad_norm_(critic, max_norm))


def gae(rewards, values, dones, time_outs, last_value, gamma: float, lam: float):
    """Advantages and returns over a (T, N) rollout. Time-outs bootstrap from the value (not terminal)."""
    T = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(last_value)
    rewards = rewards + gamma * values * time_outs  # the episode did not end: the future is the value
    for t in reversed(range(T)):
        next_v = last_value if t == T - 1 else values[t + 1]
        not_done = 1.0 - dones[t]
        delta = rewards[t] + gamma * next_v * not_done - values[t]
        last = delta + gamma * lam * not_done * last
        adv[t] = last
    returns = adv + values
    return adv, returns
