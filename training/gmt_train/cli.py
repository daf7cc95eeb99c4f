"""`gmt-train`: headless GMT training. Each command registers itself from the module it runs;
heavy imports (torch, MuJoCo, the environment) happen on use."""

from __future__ import annotations

import argparse
import os
import sys

# Top-level modules of the `train` extra (pyproject.toml), which a runtime-only install lacks.
TRAIN_EXTRA = frozenset({"torch", "tensorboard", "ray", "rsl_rl", "tensordict"})


def build_parser() -> argparse.ArgumentParser:
    from gmt_train import (
        ablation,
        checkpoint_eval,
        curves,
        data_curation,
        env_bench,
        model_card,
        onnx_export,
        speed_study,
        student,
        teacher,
    )

    parser = argparse.ArgumentParser(prog="gmt-train", description="Headless GMT training for the Unitree G1")
    sub = parser.add_subparsers(dest="command", required=True)
    for register in (
        env_bench.register,
        data_curation.register,
        teacher.register,
        student.register,
        checkpoint_eval.register,
        ablation.register,
        speed_study.register,
        curves.register,
        model_card.register,
        onnx_export.register,
    ):
        register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    # Idle OpenMP threads sleep instead of spinning: on a shared 2-core machine a spinning waiter
    # holds the core the other update thread needs (the update took 2-7x longer, see docs/benchmarks.md).
    # Set before torch is first imported; an explicit OMP_WAIT_POLICY wins.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as err:
        print(f"gmt-train: error: {err}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as err:
        missing = (err.name or "").split(".")[0]
        if missing not in TRAIN_EXTRA:
            raise
        print(
            f"gmt-train: error: `gmt-train {args.command}` needs {missing}, which comes with the training extra: "
            "pip install -e '.[train]' (from a clone) or pip install 'gmt-play[train]'",
            file=sys.stderr,
        )
        return 2


if __name__ == "__main__":
    sys.exit(main())
