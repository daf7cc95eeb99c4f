"""`gmt-train plot RUN_DIR`: training curves from progress.csv (return, episode length, reward terms,
losses, time split) as one PNG; `gmt-train plot RUN_A RUN_B ... --out F.png`: runs overlaid."""

from __future__ import annotations

import csv
import sys
from pathlib import Path


def progress_rows(run_dir: Path) -> list[dict]:
    """The rows of `run_dir`/progress.csv, one per sample count: a run resumed from a checkpoint logs
    again the iterations after it, and the last of each is the one the run went on from."""
    rows = list({r["samples"]: r for r in csv.DictReader(open(run_dir / "progress.csv"))}.values())
    if not rows:
        raise ValueError(f"{run_dir}/progress.csv has no rows yet")
    return rows


def _series(rows: list[dict], key: str) -> tuple[list[float], list[float]]:
    """(samples in M, value) of the rows that logged `key` (some keys are logged only now and then)."""
    pts = [(float(r["samples"]) / 1e6, float(r[key])) for r in rows if r.get(key) not in (None, "")]
    return [p[0] for p in pts], [p[1] for p in pts]


def plot_run(run_dir: str | Path, out: str | Path | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    rows = progress_rows(run_dir)

    def series(key):
        return _series(rows, key)

    if "loss/imitation" in rows[0]:
        fig, axes = plt.subplots(1, 3, figsize=(14, 4))
        axes[0].plot(*series("loss/imitation"), lw=1)
        axes[0].set_yscale("log")
        axes[0].set_title("DAgger imitation loss (L2 to the teacher)")
        axes[1].plot(*series("episode/fall_rate"), lw=1)
        axes[1].set_title("falls per step (the student drives)")
        _eval_panel(axes[2], series)
        return _save(fig, axes, run_dir, out, plt)
    fig, axes = plt.subplots(2, 3, figsize=(15, 7))
    ax = axes[0, 0]
    ax.plot(*series("episode/return"), label="episode return")
    ax2 = ax.twinx()
    ax2.plot(*series("episode/length"), color="tab:orange", alpha=0.6, label="episode length (steps)")
    ax.set_title("episodes")
    ax.legend(loc="upper left", fontsize=8)
    ax2.legend(loc="lower right", fontsize=8)
    ax = axes[0, 1]
    for k in rows[-1]:
        if k.startswith("/reward/") and k not in ("/reward/alive",):
            ax.plot(*series(k), label=k[8:], lw=1)
    ax.set_title("reward terms (mean per step)")
    ax.legend(fontsize=7, ncol=2)
    ax = axes[0, 2]
    for k in ("loss/value", "loss/surrogate", "kl"):
        if k in rows[-1]:
            ax.plot(*series(k), label=k, lw=1)
    ax.set_yscale("symlog", linthresh=1e-3)
    ax.set_title("learner")
    ax.legend(fontsize=8)
    ax = axes[1, 0]
    ax.plot(*series("time/update_share"), label="update share of wall time")
    for k in ("/episode/fall_rate", "/episode/tracking_fail_rate"):
        if k in rows[-1]:
            ax.plot(*series(k), label=k[9:], lw=1)
    ax.set_title("time split and terminations")
    ax.legend(fontsize=8)
    _eval_panel(axes[1, 1], series)
    ax = axes[1, 2]
    ax.plot(*series("lr"), lw=1)
    ax.set_yscale("log")
    ax.set_title("adaptive learning rate")
    return _save(fig, axes, run_dir, out, plt)


def _eval_panel(ax, series) -> None:
    """Held-out clips, evaluated from their first frame every `eval_every` iterations."""
    ax.plot(*series("eval/E_mpkpe"), "o-", ms=3, label="E_mpkpe (mm)")
    ax.set_ylabel("E_mpkpe (mm)")
    ax2 = ax.twinx()
    ax2.plot(*series("eval/completion"), "s-", ms=3, color="tab:green", label="completion")
    ax2.plot(*series("eval/E_mpjpe"), "^-", ms=3, color="tab:red", label="E_mpjpe (rad)")
    ax2.set_ylim(0, 1.05)
    ax.set_title("held-out clips")
    ax.legend(loc="upper left", fontsize=8)
    ax2.legend(loc="lower right", fontsize=8)


def plot_holdout(run_dir: str | Path, out: str | Path) -> Path:
    """Held-out completion and E_mpjpe against samples, teacher and student side by side (the
    evaluation each logs every `eval_every` iterations: held-out clips from their first frame)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    stages = [("teacher", run_dir), ("student", run_dir / "student")]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for label, folder in stages:
        if not (folder / "progress.csv").exists():
            continue
        rows = progress_rows(folder)
        for ax, key in zip(axes, ("eval/completion", "eval/E_mpjpe")):
            ax.plot(*_series(rows, key), "o-", ms=3, lw=1, label=label)
    axes[0].set_title("held-out clips: mean completion")
    axes[0].set_ylim(0, 1.02)
    axes[1].set_title("held-out clips: E_mpjpe (rad)")
    for ax in axes:
        ax.set_xlabel("samples (M)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return Path(out)


COMPARE = ("episode/length", "/reward/joint_pos", "/reward/root_vel", "/reward/key_body")


def plot_compare(run_dirs: list[str | Path], out: str | Path, keys: tuple[str, ...] = COMPARE) -> Path:
    """The runs' `keys` against samples, one panel per key and one line per run; by default episode
    length and the tracking terms (for runs with the same reward weights: compared as logged)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.6), squeeze=False)
    axes = axes[0]
    for run in map(Path, run_dirs):
        rows = progress_rows(run)
        for ax, key in zip(axes, keys):
            ax.plot(*_series(rows, key), lw=1, label=run.name)
    for ax, key in zip(axes, keys):
        ax.set_title(key.strip("/").replace("reward/", "reward term: "))
        ax.set_xlabel("samples (M)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return Path(out)


def _save(fig, axes, run_dir: Path, out, plt) -> Path:
    for a in axes.flat:
        a.set_xlabel("samples (M)")
    fig.suptitle(f"gmt-train: {run_dir.name}")
    fig.tight_layout()
    out = Path(out) if out else run_dir / "curves.png"
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def register(sub) -> None:
    pl = sub.add_parser("plot", help="training curves of a run as a PNG")
    pl.add_argument("run_dir", nargs="+", help="one run (its curves), or several (overlaid; needs --out)")
    pl.add_argument("--out", default=None)
    pl.set_defaults(func=main)


def main(args) -> int:
    if len(args.run_dir) == 1:
        print(f"wrote {plot_run(args.run_dir[0], args.out)}")
        return 0
    if not args.out:
        print("gmt-train plot: several runs are overlaid into one file; give --out F.png", file=sys.stderr)
        return 2
    print(f"wrote {plot_compare(args.run_dir, args.out)}")
    return 0
