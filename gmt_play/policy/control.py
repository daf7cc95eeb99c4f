"""Between the policy and the robot: joint orders, the action map and the observation normaliser.

Per-joint config values follow `joint_names` (the joints the policy drives, the order of kp, kd,
default_pos, torque_limit, action_scale); the policy may read and write them in other orders,
`obs_joint_names` and `action_joint_names`, both orderings of the same joints.

ActionMap, raw output (action order) -> one command per joint (joint_names order):
    a       = clip(raw, action_clip)             GMT / legged_gym clip the raw output
    command = action_offset + action_scale * a   Isaac Lab JointPositionAction: raw * scale + offset
    command = clip(command, target_clip)         Isaac Lab JointActionCfg.clip, on the processed action
  control = "position": the command is the PD target; "torque": it is the joint torque.
ObsNormalizer: (obs - mean) / (std + eps), then clipped to ±clip — rsl_rl's EmpiricalNormalization
  (eps 0.01, no clip), for policies exported without it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gmt_play.policy.config import ConfigError, PolicyConfig, bounds


def order_index(order: list[str] | None, names: list[str]) -> np.ndarray | None:
    """For each of `names`, its position in `order`; None when the orders are the same."""
    if order is None or list(order) == list(names):
        return None
    return np.array([list(order).index(n) for n in names], dtype=np.intp)


@dataclass(frozen=True)
class ActionMap:
    """Raw policy output -> one command per joint of joint_names (see the module docstring)."""

    order: np.ndarray | None  # joint k takes raw output order[k]; None: the same order
    scale: np.ndarray
    offset: np.ndarray
    clip: tuple[float, float] | None
    target_clip: tuple[np.ndarray, np.ndarray] | None

    def __call__(self, action: np.ndarray) -> np.ndarray:
        a = action if self.order is None else action.take(self.order)
        if self.clip is not None:
            a = np.minimum(np.maximum(a, self.clip[0]), self.clip[1])  # np.clip, minus its wrapper
        command = self.offset + self.scale * a
        if self.target_clip is not None:
            command = np.minimum(np.maximum(command, self.target_clip[0]), self.target_clip[1])
        return command


def action_map(cfg: PolicyConfig) -> ActionMap:
    names = list(cfg.joint_names)
    default = np.asarray(cfg.default_pos, dtype=np.float64)
    offset = cfg.action_offset
    if offset is None:
        offset = "default" if cfg.control == "position" else "zero"
    if offset == "default":
        off = default
    elif offset == "zero":
        off = np.zeros(len(names))
    else:
        off = np.asarray(offset, dtype=np.float64)
    clip = None if cfg.action_clip is None else bounds(cfg.action_clip, "action_clip", cfg.name or "config")
    target = None
    if cfg.target_clip is not None:
        b = np.asarray(cfg.target_clip, dtype=np.float64)
        target = (b[:, 0].copy(), b[:, 1].copy())
    return ActionMap(order_index(cfg.action_joint_names, names), np.asarray(cfg.action_scale, dtype=np.float64),
                     off, clip, target)  # fmt: skip


@dataclass(frozen=True)
class ObsNormalizer:
    mean: np.ndarray  # float32, like the networks that learned it
    denom: np.ndarray  # std + eps
    clip: float | None

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = (obs - self.mean) / self.denom
        if self.clip is not None:
            x = np.minimum(np.maximum(x, -self.clip), self.clip)
        return x


def load_normalizer(d: dict, size: int, source: str = "config") -> ObsNormalizer:
    """The normaliser of a config's `obs_normalizer` table, checked against the observation size."""
    where = f"{source}: field 'obs_normalizer'"
    arrays = d
    if "file" in d:
        path = Path(d["file"])
        if not path.is_file():
            raise ConfigError(f"{where}: file {path} not found")
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError) as err:
            raise ConfigError(f"{where}: {path} is not a readable .npz: {err}") from None
        if "mean" not in arrays or ("std" not in arrays and "var" not in arrays):
            raise ConfigError(f"{where}: {path} needs arrays 'mean' and 'std' (or 'var'); it has {sorted(arrays)}")
    mean = np.asarray(arrays["mean"], dtype=np.float64).ravel()
    std = np.sqrt(np.asarray(arrays["var"], dtype=np.float64)).ravel() if "std" not in arrays else (
        np.asarray(arrays["std"], dtype=np.float64).ravel())  # fmt: skip
    for name, arr in (("mean", mean), ("std", std)):
        if arr.size != size:
            raise ConfigError(f"{where}: {name} has {arr.size} values, the observation has {size}")
    eps = float(d.get("eps", 0.01))
    denom = std + eps
    if not np.all(denom > 0):
        raise ConfigError(f"{where}: std + eps must be > 0 for every entry")
    clip = d.get("clip")
    return ObsNormalizer(mean.astype(np.float32), denom.astype(np.float32), None if clip is None else float(clip))
