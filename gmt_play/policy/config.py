"""Policy configuration: the observation spec and the control constants a policy was trained with.

Comes from the policy file's metadata (this project's ONNX files, mjlab ONNX files), from a policy
config file (TOML or JSON) or from a built-in name (`gmt`, `mjlab`). See docs/policy_config.md.
"""

from __future__ import annotations

import json
import re
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from gmt_play.robot.presets import get_preset


@dataclass
class PolicyConfig:
    spec: str  # built-in spec name or path to a spec file; `spec_inline` wins when given
    robot_variant: str
    joint_names: list[str]
    default_pos: list[float]
    kp: list[float]
    kd: list[float]
    torque_limit: list[float]
    action_scale: list[float]
    action_clip: float | None
    physics_dt: float
    decimation: int
    robot_xml: str | None = None
    preset: str | None = None  # model preset (armature, solver, contacts) for the built-in robot
    gating_output: str | None = None
    clip_target_to_range: bool = False  # mjlab clips targets to the joint range; GMT does not
    # Fields for other trainers' conventions (gmt_play/policy/control.py):
    control: str = "position"  # "position": PD on the command as a target; "torque": the command is the torque
    obs_joint_names: list[str] | None = None  # joint order of the observation's joint terms (None: joint_names)
    action_joint_names: list[str] | None = None  # joint order of the policy's outputs (None: joint_names)
    action_offset: str | list[float] | None = None  # "default" | "zero" | per joint; None: by `control`
    target_clip: list | dict | None = None  # per-joint [lo, hi] on the command (Isaac Lab's action clip)
    obs_normalizer: dict | None = None  # mean + std (or var), eps, clip; or file = an .npz of them
    spec_inline: dict | None = None
    name: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def control_dt(self) -> float:
        return self.physics_dt * self.decimation

    def to_dict(self) -> dict:
        return asdict(self)


REQUIRED = ("spec", "robot_variant", "joint_names", "default_pos", "kp", "kd", "torque_limit", "action_scale",
            "physics_dt", "decimation")  # fmt: skip


def from_preset(preset_name: str, spec: str) -> PolicyConfig:
    p = get_preset(preset_name)
    return PolicyConfig(
        spec=spec,
        robot_variant=p.variant,
        joint_names=list(p.joint_names),
        default_pos=list(p.default_pos),
        kp=list(p.kp),
        kd=list(p.kd),
        torque_limit=list(p.torque_limit),
        action_scale=list(p.action_scale),
        action_clip=p.action_clip,
        physics_dt=p.physics_dt,
        decimation=p.decimation,
        preset=p.name,
        clip_target_to_range=p.name == "mjlab",
        name=p.name,
    )


BUILTIN_CONFIGS = {
    "gmt": lambda: from_preset("gmt", "gmt-official"),
    "mjlab": lambda: from_preset("mjlab", "mjlab-tracking"),
}


def config_from_dict(d: dict, source: str) -> PolicyConfig:
    base = dict(BUILTIN_CONFIGS[d["base"]]().to_dict()) if "base" in d else {}
    if "base" in d and d["base"] not in BUILTIN_CONFIGS:
        raise ValueError(f"{source}: field 'base': expected one of {sorted(BUILTIN_CONFIGS)}")
    merged = {**base, **{k: v for k, v in d.items() if k != "base"}}
    if isinstance(merged.get("spec"), dict):  # an inline spec table
        merged["spec_inline"] = merged["spec"]
        merged["spec"] = merged["spec_inline"].get("name", "inline")
    missing = [k for k in REQUIRED if k not in merged]
    if missing:
        raise ValueError(f"{source}: missing fields {missing} (or set base = 'gmt' | 'mjlab' to start from one)")
    known = set(PolicyConfig.__dataclass_fields__)
    unknown = sorted(set(merged) - known)
    if unknown:
        raise ValueError(f"{source}: unknown fields {unknown}; known: {sorted(known)}")
    cfg = PolicyConfig(**merged)
    # Joint orders and per-joint values (a number, a list, or {name or regex: value}), by field name.
    check_config(cfg, source)
    if cfg.physics_dt <= 0 or cfg.decimation < 1:
        raise ValueError(f"{source}: physics_dt must be > 0 and decimation >= 1")
    return cfg


def load_config(name_or_path: str) -> PolicyConfig:
    if name_or_path in BUILTIN_CONFIGS:
        return BUILTIN_CONFIGS[name_or_path]()
    path = Path(name_or_path)
    if not path.is_file():
        raise FileNotFoundError(f"policy config {path} not found (built-in configs: {sorted(BUILTIN_CONFIGS)})")
    text = path.read_text()
    try:
        d = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as err:
        raise ValueError(f"{path}: not valid {'JSON' if path.suffix == '.json' else 'TOML'}: {err}") from None
    if "spec" in d and isinstance(d["spec"], str) and not Path(d["spec"]).is_absolute():
        candidate = path.parent / d["spec"]
        if candidate.exists():
            d["spec"] = str(candidate)
    norm = d.get("obs_normalizer")
    if isinstance(norm, dict) and isinstance(norm.get("file"), str) and not Path(norm["file"]).is_absolute():
        d["obs_normalizer"] = {**norm, "file": str(path.parent / norm["file"])}  # next to the config
    return config_from_dict(d, str(path))


def _floats(s: str) -> list[float]:
    return [float(x) for x in s.split(",")]


def config_from_metadata(meta: dict[str, str], source: str) -> PolicyConfig | None:
    """Recognise this project's ONNX metadata or mjlab's; None when the file carries neither."""
    if "gmt_play_config" in meta:
        d = json.loads(meta["gmt_play_config"])
        return config_from_dict(d, f"{source} (metadata)")
    if "observation_names" in meta and "anchor_body_name" in meta and "joint_names" in meta:
        cfg = from_preset("mjlab", "mjlab-tracking")
        names = meta["joint_names"].split(",")
        from gmt_play.robot.g1_data import JOINTS_23, JOINTS_29

        variant = "g1_29dof" if tuple(names) == JOINTS_29 else "g1_23dof" if tuple(names) == JOINTS_23 else None
        if variant is None:
            raise ValueError(f"{source}: mjlab metadata joint_names fit no G1 joint set: {names}")
        kp, kd = _floats(meta["joint_stiffness"]), _floats(meta["joint_damping"])
        effort = dict(zip(cfg.joint_names, cfg.torque_limit))
        cfg.robot_variant = variant
        cfg.joint_names = names
        cfg.default_pos = _floats(meta["default_joint_pos"])
        cfg.kp, cfg.kd = kp, kd
        cfg.torque_limit = [effort.get(n, 25.0) for n in names]
        cfg.action_scale = _floats(meta["action_scale"])
        cfg.name = "mjlab"
        cfg.extra = {
            "anchor_body_name": meta["anchor_body_name"],
            "body_names": meta.get("body_names", "").split(","),
            "observation_names": meta["observation_names"].split(","),
        }
        return cfg
    return None


# --- validation: joint orders and per-joint values, each error naming its field ---------------------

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


def bounds(value, field: str, source: str) -> tuple[float, float]:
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
    for key in ("joint_names", "action_joint_names", "obs_joint_names"):
        names = getattr(cfg, key)
        if names is not None:
            _order(key, names, cfg, robot, source)
    names = list(cfg.joint_names)
    for key in PER_JOINT:
        setattr(cfg, key, _numbers(per_joint(getattr(cfg, key), names, key, source), key, source))
    if cfg.control not in CONTROL_MODES:
        raise ConfigError(f"{source}: field 'control': {cfg.control!r}; expected one of {list(CONTROL_MODES)}")
    if cfg.action_offset is not None and cfg.action_offset not in ("default", "zero"):
        cfg.action_offset = _numbers(
            per_joint(cfg.action_offset, names, "action_offset", source), "action_offset", source
        )
    if cfg.action_clip is not None:
        bounds(cfg.action_clip, "action_clip", source)
    if cfg.target_clip is not None:
        pairs = per_joint(cfg.target_clip, names, "target_clip", source, default=[-np.inf, np.inf])
        cfg.target_clip = [list(bounds(p, f"target_clip ({n})", source)) for p, n in zip(pairs, names)]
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
