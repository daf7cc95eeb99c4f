"""Manifest clips that are human motion (BVH, MDM `.npy`) as G1 motions, through the project's retargeter.

Training (`gmt_train.training_data`, which caches the result) and `gmt-play eval` (which writes it
beside its report) both read a manifest's human clips through `retarget_entry`, so a clip is the same
motion wherever it is used.
"""

from __future__ import annotations

import sys

from gmt_play.motion.dataset import DatasetEntry
from gmt_play.motion.motion import Motion

HUMAN_SUFFIXES = (".bvh", ".npy")
RETARGET_FPS = 50.0  # the G1 motions' frame rate: the control rate of the shipped policies


def is_human(entry: DatasetEntry) -> bool:
    return entry.path.suffix.lower() in HUMAN_SUFFIXES


def reader_options(entry: DatasetEntry) -> dict[str, int]:
    """The MDM sample and repetition the entry names (nothing for BVH)."""
    return {k: v for k, v in (("sample", entry.sample), ("repetition", entry.repetition)) if v is not None}


def retarget_entry(entry: DatasetEntry, dof: int = 23) -> Motion:
    """The entry's human clip retargeted to the G1 at RETARGET_FPS, named as the manifest names it."""
    from gmt_play.retarget.formats import load_human
    from gmt_play.retarget.retarget import retarget

    options = reader_options(entry)
    print(f"retargeting {entry.path.name} {options or ''} to the G1 ...", file=sys.stderr, flush=True)
    motion, _ = retarget(load_human(entry.path, **options), dof=dof, fps=RETARGET_FPS)
    return with_provenance(motion, entry)


def with_provenance(motion: Motion, entry: DatasetEntry) -> Motion:
    meta = {**motion.meta, "weight": entry.weight, "category": entry.category, "split": entry.split,
            "source": entry.source, "licence": entry.licence, "retargeted_from": entry.path.name}  # fmt: skip
    return motion.copy(name=entry.name, meta=meta)
