"""`gmt-train evaluate`: teacher or student checkpoints on a run config's clips, in the training
environment (privileged observations for a teacher), deterministic actions, no randomisation, every
clip from its first frame, with the runtime's metrics (`env_eval.evaluate`). For comparing
checkpoints of a run, or two runs, before one is distilled or exported; an exported policy is
evaluated by `gmt-play eval`."""

from __future__ import annotations

import json
import sys
from pathlib import Path

SPLITS = ("train", "holdout")


def load_checkpoint(path: Path):
    """(policy function on its observation group, group, samples) of a teacher or student checkpoint:
    a teacher's carries the Adaptive Sampling state, a student's does not."""
    import torch

    from gmt_train.networks import ModelConfig, Student
    from gmt_train.student import teacher_from_state
    from gmt_train.teacher import device

    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint")
    state = torch.load(path, map_location=device(), weights_only=False)
    if "sampler" in state or "sampler_c" in state:
        model, _, meta = teacher_from_state(state)
        return model.mean, "teacher", meta["samples"]
    student = Student(ModelConfig.from_dict(state["model_config"])).to(device())
    student.load_state_dict(state["model"])
    student.eval()
    return (lambda obs: student(obs)[0]), "student", int(state.get("samples", 0))


def evaluate_checkpoints(checkpoints: list[Path], config: str, splits=SPLITS, clips: list[str] | None = None,
                         seconds: float = 20.0, rollouts: int = 1, mirrored: bool = False) -> list[dict]:  # fmt: skip
    """One row per checkpoint and split: the aggregate metrics and the per-clip ones."""
    import torch

    from gmt_train.env_eval import evaluate
    from gmt_train.run_config import load_run_config
    from gmt_train.teacher import split_data

    cfg = load_run_config(config)
    train, held = split_data(cfg)
    by_split = {"train": [m for m in train if mirrored or not m.name.endswith("~mirror")], "holdout": held}
    rows = []
    for path in checkpoints:
        fn, group, samples = load_checkpoint(path)
        for split in splits:
            motions = [m for m in by_split[split] if not clips or any(c in m.name for c in clips)]
            if not motions:
                continue
            with torch.no_grad():
                result = evaluate(fn, motions, cfg.env, group, seconds, rollouts=rollouts)
            rows.append({"checkpoint": str(path), "group": group, "samples": samples, "split": split,
                         "clips": len(motions), "rollouts": rollouts, "seconds": seconds,
                         "aggregate": result["aggregate"], "per_clip": result["clips"]})  # fmt: skip
            a = result["aggregate"]
            print(f"{path} ({group}, {samples / 1e6:.2f}M samples) {split}: {len(motions)} clips x {rollouts}, "
                  f"completion {a['completion']:.3f}, success {a['success']:.3f}, E_mpkpe {a['E_mpkpe']:.1f} mm, "
                  f"E_mpjpe {a['E_mpjpe']:.4f} rad", file=sys.stderr, flush=True)  # fmt: skip
    return rows


def register(sub) -> None:
    e = sub.add_parser("evaluate", help="teacher or student checkpoints on a run config's clips (training env)")
    e.add_argument("checkpoints", nargs="+", type=Path, help="teacher_last.pt / student_last.pt files")
    e.add_argument("--config", required=True, help="the run config whose data, held-out clips and env to use")
    e.add_argument("--split", choices=[*SPLITS, "both"], default="both")
    e.add_argument("--clips", nargs="*", default=None, help="only clips whose name contains one of these")
    e.add_argument("--seconds", type=float, default=20.0, help="episode length (s)")
    e.add_argument(
        "--rollouts",
        type=int,
        default=1,
        help="rollouts per clip; more than 1 perturbs the starts like training's initialisation",
    )
    e.add_argument("--mirrored", action="store_true", help="the training split's mirrored clips too")
    e.add_argument("--json", action="store_true", help="print the rows as JSON on stdout")
    e.set_defaults(func=_evaluate)


def _evaluate(args) -> int:
    splits = SPLITS if args.split == "both" else (args.split,)
    rows = evaluate_checkpoints(args.checkpoints, args.config, splits, args.clips, args.seconds, args.rollouts,
                                args.mirrored)  # fmt: skip
    if args.json:
        print(json.dumps(rows, indent=2))
    return 0
