"""Write gmt-play metadata into an ONNX file so that it runs with no extra flags."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

from gmt_play.obs.spec import ObsSpec
from gmt_play.policy.config import PolicyConfig


def config_with_spec(config: PolicyConfig, spec: ObsSpec) -> dict:
    """The config as stored in the file: the spec goes inline, so the file is self-describing."""
    d = replace(config, spec=spec.name, spec_inline=spec.to_dict()).to_dict()
    return d


def write_metadata(
    onnx_path: str | Path, config: PolicyConfig, spec: ObsSpec, extra: dict[str, str] | None = None
) -> None:
    import onnx

    model = onnx.load(str(onnx_path))
    props = {p.key: p.value for p in model.metadata_props}
    props["gmt_play_config"] = json.dumps(config_with_spec(config, spec))
    props["observation_spec"] = spec.name
    props["joint_names"] = ",".join(config.joint_names)
    props["robot_variant"] = config.robot_variant
    if config.gating_output:
        props["gating_output"] = config.gating_output
    props.update(extra or {})
    del model.metadata_props[:]
    for k, v in props.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    onnx.save(model, str(onnx_path))
