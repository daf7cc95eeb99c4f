"""`gmt-train card`: a policy's model card from what was measured — the run's progress logs, its
data, and a `gmt-play eval` report — so no number in a card is typed by hand. Prose that cannot
be measured (known failure modes seen in the viewer, caveats) comes from a notes file."""

from __future__ import annotations

import json
import os
import platform
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class CardGoals:
    """What the default policy is held to (sim-to-sim, nominal dynamics unless a setting is named)."""

    train_completed: float = 0.95  # share of training clips completed
    train_E_mpkpe: float = 50.0  # mm, mean over training clips
    train_E_mpjpe: float = 0.085  # rad
    holdout_completed: float = 0.70  # share of held-out clips completed
    holdout_completion: float = 0.85  # mean completion over held-out clips
    # `gmt-play eval --sweep` setting -> share of training clips completed under it
    robustness: dict[str, float] = field(
        default_factory=lambda: {"push=0.5": 0.80, "friction=0.5": 0.90, "delay=0.02": 0.90}
    )


def run_summary(progress_csv: Path, upto: int | None = None) -> dict:
    """Samples, iterations and summed iteration wall time (collect + update) of one run's CSV, up to
    `upto` samples (the checkpoint a student was distilled from) when given."""
    from gmt_train.curves import progress_rows

    rows = progress_rows(Path(progress_csv).parent)
    if upto is not None:
        rows = [r for r in rows if int(float(r["samples"])) <= upto]
    if not rows:
        raise ValueError(f"{progress_csv}: no rows")

    def col(k: str) -> np.ndarray:
        return np.array([float(r[k]) if r.get(k) not in (None, "") else np.nan for r in rows])

    if "time/iteration_s" in rows[0]:  # student logs
        wall = np.nansum(col("time/iteration_s"))
    elif "time/collect_s" in rows[0]:  # teacher logs
        wall = np.nansum(col("time/collect_s")) + np.nansum(col("time/update_s"))
    else:
        wall = np.nan
    return {"samples": int(float(rows[-1]["samples"])), "iterations": len(rows), "wall_s": float(wall)}


def teacher_lineage(teachers: list[dict]) -> str:
    """One sentence: which teacher checkpoint(s) labelled the student, from which student sample on."""
    if not teachers:
        return "\nThe teacher row counts the whole teacher run (no student/teachers.json)."
    parts = [f"the teacher at {t['teacher_samples'] / 1e6:.2f} M samples (iteration {t['teacher_iteration']}) "
             f"from student sample {t['from_student_samples'] / 1e6:.2f} M" for t in teachers]  # fmt: skip
    return "\nLabels: " + ", then ".join(parts) + "; the teacher row stops at the last of these."


def _fmt_time(s: float) -> str:
    if not np.isfinite(s):
        return "not logged"
    return f"{int(s // 3600)} h {int(s % 3600 // 60):02d} min"


def _clip_split(clip: dict, holdout: set[str], train_names: set[str]) -> str:
    name = clip["motion"]
    if name in holdout:
        return "held out"
    return "training" if name in train_names else "not in the data"


def metrics_rows(report: dict, holdout: set[str], train_names: set[str], world: dict | None = None) -> list[dict]:
    """Default-setting clips; `world`: the same eval under the world-frame failure rule (its
    completion is added as `world_completion`)."""
    world_by = {c["motion"]: c for c in (world or {}).get("clips", []) if c.get("setting", "default") == "default"}
    rows = []
    for c in report["clips"]:
        if c.get("setting", "default") != "default":
            continue
        row = {**c, "split": _clip_split(c, holdout, train_names)}
        if c["motion"] in world_by:
            row["world_completion"] = world_by[c["motion"]].get("completion", 0.0)
        rows.append(row)
    return rows


def _mean(rows: list[dict], key: str) -> float:
    vals = [float(r[key]) for r in rows if key in r and r[key] is not None]
    return float(np.nanmean(vals)) if vals else float("nan")


def _pct(v) -> str:
    return "—" if v is None or not np.isfinite(v) else f"{v:.0%}"


def metrics_table(rows: list[dict]) -> str:
    lines = ["| clip | split | completed | completion | E_mpkpe (mm) | E_mpjpe (rad) | E_vel (m/s) | E_yaw_vel (rad/s) | global MPKPE (mm) | completion, world-frame rule |",
             "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        done = "yes" if r.get("success") else f"no ({r.get('reason')})"
        lines.append(f"| {r['motion']} | {r['split']} | {done} | {r.get('completion', 0):.0%} | {r.get('E_mpkpe', np.nan):.1f} | "
                     f"{r.get('E_mpjpe', np.nan):.3f} | {r.get('E_vel', np.nan):.3f} | {r.get('E_yaw_vel', np.nan):.3f} | "
                     f"{r.get('global_mpkpe', np.nan):.0f} | {_pct(r.get('world_completion'))} |")  # fmt: skip
    for split in ("training", "held out"):
        sel = [r for r in rows if r["split"] == split]
        if sel:
            ok = sum(bool(r.get("success")) for r in sel)
            lines.append(f"| **mean, {split}** | | {ok}/{len(sel)} | {_mean(sel, 'completion'):.0%} | {_mean(sel, 'E_mpkpe'):.1f} | "
                         f"{_mean(sel, 'E_mpjpe'):.3f} | {_mean(sel, 'E_vel'):.3f} | {_mean(sel, 'E_yaw_vel'):.3f} | "
                         f"{_mean(sel, 'global_mpkpe'):.0f} | {_pct(_mean(sel, 'world_completion'))} |")  # fmt: skip
    return "\n".join(lines)


def setting_rows(report: dict, holdout: set[str], train_names: set[str]) -> dict[str, list[dict]]:
    """Per swept setting of the eval (`--sweep`), its clips with their split."""
    out: dict[str, list[dict]] = {}
    for c in report["clips"]:
        if c.get("setting", "default") != "default":
            out.setdefault(c["setting"], []).append({**c, "split": _clip_split(c, holdout, train_names)})
    return out


def robustness_table(settings: dict[str, list[dict]]) -> str:
    """One row per swept setting and split: the same clips as the nominal table, one disturbance."""
    if not settings:
        return "No robustness sweep in this report."
    lines = ["| setting | split | clips | completed | completion | E_mpkpe (mm) | E_mpjpe (rad) |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, rows in settings.items():
        for split in ("training", "held out", "not in the data"):
            sel = [r for r in rows if r["split"] == split]
            if sel:
                ok = sum(bool(r.get("success")) for r in sel) / len(sel)
                lines.append(f"| {name} | {split} | {len(sel)} | {ok:.0%} | {_mean(sel, 'completion'):.0%} | "
                             f"{_mean(sel, 'E_mpkpe'):.1f} | {_mean(sel, 'E_mpjpe'):.3f} |")  # fmt: skip
    return "\n".join(lines)


def _verdict(ok: bool) -> str:
    return "met" if ok else "NOT met"


def _completed(rows: list[dict]) -> float:
    return sum(bool(r.get("success")) for r in rows) / len(rows) if rows else float("nan")


def goals_lines(rows: list[dict], shipped: set[str], settings: dict[str, list[dict]] | None = None,
                goals: CardGoals = CardGoals(), human: set[str] = frozenset()) -> list[str]:  # fmt: skip
    """Each goal with its measured value and verdict; a goal without measurements says so."""
    train = [r for r in rows if r["split"] == "training"]
    held = [r for r in rows if r["split"] == "held out"]
    ship = [r for r in rows if r["motion"] in shipped]
    ok = sum(bool(r.get("success")) for r in ship)
    out = [f"- every shipped motion completed: {ok}/{len(ship)} — {_verdict(bool(ship) and ok == len(ship))}"]
    if ship and all("world_completion" in r for r in ship):
        w = sum(r["world_completion"] >= 1.0 for r in ship)
        out.append(f"- every shipped motion completed under the world-frame rule: {w}/{len(ship)} — "
                   f"{_verdict(w == len(ship))}")  # fmt: skip
    if train:
        n = sum(bool(r.get("success")) for r in train)
        out.append(f"- training clips completed ≥ {goals.train_completed:.0%}: {n}/{len(train)} "
                   f"({_completed(train):.0%}) — {_verdict(_completed(train) >= goals.train_completed)}")  # fmt: skip
        for key, bound, unit, shown in (("E_mpkpe", goals.train_E_mpkpe, "mm", "{:.1f}"),
                                        ("E_mpjpe", goals.train_E_mpjpe, "rad", "{:.3f}")):  # fmt: skip
            v = _mean(train, key)
            out.append(
                f"- mean {key} over the training clips ≤ {bound:g} {unit}: {shown.format(v)} — {_verdict(v <= bound)}"
            )
    if held:
        n = sum(bool(r.get("success")) for r in held)
        c = _mean(held, "completion")
        out.append(f"- held-out clips completed ≥ {goals.holdout_completed:.0%}: {n}/{len(held)} "
                   f"({_completed(held):.0%}) — {_verdict(_completed(held) >= goals.holdout_completed)}")  # fmt: skip
        out.append(f"- mean completion over the held-out clips ≥ {goals.holdout_completion:.0%}: {c:.0%} — "
                   f"{_verdict(c >= goals.holdout_completion)}")  # fmt: skip
    humans = [r for r in rows if r["motion"] in human]
    if humans:
        n = sum(bool(r.get("success")) for r in humans)
        out.append(f"- retargeted human clips completed: {n}/{len(humans)} — {_verdict(n == len(humans))}")
    for name, bound in goals.robustness.items():
        sel = [r for r in (settings or {}).get(name, []) if r["split"] == "training"]
        if not sel:
            out.append(f"- training clips completed under {name} ≥ {bound:.0%}: not measured in this report")
            continue
        v = _completed(sel)
        out.append(
            f"- training clips completed under {name} ≥ {bound:.0%}: {v:.0%} of {len(sel)} — {_verdict(v >= bound)}"
        )
    return out


def gating_table(rows: list[dict]) -> str:
    gated = [r for r in rows if r.get("gating_mean")]
    if not gated:
        return "This policy has no gating output."
    n = len(gated[0]["gating_mean"])
    head = " | ".join(f"expert {i}" for i in range(n))
    lines = ["Mean gating weight per clip (in brackets: share of steps where that expert is the strongest).\n",
             f"| clip | {head} |", "|---|" + "---|" * n]  # fmt: skip
    for r in gated:
        cells = " | ".join(f"{m:.2f} ({s:.0%})" for m, s in zip(r["gating_mean"], r["gating_top_share"]))
        lines.append(f"| {r['motion']} | {cells} |")
    return "\n".join(lines)


def write_card(run_dir: Path, report_path: Path, policy: Path, out: Path, notes: Path | None = None,
               shipped_category: str = "shipped", world_report: Path | None = None) -> Path:  # fmt: skip
    from gmt_train.run_config import load_run_config
    from gmt_train.teacher import split_data

    run_dir, policy = Path(run_dir), Path(policy)
    cfg_dict = json.loads((run_dir / "config.json").read_text())
    cfg = load_run_config(
        None, {k: v for k, v in cfg_dict.items() if k in ("data", "holdout", "fps", "name", "mirror")}
    )
    train, held = split_data(cfg)
    report = json.loads(Path(report_path).read_text())
    holdout = {m.name for m in held}
    world = json.loads(Path(world_report).read_text()) if world_report else None
    rows = metrics_rows(report, holdout, {m.name for m in train}, world)
    settings = setting_rows(report, holdout, {m.name for m in train})
    categories = _categories(cfg.data)
    shipped = {n for n, c in categories.items() if c == shipped_category}
    teachers_json = run_dir / "student" / "teachers.json"
    teachers = json.loads(teachers_json.read_text()) if teachers_json.exists() else []
    # The teacher as it was when it labelled the student (it may have trained on since).
    teacher = run_summary(run_dir / "progress.csv", upto=teachers[-1]["teacher_samples"] if teachers else None)
    student = run_summary(run_dir / "student" / "progress.csv")
    env, net = cfg_dict["env"], cfg_dict["net"]
    opts = report["config"].get("options", {})
    from gmt_play.policy.load import load_policy

    physics_hz = 1.0 / load_policy(policy).config.physics_dt
    data_lines = ["| clip | category | seconds | split |", "|---|---|---|---|"]
    for m in train + held:
        data_lines.append(
            f"| {m.name} | {categories.get(m.name, '?')} | {m.duration:.1f} | {'held out' if m.name in holdout else 'training'} |"
        )
    parts = [
        f"# {policy.stem}: GMT student policy for the Unitree G1 (23 DoF)\n",
        f"- File: `{policy.name}` ({policy.stat().st_size / 1e6:.2f} MB, ONNX; outputs `actions` and `gating`), "
        f"observation spec `gmt-play` in its metadata; `gmt-play serve` loads it as the default policy.",
        f"- Student: {net['experts']}-expert Motion MoE (experts {tuple(net['hidden'])}, gating {tuple(net['gate_hidden'])}), "
        f"1-D conv encoder ({net['conv_channels']} channels) over the future window to a {net['latent']}-d latent; "
        "input: proprioception, 20-step history, next reference frame, window.",
        f"- Trained by this project's code (`gmt-train teacher`, then `gmt-train student`), config `{cfg_dict['name']}` "
        f"(as run: `{run_dir}/config.json`), {env['num_envs']} environments, physics {1 / env['physics_dt']:.0f} Hz, "
        f"control {1 / (env['physics_dt'] * env['decimation']):.0f} Hz, domain randomisation and Adaptive Sampling on.\n",
        "## Data\n",
        "\n".join(data_lines),
        "\nClips of the `g1_moves` category are from **G1 Moves** (CC-BY-4.0), used at 60 fps; the shipped ones were "
        "made by this project (motions/README.md).\n",
        "## Training\n",
        "| stage | samples | iterations | wall time (sum of iterations) |",
        "|---|---|---|---|",
        f"| teacher (PPO, privileged) | {teacher['samples'] / 1e6:.2f} M | {teacher['iterations']} | {_fmt_time(teacher['wall_s'])} |",
        f"| student (DAgger) | {student['samples'] / 1e6:.2f} M | {student['iterations']} | {_fmt_time(student['wall_s'])} |",
        teacher_lineage(teachers),
        f"\nHardware: {_cpu_name()}, {os.cpu_count()} cores, {_gpu()} (the development machine, "
        "shared with other work part of the time). Curves: `gmt-train plot " + str(run_dir) + "`.\n",
        "## Learning curves\n",
        learning_curves(run_dir, out),
        "\n## Sim-to-sim evaluation\n",
        f"`gmt-play eval` on the built-in 23-DoF model, physics {physics_hz:.0f} Hz, nominal dynamics "
        f"(friction {opts.get('friction') or 'default'}, no pushes, no delay), every clip from its first frame, "
        f"deterministic actions. A clip fails on a fall or when the mean key-body error passes 0.5 m, measured "
        "root-relative as E_mpkpe is; the last column reruns the clips with that error measured in the world "
        "(`--failure-frame global`), which also fails a robot that drifts away from the reference's path. "
        f"Report: `{report_path}`" + (f", world-frame rule: `{world_report}`" if world_report else "") + ".\n",
        metrics_table(rows),
        "\nGoals:\n",
        "\n".join(
            goals_lines(rows, shipped, settings, human={n for n, c in categories.items() if c.startswith("human")})
        ),
        "\n### Robustness (same clips, one disturbance at a time)\n",
        robustness_table(settings),
        "\n## Gating behaviour\n",
        gating_table(rows),
        "\n## Known failure modes\n",
    ]
    failed = [r for r in rows if not r.get("success")]
    parts += [
        f"- {r['motion']} ({r['split']}): stops at {r.get('completion', 0):.0%} — {r.get('reason')}" for r in failed
    ]
    if notes and Path(notes).exists():
        parts.append("\n" + Path(notes).read_text().strip())
    out = Path(out)
    out.write_text("\n".join(parts) + "\n")
    return out


def learning_curves(run_dir: Path, card: Path) -> str:
    """The held-out curves as `<card>.curves.png` beside the card, and their points as a table."""
    from gmt_train.curves import plot_holdout, progress_rows

    png = plot_holdout(run_dir, Path(card).with_suffix(".curves.png"))
    lines = [f"![held-out completion and E_mpjpe against samples]({png.name})\n",
             "Held-out clips, from their first frame, in training's own evaluation (`eval_seconds` per clip):\n",
             "| stage | samples (M) | completion | success | E_mpjpe (rad) | E_mpkpe (mm) |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for label, folder in (("teacher", run_dir), ("student", run_dir / "student")):
        if not (folder / "progress.csv").exists():
            continue
        for r in progress_rows(folder):
            if r.get("eval/completion") in (None, ""):
                continue
            lines.append(f"| {label} | {float(r['samples']) / 1e6:.2f} | {float(r['eval/completion']):.2f} | "
                         f"{float(r['eval/success']):.2f} | {float(r['eval/E_mpjpe']):.3f} | "
                         f"{float(r['eval/E_mpkpe']):.0f} |")  # fmt: skip
    return "\n".join(lines)


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _gpu() -> str:
    import torch

    return f"GPU {torch.cuda.get_device_name(0)}" if torch.cuda.is_available() else "no GPU"


def _categories(data: list[str]) -> dict[str, str]:
    """Clip name -> category from TOML manifests ([[clips]] path/category)."""
    from gmt_train.run_config import tomllib

    out: dict[str, str] = {}
    for p in data:
        p = Path(p)
        if p.suffix != ".toml" or not p.exists():
            continue
        for c in tomllib.loads(p.read_text()).get("clips", []):
            out[c.get("name") or Path(c["path"]).stem] = c.get("category", "")
    return out


def register(sub) -> None:
    mc = sub.add_parser("card", help="a policy's model card from its run logs, data and a gmt-play eval report")
    mc.add_argument("--run", required=True, help="run folder (runs/<name>) with progress.csv and student/")
    mc.add_argument("--report", required=True, help="report.json written by `gmt-play eval`")
    mc.add_argument("--policy", required=True, help="the exported ONNX the card describes")
    mc.add_argument("--out", required=True, help="where to write the card (policies/<name>.md)")
    mc.add_argument("--notes", default=None, help="markdown appended under 'Known failure modes'")
    mc.add_argument("--world-report", default=None, help="the same eval with --failure-frame global (optional)")
    mc.set_defaults(func=main)


def main(args) -> int:
    out = write_card(Path(args.run), Path(args.report), Path(args.policy), Path(args.out), args.notes,
                     world_report=Path(args.world_report) if args.world_report else None)  # fmt: skip
    print(f"wrote {out}")
    return 0
