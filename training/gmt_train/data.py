"""Training data: a dataset folder or manifest (TOML/JSON) loaded as 23-DoF motions."""

from __future__ import annotations

from pathlib import Path

from gmt_play.motion.dataset import load_dataset_motions
from gmt_play.motion.motion import Motion, to_dof

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "motions" / "manifest.toml"


def load_training_motions(paths: list[str | Path] | None = None, fps: float | None = None) -> list[Motion]:
    """Every clip of every dataset given (default: the shipped motions), converted to 23-DoF."""
    out: list[Motion] = []
    for p in paths or [SHIPPED]:
        out.extend(to_dof(m, 23) for m in load_dataset_motions(Path(p), fps=fps))
    if not out:
        raise ValueError(f"no motions found in {paths}")
    return out
