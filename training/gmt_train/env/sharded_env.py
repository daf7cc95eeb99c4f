"""Environment runners behind one interface: in-process, or sharded over worker processes / machines
with Ray. A shard is a TrackingEnv with num_envs / workers environments and seed + 1000·shard; the
in-process `LocalShards` runs the same shards one after another, so both give identical results."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from gmt_play.motion.motion import Motion
from gmt_train.env.config import EnvConfig
from gmt_train.env.tracking_env import TrackingEnv

SEED_STRIDE = 1000

try:
    from rsl_rl.env import VecEnv as _VecEnvBase
except ImportError:  # pragma: no cover
    _VecEnvBase = object


def shard_configs(config: EnvConfig, workers: int) -> list[EnvConfig]:
    if config.num_envs % workers:
        raise ValueError(f"num_envs {config.num_envs} must be a multiple of workers {workers}")
    n = config.num_envs // workers
    return [replace(config, num_envs=n, seed=config.seed + SEED_STRIDE * k, threads=1) for k in range(workers)]


class _ShardCore:
    """What a shard does per call, with numpy in and out (what crosses a process boundary)."""

    def __init__(self, motions: list[Motion], config: EnvConfig):
        self.env = TrackingEnv(motions, config)

    def info(self) -> dict:
        e = self.env
        return {"num_envs": e.num_envs, "max_episode_length": e.max_episode_length, "obs_sizes": e.obs_sizes}

    def observations(self) -> dict[str, np.ndarray]:
        return {k: v.numpy() for k, v in self.env.get_observations().items()}

    def step(self, actions: np.ndarray):
        o, r, d, extras = self.env.step(actions)
        return ({k: v.numpy() for k, v in o.items()}, r.numpy(), d.numpy(), extras["time_outs"].numpy(), extras["log"],
                self.env.episode_length_buf.numpy())  # fmt: skip


class ShardedEnv(_VecEnvBase):
    """rsl-rl VecEnv over shards; `backend` is "local" (in-process) or "ray" (actors)."""

    def __init__(self, motions: list[Motion], config: EnvConfig, workers: int = 2, backend: str = "local",
                 ray_address: str | None = None):  # fmt: skip
        self.cfg = config
        self.device = "cpu"
        self.backend = backend
        configs = shard_configs(config, workers)
        if backend == "local":
            self._shards = [_ShardCore(motions, c) for c in configs]
            self._call = lambda name: [getattr(s, name)() for s in self._shards]
        elif backend == "ray":
            import ray

            if not ray.is_initialized():
                # address=None starts a local cluster on this machine; "auto" or "ray://host:10001" joins one.
                ray.init(address=ray_address, num_cpus=None if ray_address else workers, include_dashboard=False,
                         log_to_driver=False, ignore_reinit_error=True)  # fmt: skip
            actor = ray.remote(num_cpus=1)(_ShardCore)
            motions_ref = ray.put(motions)
            self._shards = [actor.remote(motions_ref, c) for c in configs]
            self._call = lambda name: ray.get([getattr(s, name).remote() for s in self._shards])
        else:
            raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
        infos = self._call("info")
        self.num_envs = sum(i["num_envs"] for i in infos)
        self.num_actions = 23
        self.max_episode_length = infos[0]["max_episode_length"]
        self.obs_sizes = infos[0]["obs_sizes"]
        self._split = np.cumsum([i["num_envs"] for i in infos])[:-1]
        self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long)
        self._obs = self._merge(self._call("observations"))

    def _merge(self, parts: list[dict[str, np.ndarray]]):
        from tensordict import TensorDict

        return TensorDict({k: torch.from_numpy(np.concatenate([p[k] for p in parts])) for k in parts[0]},
                          batch_size=[self.num_envs])  # fmt: skip

    def get_observations(self):
        return self._obs

    def step(self, actions):
        a = actions.detach().cpu().numpy() if isinstance(actions, torch.Tensor) else np.asarray(actions)
        chunks = np.split(a.astype(np.float32), self._split)
        if self.backend == "local":
            results = [s.step(c) for s, c in zip(self._shards, chunks)]
        else:
            import ray

            results = ray.get([s.step.remote(c) for s, c in zip(self._shards, chunks)])
        self._obs = self._merge([r[0] for r in results])
        rewards = torch.from_numpy(np.concatenate([r[1] for r in results]))
        dones = torch.from_numpy(np.concatenate([r[2] for r in results]))
        time_outs = torch.from_numpy(np.concatenate([r[3] for r in results]))
        self.episode_length_buf = torch.from_numpy(np.concatenate([r[5] for r in results]))
        keys = set().union(*(r[4] for r in results))
        log = {k: float(np.mean([r[4][k] for r in results if k in r[4]])) for k in keys}
        return self._obs, rewards, dones, {"time_outs": time_outs, "log": log}

    def close(self) -> None:
        if self.backend == "ray":
            import ray

            for s in self._shards:
                ray.kill(s)
