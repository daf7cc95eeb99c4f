"""`gmt-play eval`: many clips, parallel workers, reports, robustness sweeps."""

from __future__ import annotations

from collections.abc import Sequence


def register(sub) -> None:
    from gmt_play.sim.cli import add_disturbance_args, add_policy_args

    p = sub.add_parser("eval", help="evaluate a policy over many motions; writes report.json/csv/html")
    add_policy_args(p)
    p.add_argument("--motions", nargs="*", default=[], help="motion files, folders or manifests")
    p.add_argument("--split", choices=("train", "holdout"), default=None,
                   help="of a manifest's clips, only those of this split (default: all)")  # fmt: skip
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--duration", type=float, default=None, help="cap each clip at this many seconds")
    p.add_argument("--sweep", nargs="*", default=[], help="name=start:stop:count (friction, mass, delay, push, motor)")
    add_disturbance_args(p)
    p.set_defaults(func=_eval)


def expand_motions(paths: list[str], split: str | None = None, out_dir: str | None = None) -> list[str]:
    """The motion files of `expand_named`."""
    return [path for path, _ in expand_named(paths, split, out_dir)]


def expand_named(
    paths: list[str], split: str | None = None, out_dir: str | None = None
) -> list[tuple[str, str | None]]:
    """(file, name) per clip: files as given (named by their motion); folders and manifests as their
    clips, named as the manifest names them (only `split`'s, when given). A manifest's human clips
    (BVH, MDM) are retargeted as training retargets them, into `out_dir`/retargeted/."""
    from pathlib import Path

    from gmt_play.motion.io import save_motion

    out: list[tuple[str, str | None]] = []
    for p in paths:
        path = Path(p)
        if not (path.is_dir() or path.suffix in (".toml", ".json")):
            out.append((str(path), None))
            continue
        from gmt_play.motion.dataset import load_dataset
        from gmt_play.retarget.dataset import is_human, retarget_entry

        for e in load_dataset(path):
            if split is not None and e.split != split:
                continue
            if not is_human(e):
                out.append((str(e.path), e.name))
            elif out_dir is None:
                raise ValueError(f"{path}: clip {e.name!r} ({e.path.name}) is human motion; retarget it first")
            else:
                target = save_motion(retarget_entry(e), Path(out_dir) / "retargeted" / f"{e.name}.npz")
                out.append((str(target), e.name))
    return out


def _eval(args) -> int:
    import time
    from dataclasses import asdict
    from pathlib import Path

    from gmt_play.evaluation.report import write_reports
    from gmt_play.evaluation.runner import EvalJob, EvalSetup, apply_setting, parse_sweep, run_jobs
    from gmt_play.sim.cli import options_from_args

    setup = EvalSetup(args.policy, args.config, args.spec, args.robot_xml, args.fps)
    clips: Sequence[tuple[str | None, str | None]] = expand_named(args.motions, args.split, args.out) or [(None, None)]
    base = options_from_args(args, args.duration)
    jobs = [EvalJob(i, m, base, name=n) for i, (m, n) in enumerate(clips)]
    for key, values in parse_sweep(args.sweep).items():
        for v in values:
            for m, n in clips:
                jobs.append(EvalJob(len(jobs), m, apply_setting(base, key, v), label=f"{key}={v:g}", name=n))
    t0 = time.perf_counter()
    results = run_jobs(setup, jobs, workers=args.workers)
    wall = time.perf_counter() - t0
    config = {**asdict(setup), "options": base.to_dict(), "workers": args.workers, "sweep": args.sweep,
              "wall_s": wall, "clips_per_min": len(jobs) / wall * 60}  # fmt: skip
    report = write_reports(Path(args.out), results, config)
    agg = report["aggregate"]
    print(
        f"{len(jobs)} runs in {wall:.1f} s; success {agg.get('success', 0):.0%}, "
        f"E_mpkpe {agg.get('E_mpkpe', float('nan')):.1f} mm, E_mpjpe {agg.get('E_mpjpe', float('nan')):.4f} rad"
    )
    print(f"reports in {args.out}/report.(json|csv|html)")
    return _report_errors(results)


def _report_errors(results) -> int:
    """1 when any clip could not be loaded or run (the report covers the others), else 0."""
    import sys

    broken = [r for r in results if r.error]
    for r in broken:
        label = f" [{r.label}]" if r.label else ""
        print(f"gmt-play eval: {r.motion}{label}: {r.error}", file=sys.stderr)
    if broken:
        print(f"gmt-play eval: {len(broken)} of {len(results)} runs failed to load or run", file=sys.stderr)
    return 1 if broken else 0
