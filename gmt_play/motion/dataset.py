"""Datasets: a folder of motion files, or a manifest (TOML or JSON) listing clips.

A **folder** is searched recursively for `.pkl`, `.pickle`, `.npz` and `.csv` files (hidden files
and folders skipped, sorted by path). Each clip gets weight 1, its folder (relative to the
dataset root, "" at the top) as category, and `name` = its path relative to the root without
the extension. CSV clips take their fps from their sidecar JSON (see `formats/g1_csv.py`).

A **manifest** is a `.toml` or `.json` file:

    # optional defaults for every clip
    fps = 60               # frame rate for clips that store none (G1 CSV)
    weight = 1.0           # sampling weight, >= 0
    category = "dance"

    [[clips]]
    path = "csv/B_HandsUp.csv"   # required; relative paths resolve against the manifest's folder
    name = "hands_up"            # optional, default: the file's stem
    weight = 2.0                 # optional
    category = "gesture"         # optional
    fps = 60                     # optional (per-clip beats the default)
    source = "G1 Moves"          # optional provenance, kept in the motion's meta
    licence = "CC-BY-4.0"        # optional
    duration_s = 12.4            # optional, informational
    split = "holdout"            # optional: "train" (default) or "holdout" (never trained on)
    sample = 0                   # human files only: the sample and repetition of an MDM results file
    repetition = 1

A clip may be a human motion file (BVH, MDM/HumanML3D `.npy`): training retargets it to the G1
(`gmt_train.data`); the runtime's readers take G1 motion files only.

    [[clips]]
    path = "gmt"                 # a folder: every motion file under it, with this entry's settings

JSON is the same structure: `{"fps": 60, "clips": [{"path": "...", "weight": 2}, "other.pkl"]}`; a
clip may also be a bare path string. Unknown keys are errors (a typo like `wieght` must not be
ignored silently).
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from gmt_play.motion.errors import MotionFormatError
from gmt_play.motion.motion import Motion

MOTION_EXTENSIONS = (".pkl", ".pickle", ".npz", ".csv")
MANIFEST_EXTENSIONS = (".toml", ".json")
_CLIP_KEYS = {
    "path",
    "name",
    "weight",
    "category",
    "fps",
    "source",
    "licence",
    "duration_s",
    "split",
    "sample",
    "repetition",
}
SPLITS = ("train", "holdout")
_TOP_KEYS = {"clips", "weight", "category", "fps", "name", "description"}


@dataclass(frozen=True)
class DatasetEntry:
    path: Path
    name: str
    weight: float = 1.0
    category: str = ""
    fps: float | None = None  # only needed for formats that store no frame rate (G1 CSV)
    split: str = "train"  # "holdout": evaluated, never trained on
    source: str = ""
    licence: str = ""
    sample: int | None = None  # MDM results files: which sample and repetition
    repetition: int | None = None


def motion_files(folder: str | Path) -> list[Path]:
    """Motion files under `folder`, recursively, sorted, hidden entries skipped."""
    folder = Path(folder)
    found = (p for p in folder.rglob("*") if p.suffix.lower() in MOTION_EXTENSIONS and p.is_file())
    return sorted(p for p in found if not any(part.startswith(".") for part in p.relative_to(folder).parts))


def _folder_entries(
    folder: Path, weight: float = 1.0, category: str | None = None, fps: float | None = None
) -> list[DatasetEntry]:
    out = []
    for p in motion_files(folder):
        rel = p.relative_to(folder)
        # No category given: the sub-folder is the category (clips at the top get "").
        cat = category if category is not None else ("" if rel.parent == Path(".") else rel.parent.as_posix())
        out.append(DatasetEntry(path=p, name=rel.with_suffix("").as_posix(), weight=weight, category=cat, fps=fps))
    return out


def _read_manifest(path: Path) -> dict:
    try:
        if path.suffix.lower() == ".toml":
            if sys.version_info >= (3, 11):
                import tomllib
            else:  # Python 3.10
                import tomli as tomllib

            data = tomllib.loads(path.read_text(encoding="utf-8"))
        else:
            data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, ValueError) as err:  # TOMLDecodeError and JSONDecodeError are ValueErrors
        raise MotionFormatError(path, None, f"not a valid {path.suffix[1:].upper()} manifest ({err})") from None
    if isinstance(data, list):  # a JSON list of clips is accepted as shorthand
        data = {"clips": data}
    if not isinstance(data, dict):
        raise MotionFormatError(path, None, f"expected a table/object with a 'clips' list, got {type(data).__name__}")
    return data


def _number(manifest: Path, field: str, value, positive: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise MotionFormatError(manifest, field, f"expected a finite number, got {value!r}")
    if (positive and value <= 0) or value < 0:
        raise MotionFormatError(manifest, field, f"expected a number {'> 0' if positive else '>= 0'}, got {value!r}")
    return float(value)


def _string(manifest: Path, field: str, value) -> str:
    if not isinstance(value, str):
        raise MotionFormatError(manifest, field, f"expected a string, got {value!r}")
    return value


def _index(manifest: Path, field: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise MotionFormatError(manifest, field, f"expected an integer >= 0, got {value!r}")
    return value


def _manifest_entries(manifest: Path) -> list[DatasetEntry]:
    data = _read_manifest(manifest)
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise MotionFormatError(manifest, unknown[0], f"unknown key (allowed at the top: {sorted(_TOP_KEYS)})")
    clips = data.get("clips")
    if not isinstance(clips, list):
        raise MotionFormatError(
            manifest,
            "clips",
            f"expected a list of clips, got {type(clips).__name__ if clips is not None else 'nothing'}",
        )
    d_weight = _number(manifest, "weight", data.get("weight", 1.0), positive=False)
    d_fps = None if data.get("fps") is None else _number(manifest, "fps", data["fps"], positive=True)
    d_cat = None if data.get("category") is None else _string(manifest, "category", data["category"])
    base = manifest.parent
    out: list[DatasetEntry] = []
    for i, clip in enumerate(clips):
        where = f"clips[{i}]"
        if isinstance(clip, str):
            clip = {"path": clip}
        if not isinstance(clip, dict):
            raise MotionFormatError(manifest, where, f"expected a path string or a table with 'path', got {clip!r}")
        unknown = sorted(set(clip) - _CLIP_KEYS)
        if unknown:
            raise MotionFormatError(manifest, f"{where}.{unknown[0]}", f"unknown key (allowed: {sorted(_CLIP_KEYS)})")
        if "path" not in clip:
            raise MotionFormatError(manifest, f"{where}.path", "missing (every clip needs a path)")
        rel = Path(_string(manifest, f"{where}.path", clip["path"])).expanduser()
        target = rel if rel.is_absolute() else base / rel
        weight = _number(manifest, f"{where}.weight", clip["weight"], positive=False) if "weight" in clip else d_weight
        fps = _number(manifest, f"{where}.fps", clip["fps"], positive=True) if "fps" in clip else d_fps
        category = _string(manifest, f"{where}.category", clip["category"]) if "category" in clip else d_cat
        if target.is_dir():
            if "name" in clip:
                raise MotionFormatError(manifest, f"{where}.name", "a folder entry names many clips; drop 'name'")
            found = _folder_entries(target, weight, category, fps)
            if not found:
                raise MotionFormatError(
                    manifest, f"{where}.path", f"folder {target} holds no motion files ({', '.join(MOTION_EXTENSIONS)})"
                )
            out.extend(found)
            continue
        if not target.is_file():
            raise MotionFormatError(manifest, f"{where}.path", f"{target} does not exist")
        name = _string(manifest, f"{where}.name", clip["name"]) if "name" in clip else target.stem
        split = _string(manifest, f"{where}.split", clip.get("split", "train"))
        if split not in SPLITS:
            raise MotionFormatError(manifest, f"{where}.split", f"expected one of {list(SPLITS)}, got {split!r}")
        if "duration_s" in clip:
            _number(manifest, f"{where}.duration_s", clip["duration_s"], positive=False)
        out.append(DatasetEntry(path=target, name=name, weight=weight, category=category or "", fps=fps, split=split,
                                source=_string(manifest, f"{where}.source", clip.get("source", "")),
                                licence=_string(manifest, f"{where}.licence", clip.get("licence", "")),
                                **{k: _index(manifest, f"{where}.{k}", clip[k]) for k in ("sample", "repetition") if k in clip}))  # fmt: skip
    _check_unique_names(manifest, out)
    return out


def _check_unique_names(manifest: Path, entries: list[DatasetEntry]) -> None:
    """Reports, held-out lists and sampling statistics go by clip name: two clips may not share one."""
    seen: dict[str, Path] = {}
    for e in entries:
        if e.name in seen:
            raise MotionFormatError(manifest, "clips", f"two clips are named {e.name!r} ({seen[e.name]} and {e.path}); "
                                    "give one a 'name' of its own")  # fmt: skip
        seen[e.name] = e.path


def is_manifest(path: str | Path) -> bool:
    return Path(path).suffix.lower() in MANIFEST_EXTENSIONS and Path(path).is_file()


def load_dataset(path: str | Path) -> list[DatasetEntry]:
    """The clips of a folder, a manifest, or a single motion file (as a one-clip dataset)."""
    path = Path(path)
    if path.is_dir():
        return _folder_entries(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file or folder")
    if is_manifest(path):
        return _manifest_entries(path)
    return [DatasetEntry(path=path, name=path.stem)]


def expand(paths: Iterable[str | Path]) -> list[DatasetEntry]:
    """`load_dataset` over several paths, concatenated (for CLI commands taking PATH...)."""
    return [entry for p in paths for entry in load_dataset(p)]


def load_entry(entry: DatasetEntry, fps: float | None = None) -> Motion:
    """Load one clip: its manifest fps (or `fps`) for CSVs, its name, weight and category in meta."""
    from gmt_play.motion.io import load_motion

    motion = load_motion(entry.path, fps=entry.fps if entry.fps is not None else fps, name=entry.name)
    extra = {k: v for k, v in (("source", entry.source), ("licence", entry.licence)) if v}
    return motion.copy(meta={**motion.meta, "weight": entry.weight, "category": entry.category, "split": entry.split,
                             **extra})  # fmt: skip


def load_dataset_motions(path: str | Path, fps: float | None = None) -> list[Motion]:
    """Every clip of a dataset as a validated Motion (first bad file raises)."""
    return [load_entry(e, fps) for e in load_dataset(path)]
