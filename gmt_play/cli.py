"""`gmt-play` command line. Each command group registers itself; heavy imports happen on use."""

from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    from gmt_play.evaluation import atlas_cli, check_cli
    from gmt_play.evaluation import cli as eval_cli
    from gmt_play.motion import cli as motion_cli
    from gmt_play.retarget import cli as retarget_cli
    from gmt_play.robot import cli as robot_cli
    from gmt_play.server import cli as serve_cli
    from gmt_play.sim import cli as sim_cli
    from gmt_play.viewer import cli as view_cli

    parser = argparse.ArgumentParser(prog="gmt-play", description="General Motion Tracking for the Unitree G1")
    sub = parser.add_subparsers(dest="command", required=True)
    for register in (
        robot_cli.register,
        motion_cli.register,
        view_cli.register,
        sim_cli.register,
        eval_cli.register,
        check_cli.register,
        atlas_cli.register,
        serve_cli.register,
        retarget_cli.register,
    ):
        register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except (ValueError, FileNotFoundError, KeyError) as err:
        print(f"gmt-play: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
