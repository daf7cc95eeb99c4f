"""`gmt-play play`: one headless sim-to-sim run."""

from __future__ import annotations

import argparse
import json


def add_policy_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--policy", required=True, help="ONNX or TorchScript policy file")
    p.add_argument("--config", default=None, help="policy config: built-in name (gmt, mjlab) or TOML/JSON file")
    p.add_argument("--spec", default=None, help="observation spec: built-in name or TOML/JSON file")
    p.add_argument("--robot-xml", default=None, help="MJCF to use instead of the built-in G1")
    p.add_argument("--fps", type=float, default=None, help="frame rate of CSV motions")


def add_disturbance_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--action-delay", type=float, default=0.0, help="seconds")
    p.add_argument("--friction", type=float, default=None)
    p.add_argument("--mass", type=float, default=0.0, help="kg added to the pelvis")
    p.add_argument("--motor-strength", type=float, default=1.0)
    p.add_argument("--push", type=float, default=0.0, help="random push speed (m/s) every --push-interval s")
    p.add_argument("--push-interval", type=float, default=3.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--failure-frame", choices=["local", "global"], default="local",
                   help="tracking failure: mean key-body error > 0.5 m root-relative (as E_mpkpe) or in the world")  # fmt: skip


def options_from_args(args, duration: float | None = None):
    from gmt_play.metrics import FailureRule
    from gmt_play.sim.options import SimOptions

    return SimOptions(
        duration=duration, action_delay=args.action_delay, friction=args.friction, mass_delta=args.mass,
        motor_strength=args.motor_strength, random_push=args.push,
        random_push_interval=args.push_interval if args.push > 0 else 0.0, seed=args.seed,
        failure=FailureRule(key_body_frame=getattr(args, "failure_frame", "local")),
    )  # fmt: skip


def register(sub) -> None:
    p = sub.add_parser("play", help="run a policy against a motion in MuJoCo, headless")
    add_policy_args(p)
    p.add_argument("--motion", default=None, help="motion file (not for mjlab policies: they carry their own)")
    p.add_argument("--duration", type=float, default=None, help="seconds (default: the motion's length)")
    p.add_argument("--record", default=None, help="write a rerun recording (.rrd)")
    p.add_argument("--dump", default=None, help="write per-step arrays (.npz) for debugging")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_disturbance_args(p)
    p.set_defaults(func=_play)


def _play(args) -> int:
    import time

    from gmt_play.sim.outputs import episode_summary, write_dump, write_recording
    from gmt_play.sim.setup import make_simulator, prepare

    setup = prepare(args.policy, args.motion, args.config, args.spec, args.robot_xml, args.fps)
    sim = make_simulator(setup, options_from_args(args, args.duration))
    t0 = time.perf_counter()
    ep = sim.run()
    wall = time.perf_counter() - t0
    summary = episode_summary(ep, sim)
    summary.update(motion=setup.motion_name, policy=args.policy, wall_s=wall,
                   real_time_factor=len(ep.records) * sim.control_dt / max(wall, 1e-9))  # fmt: skip
    if args.dump:
        write_dump(ep, sim, args.dump)
    if args.record:
        write_recording(ep, sim, args.record, name=setup.motion_name)
    if args.json:
        print(json.dumps(summary, indent=2, default=float))
    else:
        status = "completed" if not ep.failed else f"FAILED ({ep.reason})"
        print(f"{setup.motion_name}: {status}, {summary['steps']} steps, completion {summary['completion']:.0%}")
        for k in ("E_mpkpe", "E_mpjpe", "E_vel", "E_yaw_vel", "global_mpkpe"):
            if k in summary:
                print(f"  {k:<13} {summary[k]:.4f}")
        print(f"  real-time factor {summary['real_time_factor']:.1f}x")
    return 0 if not ep.failed else 1
