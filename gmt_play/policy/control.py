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

import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from gmt_play.policy.config import PolicyConfig

CONTROL_MODES = ("position", "torque")
PER_JOINT = ("default_pos", "kp", "kd", "torque_limit", "action_scale")
NORMALIZER_KEYS = {"mean", "std", "var", "eps", "clip", "file"}


class ConfigError(ValueError):
    pass


def _robot_joints(variant: str) -> tuple[str, ...] | None:
    from gmt_play.robot.mjcf import VARIANTS

    return VARIANTS.get(variant)


def per_joint(value, names: list[str], field: str, source: str, default=None) -> list:
    """One value per joint from a number, a list in `names` order, or a table {name or regex: value}
    (Isaac Lab's style: each joint must match exactly one key, by name or as a full regex match)."""
    n = len(names)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return [float(value)] * n
    if isinstance(value, dict):

        def match(key: str, name: str) -> bool:
            try:
                return key == name or re.fullmatch(key, name) is not None
            except re.error as err:
                raise ConfigError(f"{source}: field '{field}': {key!r} is not a valid pattern: {err}") from None

        out = []
        for name in names:
            hits = [k for k in value if match(k, name)]
            if not hits and default is None:
                raise ConfigError(f"{source}: field '{field}': no entry matches joint {name!r}")
            if len(hits) > 1:  # as Isaac Lab: one key per joint, no precedence rules to remember
                raise ConfigError(f"{source}: field '{field}': joint {name!r} matches both {hits[0]!r} and {hits[1]!r}")
            out.append(value[hits[0]] if hits else default)
        unused = [k for k in value if not any(match(k, m) for m in names)]
        if unused:
            raise ConfigError(f"{source}: field '{field}': {unused[0]!r} matches none of joint_names")
        return out
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f"{source}: field '{field}': expected a number, a list or a table, got {value!r}")
    if len(value) != n:
        raise ConfigError(f"{source}: field '{field}': expected {n} values (one per joint), got {len(value)}")
    return list(value)


def _numbers(values: list, field: str, source: str) -> list[float]:
    bad = [v for v in values if isinstance(v, bool) or not isinstance(v, (int, float))]
    if bad:
        raise ConfigError(f"{source}: field '{field}': expected numbers, got {bad[0]!r}")
    return [float(v) for v in values]


def _bounds(value, field: str, source: str) -> tuple[float, float]:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if value <= 0:
            raise ConfigError(f"{source}: field '{field}': a symmetric bound must be > 0, got {value}")
        return -float(value), float(value)
    if isinstance(value, (list, tuple)) and len(value) == 2 and all(isinstance(v, (int, float)) for v in value):
        lo, hi = float(value[0]), float(value[1])
        if lo <= hi:
            return lo, hi
    raise ConfigError(f"{source}: field '{field}': expected a number b (for ±b) or [lo, hi], got {value!r}")


def _order(field: str, names, cfg: PolicyConfig, robot: tuple[str, ...] | None, source: str) -> None:
    if not isinstance(names, (list, tuple)) or not all(isinstance(n, str) for n in names):
        raise ConfigError(f"{source}: {field}: expected a list of joint names")
    for n in names:
        if robot is not None and n not in robot:
            raise ConfigError(f"{source}: {field}: {n!r} is not a joint of the robot ({cfg.robot_variant})")
    seen = set()
    for n in names:
        if n in seen:
            raise ConfigError(f"{source}: {field}: {n!r} is listed twice")
        seen.add(n)
    if field != "joint_names" and seen != set(cfg.joint_names):
        missing = [n for n in cfg.joint_names if n not in seen]
        extra = [n for n in names if n not in cfg.joint_names]
        raise ConfigError(
            f"{source}: {field}: must order exactly the joints of joint_names"
            + (f"; missing {missing}" if missing else "")
            + (f"; not in joint_names {extra}" if extra else "")
        )


def check_config(cfg: PolicyConfig, source: str) -> None:
    """Validate the joint-related fields and expand per-joint values to lists, naming the field."""
    robot = _robot_joints(cfg.robot_variant)
    if robot is None:
        from gmt_play.robot.mjcf import VARIANTS

        raise ConfigError(f"{source}: field 'robot_variant': {cfg.robot_variant!r}; expected one of {sorted(VARIANTS)}")
    for field in ("joint_names", "action_joint_names", "obs_joint_names"):
        names = getattr(cfg, field)
        if names is not None:
            _order(field, names, cfg, robot, source)
    names = list(cfg.joint_names)
    for field in PER_JOINT:
        setattr(cfg, field, _numbers(per_joint(getattr(cfg, field), names, field, source), field, source))
    if cfg.control not in CONTROL_MODES:
        raise ConfigError(f"{source}: field 'control': {cfg.control!r}; expected one of {list(CONTROL_MODES)}")
    if cfg.action_offset is not None and cfg.action_offset not in ("default", "zero"):
        cfg.action_offset = _numbers(
            per_joint(cfg.action_offset, names, "action_offset", source), "action_offset", source
        )
    if cfg.action_clip is not None:
        _bounds(cfg.action_clip, "action_clip", source)
    if cfg.target_clip is not None:
        pairs = per_joint(cfg.target_clip, names, "target_clip", source, default=[-np.inf, np.inf])
        cfg.target_clip = [list(_bounds(p, f"target_clip ({n})", source)) for p, n in zip(pairs, names)]
    if cfg.obs_normalizer is not None:
        _check_normalizer(cfg.obs_normalizer, source)
    if cfg.control == "torque" and cfg.clip_target_to_range:
        raise ConfigError(f"{source}: field 'clip_target_to_range': joint ranges bound position targets, "
                          "not torques (control = 'torque')")  # fmt: skip


def _check_normalizer(d, source: str) -> None:
    where = f"{source}: field 'obs_normalizer'"
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: expected a table (mean, std or var, eps, clip; or file)")
    unknown = sorted(set(d) - NORMALIZER_KEYS)
    if unknown:
        raise ConfigError(f"{where}: unknown keys {unknown}; known: {sorted(NORMALIZER_KEYS)}")
    if "file" in d:
        if "mean" in d or "std" in d or "var" in d:
            raise ConfigError(f"{where}: give either 'file' or mean/std arrays, not both")
    elif "mean" not in d or ("std" in d) == ("var" in d):
        raise ConfigError(f"{where}: needs 'mean' and one of 'std' or 'var' (or 'file' = an .npz with them)")
    else:
        spread = "std" if "std" in d else "var"
        if len(d["mean"]) != len(d[spread]):
            raise ConfigError(f"{where}: mean has {len(d['mean'])} values, {spread} has {len(d[spread])}")
    eps, clip = d.get("eps", 0.01), d.get("clip")
    if not isinstance(eps, (int, float)) or eps < 0:
        raise ConfigError(f"{where}: eps must be a number >= 0, got {eps!r}")
    if clip is not None and (not isinstance(clip, (int, float)) or clip <= 0):
        raise ConfigError(f"{where}: clip must be a number > 0, got {clip!r}")


# --- runtime -----------------------------------------------------------------------------------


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
    clip = None if cfg.action_clip is None else _bounds(cfg.action_clip, "action_clip", cfg.name or "config")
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
