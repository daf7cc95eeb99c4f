"""Training data: dataset folders or manifests (TOML/JSON) loaded as 23-DoF motions.

Manifest clips may be G1 motion files or human motion files (BVH, MDM `.npy`), which are retargeted
to the G1 with the project's retargeter (cached under data/cache/retargeted, keyed by the file's
content and the options, so a run that resumes does not retarget again). With `mirror`, every clip
also enters as its left-right mirror image (`<name>~mirror`, same split).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from gmt_play.motion.dataset import DatasetEntry, load_dataset, load_entry
from gmt_play.motion.mirror import mirror as mirror_motion
from gmt_play.motion.motion import Motion, to_dof
from gmt_play.retarget.dataset import RETARGET_FPS, is_human, reader_options, retarget_entry, with_provenance

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "motions" / "manifest.toml"
CACHE = REPO / "data" / "cache" / "retargeted"


def retargeted(entry: DatasetEntry, cache: Path | None = None) -> Motion:
    """The human clip of `entry` retargeted to the 23-DoF G1 (cached)."""
    from gmt_play.motion.io import load_motion, save_motion

    cache = cache or CACHE
    key = hashlib.sha256(
        entry.path.read_bytes() + f"|{sorted(reader_options(entry).items())}|fps={RETARGET_FPS}".encode()
    ).hexdigest()
    cached = cache / f"{key[:20]}.npz"
    if cached.is_file():
        return with_provenance(load_motion(cached), entry)
    motion = retarget_entry(entry)
    cache.mkdir(parents=True, exist_ok=True)
    save_motion(motion, cached)
    return motion


def load_training_motions(paths: list[str | Path] | None = None, fps: float | None = None,
                          mirror: bool = False) -> list[Motion]:  # fmt: skip
    """Every clip of every dataset given (default: the shipped motions), converted to 23-DoF."""
    out: list[Motion] = []
    for p in paths or [SHIPPED]:
        for entry in load_dataset(Path(p)):
            motion = retargeted(entry) if is_human(entry) else load_entry(entry, fps=fps)
            out.append(to_dof(motion, 23))
    if not out:
        raise ValueError(f"no motions found in {paths}")
    if mirror:
        out += [mirror_motion(m) for m in out]
    return out


def is_held_out(motion: Motion, names: list[str] | set[str]) -> bool:
    """Held out by name (a clip's mirror goes with it) or by the manifest's `split = "holdout"`."""
    base = motion.name.removesuffix("~mirror")
    return motion.name in names or base in names or motion.meta.get("split") == "holdout"
