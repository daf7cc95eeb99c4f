"""Policy configuration: the observation spec and the control constants a policy was trained with.

Comes from the policy file's metadata (this project's ONNX files, mjlab ONNX files), from a policy
config file (TOML or JSON) or from a built-in name (`gmt`, `mjlab`). See docs/policy_config.md.
"""

from __future__ import annotations

import json
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from gmt_play.policy.control import check_config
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
