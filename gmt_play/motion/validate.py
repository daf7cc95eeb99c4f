"""Sanity checks every motion reader runs before it hands a `Motion` out.

`motion_problems` lists *all* problems (for `gmt-play motion validate`); `validate_motion` raises
the first one and otherwise returns the clip with float64 arrays and unit root quaternions.

Quaternion policy: real files carry root quaternions that are not quite unit length (GMT's
pickles: norms 0.947-0.997), so a norm inside `Limits.quat_norm_range` (default [0.5, 1.5]) is
silently normalised; a norm outside it (including zero) means the column holds something else
and the file is refused instead of being "repaired" into an arbitrary rotation.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gmt_play.motion.errors import MotionFormatError
from gmt_play.motion.motion import JOINT_SETS, Motion

_ENV_MAX_BYTES = "GMT_PLAY_MAX_MOTION_BYTES"
_ENV_MAX_FRAMES = "GMT_PLAY_MAX_MOTION_FRAMES"
_ENV_MAX_ARRAY_BYTES = "GMT_PLAY_MAX_MOTION_ARRAY_BYTES"
_ENV_MAX_PICKLE_ITEMS = "GMT_PLAY_MAX_PICKLE_ITEMS"

# 1 GiB: the largest real clip we know is a few MB; a bigger "motion" is a mistake or an attack.
DEFAULT_MAX_FILE_BYTES = 1 << 30
# 1 M frames = 5.5 h at 50 fps, 2.3 h of 120 fps mocap: longer than any real clip, yet small
# enough that a clip's arrays stay near 1 GB (1 M frames x (3 + 4 + 29 joints + 38 bodies x 3)
# float64 = 1.2 GB). One default for disk files and uploads: a 10 M default would let a tiny
# compressed file ask for ten times that before anything else is checked.
DEFAULT_MAX_FRAMES = 1_000_000
# Decompressed / allocated bytes a reader may build per byte of input file: a real motion npz
# compresses 1-3x and text formats shrink when parsed, so 8x never refuses real data, while a
# compression or allocation bomb (1000x and more) is refused before it is inflated.
ARRAY_BYTES_PER_FILE_BYTE = 8
# Whatever the file limit, no single file may make a reader allocate more than this: a 1 M-frame
# mjlab clip (joint_pos + body_pos_w + body_quat_w, 30 bodies) needs 1.9 GB.
MAX_ARRAY_BYTES_CAP = 2 << 30
# A pickle's objects (one per opcode, plus the elements of every container built by a call)
# cost at least this much memory each; the item budget follows from the byte budget.
PICKLE_ITEM_BYTES = 64
# Real motion pickles hold numpy arrays and use a few thousand items at most; 2 M items (lists
# of ~55 k frames of Python floats) is generous and unpickles in well under a second.
MAX_PICKLE_ITEMS_CAP = 2_000_000
# The smallest a frame can be in any file we read (a G1 CSV row of 30 one-digit values, or a
# compressed npz of real data): turns an upload's byte limit into a frame limit.
MIN_FILE_BYTES_PER_FRAME = 60


def _env_int(name: str, default: int) -> int:
    raw = os.environ.get(name, "")
    return int(raw) if raw.strip().isdigit() else default


def _default_max_bytes() -> int:
    return _env_int(_ENV_MAX_BYTES, DEFAULT_MAX_FILE_BYTES)


@dataclass(frozen=True)
class Limits:
    """What counts as absurd. A size field left at -1 is read from the environment (or the default)
    when it is used, through the method of the same name:

      max_file_bytes   `file_bytes()`    1 GiB              $GMT_PLAY_MAX_MOTION_BYTES
      max_frames       `frames()`        1,000,000          $GMT_PLAY_MAX_MOTION_FRAMES
      max_array_bytes  `array_bytes()`   8 x file_bytes(), at most 2 GiB
                                                            $GMT_PLAY_MAX_MOTION_ARRAY_BYTES
      max_pickle_items `pickle_items()`  array_bytes() / 64, at most 2 M
                                                            $GMT_PLAY_MAX_PICKLE_ITEMS

    Readers check declared sizes (npy headers, BVH `Frames:`, CSV row counts, pickled array
    shapes) against these *before* allocating. Servers: use `limits_for_upload`.
    """

    max_frames: int = -1
    max_file_bytes: int = -1
    max_array_bytes: int = -1
    max_pickle_items: int = -1
    max_fps: float = 2000.0  # optical mocap tops out near 1 kHz
    quat_norm_range: tuple[float, float] = (0.5, 1.5)
    min_frames: int = 1

    def file_bytes(self) -> int:
        return self.max_file_bytes if self.max_file_bytes >= 0 else _default_max_bytes()

    def frames(self) -> int:
        return self.max_frames if self.max_frames >= 0 else _env_int(_ENV_MAX_FRAMES, DEFAULT_MAX_FRAMES)

    def array_bytes(self) -> int:
        if self.max_array_bytes >= 0:
            return self.max_array_bytes
        derived = min(self.file_bytes() * ARRAY_BYTES_PER_FILE_BYTE, MAX_ARRAY_BYTES_CAP)
        return _env_int(_ENV_MAX_ARRAY_BYTES, derived)

    def pickle_items(self) -> int:
        if self.max_pickle_items >= 0:
            return self.max_pickle_items
        derived = min(self.array_bytes() // PICKLE_ITEM_BYTES, MAX_PICKLE_ITEMS_CAP)
        return _env_int(_ENV_MAX_PICKLE_ITEMS, derived)


DEFAULT_LIMITS = Limits()


def limits_for_upload(upload_limit_bytes: int) -> Limits:
    """Limits for files of at most `upload_limit_bytes` (a server's upload limit), never looser
    than the process-wide defaults. A 50 MiB upload limit gives 50 MiB files, a 400 MiB array
    budget, 873,813 frames (4.9 h at 50 fps) and 2 M pickle items."""
    if upload_limit_bytes <= 0:
        raise ValueError(f"upload limit must be > 0 bytes, got {upload_limit_bytes}")
    file_bytes = min(int(upload_limit_bytes), DEFAULT_LIMITS.file_bytes())
    array_bytes = min(file_bytes * ARRAY_BYTES_PER_FILE_BYTE, DEFAULT_LIMITS.array_bytes())
    return Limits(
        max_frames=min(max(file_bytes // MIN_FILE_BYTES_PER_FRAME, 1), DEFAULT_LIMITS.frames()),
        max_file_bytes=file_bytes,
        max_array_bytes=array_bytes,
        max_pickle_items=min(array_bytes // PICKLE_ITEM_BYTES, DEFAULT_LIMITS.pickle_items()),
    )


def check_frames(
    path: str | Path, field: str | None, frames: int, limits: Limits = DEFAULT_LIMITS, count: str | None = None
) -> None:
    """MotionFormatError when a file declares (or holds) more frames than `limits.frames()`.
    `count` says how many in words when the exact number is not known ("more than 1000000")."""
    if frames > limits.frames():
        raise MotionFormatError(
            path,
            field,
            f"{count or frames} frames is absurd (limit {limits.frames()}; set ${_ENV_MAX_FRAMES} or pass "
            "Limits(max_frames=...) to raise it)",
        )


def check_array_bytes(
    path: str | Path, field: str | None, nbytes: int, what: str, limits: Limits = DEFAULT_LIMITS
) -> None:
    """MotionFormatError when reading `what` (e.g. "shape (10, 3) float64") would allocate more
    than `limits.array_bytes()`; called with the *declared* size, before anything is allocated."""
    if nbytes > limits.array_bytes():
        raise MotionFormatError(
            path,
            field,
            f"{what} needs {nbytes} bytes, over the {limits.array_bytes()}-byte array budget "
            f"(set ${_ENV_MAX_ARRAY_BYTES} or pass Limits(max_array_bytes=...) to raise it)",
        )


# Problems are reported under the name the *file* uses for a field (meta["format"] says which
# file it came from), so a user can find it: GMT's `dof_pos`, not our `joint_pos`.
FILE_FIELDS: dict[str, dict[str, str]] = {
    "gmt-pickle": {"joint_pos": "dof_pos", "root_quat_wxyz": "root_rot"},
    "g1-csv": {
        "root_pos": "root_pos (columns 0-2)",
        "root_quat_wxyz": "root_quat (columns 3-6, x,y,z,w)",
        "joint_pos": "joints (columns 7+)",
    },
    "mjlab-npz": {"root_pos": "body_pos_w[:, 0]", "root_quat_wxyz": "body_quat_w[:, 0]", "body_pos": "body_pos_w"},
}


def check_file_size(path: str | Path, limits: Limits = DEFAULT_LIMITS) -> int:
    """Size in bytes; MotionFormatError when the file is empty or larger than the limit."""
    size = Path(path).stat().st_size
    if size == 0:
        raise MotionFormatError(path, None, "empty file (0 bytes)")
    if size > limits.file_bytes():
        raise MotionFormatError(
            path,
            None,
            f"file is {size} bytes, over the {limits.file_bytes()}-byte limit (set ${_ENV_MAX_BYTES} to raise it)",
        )
    return size


def _first_bad(mask: np.ndarray) -> str:
    """'N values, first at frame F' for a boolean mask whose axis 0 is time."""
    frames = np.nonzero(mask.reshape(mask.shape[0], -1).any(axis=1))[0]
    n = int(mask.sum())
    return f"{n} value{'s' if n != 1 else ''}, first at frame {int(frames[0])}"


def _shape_problem(path, field: str, arr, expected: tuple, label: str) -> MotionFormatError | None:
    """`expected` uses None for free dimensions."""
    if not isinstance(arr, np.ndarray) or arr.ndim != len(expected):
        shape = getattr(arr, "shape", type(arr).__name__)
        return MotionFormatError(path, field, f"expected shape {label}, got {shape}")
    if any(e is not None and s != e for s, e in zip(arr.shape, expected, strict=True)):
        return MotionFormatError(path, field, f"expected shape {label}, got {arr.shape}")
    return None


def motion_problems(
    motion: Motion, path: str | Path | None = None, limits: Limits = DEFAULT_LIMITS
) -> list[MotionFormatError]:
    """Every problem with `motion`, each naming the file, the field and what was expected."""
    path = str(path if path is not None else (motion.source or motion.name or "<motion>"))
    out: list[MotionFormatError] = []

    try:
        fps = float(motion.fps)
    except (TypeError, ValueError):
        fps = float("nan")
    if not np.isfinite(fps) or fps <= 0:
        out.append(MotionFormatError(path, "fps", f"expected a finite frame rate > 0, got {motion.fps!r}"))
    elif fps > limits.max_fps:
        out.append(MotionFormatError(path, "fps", f"{fps:g} fps is absurd (limit {limits.max_fps:g})"))

    known = {len(j): name for name, j in JOINT_SETS.items()}
    arrays = {
        "root_pos": (motion.root_pos, (None, 3), "(T, 3)"),
        "root_quat_wxyz": (motion.root_quat_wxyz, (None, 4), "(T, 4)"),
        "joint_pos": (motion.joint_pos, (None, None), "(T, 23|29)"),
    }
    if motion.body_pos is not None:
        arrays["body_pos"] = (motion.body_pos, (None, None, 3), "(T, B, 3)")
    good: dict[str, np.ndarray] = {}
    for field, (arr, expected, label) in arrays.items():
        problem = _shape_problem(path, field, arr, expected, label)
        if problem is not None:
            out.append(problem)
        else:
            good[field] = arr

    if "joint_pos" in good:
        j = good["joint_pos"].shape[1]
        if j not in known:
            out.append(
                MotionFormatError(
                    path, "joint_pos", f"{j} joints fit no known joint set (23 for g1_23dof, 29 for g1_29dof)"
                )
            )
        elif motion.joint_set != known[j]:
            out.append(
                MotionFormatError(path, "joint_set", f"{motion.joint_set!r} does not match {j} joints ({known[j]})")
            )

    frames = {field: arr.shape[0] for field, arr in good.items()}
    if frames:
        t = frames.get("root_pos", next(iter(frames.values())))
        for field, n in frames.items():
            if n != t:
                out.append(
                    MotionFormatError(path, field, f"has {n} frames but root_pos has {t} (frame counts must match)")
                )
        if t < limits.min_frames:
            out.append(MotionFormatError(path, "root_pos", f"no frames (expected at least {limits.min_frames})"))
        elif t > limits.frames():
            out.append(MotionFormatError(path, "root_pos", f"{t} frames is absurd (limit {limits.frames()})"))

    for field, arr in good.items():
        if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
            out.append(MotionFormatError(path, field, f"expected real numbers, got dtype {arr.dtype}"))
            continue
        bad = ~np.isfinite(arr)
        if bad.any():
            out.append(MotionFormatError(path, field, f"NaN or inf (expected finite numbers): {_first_bad(bad)}"))

    q = good.get("root_quat_wxyz")
    if q is not None and np.issubdtype(q.dtype, np.number) and q.shape[0] > 0:
        norm = np.linalg.norm(q.astype(np.float64), axis=-1)
        lo, hi = limits.quat_norm_range
        far = np.isfinite(norm) & ((norm < lo) | (norm > hi))
        if far.any():
            f = int(np.nonzero(far)[0][0])
            kind = "zero" if norm[f] < 1e-9 else f"{norm[f]:.4g}"
            out.append(
                MotionFormatError(
                    path,
                    "root_quat_wxyz",
                    f"quaternion norm {kind} at frame {f} ({int(far.sum())} frames outside [{lo:g}, {hi:g}]): "
                    "not a rotation (near-unit quaternions are normalised, these are refused)",
                )
            )

    if motion.body_pos is not None and "body_pos" in good:
        b = good["body_pos"].shape[1]
        if motion.body_names is None or len(motion.body_names) != b:
            n = None if motion.body_names is None else len(motion.body_names)
            out.append(MotionFormatError(path, "body_names", f"expected {b} names (one per body_pos body), got {n}"))
    names = FILE_FIELDS.get(str(motion.meta.get("format", "")), {})
    if names:
        out = [
            MotionFormatError(e.path, e.field if e.field is None else names.get(e.field, e.field), e.problem)
            for e in out
        ]
    return out


def validate_motion(motion: Motion, path: str | Path | None = None, limits: Limits = DEFAULT_LIMITS) -> Motion:
    """Raise the first problem (saying how many more there are); else return a cleaned copy."""
    problems = motion_problems(motion, path, limits)
    if problems:
        first = problems[0]
        if len(problems) > 1:
            raise MotionFormatError(first.path, first.field, f"{first.problem} (and {len(problems) - 1} more problems)")
        raise first
    q = np.asarray(motion.root_quat_wxyz, dtype=np.float64)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    meta = dict(motion.meta)
    if q.size and np.abs(norm - 1.0).max() > 1e-6:
        # Keep a record: a reviewer may want to know the file was not unit length.
        meta["root_quat_norm_range"] = [float(norm.min()), float(norm.max())]
    body = None if motion.body_pos is None else np.asarray(motion.body_pos, dtype=np.float64)
    return motion.copy(
        fps=float(motion.fps),
        root_pos=np.ascontiguousarray(motion.root_pos, dtype=np.float64),
        root_quat_wxyz=np.ascontiguousarray(q / norm),
        joint_pos=np.ascontiguousarray(motion.joint_pos, dtype=np.float64),
        body_pos=body,
        body_names=None if motion.body_names is None else tuple(str(n) for n in motion.body_names),
        meta=meta,
    )


# -- helpers readers share: turn whatever a file holds into float arrays, or say what is wrong --


def to_float_array(path: str | Path, field: str, value, ndim: int | None = None, label: str = "") -> np.ndarray:
    """`value` as a float64 array; MotionFormatError when it is not numeric or has the wrong rank."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise MotionFormatError(path, field, f"expected numbers {label}, got {type(value).__name__} ({err})") from None
    if ndim is not None and arr.ndim != ndim:
        raise MotionFormatError(path, field, f"expected shape {label or f'of rank {ndim}'}, got {arr.shape}")
    return arr


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


@dataclass(frozen=True)
class TextTable:
    """What `scan_text_table` found: data rows, the first row's column count, the header's line."""

    rows: int
    columns: int
    header_line: int = 0  # 1-based line number of a header row; 0: none


def scan_text_table(
    path: str | Path, limits: Limits = DEFAULT_LIMITS, *, header_allowed: bool = False, errors: str = "strict"
) -> TextTable:
    """Count the rows of a comma-separated text file (one frame per row) line by line, without
    holding it, and refuse it when the rows exceed `limits.frames()` or the float64 table would
    exceed `limits.array_bytes()`. Blank lines and '#' comments are not rows (as for np.loadtxt).
    UnicodeDecodeError (with errors="strict") means the file is not text."""
    rows = columns = header_line = 0
    max_rows = limits.frames()
    with open(path, encoding="utf-8", errors=errors) as f:
        for lineno, line in enumerate(f, 1):
            text = (line.split("#", 1)[0] if "#" in line else line).strip()
            if not text:
                continue
            if not rows:
                if header_allowed and not header_line and not all(map(_is_number, text.split(","))):
                    header_line = lineno
                    continue
                columns = text.count(",") + 1
            rows += 1
            if rows > max_rows:  # stop reading: the rest cannot make it acceptable
                check_frames(path, "rows", rows, limits, count=f"more than {max_rows}")
    check_array_bytes(path, "rows", rows * columns * 8, f"{rows} rows x {columns} columns of float64", limits)
    return TextTable(rows, columns, header_line)


def to_fps(path: str | Path, field: str, value) -> float:
    """A frame rate stored as int, float, numpy scalar or an array of one."""
    arr = to_float_array(path, field, value)
    if arr.size != 1:
        raise MotionFormatError(path, field, f"expected one number, got shape {arr.shape}")
    return float(arr.reshape(()))
