"""`gmt-play robot export|info`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gmt_play.robot.mjcf import VARIANTS


def add_robot_args(p: argparse.ArgumentParser, default_variant: str = "g1_23dof") -> None:
    """Flags every command that takes a robot shares."""
    p.add_argument("--variant", choices=sorted(VARIANTS), default=default_variant)
    p.add_argument("--robot-xml", default=None, help="use this MJCF instead of the built-in model")
    p.add_argument("--meshes", default=None, help="Unitree mesh folder for visuals (or $GMT_PLAY_G1_MESHES)")


def register(sub) -> None:
    robot = sub.add_parser("robot", help="the built-in G1 model").add_subparsers(dest="robot_cmd", required=True)
    exp = robot.add_parser("export", help="write a self-contained MJCF")
    exp.add_argument("out", help="output .xml path")
    exp.add_argument("--variant", choices=sorted(VARIANTS), default="g1_23dof")
    exp.add_argument("--preset", default=None, help="control preset (gmt, mjlab); default: the variant's own")
    exp.add_argument("--actuators", choices=["motor", "position", "none"], default=None)
    exp.add_argument("--meshes", default=None, help="include Unitree mesh visuals from this folder")
    exp.add_argument("--self-collision", action=argparse.BooleanOptionalAction, default=None)
    exp.add_argument("--no-floor", action="store_true")
    exp.set_defaults(func=_export)
    info = robot.add_parser("info", help="joints, bodies, masses, key bodies, presets")
    add_robot_args(info)
    info.add_argument("--json", action="store_true")
    info.set_defaults(func=_info)


def _export(args) -> int:
    from gmt_play.robot.mjcf import ModelOptions, build_mjcf

    opts = ModelOptions(
        variant=args.variant, preset=args.preset, actuators=args.actuators, meshes=args.meshes,
        self_collision=args.self_collision, floor=not args.no_floor,
    )  # fmt: skip
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(build_mjcf(opts))
    print(f"wrote {out} ({args.variant})")
    return 0


def _info(args) -> int:
    from gmt_play.robot.mjcf import ModelOptions
    from gmt_play.robot.robot import load_robot, robot_info

    robot = load_robot(args.variant, args.robot_xml, ModelOptions(variant=args.variant, meshes=args.meshes))
    info = robot_info(robot)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f"{info['variant']} ({info['source']}): {len(info['joints'])} joints, mass {info['total_mass']:.3f} kg")
    for j in info["joints"]:
        print(f"  {j['index']:2d} {j['name']:<28} [{j['range'][0]:+.3f}, {j['range'][1]:+.3f}]")
    print("key bodies: " + ", ".join(k["name"] for k in info["key_bodies"]))
    print("presets: " + ", ".join(info["presets"]))
    return 0
