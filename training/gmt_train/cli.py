"""`gmt-train`: headless GMT training (environment benchmark, data curation; teacher and student runs)."""

from __future__ import annotations

import argparse
import sys


def _plot(a) -> int:
    from gmt_train import plot

    if len(a.run_dir) == 1:
        print(f"wrote {plot.plot_run(a.run_dir[0], a.out)}")
        return 0
    if not a.out:
        print("gmt-train plot: several runs are overlaid into one file; give --out F.png", file=sys.stderr)
        return 2
    print(f"wrote {plot.plot_compare(a.run_dir, a.out)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gmt-train", description="Headless GMT training for the Unitree G1")
    sub = p.add_subparsers(dest="command", required=True)
    b = sub.add_parser("bench", help="environment samples/s vs the raw MuJoCo ceiling")
    b.add_argument("--data", nargs="*", default=None, help="dataset folders/manifests (default: shipped motions)")
    b.add_argument("--envs", default="64,256,1024")
    b.add_argument("--workers", default="1,2", help="rollout threads (processes with Ray: see docs/training.md)")
    b.add_argument("--steps", type=int, default=30)
    b.add_argument("--backend", choices=["threads", "ray"], default="threads")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=lambda a: __import__("gmt_train.bench", fromlist=["main"]).main(a))
    c = sub.add_parser("curate", help="the paper's two-stage data curation: rule filter, then policy failures")
    c.add_argument("data", nargs="+", help="dataset folders/manifests")
    c.add_argument("--out", required=True, help="write the kept clips as a TOML manifest here")
    c.add_argument("--policy", default=None, help="a trained policy: clips it fails to complete are removed")
    c.add_argument("--config", default=None, help="policy config (for policies without metadata)")
    c.add_argument("--fps", type=float, default=None, help="frame rate of CSV clips")
    c.add_argument("--workers", type=int, default=1)
    c.set_defaults(func=lambda a: __import__("gmt_train.curate", fromlist=["main"]).main(a))
    t = sub.add_parser("teacher", help="PPO teacher with privileged observations and the Motion MoE")
    t.add_argument("--config", default=None, help="run config (TOML/JSON); see training/configs/")
    t.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint instead of resuming")
    t.add_argument("--iterations", type=int, default=None, help="stop after this many iterations of this invocation")
    t.add_argument("--no-moe", action="store_true", help="an MLP of matching parameter count instead of the MoE")
    t.set_defaults(func=_teacher)
    s = sub.add_parser("student", help="DAgger student distilled from a teacher checkpoint")
    s.add_argument("--teacher", required=True, help="teacher checkpoint (runs/<name>/teacher_last.pt)")
    s.add_argument("--config", default=None)
    s.add_argument("--fresh", action="store_true")
    s.add_argument("--iterations", type=int, default=None)
    s.add_argument("--no-moe", action="store_true", help="an MLP student of matching parameter count")
    s.set_defaults(func=_student)
    ab = sub.add_parser("ablate", help="a small version of the paper's ablation table at an equal budget")
    ab.add_argument("--config", default=None, help="base run config")
    ab.add_argument("--samples", type=int, default=2_000_000, help="samples per variant")
    ab.add_argument("--only", nargs="*", default=None, help="variant names to run")
    ab.add_argument("--out", default=None, help="also write the table (markdown) here")
    ab.add_argument(
        "--rollouts", type=int, default=8, help="also evaluate this many perturbed starts per clip (1: off)"
    )
    ab.set_defaults(func=lambda a: __import__("gmt_train.ablate", fromlist=["main"]).main(a))
    su = sub.add_parser("ablate-summary", help="ablation variants over several seeds: mean and spread")
    su.add_argument("prefixes", nargs="*", help="run names of the seeds' base configs, e.g. baseline8 baseline8s2")
    su.add_argument("--row", action="append", metavar="LABEL=RUN[,RUN...]",
                    help="an extra row from named run folders (one per seed), e.g. 'full e_low 0.6=baseline8e60_ablate_full'")  # fmt: skip
    su.add_argument("--only", nargs="+", default=["full", "plain_ppo"], help="variant names")
    su.add_argument("--runs-root", default="training/runs")
    su.add_argument("--out", default=None, help="also write the table (markdown) here")
    su.set_defaults(func=lambda a: __import__("gmt_train.ablate", fromlist=["summary_main"]).summary_main(a))
    ss = sub.add_parser("speed-study", help="learning per wall-clock minute of training settings (equal wall time)")
    ss.add_argument("candidates", help="TOML with `base` and [[candidates]] name + overrides")
    ss.add_argument("--config", default=None, help="base run config (default: the file's `base`)")
    ss.add_argument("--minutes", type=float, default=10.0, help="training wall time per candidate")
    ss.add_argument("--snapshots", type=int, default=4, help="evaluations along the way")
    ss.add_argument("--only", nargs="*", default=None, help="candidate names to run")
    ss.add_argument("--runs-root", default="training/runs", help="where candidates' run folders go")
    ss.add_argument("--out", required=True, help="folder for speed_study.{md,json,png}")
    ss.add_argument("--json", action="store_true", help="print the results as JSON on stdout")
    ss.set_defaults(func=lambda a: __import__("gmt_train.speed_study", fromlist=["main"]).main(a))
    pl = sub.add_parser("plot", help="training curves of a run as a PNG")
    pl.add_argument("run_dir", nargs="+", help="one run (its curves), or several (overlaid; needs --out)")
    pl.add_argument("--out", default=None)
    pl.set_defaults(func=_plot)
    mc = sub.add_parser("card", help="a policy's model card from its run logs, data and a gmt-play eval report")
    mc.add_argument("--run", required=True, help="run folder (runs/<name>) with progress.csv and student/")
    mc.add_argument("--report", required=True, help="report.json written by `gmt-play eval`")
    mc.add_argument("--policy", required=True, help="the exported ONNX the card describes")
    mc.add_argument("--out", required=True, help="where to write the card (policies/<name>.md)")
    mc.add_argument("--notes", default=None, help="markdown appended under 'Known failure modes'")
    mc.add_argument("--world-report", default=None, help="the same eval with --failure-frame global (optional)")
    mc.set_defaults(func=lambda a: __import__("gmt_train.card", fromlist=["main"]).main(a))
    e = sub.add_parser("export", help="student checkpoint -> ONNX with gmt-play metadata (actions, gating)")
    e.add_argument("checkpoint")
    e.add_argument("out")
    e.set_defaults(func=_export)
    return p


def _load(args):
    """The run config, with --no-moe applied (its own run folder: the checkpoints differ in shape)."""
    from dataclasses import replace

    from gmt_train.run_config import load_run_config

    cfg = load_run_config(args.config)
    if getattr(args, "no_moe", False):
        cfg = replace(cfg, name=f"{cfg.name}_no_moe", net=replace(cfg.net, moe=False))
    return cfg


def _teacher(args) -> int:
    from gmt_train.train import train_teacher

    cfg = _load(args)
    print(
        f"gmt-train teacher: run {cfg.run_dir}, {cfg.env.num_envs} envs, {cfg.total_samples / 1e6:.1f}M samples",
        flush=True,
    )
    result = train_teacher(cfg, resume=not args.fresh, max_iterations=args.iterations)
    print(f"done: {result['iterations']} iterations, {result['samples']} samples")
    return 0


def _student(args) -> int:
    from pathlib import Path

    from gmt_train.distill import train_student

    cfg = _load(args)
    result = train_student(cfg, Path(args.teacher), resume=not args.fresh, max_iterations=args.iterations)
    print(
        f"done: {result['iterations']} iterations, imitation loss {result['losses'][-1] if result['losses'] else float('nan'):.4f}"
    )
    return 0


def _export(args) -> int:
    from gmt_train.export import export_onnx

    print(f"wrote {export_onnx(args.checkpoint, args.out)}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as err:
        print(f"gmt-train: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
