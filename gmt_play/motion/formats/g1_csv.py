"""Unitree G1 CSV (Unitree's LAFAN1 retargets, g1-moves): one frame per row, no header.

Columns: root x, y, z (metres); root quaternion **x, y, z, w**; then the joint angles (radians)
in Unitree's 29-DoF order (36 columns), or GMT's 23-DoF order (30 columns).

The frame rate is not stored in the file (Unitree data is 30 fps, g1-moves 60 fps), so it comes
from, in order: the explicit `fps` argument (CLI `--fps` / `--in-fps`), a sidecar JSON next to the
file, `<file>.json` (e.g. `clip.csv.json`) then `<stem>.json` (e.g. `clip.json`), holding
`{"fps": N}`. With none of these the reader refuses rather than guess. The writer always writes
`<file>.json`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gmt_play import quat
from gmt_play.motion.errors import MotionFormatError
from gmt_play.motion.motion import Motion
from gmt_play.motion.validate import (
    DEFAULT_LIMITS,
    Limits,
    check_file_size,
    scan_text_table,
    to_fps,
    validate_motion,
)

ROOT_COLUMNS = 7  # x, y, z, qx, qy, qz, qw
COLUMNS = {ROOT_COLUMNS + 29: "g1_29dof", ROOT_COLUMNS + 23: "g1_23dof"}


def sidecar_paths(path: str | Path) -> list[Path]:
    """Where a CSV's fps may be written down, in the order they are looked at."""
    path = Path(path)
    return [path.with_name(path.name + ".json"), path.with_suffix(".json")]


def sidecar_fps(path: str | Path) -> tuple[float, Path] | None:
    """(fps, sidecar) from the first sidecar that exists, or None."""
    for side in sidecar_paths(path):
        if side == Path(path) or not side.is_file():
            continue
        try:
            data = json.loads(side.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise MotionFormatError(side, None, f"sidecar of {Path(path).name} is not valid JSON ({err})") from None
        if not isinstance(data, dict) or "fps" not in data:
            raise MotionFormatError(side, "fps", f'missing: a sidecar must hold {{"fps": N}} for {Path(path).name}')
        return to_fps(side, "fps", data["fps"]), side
    return None


def _locate_bad_row(path: Path) -> MotionFormatError:
    """np.loadtxt failed: find the first bad row to say exactly what is wrong with it (streamed)."""
    width = None
    with open(path, encoding="utf-8") as f:
        for lineno, line in enumerate(f, start=1):
            if not line.strip():
                continue
            cells = line.split(",")
            if width is None:
                width = len(cells)
            if len(cells) != width:
                return MotionFormatError(
                    path,
                    f"row {lineno}",
                    f"has {len(cells)} columns, earlier rows have {width} (ragged or truncated row)",
                )
            for col, cell in enumerate(cells):
                try:
                    float(cell)
                except ValueError:
                    hint = " (a G1 CSV has no header row)" if lineno == 1 else ""
                    return MotionFormatError(
                        path, f"row {lineno}", f"column {col}: {cell.strip()[:40]!r} is not a number{hint}"
                    )
    return MotionFormatError(path, None, "not a readable G1 CSV (comma-separated numbers, one frame per row)")


def read_csv_array(path: str | Path, limits: Limits = DEFAULT_LIMITS) -> np.ndarray:
    """The (T, 30|36) table; MotionFormatError for empty, ragged or non-numeric content.

    The rows are counted first, line by line, and checked against `limits` (frames, array bytes);
    only then is the file parsed, streamed by np.loadtxt rather than held as text.
    """
    path = Path(path)
    check_file_size(path, limits)
    try:
        table_shape = scan_text_table(path, limits)
    except UnicodeDecodeError:
        raise MotionFormatError(path, None, "not a text file, so not a G1 CSV (and no other known format)") from None
    if not table_shape.rows:
        raise MotionFormatError(path, None, "empty file (no rows)")
    try:
        table = np.loadtxt(path, delimiter=",", dtype=np.float64, ndmin=2, encoding="utf-8")
    except ValueError:
        raise _locate_bad_row(path) from None
    if table.shape[1] not in COLUMNS:
        raise MotionFormatError(
            path,
            "columns",
            f"expected {ROOT_COLUMNS + 29} (root 7 + 29 joints) or {ROOT_COLUMNS + 23} (root 7 + 23 joints) columns, "
            f"got {table.shape[1]} ({table.shape[1] - ROOT_COLUMNS} joints fit no known joint set)",
        )
    return table


def read_g1_csv(
    path: str | Path,
    fps: float | None = None,
    name: str | None = None,
    validate: bool = True,
    limits: Limits = DEFAULT_LIMITS,
) -> Motion:
    path = Path(path)
    if fps is not None:
        fps_source = "argument"
    else:
        found = sidecar_fps(path)
        if found is None:
            sides = " or ".join(p.name for p in sidecar_paths(path))
            raise MotionFormatError(
                path,
                "fps",
                f"unknown: a G1 CSV does not store its frame rate; give it with --fps N (fps=N in Python) "
                f'or write {{"fps": N}} to {sides} next to the file (Unitree data is 30 fps, g1-moves 60)',
            )
        fps, side = found
        fps_source = f"sidecar {side.name}"
    table = read_csv_array(path, limits)
    motion = Motion(
        fps=float(fps),
        root_pos=table[:, :3],
        root_quat_wxyz=quat.xyzw_to_wxyz(table[:, 3:7]),
        joint_pos=table[:, ROOT_COLUMNS:],
        joint_set=COLUMNS[table.shape[1]],
        name=name if name is not None else path.stem,
        source=str(path),
        meta={"format": "g1-csv", "file_quat_order": "xyzw", "fps_source": fps_source},
    )
    return validate_motion(motion, path, limits) if validate else motion


def write_g1_csv(motion: Motion, path: str | Path, sidecar: bool = True) -> Path:
    """Write the rows (23- or 29-joint, as the motion has them) and `<file>.json` with the fps."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = np.concatenate(
        [
            np.asarray(motion.root_pos),
            quat.wxyz_to_xyzw(np.asarray(motion.root_quat_wxyz)),
            np.asarray(motion.joint_pos),
        ],
        axis=1,
    )
    # 17 significant digits: float64 survives the text round trip exactly.
    np.savetxt(path, table, delimiter=",", fmt="%.17g")
    if sidecar:
        info = {"fps": float(motion.fps), "joint_set": motion.joint_set, "quat_order": "xyzw", "format": "g1-csv"}
        sidecar_paths(path)[0].write_text(json.dumps(info, indent=2) + "\n")
    return path
