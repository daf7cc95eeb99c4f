"""Load a policy file with its config and observation spec, and check they fit together."""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from gmt_play.obs.builtin import BUILTIN_SPECS
from gmt_play.obs.spec import ObsBuilder, ObsSpec, SpecError, spec_from_dict, spec_from_json_dict
from gmt_play.policy.base import Policy
from gmt_play.policy.config import PolicyConfig, config_from_metadata, load_config


class PolicyMismatchError(ValueError):
    pass


@dataclass
class LoadedPolicy:
    policy: Policy
    config: PolicyConfig
    spec: ObsSpec
    kind: str  # "gmt-play", "mjlab", "config"

    @property
    def num_actions(self) -> int:
        return len(self.config.joint_names)


def load_spec(name_or_path: str, inline: dict | None = None) -> ObsSpec:
    if inline is not None:
        return spec_from_json_dict(dict(inline)) if "items" in inline else spec_from_dict(inline, "inline spec")
    if name_or_path in BUILTIN_SPECS:
        return BUILTIN_SPECS[name_or_path]
    path = Path(name_or_path)
    if not path.is_file():
        raise FileNotFoundError(
            f"observation spec {name_or_path!r}: not a built-in ({sorted(BUILTIN_SPECS)}) nor a file"
        )
    text = path.read_text()
    try:
        d = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as err:
        raise SpecError(f"{path}: not valid {'JSON' if path.suffix == '.json' else 'TOML'}: {err}") from None
    return spec_from_dict(d, str(path))


def open_policy(path: str | Path, gating_output: str | None = None) -> Policy:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"policy file {path} not found")
    head = path.read_bytes()[:4]
    if head[:2] == b"PK":  # TorchScript archives are zip files
        from gmt_play.policy.torchscript_policy import TorchScriptPolicy

        return TorchScriptPolicy(path)
    from gmt_play.policy.onnx_policy import OnnxPolicy

    return OnnxPolicy(path, gating_output=gating_output)


def load_policy(
    path: str | Path, config: str | None = None, spec: str | None = None,
    check: Callable[[PolicyConfig], None] | None = None,
) -> LoadedPolicy:  # fmt: skip
    """Open `path` (ONNX or TorchScript); the config comes from --config, else the file's metadata.
    `check` sees the config before any file it names (spec, robot MJCF) is opened, and may raise."""
    policy = open_policy(path)
    cfg = load_config(config) if config else config_from_metadata(policy.metadata, str(path))
    if cfg is None:
        raise PolicyMismatchError(
            f"{path}: the file carries no gmt-play or mjlab metadata; give a policy config with --config "
            "(a built-in name such as 'gmt', or a TOML/JSON file; see docs/policy_config.md)"
        )
    if check is not None:
        check(cfg)
    kind = (
        "mjlab"
        if cfg.name == "mjlab" and not config
        else "gmt-play"
        if "gmt_play_config" in policy.metadata
        else "config"
    )
    from gmt_play.policy.onnx_policy import OnnxPolicy  # onnxruntime itself loads only with a session

    if cfg.gating_output and isinstance(policy, OnnxPolicy):  # TorchScript finds its gating by position
        policy.gating_name = cfg.gating_output
    obs_spec = load_spec(spec or cfg.spec, None if spec else cfg.spec_inline)
    n = len(cfg.joint_names)
    builder = ObsBuilder(obs_spec, n, n)
    check_input(policy, builder, str(path))
    return LoadedPolicy(policy, cfg, obs_spec, kind)


def check_input(policy: Policy, builder: ObsBuilder, source: str) -> None:
    """The spec's size must equal the policy's input; say which terms and sizes were expected."""
    expected = builder.size
    size = getattr(policy, "input_size", None)
    if size is None or size != expected:
        # TorchScript has no declared input size: try a forward pass at the spec's size.
        if hasattr(policy, "module"):
            try:
                out = policy(np.zeros(expected, dtype=np.float32))
                if out.actions.shape[-1] != builder.na:
                    raise PolicyMismatchError(
                        f"{source}: policy returns {out.actions.shape[-1]} actions, config has {builder.na} joints"
                    )
                policy.input_size = expected
                return
            except PolicyMismatchError:
                raise
            except Exception as err:
                raise PolicyMismatchError(
                    f"{source}: the policy does not accept the spec's {expected} inputs "
                    f"({builder.spec.name}: {builder.layout()}): {str(err).splitlines()[0]}"
                ) from None
        raise PolicyMismatchError(
            f"{source}: input size mismatch: the file takes {size} values, spec {builder.spec.name!r} builds "
            f"{expected}: {builder.layout()}"
        )
