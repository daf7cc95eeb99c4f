"""`gmt-play retarget IN --out OUT`: a human motion file (MDM / HumanML3D .npy, BVH, ...) to a G1 clip.

`register(sub)` adds the command to gmt-play's parser; heavy imports happen in the handler.
"""

from __future__ import annotations

import argparse


def register(sub) -> None:
    p = sub.add_parser(
        "retarget",
        help="retarget a human motion file (MDM/HumanML3D .npy, BVH) to the G1",
        description="Scale a human clip to the G1 per bone, hold its foot contacts, solve per-frame IK "
        "and write a G1 motion (format by OUT's extension: .npz native, .pkl GMT, .csv G1).",
    )
    p.add_argument("input", metavar="IN", help="human motion file")
    p.add_argument("--out", required=True, metavar="OUT", help="output motion file (.npz, .pkl or .csv)")
    p.add_argument("--sample", type=int, default=None, metavar="K", help="sample index in an MDM results file")
    p.add_argument("--repetition", type=int, default=None, metavar="R", help="repetition index in an MDM results file")
    p.add_argument("--fps", type=float, default=50.0, metavar="N", help="output frame rate (default 50)")
    p.add_argument("--dof", type=int, choices=[23, 29], default=23, help="joint set of the output (default 23)")
    p.add_argument("--report", default=None, metavar="REPORT.json", help="write the quality report as JSON")
    p.set_defaults(func=_retarget)


def _existing_folder(option: str, path: str) -> None:
    """Outputs go only where the user pointed, into a folder that exists: a typo in a path must
    not create a directory tree somewhere unexpected. Checked before the (slow) retarget."""
    from pathlib import Path

    folder = Path(path).parent
    if not folder.is_dir():
        what = "is not a folder" if folder.exists() else "does not exist"
        raise ValueError(f"{option} {path}: the folder {folder} {what} (create it first)")


def _retarget(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    _existing_folder("--out", args.out)
    if args.report:
        _existing_folder("--report", args.report)

    from gmt_play.motion.io import save_motion
    from gmt_play.retarget.retarget import retarget

    try:
        from gmt_play.retarget.formats import load_human
    except ImportError as err:  # the readers ship separately
        raise ValueError(f"reading human motion files needs gmt_play.retarget.formats ({err})") from None
    options = {k: v for k, v in (("sample", args.sample), ("repetition", args.repetition)) if v is not None}
    try:
        human = load_human(args.input, **options)
    except TypeError as err:  # an option the file's reader does not take (e.g. --sample on a BVH)
        raise ValueError(str(err)) from None
    motion, report = retarget(human, dof=args.dof, fps=args.fps)
    out = save_motion(motion, args.out)
    q = report.to_dict()
    print(
        f"wrote {out}: {motion.num_frames} frames at {motion.fps:g} fps ({motion.joint_set}), "
        f"{q['frames_per_s']:.0f} frames/s"
    )
    source = q["extra"]
    print(
        f"  tracking {q['position_error_mean_mm']:.1f} mm mean / {q['position_error_max_mm']:.1f} max, "
        f"foot skating {q['foot_skating_mean_cm_s']:.2f} cm/s (source {source['source_foot_skating_cm_s']:.2f}), "
        f"penetration {q['penetration_mm']:.2f} mm, joint-limit hits {q['joint_limit_hits']}, "
        f"self-collision frames {q['self_collision_frames']} (source {source['source_self_collision_frames']}), "
        f"jerk {q['jerk_mean']:.0f} rad/s³"
    )
    if args.report:
        path = Path(args.report)
        path.write_text(json.dumps(q, indent=2, default=str) + "\n")
        print(f"  report: {path}")
    return 0
