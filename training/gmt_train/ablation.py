"""`gmt-train ablate`: a small version of the paper's ablation table at an equal sample budget.

Variants (configuration only, no code forks): full (MoE + Adaptive Sampling + next frame and 2 s
window), w/o MoE, w/o Adaptive Sampling, w/o both, next frame only, 2 s window without the next
frame, and the plain-PPO baseline (MLP, uniform sampling, next frame only; the single-clip
calibration's setting). Each teacher is trained for `--samples` from the same seed on the same data, then evaluated
on every training clip from its first frame with the runtime's metrics.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

from gmt_train.run_config import DEFAULT_OUT_DIR, RunConfig, load_run_config

PAPER = {  # AMASS-test E_mpkpe (mm) from the paper, for orientation only
    "full": 42.07, "no_moe": 42.53, "no_adaptive": 43.54, "no_moe_no_adaptive": 44.34,
    "next_frame_only": 46.02, "window_no_next": 49.52, "plain_ppo": None,
}  # fmt: skip


def variants(base: RunConfig) -> dict[str, RunConfig]:
    env, net = base.env, base.net
    no_as = replace(env, sampling=replace(env.sampling, adaptive=False))
    return {
        "full": base,
        "no_moe": replace(base, net=replace(net, moe=False)),
        "no_adaptive": replace(base, env=no_as),
        "no_moe_no_adaptive": replace(base, net=replace(net, moe=False), env=no_as),
        "next_frame_only": replace(base, env=replace(env, obs=replace(env.obs, window_steps=0))),
        "window_no_next": replace(base, env=replace(env, obs=replace(env.obs, next_frame=False))),
        # The baseline the paper's method has to beat at an equal budget: none of its three parts.
        "plain_ppo": replace(
            base,
            net=replace(net, moe=False, hidden=net.plain_hidden or net.hidden),
            env=replace(no_as, obs=replace(env.obs, window_steps=0)),
        ),
    }


def run(base: RunConfig, samples: int, only: list[str] | None = None, rollouts: int = 8) -> list[dict]:
    from gmt_train.env_eval import evaluate
    from gmt_train.model_card import run_summary
    from gmt_train.student import load_teacher
    from gmt_train.teacher import split_data, train_teacher

    rows = []
    for name, cfg in variants(base).items():
        if only and name not in only:
            continue
        cfg = replace(cfg, name=f"{base.name}_ablate_{name}", total_samples=samples, eval_every=0)
        print(f"== ablation variant {name}: {samples / 1e6:.2f}M samples -> {cfg.run_dir}", flush=True)
        out = train_teacher(cfg, resume=True)  # resumes a variant whose checkpoint is short of `samples`
        # Iteration time summed over every invocation that trained this variant, not just this one.
        wall = run_summary(cfg.run_dir / "progress.csv")["wall_s"]
        model = load_teacher(cfg.run_dir / "teacher_last.pt")[0].cpu()  # evaluate() feeds CPU tensors
        train, _ = split_data(cfg)
        ev = evaluate(model.mean, train, cfg.env, "teacher", cfg.eval_seconds)
        if rollouts > 1:  # one clean rollout per clip is a coarse completion: perturbed starts too
            ev["perturbed"] = evaluate(model.mean, train, cfg.env, "teacher", cfg.eval_seconds, rollouts=rollouts)
        # Per clip (which clips fell, and where) next to the checkpoint it measured.
        (cfg.run_dir / "ablate_eval.json").write_text(json.dumps({"samples": out["samples"], **ev}, indent=1))
        perturbed = ev.get("perturbed", {}).get("aggregate", {})
        rows.append({"variant": name, "samples": out["samples"], "wall_s": wall, "params": n_params(model), **ev["aggregate"],
                     "completed": sum(c["success"] > 0 for c in ev["clips"]), "clips": len(ev["clips"]),
                     "per_clip": {c["clip"]: (c["completion"], c["E_mpjpe"]) for c in ev["clips"]},
                     "paper_E_mpkpe": PAPER[name], "rollouts": rollouts,
                     "perturbed_completion": perturbed.get("completion"), "perturbed_success": perturbed.get("success")})  # fmt: skip
        print(json.dumps(rows[-1]), flush=True)
    return rows


def n_params(model) -> int:
    return sum(p.numel() for p in model.actor.parameters())


def table(rows: list[dict], samples: int, clips: int) -> str:
    lines = [f"Ablation at {samples / 1e6:.2f}M samples per variant, {clips} training clips, evaluated from each clip's start",
             "| variant | E_mpkpe (mm) | E_mpjpe (rad) | E_vel (m/s) | E_yaw_vel (rad/s) | completion | clips completed | "
             "perturbed starts: completion, runs completed | actor params | wall (min) | paper E_mpkpe (AMASS-test) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        paper = "—" if r["paper_E_mpkpe"] is None else f"{r['paper_E_mpkpe']:.2f}"
        pert = "—" if r.get("perturbed_completion") is None else \
            f"{r['perturbed_completion']:.0%}, {r['perturbed_success']:.0%} ({r['rollouts']} per clip)"  # fmt: skip
        lines.append(f"| {r['variant']} | {r['E_mpkpe']:.1f} | {r['E_mpjpe']:.4f} | {r['E_vel']:.3f} | {r['E_yaw_vel']:.3f} | "
                     f"{r['completion']:.0%} | {r['completed']}/{r['clips']} | {pert} | {r['params']:,} | {r['wall_s'] / 60:.1f} | {paper} |")  # fmt: skip
    clip_names = list(rows[0].get("per_clip", {})) if rows else []
    if clip_names:  # where each variant fell: completion (and joint error) per clip
        lines += ["", "| clip | " + " | ".join(r["variant"] for r in rows) + " |", "|---" * (len(rows) + 1) + "|"]
        for c in clip_names:
            cells = [f"{r['per_clip'][c][0]:.0%} ({r['per_clip'][c][1]:.3f} rad)" for r in rows]
            lines.append(f"| {c} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


METRICS = ("E_mpkpe", "E_mpjpe", "E_vel", "E_yaw_vel", "completion")


def _saved_eval(path: Path, prefix: str, what: str) -> dict:
    """One run's saved evaluation, tagged with its prefix; a clear error naming the file when absent."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no ablation evaluation {what}")
    return {"prefix": prefix, **json.loads(path.read_text())}


def seed_runs(runs_root: Path, prefixes: list[str], names: list[str]) -> dict[str, list[dict]]:
    """Each variant's saved evaluations (ablate_eval.json), one per seed prefix, in prefix order."""
    out: dict[str, list[dict]] = {}
    for name in names:
        out[name] = []
        for prefix in prefixes:
            path = runs_root / f"{prefix}_ablate_{name}" / "ablate_eval.json"
            out[name].append(_saved_eval(path, prefix, f"for variant {name!r} of run {prefix!r}"))
    return out


def named_runs(runs_root: Path, rows: list[str]) -> dict[str, list[dict]]:
    """Rows given as LABEL=RUN[,RUN...] (run folder names, one per seed): runs of different configs
    (e.g. a variant with one setting changed) in the same table as the ablation's own."""
    out: dict[str, list[dict]] = {}
    for row in rows:
        label, sep, names = row.partition("=")
        if not sep or not label or not names:
            raise ValueError(
                f"--row {row!r}: expected LABEL=RUN[,RUN...], e.g. 'full e_low 0.6=baseline8e60_ablate_full'"
            )
        out[label] = []
        for name in names.split(","):
            path = runs_root / name / "ablate_eval.json"
            out[label].append(_saved_eval(path, name, f"for row {label!r} (run `gmt-train ablate` first)"))
    return out


def seeds_table(runs: dict[str, list[dict]]) -> str:
    """Mean over seeds with the min-max spread, so one lucky or unlucky seed cannot carry the verdict."""
    import numpy as np

    counts = sorted({len(v) for v in runs.values()})
    n = "-".join(map(str, counts))
    lines = [f"Ablation over {n} seed{'s' * (counts[-1] > 1)} per row: mean (min-max); clips completed listed per seed",
             "| variant | samples | E_mpkpe (mm) | E_mpjpe (rad) | E_vel (m/s) | E_yaw_vel (rad/s) | completion | clips completed | "
             "perturbed starts: completion | runs completed |",
             "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    fmt = {"E_mpkpe": ".1f", "E_mpjpe": ".4f", "E_vel": ".3f", "E_yaw_vel": ".3f", "completion": ".0%"}
    for name, evs in runs.items():
        cells = []
        for m in METRICS:
            v = np.array([e["aggregate"][m] for e in evs])
            f = fmt[m]
            cells.append(f"{v.mean():{f}} ({v.min():{f}}-{v.max():{f}})")
        done = ", ".join(f"{sum(c['success'] > 0 for c in e['clips'])}/{len(e['clips'])}" for e in evs)
        samples = "/".join(f"{e['samples'] / 1e6:.2f}M" for e in evs)
        for m in ("completion", "success"):  # over K perturbed starts per clip, where evaluated
            v = np.array([e["perturbed"]["aggregate"][m] if "perturbed" in e else np.nan for e in evs])
            cells.append("—" if np.isnan(v).all() else f"{np.nanmean(v):.0%} ({np.nanmin(v):.0%}-{np.nanmax(v):.0%})")
        lines.append(
            f"| {name} | {samples} | " + " | ".join(cells[:5]) + f" | {done} | " + " | ".join(cells[5:]) + " |"
        )
    first = next(iter(runs.values()))[0]["clips"]
    lines += ["", "| clip (completion per seed) | " + " | ".join(runs) + " |", "|---" * (len(runs) + 1) + "|"]
    for clip in (c["clip"] for c in first):  # by name: rows from other configs may list clips differently
        done = [[{c["clip"]: c["completion"] for c in e["clips"]}.get(clip) for e in evs] for evs in runs.values()]
        cells = [" / ".join("—" if v is None else f"{v:.0%}" for v in row) for row in done]
        lines.append(f"| {clip} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _emit(text: str, out: str | None) -> int:
    print(text)
    if out:
        Path(out).write_text(text + "\n")
    return 0


def summary_main(args) -> int:
    root = Path(args.runs_root)
    runs = seed_runs(root, args.prefixes, args.only) if args.prefixes else {}
    runs.update(named_runs(root, args.row or []))
    if not runs:
        raise SystemExit("ablate-summary: give seed prefixes, --row LABEL=RUN[,RUN...], or both")
    return _emit(seeds_table(runs), args.out)


def main(args) -> int:
    from gmt_train.teacher import split_data

    base = load_run_config(args.config)
    rows = run(base, args.samples, args.only, args.rollouts)
    return _emit(table(rows, args.samples, len(split_data(base)[0])), args.out)


def register(sub) -> None:
    ab = sub.add_parser("ablate", help="a small version of the paper's ablation table at an equal budget")
    ab.add_argument("--config", default=None, help="base run config")
    ab.add_argument("--samples", type=int, default=2_000_000, help="samples per variant")
    ab.add_argument("--only", nargs="*", default=None, help="variant names to run")
    ab.add_argument("--out", default=None, help="also write the table (markdown) here")
    ab.add_argument(
        "--rollouts", type=int, default=8, help="also evaluate this many perturbed starts per clip (1: off)"
    )
    ab.set_defaults(func=main)
    su = sub.add_parser("ablate-summary", help="ablation variants over several seeds: mean and spread")
    su.add_argument("prefixes", nargs="*", help="run names of the seeds' base configs, e.g. baseline8 baseline8s2")
    su.add_argument("--row", action="append", metavar="LABEL=RUN[,RUN...]",
                    help="an extra row from named run folders (one per seed), e.g. 'full e_low 0.6=baseline8e60_ablate_full'")  # fmt: skip
    su.add_argument("--only", nargs="+", default=["full", "plain_ppo"], help="variant names")
    su.add_argument("--runs-root", default=DEFAULT_OUT_DIR, help="the folder the ablation runs are in")
    su.add_argument("--out", default=None, help="also write the table (markdown) here")
    su.set_defaults(func=summary_main)
