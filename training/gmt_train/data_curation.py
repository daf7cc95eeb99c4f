"""`gmt-train curate`: the paper's two-stage data curation.

Stage 1, rules: gmt_play.motion.filter (root roll/pitch beyond thresholds, abnormal root height).
Stage 2, policy: clips a trained policy fails to complete in sim-to-sim (gmt-play eval) are removed.
The kept clips are written as a manifest (paths relative to it), with a report of what was removed.
"""

from __future__ import annotations

import json
import os
from pathlib import Path


def register(sub) -> None:
    c = sub.add_parser("curate", help="the paper's two-stage data curation: rule filter, then policy failures")
    c.add_argument("data", nargs="+", help="dataset folders/manifests")
    c.add_argument("--out", required=True, help="write the kept clips as a TOML manifest here")
    c.add_argument("--policy", default=None, help="a trained policy: clips it fails to complete are removed")
    c.add_argument("--config", default=None, help="policy config (for policies without metadata)")
    c.add_argument("--fps", type=float, default=None, help="frame rate of CSV clips")
    c.add_argument("--workers", type=int, default=1)
    c.set_defaults(func=main)


def main(args) -> int:
    from gmt_play.motion.dataset import expand, load_entry
    from gmt_play.motion.filter import FilterConfig, filter_motion

    entries = expand([Path(p) for p in args.data])
    kept, removed = [], []
    for e in entries:
        try:
            m = load_entry(e, fps=args.fps)
        except ValueError as err:
            removed.append({"clip": str(e.path), "stage": "load", "reason": str(err)})
            continue
        verdict = filter_motion(m, FilterConfig())
        if verdict.passed:
            kept.append(e)
        else:
            removed.append({"clip": str(e.path), "stage": "rules", "reason": "; ".join(verdict.reasons)})
    print(f"stage 1 (rules): {len(kept)} kept, {len(removed)} removed")
    if args.policy:
        from gmt_play.evaluation.runner import EvalJob, EvalSetup, run_jobs
        from gmt_play.sim.options import SimOptions

        jobs = [EvalJob(i, str(e.path), SimOptions()) for i, e in enumerate(kept)]
        results = run_jobs(EvalSetup(args.policy, args.config, fps=args.fps), jobs, workers=args.workers)
        survivors = []
        for e, r in zip(kept, results):
            if r.summary.get("success"):
                survivors.append(e)
            else:
                removed.append({"clip": str(e.path), "stage": "policy", "reason": r.summary.get("reason"),
                                "completion": r.summary.get("completion")})  # fmt: skip
        print(f"stage 2 (policy {Path(args.policy).name}): {len(survivors)} kept, {len(kept) - len(survivors)} removed")
        kept = survivors
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    lines = ["# Curated by gmt-train curate", f"name = {json.dumps(out.stem)}", ""]
    for e in kept:
        rel = os.path.relpath(Path(e.path).resolve(), out.parent.resolve())
        lines += ["[[clips]]", f"path = {json.dumps(rel)}", f"name = {json.dumps(e.name)}",
                  f"weight = {e.weight}", f"category = {json.dumps(e.category)}"]  # fmt: skip
        if e.fps or args.fps:
            lines.append(f"fps = {e.fps or args.fps}")
        lines += [f"{k} = {json.dumps(v)}" for k, v in (("source", e.source), ("licence", e.licence)) if v]
        if e.split != "train":
            lines.append(f"split = {json.dumps(e.split)}")
        lines.append("")
    out.write_text("\n".join(lines))
    report = out.with_suffix(".removed.json")
    report.write_text(json.dumps(removed, indent=2))
    print(f"wrote {out} ({len(kept)} clips) and {report} ({len(removed)} removed)")
    return 0
