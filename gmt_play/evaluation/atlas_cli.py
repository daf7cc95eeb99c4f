"""`gmt-play atlas`: run a library through a Mixture-of-Experts policy and map what each expert does."""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict
from pathlib import Path


def register(sub) -> None:
    from gmt_play.sim.cli import add_disturbance_args, add_policy_args

    p = sub.add_parser("atlas", help="the expert atlas of a MoE policy over a motion library; writes index.html")
    add_policy_args(p)
    p.add_argument("--motions", nargs="*", default=[], help="motion files, folders or manifests")
    p.add_argument("--out", required=True, help="output folder: index.html and atlas.json")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--duration", type=float, default=None, help="cap each clip at this many seconds")
    p.add_argument("--playground-url", default="/", help="where the page's deep links point (default: /)")
    add_disturbance_args(p)
    p.set_defaults(func=_atlas)


def library(paths: list[str]) -> list[tuple[str | None, str]]:
    """(file, clip name) for every clip: names as the playground lists them (a manifest's `name`,
    a folder clip's path below the folder, a file's stem)."""
    from gmt_play.motion.dataset import expand

    return [(str(e.path), e.name) for e in expand(paths)] or [(None, "baked motion")]


def run_atlas(
    policy: str, motions: list[str], out: str | Path, *, config: str | None = None, spec: str | None = None,
    robot_xml: str | None = None, fps: float | None = None, options=None, workers: int = 1,
    playground_url: str = "/", progress: bool = True,
) -> dict:  # fmt: skip
    """Run every clip once (the eval's runner) and write `out/index.html` and `out/atlas.json`."""
    from gmt_play.evaluation.atlas import build_atlas, check_gating, clips_from_results
    from gmt_play.evaluation.atlas_page import write_atlas
    from gmt_play.evaluation.runner import EvalJob, EvalSetup, run_jobs
    from gmt_play.sim.options import SimOptions

    check_gating(policy, config, spec)  # before any worker starts: a clear error, not one per clip
    clips = library(motions)
    options = options or SimOptions()
    setup = EvalSetup(policy, config, spec, robot_xml, fps)
    jobs = [EvalJob(i, path, options, steps=True) for i, (path, _) in enumerate(clips)]
    t0 = time.perf_counter()
    results = run_jobs(setup, jobs, workers=workers, progress=progress)
    wall = time.perf_counter() - t0
    steps, broken = clips_from_results(results, [name for _, name in clips])
    cfg = {**asdict(setup), "options": options.to_dict(), "workers": workers, "wall_s": round(wall, 2)}
    atlas = build_atlas(steps, policy, playground_url, broken, cfg)
    write_atlas(Path(out), atlas)
    return atlas


def _atlas(args) -> int:
    from gmt_play.sim.cli import options_from_args

    atlas = run_atlas(
        args.policy, args.motions, args.out, config=args.config, spec=args.spec, robot_xml=args.robot_xml,
        fps=args.fps, options=options_from_args(args, args.duration), workers=args.workers,
        playground_url=args.playground_url,
    )  # fmt: skip
    out = Path(args.out)
    size = sum(p.stat().st_size for p in out.iterdir() if p.is_file())
    shares = ", ".join(f"{d['expert']}: {d['share']:.0%}" for d in atlas["dominance"])
    print(
        f"{len(atlas['clips'])} clips, {atlas['steps']} steps, {atlas['experts']} experts "
        f"(argmax share {shares}); {out}/index.html and atlas.json ({size / 1024:.0f} KiB), "
        f"runs {atlas['config']['wall_s']:.1f} s"
    )
    for b in atlas["not_run"]:
        print(f"gmt-play atlas: {b['clip']}: {b['reason']}", file=sys.stderr)
    return 1 if atlas["not_run"] else 0


def load_atlas(folder: str | Path) -> dict:
    """The atlas.json of an atlas folder."""
    path = Path(folder) / "atlas.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no atlas here (expected atlas.json written by gmt-play atlas)")
    return json.loads(path.read_text())
