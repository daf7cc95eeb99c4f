"""`gmt-play view PATH...`: replay motion files on the G1 in the browser."""

from __future__ import annotations

import argparse
import signal

from gmt_play.robot.cli import add_robot_args


def register(sub) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "view",
        help="replay motions on the G1 in the browser (viser)",
        description="Replay motion files on the G1 in the browser.",
    )
    p.add_argument("paths", nargs="+", metavar="PATH", help="motion files (.npz, .pkl, .csv)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (0.0.0.0 to serve the network)")
    p.add_argument("--port", type=int, default=8080, help="port (the next free one if taken)")
    p.add_argument("--fps", type=float, default=None, help="frame rate of CSV input (CSV files carry none)")
    add_robot_args(p)
    p.set_defaults(func=_view)


def _view(args: argparse.Namespace) -> int:
    from gmt_play.motion.io import load_motion
    from gmt_play.robot.mjcf import ModelOptions
    from gmt_play.robot.robot import load_robot
    from gmt_play.viewer.app import MotionViewer

    motions = [load_motion(path, fps=args.fps) for path in args.paths]
    robot = load_robot(args.variant, args.robot_xml, ModelOptions(variant=args.variant, meshes=args.meshes))
    # Ctrl-C stops the viewer even where SIGINT was inherited ignored (a script's background job).
    signal.signal(signal.SIGINT, signal.default_int_handler)
    MotionViewer(motions, robot, host=args.host, port=args.port).serve_forever()
    return 0
