"""`gmt-play check` results: per-clip and overall criterion values and verdicts, the two-policy
comparison, and the report files (check.json; check.html with its plots as PNG files beside it)."""

from __future__ import annotations

import html
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from gmt_play.evaluation.check_verdict import CRITERIA, CRITERION, over_clips, overall, verdicts

# Per-run numbers shown side by side for the training-like and the validation setting.
SIDE_BY_SIDE = (
    ("completion", "completion", "share"),
    ("E_mpkpe", "E_mpkpe", "mm"),
    ("E_mpjpe", "E_mpjpe", "rad"),
    ("E_vel", "E_vel", "m/s"),
    ("global_mpkpe", "global MPKPE", "mm"),
    ("torque_peak", "torque peak / limit", "ratio"),
    ("torque_limit_time", "time at torque limit", "share"),
    ("joint_velocity", "joint velocity peak / limit", "ratio"),
    ("joint_position_margin", "joint position margin", "rad"),
    ("joint_limit_time", "time within 0.01 rad of a joint limit", "share"),
    ("action_rate", "action rate", "rad/s"),
    ("jerk", "joint jerk (RMS)", "rad/s³"),
    ("foot_slip", "foot slip", "m/s"),
    ("contact_force_peak", "foot contact force peak", "body weights"),
    ("base_tilt_max", "base tilt, largest", "deg"),
    ("base_tilt_excess", "base tilt beyond reference", "deg"),
)
# How clips combine for the numbers that are not criteria: bigger-is-worse worst clip, or the mean.
_EXTRA_RULES = {"E_vel": ("mean", "higher"), "global_mpkpe": ("mean", "higher"),
                "joint_limit_time": ("worst", "higher"), "base_tilt_max": ("worst", "higher")}  # fmt: skip
PER_JOINT_WORST = {"torque_peak": "max", "torque_limit_time": "max", "joint_velocity": "max",
                   "joint_position_margin": "min", "joint_limit_time": "max", "action_rate": "max", "jerk": "max"}  # fmt: skip
COLORS = {"pass": "#1a7f37", "warn": "#b36b00", "fail": "#c62828"}
POLICY_COLORS = ("#1f77b4", "#d62728")


# --- assembling the results -----------------------------------------------------------------------


def run_values(result) -> dict[str, float]:
    """The side-by-side numbers of one run: its summary and its readiness metrics (NaN where absent)."""
    if result is None:
        return {k: float("nan") for k, _, _ in SIDE_BY_SIDE}
    extra = (result.extra or {}).get("values", {})
    out = {}
    for key, _, _ in SIDE_BY_SIDE:
        v = result.summary.get(key, extra.get(key))
        out[key] = float(v) if isinstance(v, (int, float)) else float("nan")
    return out


def clip_criteria(nominal: dict, validation: dict, sweep_points: dict[str, list[dict]]) -> dict[str, float]:
    """One clip's criterion values from its runs' numbers (run_values) and its sweep points."""
    values = {c.key: nominal.get(c.key, float("nan")) for c in CRITERIA if c.group not in ("sim-to-sim", "robustness")}
    values["sim2sim_completion_gap"] = nominal["completion"] - validation["completion"]
    values["sim2sim_mpkpe_gap"] = validation["E_mpkpe"] - nominal["E_mpkpe"]
    for name, points in sweep_points.items():
        values[f"sweep.{name}"] = float(min(p["completion"] for p in points)) if points else float("nan")
    return values


def _combine(key: str, values: list[float]) -> float:
    """Clips into one number: a criterion by its own rule, other numbers by _EXTRA_RULES."""
    if key in CRITERION:
        return over_clips([{key: v} for v in values]).get(key, float("nan"))
    rule, worse = _EXTRA_RULES.get(key, ("mean", "higher"))
    arr = np.array(values, dtype=np.float64)
    if arr.size == 0 or np.isnan(arr).any():
        return float("nan")
    return float(arr.mean() if rule == "mean" else arr.max() if worse == "higher" else arr.min())


def assemble_policy(plan, results, meta, motions, sweeps, thresholds) -> dict:
    """Everything the report shows of one policy. `meta[i]` is (clip index, Setting) of job i."""
    by = {(meta[r.index][0], meta[r.index][1].name): r for r in results}
    errors = [{"motion": r.motion, "setting": r.label, "error": r.error} for r in results if r.error]
    clips, per_clip_values = [], []
    sweep_curves: dict[str, dict] = {}
    for ci, motion in enumerate(motions):
        nom_r, val_r = by.get((ci, "nominal")), by.get((ci, "validation"))
        nominal, validation = run_values(nom_r), run_values(val_r)
        points: dict[str, list[dict]] = {}
        for name, vals in sweeps.items():
            pts = []
            for v in vals:
                r = by.get((ci, f"{name}={v:g}"))
                if r is None:  # the nominal run stands for this point
                    r = nom_r
                pts.append({"value": v, "completion": float(r.summary.get("completion", 0.0)) if r else 0.0,
                            "E_mpkpe": _f(r.summary.get("E_mpkpe")) if r else None,
                            "reason": r.summary.get("reason") if r else "not run"})  # fmt: skip
            points[name] = pts
        values = clip_criteria(nominal, validation, points)
        rows = verdicts(values, thresholds)
        per_clip_values.append(values)
        name = nom_r.motion if nom_r is not None else (motion or "baked motion")
        clips.append({
            "motion": name, "file": motion, "overall": overall(rows), "criteria": rows,
            "nominal": nominal, "validation": validation, "sweeps": points,
            "nominal_reason": nom_r.summary.get("reason") if nom_r else None,
            "validation_reason": val_r.summary.get("reason") if val_r else None,
            "per_joint": {"nominal": (nom_r.extra or {}).get("per_joint", {}) if nom_r else {},
                          "validation": (val_r.extra or {}).get("per_joint", {}) if val_r else {}},
            "feet": {"nominal": (nom_r.extra or {}).get("feet", {}) if nom_r else {},
                     "validation": (val_r.extra or {}).get("feet", {}) if val_r else {}},
            "sampling": (nom_r.extra or {}).get("sampling", {}) if nom_r else {},
            "series": {"nominal": _series(nom_r), "validation": _series(val_r)},
        })  # fmt: skip
    totals = over_clips(per_clip_values)
    for name, vals in sweeps.items():
        means = [float(np.mean([c["sweeps"][name][k]["completion"] for c in clips])) for k in range(len(vals))]
        totals[f"sweep.{name}"] = float(min(means)) if means else float("nan")
        sweep_curves[name] = {
            "values": vals, "completion": means,
            "nominal": {"value": plan.nominal_values.get(name),
                        "completion": float(np.mean([c["nominal"]["completion"] for c in clips]))},
        }  # fmt: skip
    rows = verdicts(totals, thresholds)
    side = {
        setting: {key: _combine(key, [c[setting][key] for c in clips]) for key, _, _ in SIDE_BY_SIDE}
        for setting in ("nominal", "validation")
    }
    joint_names = next((r.extra["joint_names"] for r in results if r.extra.get("joint_names")), [])
    return {
        "label": plan.label, "policy": plan.policy, "config": plan.config, "spec": plan.spec, "kind": plan.kind,
        "overall": overall(rows), "criteria": rows,
        "settings": {
            "nominal": {"physics_dt": plan.physics_dt, "control_dt": plan.control_dt, "model": plan.models["nominal"]},
            "validation": {"physics_dt": plan.validation_dt, "control_dt": plan.control_dt,
                           "model": plan.models["validation"]},
        },
        "side_by_side": side, "sweeps": sweep_curves,
        "per_joint": {"joint_names": joint_names,
                      "nominal": _worst_per_joint(clips, "nominal"),
                      "validation": _worst_per_joint(clips, "validation")},
        "clips": clips, "errors": errors,
    }  # fmt: skip


def _series(r) -> dict:
    if r is None:
        return {}
    s = dict((r.extra or {}).get("series", {}))
    for k in ("time", "E_mpkpe"):
        if k in r.series:
            s[f"tracking_{k}"] = r.series[k]
    return s


def _worst_per_joint(clips: list[dict], setting: str) -> dict[str, list[float | None]]:
    out: dict[str, list[float | None]] = {}
    tables = [c["per_joint"][setting] for c in clips if c["per_joint"][setting]]
    if not tables:
        return out
    for key, how in PER_JOINT_WORST.items():
        arr = np.array([t[key] for t in tables], dtype=np.float64)
        with np.errstate(all="ignore"):
            worst = np.nanmax(arr, axis=0) if how == "max" else np.nanmin(arr, axis=0)
        out[key] = [_f(v) for v in worst]
    for key in ("torque_limit", "velocity_limit"):
        out[key] = [_f(v) for v in tables[0][key]]
    return out


def compare(a: dict, b: dict) -> dict:
    """Per criterion: A's value and verdict beside B's."""
    by_b = {r["key"]: r for r in b["criteria"]}
    rows = []
    for r in a["criteria"]:
        o = by_b.get(r["key"])
        rows.append({"key": r["key"], "title": r["title"], "unit": r["unit"],
                     "A": r["value"], "A_verdict": r["verdict"],
                     "B": o["value"] if o else None, "B_verdict": o["verdict"] if o else None})  # fmt: skip
    return {"A": a["policy"], "B": b["policy"], "A_overall": a["overall"], "B_overall": b["overall"], "criteria": rows}


def _f(v) -> float | None:
    return None if v is None or not math.isfinite(float(v)) else float(v)


def _json_safe(x: Any) -> Any:
    """NaN and infinities as null: check.json stays valid JSON."""
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return _f(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


# --- files ----------------------------------------------------------------------------------------


def write_check(out: Path, report: dict) -> dict:
    """check.json, the plots (check_*.png) and check.html, all in `out`."""
    out.mkdir(parents=True, exist_ok=True)
    report = _json_safe(report)
    (out / "check.json").write_text(json.dumps(report, indent=1, allow_nan=False))
    plots = write_plots(out, report)
    (out / "check.html").write_text(render_html(report, plots))
    return report


def write_plots(out: Path, report: dict) -> list[tuple[str, str]]:
    """(title, file name) of every plot written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    policies = report["policies"]
    written: list[tuple[str, str]] = []

    def save(fig, name: str, title: str) -> None:
        fig.savefig(out / name, dpi=80)
        plt.close(fig)
        written.append((title, name))

    def tag(p: dict) -> str:
        return f"{p['label']}: {Path(p['policy']).name}" if len(policies) > 1 else Path(p["policy"]).name

    sweeps = list(policies[0]["sweeps"])
    if sweeps:
        cols = min(4, len(sweeps))
        rows = math.ceil(len(sweeps) / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(3.4 * cols, 2.7 * rows), squeeze=False, layout="constrained")
        bounds = report["thresholds"]
        for ax, name in zip(axes.flat, sweeps):
            for k, p in enumerate(policies):
                s = p["sweeps"][name]
                xs, ys = list(s["values"]), list(s["completion"])
                nom = s["nominal"]
                if nom["value"] is not None:
                    xs.append(nom["value"])
                    ys.append(nom["completion"])
                    ax.plot([nom["value"]], [nom["completion"]], "*", ms=10, color=POLICY_COLORS[k])
                order = np.argsort(xs)
                ax.plot(np.array(xs)[order], np.array(ys)[order], "o-", color=POLICY_COLORS[k], label=tag(p))
            b = bounds[f"sweep.{name}"]
            ax.axhline(b["warn"], color=COLORS["warn"], ls="--", lw=0.8)
            ax.axhline(b["fail"], color=COLORS["fail"], ls="--", lw=0.8)
            ax.set_ylim(-0.05, 1.05)
            ax.set_title(name, fontsize=10)
            ax.set_xlabel(_SWEEP_UNITS.get(name, ""), fontsize=8)
            ax.set_ylabel("mean completion", fontsize=8)
            ax.tick_params(labelsize=8)
        for ax in list(axes.flat)[len(sweeps) :]:
            ax.axis("off")
        axes.flat[0].legend(fontsize=7)
        fig.suptitle("Completion per sweep (star: nominal; dashed: warn / fail bounds)", fontsize=10)
        save(fig, "check_sweeps.png", "Robustness sweeps: completion curves")

    names = policies[0]["per_joint"]["joint_names"] or []
    if names and policies[0]["per_joint"]["nominal"]:
        short = [n.replace("_joint", "").replace("left_", "L ").replace("right_", "R ") for n in names]
        panels = (("torque_peak", "torque peak / limit", "torque_peak"),
                  ("torque_limit_time", "time at torque limit", "torque_limit_time"),
                  ("joint_velocity", "joint velocity peak / limit", "joint_velocity"),
                  ("joint_position_margin", "joint position margin (rad)", "joint_position_margin"),
                  ("action_rate", "action rate (rad/s)", "action_rate"),
                  ("jerk", "joint jerk, RMS (rad/s³)", "jerk"))  # fmt: skip
        fig, axes = plt.subplots(len(panels), 1, figsize=(11, 2.1 * len(panels)), sharex=True, layout="constrained")
        series = [(p, "nominal") for p in policies] + ([(policies[0], "validation")] if len(policies) == 1 else [])
        width = 0.8 / len(series)
        x = np.arange(len(names))
        for ax, (key, title, crit) in zip(axes, panels):
            for k, (p, setting) in enumerate(series):
                vals = np.array([np.nan if v is None else v for v in p["per_joint"][setting].get(key, [])], float)
                if vals.size != len(names):
                    continue
                color = POLICY_COLORS[k] if setting == "nominal" else "#9ecae1"
                label = f"{tag(p)}, {'training-like' if setting == 'nominal' else 'validation'}"
                ax.bar(x + (k - (len(series) - 1) / 2) * width, vals, width, color=color, label=label)
            b = report["thresholds"][crit]
            ax.axhline(b["warn"], color=COLORS["warn"], ls="--", lw=0.8)
            ax.axhline(b["fail"], color=COLORS["fail"], ls="--", lw=0.8)
            ax.set_ylabel(title, fontsize=8)
            ax.tick_params(labelsize=7)
        axes[0].legend(fontsize=7, loc="upper right")
        axes[-1].set_xticks(x)
        axes[-1].set_xticklabels(short, rotation=70, fontsize=7)
        fig.suptitle("Per joint, worst clip (dashed: warn / fail bounds)", fontsize=10)
        save(fig, "check_joints.png", "Per joint: motor limits and smoothness")

    clip_names = [Path(c["motion"]).stem for c in policies[0]["clips"]]
    if clip_names:
        fig, axes = plt.subplots(1, 2, figsize=(11, 3.2), layout="constrained")
        n = len(policies) * 2
        width = 0.8 / n
        x = np.arange(len(clip_names))
        for ax, key, title in ((axes[0], "completion", "completion"), (axes[1], "E_mpkpe", "E_mpkpe (mm)")):
            k = 0
            for pi, p in enumerate(policies):
                for setting, alpha in (("nominal", 1.0), ("validation", 0.45)):
                    vals = [np.nan if c[setting][key] is None else c[setting][key] for c in p["clips"]]
                    label = f"{tag(p)}, {'training-like' if setting == 'nominal' else 'validation'}"
                    ax.bar(x + (k - (n - 1) / 2) * width, vals, width, color=POLICY_COLORS[pi], alpha=alpha,
                           label=label)  # fmt: skip
                    k += 1
            ax.set_xticks(x)
            ax.set_xticklabels(clip_names, rotation=30, fontsize=8)
            ax.set_ylabel(title, fontsize=9)
        axes[0].legend(fontsize=7)
        fig.suptitle("Sim-to-sim: training-like setting against the validation setting, per clip", fontsize=10)
        save(fig, "check_sim2sim.png", "Sim-to-sim gap per clip")

        fig, axes = plt.subplots(2, 1, figsize=(11, 5.2), sharex=False, layout="constrained")
        for pi, p in enumerate(policies):
            worst = max(p["clips"], key=lambda c: c["nominal"]["contact_force_peak"] or 0.0)
            for setting, ls in (("nominal", "-"), ("validation", ":")):
                s = worst["series"][setting]
                if not s.get("foot_force"):
                    continue
                f = np.array(s["foot_force"], dtype=float)
                label = f"{tag(p)} {Path(worst['motion']).stem}, {'training-like' if setting == 'nominal' else 'validation'}"
                axes[0].plot(s["foot_force_time"], f.max(axis=1), ls, color=POLICY_COLORS[pi], lw=1, label=label)
                axes[1].plot(s["time"], s["tilt_excess"], ls, color=POLICY_COLORS[pi], lw=1, label=label)
        b = report["thresholds"]
        axes[0].axhline(b["contact_force_peak"]["warn"], color=COLORS["warn"], ls="--", lw=0.8)
        axes[0].axhline(b["contact_force_peak"]["fail"], color=COLORS["fail"], ls="--", lw=0.8)
        axes[0].set_ylabel("foot force (body weights)", fontsize=8)
        axes[1].axhline(b["base_tilt_excess"]["warn"], color=COLORS["warn"], ls="--", lw=0.8)
        axes[1].set_ylabel("tilt beyond reference (deg)", fontsize=8)
        axes[1].set_xlabel("time (s)", fontsize=8)
        axes[0].legend(fontsize=7)
        fig.suptitle("Contacts and base tilt over time, clip with the highest contact force", fontsize=10)
        save(fig, "check_contacts.png", "Foot contact force and base tilt over time")
    return written


_SWEEP_UNITS = {"friction": "sliding friction", "mass": "kg added to the pelvis", "push": "push speed (m/s)",
                "delay": "action delay (s)", "motor": "motor strength", "kp": "kp scale", "kd": "kd scale",
                "noise": "sensor noise (x training noise)"}  # fmt: skip


def _fmt(v, unit: str = "") -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        if unit == "share":
            return f"{v:.1%}" if abs(v) < 10 else f"{v:.3g}"
        return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
    return html.escape(str(v))


def _badge(verdict: str | None) -> str:
    if verdict is None:
        return "<td>—</td>"
    return f"<td class='v {verdict}'>{verdict.upper()}</td>"


def render_html(report: dict, plots: list[tuple[str, str]]) -> str:
    policies = report["policies"]
    cfg = report["config"]
    two = len(policies) == 2
    e = html.escape
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>gmt-play check</title><style>",
        "body{font-family:system-ui,sans-serif;margin:1.5em 2em;max-width:1200px;color:#222}"
        "table{border-collapse:collapse;margin:0.4em 0 1em}td,th{border:1px solid #ccc;padding:3px 8px;"
        "font-size:13px;text-align:left}th{background:#f0f0f0}td.num{text-align:right;font-variant-numeric:"
        "tabular-nums}.v{font-weight:600;text-align:center}.pass{color:#fff;background:#1a7f37}"
        ".warn{color:#fff;background:#b36b00}.fail{color:#fff;background:#c62828}.banner{display:inline-block;"
        "padding:6px 16px;border-radius:4px;font-size:20px;font-weight:700;margin-right:1em}"
        "small{color:#555}img{max-width:100%;border:1px solid #ddd}h2{margin-top:1.4em}",
        "</style></head><body><h1>gmt-play check: hardware readiness</h1>",
    ]
    for p in policies:
        who = f"{p['label']}: " if two else ""
        parts.append(
            f"<p><span class='banner {p['overall']}'>{who}{p['overall'].upper()}</span>"
            f"<code>{e(p['policy'])}</code> <small>({e(p['kind'])} policy"
            f"{', config ' + e(str(p['config'])) if p['config'] else ''})</small></p>"
        )
    n_clips = len(policies[0]["clips"])
    parts.append(
        f"<p>{n_clips} clip{'s' if n_clips != 1 else ''}, {cfg['runs']} runs on {cfg['workers']} worker(s) in "
        f"{cfg['wall_s']:.0f} s (load average {cfg['load_average_before'][0]:.1f} at the start). "
        "Overall: fail if any criterion fails, warn if any warns, else pass. Each value is over all clips: "
        "the mean for tracking, the sim-to-sim gap and sweep completion, the worst clip for everything else. "
        "What each criterion means: docs/validation.md.</p>"
    )
    parts.append("<h2>Settings</h2><table><tr><th>setting</th>" + "".join(
        f"<th>{e(p['label']) + ': ' if two else ''}physics / control step</th><th>robot model</th>" for p in policies
    ) + "</tr>")  # fmt: skip
    for setting, title in (("nominal", "training-like (nominal)"), ("validation", "validation")):
        cells = ""
        for p in policies:
            s = p["settings"][setting]
            m = s["model"]
            where = f" <small>{e(m['path'])}</small>" if m.get("path") else ""
            cells += (f"<td>{s['physics_dt'] * 1000:g} ms / {s['control_dt'] * 1000:g} ms</td>"
                      f"<td>{e(m['source'])}: {e(m['collision'])} collision, {m['collision_geoms']} geoms "
                      f"touch the floor{where}</td>")  # fmt: skip
        parts.append(f"<tr><td>{title}</td>{cells}</tr>")
    parts.append("</table>")

    parts.append("<h2>Criteria</h2>")
    if two:
        comp = report["comparison"]
        parts.append("<table><tr><th>criterion</th><th>unit</th><th>A</th><th>A verdict</th><th>B</th>"
                     "<th>B verdict</th><th>warn</th><th>fail</th></tr>")  # fmt: skip
        for r in comp["criteria"]:
            b = report["thresholds"][r["key"]]
            parts.append(
                f"<tr><td>{e(r['title'])}</td><td>{e(r['unit'])}</td><td class='num'>{_fmt(r['A'], r['unit'])}</td>"
                f"{_badge(r['A_verdict'])}<td class='num'>{_fmt(r['B'], r['unit'])}</td>{_badge(r['B_verdict'])}"
                f"<td class='num'>{_fmt(b['warn'], r['unit'])}</td><td class='num'>{_fmt(b['fail'], r['unit'])}</td></tr>"
            )
        parts.append("</table>")
    else:
        p = policies[0]
        parts.append("<table><tr><th>criterion</th><th>value</th><th>unit</th><th>verdict</th><th>decided by</th></tr>")
        for r in p["criteria"]:
            parts.append(
                f"<tr><td>{e(r['title'])}</td><td class='num'>{_fmt(r['value'], r['unit'])}</td><td>{e(r['unit'])}</td>"
                f"{_badge(r['verdict'])}<td><small>{e(r['reason'])}</small></td></tr>"
            )
        parts.append("</table>")

    for p in policies:
        # Criteria down, clips across (each cell: the clip's value, coloured by its verdict).
        who = f" — {e(p['label'])}" if two else ""
        parts.append(f"<h2>Per clip{who}</h2><div style='overflow-x:auto'><table><tr><th>criterion</th>"
                     + "".join(f"<th>{e(Path(c['motion']).stem)}</th>" for c in p["clips"]) + "</tr>")  # fmt: skip
        parts.append("<tr><td><b>overall</b></td>" + "".join(_badge(c["overall"]) for c in p["clips"]) + "</tr>")
        by_key = [{row["key"]: row for row in c["criteria"]} for c in p["clips"]]
        for r in p["criteria"]:
            cells = "".join(
                f"<td class='v {rows[r['key']]['verdict']}' title='{e(rows[r['key']]['reason'])}'>"
                f"{_fmt(rows[r['key']]['value'], r['unit'])}</td>"
                if r["key"] in rows
                else "<td>—</td>"
                for rows in by_key
            )
            parts.append(f"<tr><td>{e(r['title'])} <small>({e(r['unit'])})</small></td>{cells}</tr>")
        parts.append("</table></div>")

    parts.append("<h2>Sim-to-sim: training-like against validation</h2><table><tr><th>metric</th><th>unit</th>")
    for p in policies:
        who = f"{p['label']} " if two else ""
        parts.append(f"<th>{who}training-like</th><th>{who}validation</th>")
    parts.append("</tr>")
    for key, title, unit in SIDE_BY_SIDE:
        cells = "".join(
            f"<td class='num'>{_fmt(p['side_by_side']['nominal'].get(key), unit)}</td>"
            f"<td class='num'>{_fmt(p['side_by_side']['validation'].get(key), unit)}</td>"
            for p in policies
        )
        parts.append(f"<tr><td>{e(title)}</td><td>{e(unit)}</td>{cells}</tr>")
    parts.append("</table>")

    for title, name in plots:
        parts.append(f"<h2>{e(title)}</h2><img src='{e(name)}' alt='{e(title)}'>")

    for p in policies:
        if p["errors"]:
            parts.append(f"<h2>Runs that could not run{' — ' + e(p['label']) if two else ''}</h2><ul>")
            parts.extend(f"<li>{e(str(x['motion']))} [{e(x['setting'])}]: {e(x['error'])}</li>" for x in p["errors"])
            parts.append("</ul>")
    parts.append("<h2>Thresholds</h2><table><tr><th>criterion</th><th>worse when</th><th>warn</th><th>fail</th></tr>")
    for c in CRITERIA:
        b = report["thresholds"][c.key]
        parts.append(f"<tr><td>{e(c.title)} <small>[{e(c.key)}]</small></td><td>{'bigger' if c.worse == 'higher' else 'smaller'}"
                     f"</td><td class='num'>{b['warn']:g}</td><td class='num'>{b['fail']:g}</td></tr>")  # fmt: skip
    src = cfg.get("thresholds_file") or "gmt_play/evaluation/check_thresholds.toml"
    parts.append(f"</table><p><small>thresholds: {e(str(src))} (over the defaults)</small></p></body></html>")
    return "\n".join(parts)
