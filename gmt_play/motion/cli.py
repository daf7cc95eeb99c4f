"""`gmt-play motion info|convert|validate|filter`. Heavy imports happen inside the handlers."""

from __future__ import annotations

import argparse


def register(sub) -> None:
    motion = sub.add_parser("motion", help="inspect, convert, validate and filter motion files")
    cmds = motion.add_subparsers(dest="motion_cmd", required=True)

    info = cmds.add_parser("info", help="frame rate, length, joint set, root height range, format")
    info.add_argument("path")
    info.add_argument("--fps", type=float, default=None, help="frame rate for files that store none (G1 CSV)")
    info.add_argument("--json", action="store_true", help="print one JSON object")
    info.set_defaults(func=_info)

    conv = cmds.add_parser(
        "convert", help="convert between formats (by OUT's extension: .npz native, .pkl GMT, .csv G1)"
    )
    conv.add_argument("input")
    conv.add_argument("output")
    conv.add_argument("--fps", type=float, default=None, help="resample to this frame rate")
    conv.add_argument("--in-fps", type=float, default=None, help="frame rate of the input when it stores none (G1 CSV)")
    conv.add_argument(
        "--dof", type=int, choices=[23, 29], default=None, help="joint set of the output (29 -> 23 drops the wrists)"
    )
    conv.add_argument(
        "--format", dest="fmt", default=None, help="output format when the extension does not say (npz, pkl, csv)"
    )
    conv.add_argument("--name", default=None, help="clip name stored in the output")
    conv.set_defaults(func=_convert)

    val = cmds.add_parser("validate", help="check files; list every problem; exit 1 if any")
    val.add_argument("paths", nargs="+", metavar="PATH", help="motion files, folders or manifests")
    val.add_argument("--fps", type=float, default=None, help="frame rate for files that store none (G1 CSV)")
    val.set_defaults(func=_validate)

    filt = cmds.add_parser("filter", help="GMT's rule-based filter (root roll/pitch, root height)")
    filt.add_argument("paths", nargs="+", metavar="PATH", help="motion files, folders or manifests")
    filt.add_argument("--fps", type=float, default=None, help="frame rate for files that store none (G1 CSV)")
    filt.add_argument("--json", action="store_true", help="print one JSON object")
    filt.add_argument("--strict", action="store_true", help="exit 1 when any clip is flagged")
    filt.add_argument("--max-roll", type=float, default=None, help="max |root roll|, rad (default 1.2)")
    filt.add_argument("--max-pitch", type=float, default=None, help="max |root pitch|, rad (default 1.2)")
    filt.add_argument("--min-height", type=float, default=None, help="min root height, m (default 0.35)")
    filt.add_argument("--max-height", type=float, default=None, help="max root height, m (default 1.1)")
    filt.add_argument(
        "--max-rise", type=float, default=None, help="max rise above the median root height, m (default 0.3)"
    )
    filt.add_argument("--max-speed", type=float, default=None, help="max frame-to-frame root speed, m/s (default 10)")
    filt.set_defaults(func=_filter)


def motion_info(motion, path: str, fmt: str) -> dict:
    import numpy as np

    z = motion.root_pos[:, 2]
    return {
        "path": str(path),
        "name": motion.name,
        "format": fmt,
        "fps": motion.fps,
        "fps_source": motion.meta.get("fps_source", "file"),
        "frames": motion.num_frames,
        "duration_s": motion.duration,
        "joint_set": motion.joint_set,
        "dof": motion.dof,
        "root_height": {"min": float(z.min()), "mean": float(z.mean()), "max": float(z.max())},
        "root_travel_xy_m": float(np.linalg.norm(motion.root_pos[-1, :2] - motion.root_pos[0, :2])),
        "bodies": 0 if motion.body_pos is None else int(motion.body_pos.shape[1]),
        "body_names": list(motion.body_names or ()),
        "root_quat_norm_range": motion.meta.get("root_quat_norm_range"),
        "meta": motion.meta,
    }


def _info(args) -> int:
    import json

    from gmt_play.motion.io import detect_format, load_motion

    motion = load_motion(args.path, fps=args.fps)
    info = motion_info(motion, args.path, detect_format(args.path))
    if args.json:
        print(json.dumps(info, indent=2, default=str))
        return 0
    h = info["root_height"]
    print(f"{info['path']}: {info['format']}, clip {info['name']!r}")
    print(f"  fps        {info['fps']:g} ({info['fps_source']})")
    print(f"  frames     {info['frames']} ({info['duration_s']:.2f} s)")
    print(f"  joints     {info['joint_set']} ({info['dof']})")
    print(f"  root z     {h['min']:.3f} .. {h['max']:.3f} m (mean {h['mean']:.3f})")
    print(f"  travel xy  {info['root_travel_xy_m']:.2f} m")
    print(f"  bodies     {info['bodies']}")
    if info["root_quat_norm_range"]:
        lo, hi = info["root_quat_norm_range"]
        print(f"  note       root quaternions normalised (file norms {lo:.3f} .. {hi:.3f})")
    return 0


def _convert(args) -> int:
    from gmt_play.motion.io import load_motion, save_motion
    from gmt_play.motion.motion import resample, to_dof

    motion = load_motion(args.input, fps=args.in_fps, name=args.name)
    if args.dof is not None and args.dof != motion.dof:
        # Body positions came from the old joint set's pose (hands move with the wrists): drop them.
        motion = to_dof(motion, args.dof).copy(body_pos=None, body_names=None)
    if args.fps is not None:
        motion = resample(motion, args.fps)
    out = save_motion(motion, args.output, fmt=args.fmt)
    print(f"wrote {out} ({motion.num_frames} frames at {motion.fps:g} fps, {motion.joint_set})")
    return 0


def _entries(paths: list[str], problems: list):
    """Expand folders/manifests; a path that fails to expand becomes a problem, not an abort."""
    from gmt_play.motion.dataset import load_dataset
    from gmt_play.motion.errors import MotionFormatError

    entries = []
    for p in paths:
        try:
            found = load_dataset(p)
        except MotionFormatError as err:
            problems.append(err)
            continue
        except FileNotFoundError:
            problems.append(MotionFormatError(p, None, "no such file or folder"))
            continue
        if not found:
            problems.append(MotionFormatError(p, None, "folder holds no motion files (.pkl, .npz, .csv)"))
        entries.extend(found)
    return entries


def _check_one(path, fps) -> list:
    """check_file, with anything it did not foresee turned into a problem line: one broken file
    must not hide the report on the others."""
    from gmt_play.motion.errors import MotionFormatError
    from gmt_play.motion.io import check_file

    try:
        return check_file(path, fps=fps)
    except MotionFormatError as err:
        return [err]
    except Exception as err:  # noqa: BLE001 - reported per file, then the next file is checked
        return [MotionFormatError(path, None, f"could not be read ({type(err).__name__}: {err})")]


def _validate(args) -> int:
    problems: list = []
    entries = _entries(args.paths, problems)
    for e in entries:
        found = _check_one(e.path, e.fps if e.fps is not None else args.fps)
        problems.extend(found)
        if not found:
            print(f"ok: {e.path}")
    for p in problems:
        print(p)
    bad_files = len({p.path for p in problems})
    print(f"{len(entries)} files checked, {len(problems)} problems in {bad_files} files")
    return 1 if problems else 0


def _filter(args) -> int:
    import json
    from dataclasses import replace

    from gmt_play.motion.dataset import load_entry
    from gmt_play.motion.errors import MotionFormatError
    from gmt_play.motion.filter import FilterConfig, filter_motion

    overrides = {
        "max_abs_roll": args.max_roll, "max_abs_pitch": args.max_pitch, "min_root_height": args.min_height,
        "max_root_height": args.max_height, "max_rise": args.max_rise, "max_root_speed": args.max_speed,
    }  # fmt: skip
    config = replace(FilterConfig(), **{k: v for k, v in overrides.items() if v is not None})
    errors: list = []
    verdicts = []
    for entry in _entries(args.paths, errors):
        try:
            verdicts.append(filter_motion(load_entry(entry, fps=args.fps), config))
        except MotionFormatError as err:
            errors.append(err)
    flagged = [v for v in verdicts if not v.passed]
    if args.json:
        out = {
            "config": config.__dict__,
            "clips": [v.to_dict() for v in verdicts],
            "flagged": len(flagged),
            "errors": [str(e) for e in errors],
        }
        print(json.dumps(out, indent=2))
    else:
        for v in verdicts:
            print(f"{'PASS' if v.passed else 'FLAG'} {v.name} ({v.source})")
            for r in v.reasons:
                print(f"     - {r}")
        for e in errors:
            print(f"ERROR {e}")
        print(f"{len(flagged)} of {len(verdicts)} clips flagged" + (f", {len(errors)} unreadable" if errors else ""))
    if errors:
        return 1
    return 1 if (args.strict and flagged) else 0


def build_parser() -> argparse.ArgumentParser:
    """A parser with only the motion commands (for tests and scripts)."""
    parser = argparse.ArgumentParser(prog="gmt-play")
    register(parser.add_subparsers(dest="command", required=True))
    return parser
