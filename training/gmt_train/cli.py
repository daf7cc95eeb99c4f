"""`gmt-train`: headless GMT training (environment benchmark, data curation; teacher and student runs)."""

from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gmt-train", description="Headless GMT training for the Unitree G1")
    sub = p.add_subparsers(dest="command", required=True)
    b = sub.add_parser("bench", help="environment samples/s vs the raw MuJoCo ceiling")
    b.add_argument("--data", nargs="*", default=None, help="dataset folders/manifests (default: shipped motions)")
    b.add_argument("--envs", default="64,256,1024")
    b.add_argument("--workers", default="1,2", help="rollout threads (processes with Ray: see README)")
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
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as err:
        print(f"gmt-train: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
