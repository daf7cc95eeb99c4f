"""`gmt-train teacher`: PPO on the privileged teacher with the Motion MoE; checkpoints and resume."""

from __future__ import annotations

import json
import time
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from gmt_train.run_config import RunConfig

if TYPE_CHECKING:
    import torch

    from gmt_train.env.tracking_env import TrackingEnv
    from gmt_train.networks import ModelConfig

# torch, MuJoCo and the environment are imported where they are used: `gmt-train` builds its parser
# from every command module (see `register`), and `gmt-train --help` should not wait for them.


def device() -> torch.device:
    import torch

    if torch.cuda.is_available():
        return torch.device("cuda")
    # On a small CPU, one torch thread beats two (measured here: 14 vs 25 ms per layer call), and
    # MuJoCo's rollout threads have the cores during collection anyway.
    torch.set_num_threads(1)
    return torch.device("cpu")


@contextmanager
def learner_threads(n: int):
    """Torch threads for the big-batch update; the rollout threads are idle then (measured on the
    default teacher's update: 1.85 s with one thread, 1.08 s with two)."""
    import torch

    before = torch.get_num_threads()
    if not torch.cuda.is_available():
        torch.set_num_threads(max(1, n))
    try:
        yield
    finally:
        torch.set_num_threads(before)


class ThreadChooser:
    """Picks the update's torch thread count by measured time. A 2-thread update on 2 cores stalls at
    its barriers when another process holds a core (measured: 0.30 s per minibatch against 0.16 s
    with one thread, 0.11 s with two on idle cores), so the count that was faster last time is used,
    and the other one is tried again every `probe_every` updates in case the load has gone (a slower
    current choice switches at once, so the probe only has to find a freed core)."""

    def __init__(self, choices: list[int], probe_every: int = 50):
        self.choices = sorted(set(choices))
        self.probe_every = probe_every
        self.seconds: dict[int, float] = {}
        self.calls = 0
        self.current = self.choices[-1]

    def next(self) -> int:
        untried = [c for c in self.choices if c not in self.seconds]
        if untried:
            self.current = untried[-1]
        elif self.calls % self.probe_every == self.probe_every - 1:
            self.current = max(self.choices, key=lambda c: self.seconds[c])  # re-measure the slower one
        else:
            self.current = min(self.choices, key=lambda c: self.seconds[c])
        return self.current

    def record(self, seconds: float) -> None:
        self.seconds[self.current] = seconds
        self.calls += 1

    @contextmanager
    def threads(self):
        n = self.next()
        t = time.perf_counter()
        with learner_threads(n):
            yield n
        self.record(time.perf_counter() - t)


def update_threads(cfg: RunConfig) -> ThreadChooser:
    """`learner_threads` > 0 fixes the count; 0 lets the update choose between 1 and env.threads."""
    if cfg.learner_threads:
        return ThreadChooser([cfg.learner_threads])
    return ThreadChooser([1, max(1, cfg.env.threads)])


def split_data(cfg: RunConfig):
    from gmt_train.training_data import is_held_out, load_training_motions

    motions = load_training_motions(cfg.data, fps=cfg.fps, mirror=cfg.mirror)
    holdout = set(cfg.holdout)
    train = [m for m in motions if not is_held_out(m, holdout)]
    held = [m for m in motions if is_held_out(m, holdout) and not m.name.endswith("~mirror")]
    if not train:
        raise ValueError("every clip is held out: nothing to train on")
    return train, held


def model_config(cfg: RunConfig, group: str, obs_dim: int, env: TrackingEnv | None = None) -> ModelConfig:
    """The run's NetConfig for the observation group's input (`obs_dim` values) and the env's actions."""
    from gmt_train.networks import FRAME, ModelConfig

    o = cfg.env.obs
    window = len(o.window_offsets())
    base = obs_dim - FRAME * (int(o.next_frame) + window)
    actions = {} if env is None else {"default_pos": tuple(float(x) for x in env.default),
                                      "action_scale": float(env.action_scale)}  # fmt: skip
    return ModelConfig.for_inputs(cfg.net, base_dim=base, next_frame=o.next_frame, window=window, **actions)


def save(path: Path, **state) -> None:
    import torch

    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    tmp.replace(path)  # atomic: an interrupted save never leaves a broken checkpoint


def train_teacher(cfg: RunConfig, resume: bool = True, max_iterations: int | None = None, quiet: bool = False,
                  on_iteration=None) -> dict:  # fmt: skip
    """PPO on the teacher. `on_iteration(iteration, samples, row, model)` is called after each
    iteration (row: what progress.csv gets); returning False stops the run there."""
    import torch

    from gmt_train.env.tracking_env import TrackingEnv
    from gmt_train.ppo import PPO, ActorCritic, gae
    from gmt_train.run_log import RunLog

    torch.manual_seed(cfg.seed)
    run = cfg.run_dir
    run.mkdir(parents=True, exist_ok=True)
    (run / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2, default=str))
    train, held = split_data(cfg)
    env = TrackingEnv(train, cfg.env)
    obs = env.get_observations()
    dims = env.obs_sizes
    mcfg = model_config(cfg, "teacher", dims["teacher"], env)
    model = ActorCritic(mcfg, mcfg).to(device())
    algo = PPO(model, cfg.ppo)
    ckpt = run / "teacher_last.pt"
    it, samples = 0, 0
    start = ckpt if resume and ckpt.exists() else Path(cfg.init_checkpoint) if cfg.init_checkpoint else None
    if start is not None:
        if not start.exists():
            raise FileNotFoundError(f"init_checkpoint: {start} does not exist")
        state = torch.load(start, map_location=device(), weights_only=False)
        model.load_state_dict(state["model"])
        algo.load_optimizer(state["optimizer"], state["lr"])
        it, samples = state["iteration"], state["samples"]
        # Older checkpoints kept only the levels (`sampler_c`); a curriculum not restored starts over.
        restored = env.restore_sampler(state["sampler"] if "sampler" in state else {"c": state["sampler_c"]})
        obs = env.get_observations()
        if not quiet:
            print(f"resumed {start} at iteration {it}, {samples / 1e6:.2f}M samples", flush=True)
            if not restored:
                print("warning: the checkpoint's Adaptive Sampling state does not fit this run's clips "
                      "(or predates saving it whole); the curriculum starts over", flush=True)  # fmt: skip
    algo.project_std()  # a cap set on a resumed run applies from its first rollout

    def checkpoint() -> None:
        save(ckpt, model=model.state_dict(), optimizer=algo.opt.state_dict(), lr=algo.lr, iteration=it, samples=samples,
             sampler=env.sampler.state_dict(), model_config=mcfg.to_dict(), run_config=cfg.to_dict())  # fmt: skip

    log = RunLog(run, cfg.total_samples, samples)
    n, T = env.num_envs, cfg.ppo.steps_per_env
    chooser = update_threads(cfg)
    # The rollout's storage, allocated once and filled in place (no per-iteration lists and stacks).
    a_dim = env.num_actions
    buf = {k: torch.zeros(T, n, *shape) for k, shape in (
        ("obs", (dims["teacher"],)), ("critic_obs", (dims["critic"],)), ("actions", (a_dim,)), ("logp", ()),
        ("values", ()), ("mu", (a_dim,)), ("std", (a_dim,)), ("rewards", ()), ("dones", ()), ("time_outs", ()))}  # fmt: skip
    ep_ret = np.zeros(n)
    ep_len = np.zeros(n)
    finished_ret, finished_len = [], []
    last_eval: dict = {}
    while samples < cfg.total_samples and (max_iterations is None or it < max_iterations):
        t_iter = time.time()
        terms_sum: dict[str, float] = {}
        terms_n: dict[str, int] = {}
        for t in range(T):
            o, co = obs["teacher"], obs["critic"]
            model.actor_norm.update(o)
            model.critic_norm.update(co)
            a, logp, v, mu, std, _ = algo.act(o, co)
            obs, r, d, extras = env.step(a)
            for k, val in (("obs", o), ("critic_obs", co), ("actions", a), ("logp", logp), ("values", v), ("mu", mu),
                           ("std", std), ("rewards", r), ("dones", d.float()), ("time_outs", extras["time_outs"].float())):  # fmt: skip
                buf[k][t] = val
            for k2, v2 in extras["log"].items():  # some entries are logged only now and then: average
                terms_sum[k2] = terms_sum.get(k2, 0.0) + v2  # over the steps that carried them
                terms_n[k2] = terms_n.get(k2, 0) + 1
            ep_ret += r.numpy()
            ep_len += 1
            done = d.numpy()
            finished_ret.extend(ep_ret[done].tolist())
            finished_len.extend(ep_len[done].tolist())
            ep_ret[done] = 0
            ep_len[done] = 0
        t_collect = time.time() - t_iter
        with torch.no_grad():
            last_v = model.value(obs["critic"])
        stacked = buf
        adv, ret = gae(stacked["rewards"], stacked["values"], stacked["dones"], stacked["time_outs"], last_v,
                       cfg.ppo.gamma, cfg.ppo.lam)  # fmt: skip
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        flat = {k: v.reshape(T * n, *v.shape[2:]) for k, v in stacked.items()}
        flat["adv"], flat["returns"] = adv.reshape(-1), ret.reshape(-1)
        t_up = time.time()
        with chooser.threads() as threads:
            stats = algo.update(flat)
        t_update = time.time() - t_up
        it += 1
        samples += T * n
        row = {**stats, **{k: v / terms_n[k] for k, v in terms_sum.items()}, "time/collect_s": t_collect, "time/update_s": t_update,
               "time/update_threads": threads, "time/update_share": t_update / (time.time() - t_iter)}  # fmt: skip
        if finished_ret:
            row["episode/return"] = float(np.mean(finished_ret[-200:]))
            row["episode/length"] = float(np.mean(finished_len[-200:]))
        if held and cfg.eval_every and it % cfg.eval_every == 0:
            from gmt_train.env_eval import evaluate

            last_eval = evaluate(model.mean, held, cfg.env, "teacher", cfg.eval_seconds)
            row.update({f"eval/{k}": v for k, v in last_eval["aggregate"].items()})
        log.write(samples, row)
        if not quiet:
            log.progress(samples, f"it {it} | return {row.get('episode/return', float('nan')):.1f} | "
                                  f"len {row.get('episode/length', float('nan')):.0f} | update {t_update:.2f}s")  # fmt: skip
        if it % cfg.checkpoint_every == 0 or samples >= cfg.total_samples:
            checkpoint()
        if on_iteration is not None and on_iteration(it, samples, row, model) is False:
            break
    checkpoint()
    log.close()
    return {"iterations": it, "samples": samples, "last_eval": last_eval,
            "return": float(np.mean(finished_ret[-200:])) if finished_ret else float("nan")}  # fmt: skip


def register(sub) -> None:
    t = sub.add_parser("teacher", help="PPO teacher with privileged observations and the Motion MoE")
    t.add_argument("--config", default=None, help="run config (TOML/JSON); see training/configs/")
    t.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint instead of resuming")
    t.add_argument("--iterations", type=int, default=None, help="stop after this many iterations of this invocation")
    t.add_argument("--no-moe", action="store_true", help="an MLP of matching parameter count instead of the MoE")
    t.set_defaults(func=_teacher)


def load_command_config(args) -> RunConfig:
    """`--config` with `--no-moe` applied (its own run folder: the checkpoints differ in shape)."""
    from dataclasses import replace

    from gmt_train.run_config import load_run_config

    cfg = load_run_config(args.config)
    if getattr(args, "no_moe", False):
        cfg = replace(cfg, name=f"{cfg.name}_no_moe", net=replace(cfg.net, moe=False))
    return cfg


def _teacher(args) -> int:
    cfg = load_command_config(args)
    print(
        f"gmt-train teacher: run {cfg.run_dir}, {cfg.env.num_envs} envs, {cfg.total_samples / 1e6:.1f}M samples",
        flush=True,
    )
    result = train_teacher(cfg, resume=not args.fresh, max_iterations=args.iterations)
    print(f"done: {result['iterations']} iterations, {result['samples']} samples")
    return 0
