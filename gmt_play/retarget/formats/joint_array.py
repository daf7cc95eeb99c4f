"""Generic (T, J, 3) joint-position arrays (.npy, .npz, .csv) described by a mapping file (.toml / .json)."""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gmt_play.motion.errors import MotionFormatError
from gmt_play.motion.formats.safe_npz import NPY_MAGIC, SafeNpz
from gmt_play.motion.validate import DEFAULT_LIMITS, Limits, check_file_size, scan_text_table
from gmt_play.retarget.formats.common import (
    ZIP_MAGIC,
    finish_human,
    float_array,
    load_numeric_npy,
    roles_to_indices,
    unit_value,
)
from gmt_play.retarget.human import HumanMotion, y_up_to_z_up
from gmt_play.retarget.skeletons import SKELETONS, Skeleton


@dataclass(frozen=True)
class JointMapping:
    """What a generic (T, J, 3) array means; see docs/human_formats.md for the file schema."""

    fps: float
    up: str  # "y" or "z"
    unit_m: float  # metres per file unit
    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    canonical: dict[str, int]
    source: str = "<mapping>"


def _read_mapping_file(path: Path) -> dict:
    text = path.read_text(encoding="utf-8")
    if path.suffix.lower() == ".json":
        try:
            return json.loads(text)
        except json.JSONDecodeError as err:
            raise MotionFormatError(path, None, f"invalid JSON ({err})") from None
    try:
        if sys.version_info >= (3, 11):
            import tomllib
        else:  # pragma: no cover - Python 3.10
            import tomli as tomllib
    except ImportError:  # Python 3.10
        raise MotionFormatError(
            path, None, "TOML mapping files need Python >= 3.11; write the mapping as JSON"
        ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise MotionFormatError(path, None, f"invalid TOML ({err}); a .json mapping is read as JSON") from None


def load_mapping(mapping: str | Path | Mapping[str, Any]) -> JointMapping:
    """Parse and check a mapping (a .toml / .json file, or the same as a dict)."""
    if isinstance(mapping, Mapping):
        where, raw = "<mapping>", dict(mapping)
    else:
        where = str(mapping)
        if not Path(mapping).is_file():
            raise MotionFormatError(where, None, "mapping file not found")
        raw = _read_mapping_file(Path(mapping))
    if not isinstance(raw, dict):
        raise MotionFormatError(where, None, f"expected a table of fields, got {type(raw).__name__}")
    known = {"fps", "up", "unit", "joint_names", "canonical", "parents", "skeleton"}
    extra = sorted(set(raw) - known)
    if extra:
        raise MotionFormatError(where, extra[0], f"unknown field (expected {sorted(known)})")

    skeleton: Skeleton | None = None
    if "skeleton" in raw:
        skeleton = SKELETONS.get(str(raw["skeleton"]))
        if skeleton is None:
            raise MotionFormatError(
                where, "skeleton", f"unknown skeleton {raw['skeleton']!r} (expected one of {list(SKELETONS)})"
            )
    for key in ("fps", "up") + (() if skeleton else ("joint_names", "canonical")):
        if key not in raw:
            raise MotionFormatError(where, key, "missing (required)")

    fps = raw["fps"]
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 0 < fps <= DEFAULT_LIMITS.max_fps:
        raise MotionFormatError(
            where, "fps", f"expected frames per second in (0, {DEFAULT_LIMITS.max_fps}], got {fps!r}"
        )
    if raw["up"] not in ("y", "z"):
        raise MotionFormatError(where, "up", f"expected 'y' or 'z', got {raw['up']!r}")
    unit_m = unit_value(where, "unit", raw.get("unit", "m"))

    names = raw.get("joint_names", skeleton.joint_names if skeleton else None)
    if not isinstance(names, (list, tuple)) or not names or not all(isinstance(n, str) for n in names):
        raise MotionFormatError(where, "joint_names", "expected a non-empty list of joint names")
    if len(set(names)) != len(names):
        raise MotionFormatError(where, "joint_names", "a joint name is repeated")
    default_parents = skeleton.parents if skeleton and tuple(names) == skeleton.joint_names else [-1] * len(names)
    parents = raw.get("parents", default_parents)
    if (
        not isinstance(parents, (list, tuple))
        or len(parents) != len(names)
        or not all(isinstance(p, int) and not isinstance(p, bool) and -1 <= p < i for i, p in enumerate(parents))
    ):
        raise MotionFormatError(
            where, "parents", f"expected {len(names)} indices, each -1 (a root) or an earlier joint's index"
        )
    roles = raw.get("canonical", skeleton.canonical if skeleton else None)
    canonical = roles_to_indices(where, "canonical", roles, names)
    return JointMapping(float(fps), raw["up"], unit_m, tuple(names), tuple(parents), canonical, where)


def _bad_csv_line(path: str | Path, header_line: int) -> MotionFormatError:
    """np.loadtxt failed: stream the file again to name the first bad line."""
    width = None
    with open(path, encoding="utf-8", errors="replace") as f:
        for n, line in enumerate(f, 1):
            if n <= header_line or not line.strip() or line.lstrip().startswith("#"):
                continue
            try:
                values = [float(c) for c in line.split(",")]
            except ValueError:
                return MotionFormatError(
                    path, f"line {n}", f"expected comma-separated numbers, found {line.strip()[:60]!r}"
                )
            width = len(values) if width is None else width
            if len(values) != width:
                return MotionFormatError(
                    path, f"line {n}", f"expected {width} values like the first row, found {len(values)}"
                )
    return MotionFormatError(path, None, "not a table of comma-separated numbers")


def _read_csv_rows(path: str | Path, limits: Limits) -> np.ndarray:
    """A CSV table of numbers (one header line of names allowed), its rows counted and checked
    against `limits` before numpy parses it."""
    table = scan_text_table(path, limits, header_allowed=True, errors="replace")
    if not table.rows:
        raise MotionFormatError(path, None, "no rows of numbers")
    try:
        return np.loadtxt(path, delimiter=",", dtype=np.float64, ndmin=2, skiprows=table.header_line, encoding="utf-8")
    except (ValueError, UnicodeDecodeError):
        raise _bad_csv_line(path, table.header_line) from None


def _read_joint_data(path: str | Path, num_joints: int, limits: Limits) -> tuple[np.ndarray, str]:
    """(T, J, 3) raw values and the field they came from."""
    check_file_size(path, limits)
    with open(path, "rb") as fh:
        head = fh.read(4096)
    if head.startswith(NPY_MAGIC):
        field, arr = "array", load_numeric_npy(path, "array", limits)
    elif head.startswith(ZIP_MAGIC):
        with SafeNpz(path, limits) as npz:  # each member's header is checked before it is read
            field = next((k for k in ("positions", "joints") if k in npz.files), None)
            if field is None:
                raise MotionFormatError(
                    path, "positions", f"missing: expected array 'positions' or 'joints', found {npz.files}"
                )
            arr = npz[field]
    else:
        if b"\0" in head:
            raise MotionFormatError(path, None, "binary data; expected .npy, .npz or CSV text")
        flat = _read_csv_rows(path, limits)
        if flat.shape[1] != num_joints * 3:
            raise MotionFormatError(
                path,
                "columns",
                f"expected {num_joints}·3 = {num_joints * 3} values per row (x,y,z per joint), found {flat.shape[1]}",
            )
        return flat.reshape(len(flat), num_joints, 3), "columns"
    arr = float_array(path, field, arr, f"(T, {num_joints}, 3)")
    if arr.ndim != 3 or arr.shape[1:] != (num_joints, 3) or arr.shape[0] < 1:
        raise MotionFormatError(
            path, field, f"expected shape (T, {num_joints}, 3) for the mapping's {num_joints} joints, got {arr.shape}"
        )
    return arr, field


def read_joint_array(
    path: str | Path, mapping: str | Path | Mapping[str, Any], limits: Limits = DEFAULT_LIMITS
) -> HumanMotion:
    """A (T, J, 3) joint-position array (.npy; .npz key 'positions' or 'joints'; .csv of T rows of
    J·3 values) described by a mapping (file or dict): fps, up, unit, joint_names, canonical, parents."""
    m = load_mapping(mapping)
    arr, field = _read_joint_data(path, len(m.joint_names), limits)
    positions = arr * m.unit_m
    if m.up == "y":
        positions = y_up_to_z_up(positions)
    meta = {
        "format": "joint-array",
        "up": m.up,
        "unit_m": m.unit_m,
        "unit_source": "mapping",
        "mapping": m.source,
        "field": field,
    }
    return finish_human(path, positions, list(m.joint_names), list(m.parents), m.canonical, m.fps, meta, limits=limits)
