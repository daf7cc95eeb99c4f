"""Evaluation reports: report.json, report.csv and report.html, whose plots are PNG files beside it."""

from __future__ import annotations

import csv
import html
import json
import re
from pathlib import Path

import numpy as np

from gmt_play.evaluation.runner import ClipResult
from gmt_play.metrics import METRIC_KEYS, aggregate, top_percentile_curve

TABLE_KEYS = ("E_mpkpe", "E_mpjpe", "E_vel", "E_yaw_vel", "global_mpkpe", "success", "completion")
UNITS = {"E_mpkpe": "mm", "E_mpjpe": "rad", "E_vel": "m/s", "E_yaw_vel": "rad/s", "global_mpkpe": "mm"}


def build_report(results: list[ClipResult], config: dict) -> dict:
    groups: dict[str, list[ClipResult]] = {}
    for r in results:
        groups.setdefault(r.label or "default", []).append(r)
    return {
        "config": config,
        "aggregate": aggregate([r.summary for r in groups.get("default", results)]),
        "settings": {label: {**aggregate([r.summary for r in rs]), "clips": len(rs)} for label, rs in groups.items()},
        "clips": [{"motion": r.motion, "setting": r.label or "default", **r.summary} for r in results],
        "failures": [
            {"motion": r.motion, "setting": r.label or "default", "reason": r.summary.get("reason")}
            for r in results
            if not r.summary.get("success")
        ],
    }


def write_reports(out: Path, results: list[ClipResult], config: dict) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    report = build_report(results, config)
    (out / "report.json").write_text(json.dumps(report, indent=2, default=float))
    keys = ["motion", "setting", *TABLE_KEYS, "reason", "steps", "torque_limit_share", "joint_limit_share", "foot_slip"]
    with open(out / "report.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        for row in report["clips"]:
            w.writerow(row)
    (out / "report.html").write_text(render_html(report, results, out))
    return report


PLOT_PREFIX = "report_plot_"  # the PNG files report.html links, beside it


def _png(fig, out: Path, name: str) -> str:
    """Save the figure as `out`/report_plot_<name>.png; returns the file name report.html links."""
    import matplotlib.pyplot as plt

    file = PLOT_PREFIX + re.sub(r"[^A-Za-z0-9_.-]+", "_", name) + ".png"
    fig.savefig(out / file, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    return file


def _plots(results: list[ClipResult], out: Path) -> list[tuple[str, str]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plots = []
    default = [r for r in results if not r.label and r.series]
    if default:
        fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
        for r in default:
            axes[0].plot(r.series["time"], r.series["E_mpkpe"], label=Path(r.motion).stem, lw=1)
            axes[1].plot(r.series["time"], r.series["E_mpjpe"], lw=1)
        axes[0].set_ylabel("E_mpkpe (mm)")
        axes[1].set_ylabel("E_mpjpe (rad)")
        axes[1].set_xlabel("time (s)")
        if len(default) <= 12:
            axes[0].legend(fontsize=7, ncol=2)
        plots.append(("Tracking error over time", _png(fig, out, "tracking_error")))
        values = [r.summary.get("E_mpkpe", np.nan) for r in default]
        p, e = top_percentile_curve(np.array(values))
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.plot(p, e)
        ax.set_xlabel("top percentile of clips (%)")
        ax.set_ylabel("E_mpkpe (mm)")
        ax.set_title("Top-percentile tracking error")
        plots.append(("Top-percentile error over clips", _png(fig, out, "top_percentile")))
        gated = [r for r in default if "gating" in r.series]
        for k, r in enumerate(gated[:8]):
            g = np.array(r.series["gating"])
            fig, ax = plt.subplots(figsize=(9, 2.6))
            ax.stackplot(r.series["time"], g.T, labels=[f"expert {i}" for i in range(g.shape[1])])
            ax.set_ylim(0, 1)
            ax.set_xlabel("time (s)")
            ax.set_ylabel("gating weight")
            ax.legend(fontsize=7, loc="upper right", ncol=min(g.shape[1], 8))
            plots.append(
                (f"Gating weights: {Path(r.motion).stem}", _png(fig, out, f"gating_{k}_{Path(r.motion).stem}"))
            )
    return plots


def _fmt(v) -> str:
    if isinstance(v, float):
        return "—" if np.isnan(v) else f"{v:.4g}"
    return html.escape(str(v))


def render_html(report: dict, results: list[ClipResult], out: Path, plots_note: str | None = None) -> str:
    """The page; its plots are drawn from `results` and written to `out` as PNG files (those of an
    earlier report removed); `plots_note` says where they come from when that is not `report`'s run."""
    out.mkdir(parents=True, exist_ok=True)
    for stale in out.glob(PLOT_PREFIX + "*.png"):
        stale.unlink()
    head = "".join(f"<th>{k}{' (' + UNITS[k] + ')' if k in UNITS else ''}</th>" for k in TABLE_KEYS)
    agg = report["aggregate"]
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>gmt-play evaluation</title>",
        "<style>body{font-family:sans-serif;margin:2em;max-width:1100px}table{border-collapse:collapse}"
        "td,th{border:1px solid #ccc;padding:3px 8px;font-size:13px}th{background:#eee}.fail{color:#b00}</style>",
        "</head><body><h1>gmt-play evaluation</h1>",
        f"<p>policy <code>{html.escape(str(report['config'].get('policy')))}</code>, "
        f"{len(report['clips'])} runs, {len(report['failures'])} failed.</p>",
        "<h2>Summary (mean over steps, then over clips)</h2><table><tr><th>setting</th>" + head + "</tr>",
    ]
    for label, a in report["settings"].items():
        parts.append(
            f"<tr><td>{html.escape(label)}</td>"
            + "".join(f"<td>{_fmt(a.get(k, np.nan))}</td>" for k in TABLE_KEYS)
            + "</tr>"
        )
    parts.append("</table>")
    if len(report["settings"]) > 1:
        parts.append(
            "<h2>Robustness sweep: success rate per setting</h2><table><tr><th>setting</th><th>success rate</th><th>clips</th></tr>"
        )
        for label, a in report["settings"].items():
            parts.append(
                f"<tr><td>{html.escape(label)}</td><td>{a.get('success', 0):.0%}</td><td>{a['clips']}</td></tr>"
            )
        parts.append("</table>")
    parts.append("<h2>Per clip</h2><table><tr><th>motion</th><th>setting</th>" + head + "<th>reason</th></tr>")
    for c in report["clips"]:
        cls = "" if c.get("success") else " class='fail'"
        parts.append(
            f"<tr{cls}><td>{html.escape(Path(c['motion']).name)}</td><td>{html.escape(c['setting'])}</td>"
            + "".join(f"<td>{_fmt(c.get(k, np.nan))}</td>" for k in TABLE_KEYS)
            + f"<td>{html.escape(str(c.get('reason')))}</td></tr>"
        )
    parts.append("</table>")
    if plots_note:
        parts.append(f"<p><em>{html.escape(plots_note)}</em></p>")
    for title, src in _plots(results, out):
        parts.append(f"<h2>{html.escape(title)}</h2><img src='{html.escape(src)}' alt='{html.escape(title)}'>")
    if not any("gating" in r.series for r in results):
        parts.append("<p>This policy has no gating output.</p>")
    parts.append(f"<h2>Aggregate</h2><pre>{html.escape(json.dumps(agg, indent=1, default=float))}</pre>")
    parts.append("</body></html>")
    return "\n".join(parts)


__all__ = ["write_reports", "build_report", "render_html", "METRIC_KEYS"]
