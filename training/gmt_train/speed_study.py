"""`gmt-train speed-study`: learning per wall-clock minute of training settings on this machine.

Each candidate is the base run config with some keys overridden (epochs, minibatches, envs, steps
per env, widths, ...). Each trains from scratch, alone, for the same wall time (iteration time:
collection + update, as progress.csv sums it); snapshots of the teacher are kept in memory at even
fractions of that time and evaluated afterwards on the training clips (from each clip's first
frame, deterministic), so evaluation never counts as training time. Output: a markdown table, a
JSON file of every measurement, and a curve of E_mpjpe and completion against wall-clock minutes.
"""

from __future__ import annotations

import contextlib
import copy
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from gmt_train.run_config import DEFAULT_OUT_DIR, RunConfig, load_run_config, run_config_from_dict, tomllib


@dataclass
class Candidate:
    name: str
    overrides: dict = field(default_factory=dict)


def load_candidates(path: str) -> tuple[str | None, list[Candidate]]:
    """`base` (a run config path, relative to the file) and [[candidates]] tables with `name` and
    `overrides` (nested like a run config)."""
    p = Path(path)
    d = tomllib.loads(p.read_text())
    if not d.get("candidates"):
        raise ValueError(f"{p}: field 'candidates': expected at least one [[candidates]] table")
    out = []
    for i, c in enumerate(d["candidates"]):
        if "name" not in c:
            raise ValueError(f"{p}: candidates[{i}]: field 'name' is missing")
        out.append(Candidate(c["name"], c.get("overrides", {})))
    base = d.get("base")
    return (str((p.parent / base).resolve()) if base else None), out


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(a[k], v) if isinstance(v, dict) and isinstance(a.get(k), dict) else v
    return out


def candidate_config(base: RunConfig, cand: Candidate, out_dir: str) -> RunConfig:
    d = _merge(base.to_dict(), cand.overrides)
    d.update(name=f"{base.name}_speed_{cand.name}", out_dir=out_dir, eval_every=0, total_samples=10**12)
    return run_config_from_dict(d, f"candidate {cand.name}")


def train_for(cfg: RunConfig, minutes: float, snapshots: int) -> tuple[list[dict], dict]:
    """Train from scratch for `minutes` of iteration time; model copies at each 1/snapshots of it."""
    from gmt_train.teacher import train_teacher

    marks = [minutes * 60 * (k + 1) / snapshots for k in range(snapshots)]
    taken: list[dict] = []
    wall = [0.0]

    def hook(it: int, samples: int, row: dict, model) -> bool:
        wall[0] += row["time/collect_s"] + row["time/update_s"]
        while marks and wall[0] >= marks[0]:
            marks.pop(0)
            taken.append({"wall_s": wall[0], "samples": samples, "iteration": it,
                          "model": copy.deepcopy(model).cpu().eval()})  # fmt: skip
            print(f"  snapshot at {wall[0] / 60:.1f} min, {samples / 1e6:.2f}M samples", file=sys.stderr, flush=True)
        return bool(marks)

    t = time.time()
    with contextlib.redirect_stdout(sys.stderr):  # progress lines; stdout stays pure JSON for --json
        out = train_teacher(cfg, resume=False, on_iteration=hook)
    return taken, {"samples": out["samples"], "iterations": out["iterations"], "elapsed_s": time.time() - t,
                   "samples_per_s": out["samples"] / max(wall[0], 1e-9)}  # fmt: skip


def run(base_path: str | None, candidates: list[Candidate], minutes: float, snapshots: int, out_dir: str,
        only: list[str] | None = None) -> list[dict]:  # fmt: skip
    from gmt_train.env_eval import evaluate
    from gmt_train.teacher import split_data

    base = load_run_config(base_path)
    results = []
    for cand in candidates:
        if only and cand.name not in only:
            continue
        cfg = candidate_config(base, cand, out_dir)
        print(f"== candidate {cand.name}: {minutes:g} min from scratch ({cand.overrides})", file=sys.stderr, flush=True)
        taken, summary = train_for(cfg, minutes, snapshots)
        train, _ = split_data(cfg)
        curve = []
        for snap in taken:
            ev = evaluate(snap["model"].mean, train, cfg.env, "teacher", cfg.eval_seconds)
            curve.append({k: snap[k] for k in ("wall_s", "samples", "iteration")} | ev["aggregate"]
                         | {"completed": sum(c["success"] > 0 for c in ev["clips"]), "clips": len(ev["clips"])})  # fmt: skip
            print(f"  {snap['wall_s'] / 60:5.1f} min: E_mpjpe {ev['aggregate']['E_mpjpe']:.4f}, completion "
                  f"{ev['aggregate']['completion']:.0%}", file=sys.stderr, flush=True)  # fmt: skip
        results.append({"candidate": cand.name, "overrides": cand.overrides, **summary, "curve": curve})
    return results


def table(results: list[dict], minutes: float) -> str:
    lines = [f"Each candidate trained from scratch for {minutes:g} min of iteration time, alone on the machine; "
             "evaluated on the training clips from each clip's first frame (errors over the frames tracked "
             "before a fall, so read them beside completion).", "",
             "| candidate | overrides | wall (min) | samples/s | samples | E_mpjpe (rad) | E_mpkpe (mm) | completion | clips completed |",
             "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in results:
        last = r["curve"][-1] if r["curve"] else {}
        ov = ", ".join(f"{k}={v}" for k, v in _flat(r["overrides"]).items()) or "—"
        lines.append(f"| {r['candidate']} | {ov} | {last.get('wall_s', 0) / 60:.1f} | {r['samples_per_s']:.0f} | "
                     f"{last.get('samples', r['samples']) / 1e6:.2f}M | "
                     f"{last.get('E_mpjpe', float('nan')):.4f} | {last.get('E_mpkpe', float('nan')):.1f} | "
                     f"{last.get('completion', float('nan')):.0%} | {last.get('completed', 0)}/{last.get('clips', 0)} |")  # fmt: skip
    return "\n".join(lines)


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def plot(results: list[dict], out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for r in results:
        m = [p["wall_s"] / 60 for p in r["curve"]]
        axes[0].plot(m, [p["E_mpjpe"] for p in r["curve"]], marker="o", label=r["candidate"])
        axes[1].plot(m, [p["completion"] for p in r["curve"]], marker="o", label=r["candidate"])
    axes[0].set(xlabel="training wall time (min)", ylabel="E_mpjpe (rad)",
                title="joint error (frames tracked before a fall)")  # fmt: skip
    axes[1].set(xlabel="training wall time (min)", ylabel="completion", title="completion from the first frame")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(args) -> int:
    base, cands = load_candidates(args.candidates)
    results = run(args.config or base, cands, args.minutes, args.snapshots, args.runs_root, args.only)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    saved = out / "speed_study.json"
    if saved.exists():  # candidates run one at a time (--only) add to the earlier ones, in file order
        fresh = {r["candidate"]: r for r in results}
        earlier = {r["candidate"]: r for r in json.loads(saved.read_text())}
        merged = {**earlier, **fresh}
        results = [merged[c.name] for c in cands if c.name in merged]
    (out / "speed_study.json").write_text(json.dumps(results, indent=1))
    (out / "speed_study.md").write_text(table(results, args.minutes) + "\n")
    plot(results, out / "speed_study.png")
    print(table(results, args.minutes), file=sys.stderr)
    if args.json:
        print(json.dumps(results, indent=2))
    return 0


def register(sub) -> None:
    ss = sub.add_parser("speed-study", help="learning per wall-clock minute of training settings (equal wall time)")
    ss.add_argument("candidates", help="TOML with `base` and [[candidates]] name + overrides")
    ss.add_argument("--config", default=None, help="base run config (default: the file's `base`)")
    ss.add_argument("--minutes", type=float, default=10.0, help="training wall time per candidate")
    ss.add_argument("--snapshots", type=int, default=4, help="evaluations along the way")
    ss.add_argument("--only", nargs="*", default=None, help="candidate names to run")
    ss.add_argument("--runs-root", default=DEFAULT_OUT_DIR, help="where candidates' run folders go")
    ss.add_argument("--out", required=True, help="folder for speed_study.{md,json,png}")
    ss.add_argument("--json", action="store_true", help="print the results as JSON on stdout")
    ss.set_defaults(func=main)
