"""`gmt-train export`: a student (or teacher) checkpoint to ONNX with the metadata gmt-play reads, and
two outputs: `actions` (the action mean) and `gating` (MoE gating weights)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from gmt_train.run_config import RunConfig, run_config_from_dict

if TYPE_CHECKING:
    from gmt_train.networks import ExportedPolicy, ModelConfig


def load_exportable(ckpt: Path) -> tuple[ExportedPolicy, ModelConfig, RunConfig, str]:
    """The checkpoint's policy as exported (normaliser + actor), its model and run configs, and
    whether it is a teacher or a student checkpoint."""
    import torch

    from gmt_train.networks import ExportedPolicy, ModelConfig, MoEActor, RunningNorm

    state = torch.load(ckpt, map_location="cpu", weights_only=False)
    mcfg = ModelConfig.from_dict(state["model_config"], f"{ckpt}: model_config")
    run_cfg = run_config_from_dict(state["run_config"], f"{ckpt}: run_config")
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
    import torch

    from gmt_play.policy.config import from_preset
    from gmt_play.policy.metadata import write_metadata
    from gmt_train.env.observations import runtime_spec

    policy, mcfg, run_cfg, kind = load_exportable(Path(ckpt))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    o = run_cfg.env.obs
    spec = runtime_spec(kind, o.next_frame, o.window_offsets(), o.history)  # the layout the policy was trained on
    torch.onnx.export(policy, torch.zeros(1, mcfg.obs_dim), str(out), input_names=["obs"],
                      output_names=["actions", "gating"], dynamo=False, opset_version=17)  # fmt: skip
    cfg = from_preset("gmt", spec.name)
    cfg.gating_output = "gating" if mcfg.moe else None
    cfg.name = name or out.stem
    cfg.extra = {"trained_with": "gmt-train", "experts": mcfg.experts if mcfg.moe else 0}
    write_metadata(out, cfg, spec)
    return out


def register(sub) -> None:
    e = sub.add_parser("export", help="student checkpoint -> ONNX with gmt-play metadata (actions, gating)")
    e.add_argument("checkpoint")
    e.add_argument("out")
    e.set_defaults(func=_export)


def _export(args) -> int:
    print(f"wrote {export_onnx(args.checkpoint, args.out)}")
    return 0
