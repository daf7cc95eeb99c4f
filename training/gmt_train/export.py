"""Export a student (or teacher) checkpoint to ONNX with the metadata gmt-play reads, and two
outputs: `actions` (the action mean) and `gating` (MoE gating weights)."""

from __future__ import annotations

from pathlib import Path

import torch

from gmt_play.obs.builtin import gmt_play_spec, gmt_play_teacher_spec
from gmt_play.policy.config import from_preset
from gmt_play.policy.metadata import write_metadata
from gmt_train.models import ExportedPolicy, ModelConfig, MoEActor, RunningNorm
from gmt_train.run_config import RunConfig, _build


def load_exportable(ckpt: Path) -> tuple[ExportedPolicy, ModelConfig, RunConfig, str]:
    state = torch.load(ckpt, map_location="cpu", weights_only=False)
    mcfg = ModelConfig.from_dict(state["model_config"])
    run_cfg = _build(RunConfig, state["run_config"], str(ckpt))
    sd = state["model"]
    actor = MoEActor(mcfg)
    norm = RunningNorm(mcfg.obs_dim)
    if any(k.startswith("actor_norm.") for k in sd):  # a teacher (ActorCritic) checkpoint
        kind = "teacher"
        norm.load_state_dict({k[len("actor_norm.") :]: v for k, v in sd.items() if k.startswith("actor_norm.")})
        actor.load_state_dict({k[len("actor.") :]: v for k, v in sd.items() if k.startswith("actor.")})
    else:
        kind = "student"
        norm.load_state_dict({k[len("norm.") :]: v for k, v in sd.items() if k.startswith("norm.")})
        actor.load_state_dict({k[len("actor.") :]: v for k, v in sd.items() if k.startswith("actor.")})
    return ExportedPolicy(norm, actor).eval(), mcfg, run_cfg, kind


def export_onnx(ckpt: str | Path, out: str | Path, name: str | None = None) -> Path:
    """Students get the `gmt-play` spec. Teachers get `gmt-play-teacher`: in sim-to-sim their privileged
    inputs are read from the simulator at nominal dynamics (they cannot run on hardware)."""
    policy, mcfg, run_cfg, kind = load_exportable(Path(ckpt))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    o = run_cfg.env.obs
    if kind == "teacher":
        spec = gmt_play_teacher_spec(next_frame=o.next_frame, window_offsets=o.window_offsets())
    else:
        spec = gmt_play_spec(next_frame=o.next_frame, window_offsets=o.window_offsets(), history=o.history)
    torch.onnx.export(policy, torch.zeros(1, mcfg.obs_dim), str(out), input_names=["obs"],
                      output_names=["actions", "gating"], dynamo=False, opset_version=17)  # fmt: skip
    cfg = from_preset("gmt", spec.name)
    cfg.gating_output = "gating" if mcfg.moe else None
    cfg.name = name or out.stem
    cfg.extra = {"trained_with": "gmt-train", "experts": mcfg.experts if mcfg.moe else 0}
    write_metadata(out, cfg, spec)
    return out
