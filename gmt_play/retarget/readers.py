"""Readers for human motion: MDM results.npy, HumanML3D joints, BVH mocap, generic joint arrays.

Every reader returns a `HumanMotion` in the robot frame (metres, z up, x forward, y to the
subject's left) and applies the same start normalisation, so that a clip means the same thing
whatever file it came from:
  - the subject faces +x at frame 0. Facing is the horizontal direction `left x up`, where `left`
    is the hips' axis right_hip -> left_hip (the shoulders' when the hips give none);
  - the pelvis starts at x = y = 0. Height is left alone: putting the feet on the floor needs
    ground contact, which is the retargeter's job.
The yaw (radians, about +z) and the xy shift that were applied are in `meta["facing_yaw_applied"]`
and `meta["xy_shift_applied"]`. See docs/human_formats.md.

Safety: MDM's results.npy is a pickle. It is never given to `np.load(allow_pickle=True)`: the
.npy header is parsed as a literal (not code; format 1.0, 2.0 or 3.0), and the payload is
unpickled by `gmt_play.motion.formats.safe_pickle`, which admits dicts, lists, numbers, strings
and numpy arrays, refuses any other global before it is called, and bounds what it builds. Every
other array is loaded with `allow_pickle=False`, after its header's shape has been checked against
`Limits` (frames, array bytes, and that the file holds exactly what the header declares); .npz
members go through `safe_npz.SafeNpz`; BVH and CSV rows are counted before they are parsed.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gmt_play import quat
from gmt_play.motion.errors import MotionFormatError
from gmt_play.motion.formats.safe_npz import (
    HEAD_BYTES,
    NPY_MAGIC,
    NpyHeader,
    SafeNpz,
    check_npy_header,
    read_npy_header,
)
from gmt_play.motion.formats.safe_pickle import safe_loads
from gmt_play.motion.validate import DEFAULT_LIMITS, Limits, check_file_size, check_frames, scan_text_table
from gmt_play.retarget import bvh as bvh_mod
from gmt_play.retarget.human import CANONICAL, HumanMotion, y_up_to_z_up
from gmt_play.retarget.skeletons import SKELETONS, SMPL22, Skeleton, base_name, closest_skeleton, identify_skeleton

# Metres per file unit. "cmu": the CMU ASF files' `length 0.45` (1/0.45 inch per unit).
UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu": 0.0254 / 0.45}
MDM_FPS = 20.0  # MDM and HumanML3D resample everything to 20 fps
# Roles the start normalisation needs (facing from the hips, shift from the pelvis).
REQUIRED_ROLES: tuple[str, ...] = ("pelvis", "left_hip", "right_hip")
# Quaternion of Y_UP_TO_Z_UP (120 degrees about (1,1,1)): turns y-up joint frames into z-up ones.
_Q_Y_UP_TO_Z_UP = np.array([0.5, 0.5, 0.5, 0.5])
# Typical adult proportions used to guess a BVH file's unit: thigh + shin bone length, and the
# rest pose's largest extent when the skeleton is unknown.
_LEG_LENGTH_M = 0.85
_REST_EXTENT_M = 1.5

_ZIP_MAGIC = b"PK\x03\x04"


# --- the shared start normalisation -------------------------------------------------------------


def _facing_axis(positions: np.ndarray, canonical: dict[str, int]) -> tuple[np.ndarray | None, str]:
    """Horizontal right -> left axis at frame 0, and which joints gave it."""
    for left, right, label in (("left_hip", "right_hip", "hips"), ("left_shoulder", "right_shoulder", "shoulders")):
        if left in canonical and right in canonical:
            axis = positions[0, canonical[left]] - positions[0, canonical[right]]
            axis[2] = 0.0
            if np.linalg.norm(axis) > 1e-6:  # a lying subject can have its hips one above the other
                return axis, label
    return None, "none"


def normalise_start(
    positions: np.ndarray, orientations: np.ndarray | None, canonical: dict[str, int]
) -> tuple[np.ndarray, np.ndarray | None, dict[str, Any]]:
    """Rotate about z so the subject faces +x at frame 0 and shift so the pelvis starts at x=y=0."""
    axis, source = _facing_axis(positions, canonical)
    # facing = left x up = (left_y, -left_x, 0); the yaw that takes it to +x is minus its heading.
    yaw = -float(np.arctan2(-axis[0], axis[1])) if axis is not None else 0.0
    c, s = np.cos(yaw), np.sin(yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out = positions @ rz.T
    shift = out[0, canonical["pelvis"], :2].copy()
    out[..., :2] -= shift
    if orientations is not None:
        q_yaw = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
        orientations = quat.mul(q_yaw, orientations)
    meta = {"facing_yaw_applied": yaw, "facing_from": source, "xy_shift_applied": shift.tolist()}
    return out, orientations, meta


def _finish(
    path: str | Path,
    positions: np.ndarray,
    joint_names: list[str],
    parents: list[int],
    canonical: dict[str, int],
    fps: float,
    meta: dict[str, Any],
    orientations: np.ndarray | None = None,
    name: str | None = None,
    description: str = "",
    limits: Limits = DEFAULT_LIMITS,
) -> HumanMotion:
    """Checks every reader shares, then the start normalisation. `positions` are z-up metres."""
    check_frames(path, "positions", len(positions), limits)
    bad = ~np.isfinite(positions)
    if bad.any():
        frame = int(np.nonzero(bad.reshape(len(positions), -1).any(axis=1))[0][0])
        raise MotionFormatError(path, "positions", f"expected finite numbers, found nan/inf at frame {frame}")
    if not (np.isfinite(fps) and 0 < fps <= DEFAULT_LIMITS.max_fps):
        raise MotionFormatError(path, "fps", f"expected a frame rate in (0, {DEFAULT_LIMITS.max_fps}], got {fps}")
    missing = [r for r in REQUIRED_ROLES if r not in canonical]
    if missing:
        raise MotionFormatError(path, "canonical", f"roles {missing} are needed (to find facing and the start)")
    positions, orientations, norm = normalise_start(positions, orientations, canonical)
    return HumanMotion(
        fps=float(fps),
        joint_names=list(joint_names),
        parents=[int(p) for p in parents],
        positions=positions,
        canonical=dict(canonical),
        orientations=orientations,
        name=name if name is not None else Path(path).stem,
        source=str(path),
        description=description,
        meta={**meta, **norm},
    )


# --- .npy headers and the restricted pickle ----------------------------------------------------


def _load_numeric_npy(path: str | Path, field: str, limits: Limits) -> np.ndarray:
    """A numeric .npy whose header (shape: frames first) is checked against `limits` before loading."""
    size = check_file_size(path, limits)
    header = read_npy_header(path)
    if header.dtype.hasobject:
        raise MotionFormatError(
            path, field, "object array (a pickle); expected plain numbers (MDM's results.npy is read by read_mdm)"
        )
    check_npy_header(path, field, header, limits, time_axis=True, stored_bytes=size)
    try:
        return np.load(path, allow_pickle=False)
    except Exception as err:  # noqa: BLE001 - truncated / corrupt data
        raise MotionFormatError(path, field, f"unreadable array ({type(err).__name__}: {err})") from None


def _float_array(path: str | Path, field: str, value: Any, shape: str) -> np.ndarray:
    if not isinstance(value, np.ndarray) or value.dtype.kind not in "iuf":
        kind = value.dtype if isinstance(value, np.ndarray) else type(value).__name__
        raise MotionFormatError(path, field, f"expected a numeric array {shape}, got {kind}")
    return value.astype(np.float64)


# --- MDM ---------------------------------------------------------------------------------------


def _mdm_int(path: str | Path, d: dict, key: str, default: int) -> int:
    value = d.get(key, default)
    if isinstance(value, np.ndarray) and value.size == 1:
        value = value.reshape(()).item()
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise MotionFormatError(path, key, f"expected a whole number >= 1, got {value!r}")
    return int(value)


def read_mdm(path: str | Path, sample: int = 0, repetition: int = 0, limits: Limits = DEFAULT_LIMITS) -> HumanMotion:
    """One sample of MDM's results.npy: `motion` (N, 22, 3, T) metres y up at 20 fps, N =
    num_samples * num_repetitions, sample index `repetition * num_samples + sample`; only the first
    `lengths[index]` frames are kept and the text prompt becomes `description`."""
    size = check_file_size(path, limits)
    data = Path(path).read_bytes()
    header = read_npy_header(path, data)
    if header.dtype != np.dtype(object) or header.shape != ():
        raise MotionFormatError(
            path,
            "npy header",
            f"expected MDM results.npy (a dict saved with np.save: object dtype, shape ()), got dtype "
            f"{header.dtype} shape {header.shape}"
            + (" (HumanML3D joints? use read_humanml3d)" if header.dtype.kind == "f" else ""),
        )
    obj = safe_loads(data[header.data_offset :], path, limits)  # refuses any non-data global; runs nothing
    d = obj.item() if isinstance(obj, np.ndarray) and obj.dtype == object and obj.size == 1 else obj
    if not isinstance(d, dict):
        raise MotionFormatError(path, None, f"expected a dict (motion, text, lengths, ...), got {type(d).__name__}")
    if "motion" not in d:
        raise MotionFormatError(path, "motion", f"missing (found keys {sorted(map(str, d))})")
    motion = _float_array(path, "motion", d["motion"], "(N, 22, 3, T)")
    if motion.ndim != 4 or motion.shape[1:3] != (22, 3) or motion.shape[3] < 1:
        raise MotionFormatError(
            path,
            "motion",
            f"expected shape (N, 22, 3, T) joint positions (MDM's xyz output), got {motion.shape}",
        )
    n_total, T = motion.shape[0], motion.shape[3]
    check_frames(path, "motion", T, limits)
    num_reps = _mdm_int(path, d, "num_repetitions", 1)
    num_samples = _mdm_int(path, d, "num_samples", max(n_total // num_reps, 1))
    if num_samples * num_reps != n_total:
        raise MotionFormatError(
            path, "motion", f"holds {n_total} clips, expected num_samples·num_repetitions = {num_samples}·{num_reps}"
        )
    if not 0 <= sample < num_samples:
        raise MotionFormatError(
            path, "num_samples", f"sample {sample} asked for; the file has samples 0..{num_samples - 1}"
        )
    if not 0 <= repetition < num_reps:
        raise MotionFormatError(
            path, "num_repetitions", f"repetition {repetition} asked for; the file has repetitions 0..{num_reps - 1}"
        )
    index = repetition * num_samples + sample

    lengths = np.asarray(d.get("lengths", np.full(n_total, T))).reshape(-1)
    if lengths.shape != (n_total,) or lengths.dtype.kind not in "iu":
        raise MotionFormatError(
            path, "lengths", f"expected {n_total} whole numbers, got {lengths.dtype} {lengths.shape}"
        )
    length = int(lengths[index])
    if not 1 <= length <= T:
        raise MotionFormatError(path, "lengths", f"lengths[{index}] = {length}, expected 1..{T} (the motion's frames)")

    texts = d.get("text", [])
    texts = list(texts) if isinstance(texts, (list, tuple, np.ndarray)) else []
    # MDM repeats the prompt list once per repetition; accept one prompt per sample too.
    text = texts[index] if len(texts) == n_total else texts[sample] if len(texts) == num_samples else ""

    positions = y_up_to_z_up(motion[index].transpose(2, 0, 1)[:length])
    meta = {
        "format": "mdm", "up": "y", "unit_m": 1.0, "unit_source": "format (metres)", "skeleton": SMPL22.name,
        "sample": sample, "repetition": repetition, "index": index,
        "num_samples": num_samples, "num_repetitions": num_reps, "file_bytes": size,
    }  # fmt: skip
    return _finish(
        path, positions, list(SMPL22.joint_names), list(SMPL22.parents), SMPL22.canonical_indices(), MDM_FPS,
        meta, name=f"{Path(path).stem}_s{sample}_r{repetition}", description=str(text), limits=limits,
    )  # fmt: skip


# --- HumanML3D -----------------------------------------------------------------------------------


def read_humanml3d(path: str | Path, fps: float = MDM_FPS, limits: Limits = DEFAULT_LIMITS) -> HumanMotion:
    """HumanML3D `new_joints/*.npy`: (T, 22, 3) SMPL joint positions, metres, y up, 20 fps."""
    arr = _float_array(path, "array", _load_numeric_npy(path, "array", limits), "(T, 22, 3)")
    if arr.ndim != 3 or arr.shape[1:] != (22, 3) or arr.shape[0] < 1:
        hint = (
            " (that is new_joint_vecs features; use the new_joints file)"
            if arr.ndim == 2 and arr.shape[1] == 263
            else ""
        )
        raise MotionFormatError(path, "array", f"expected shape (T, 22, 3) SMPL joint positions, got {arr.shape}{hint}")
    meta = {"format": "humanml3d", "up": "y", "unit_m": 1.0, "unit_source": "format (metres)", "skeleton": SMPL22.name}
    return _finish(
        path, y_up_to_z_up(arr), list(SMPL22.joint_names), list(SMPL22.parents), SMPL22.canonical_indices(),
        float(fps), meta, limits=limits,
    )  # fmt: skip


# --- BVH -----------------------------------------------------------------------------------------


def _unit_value(where: str | Path, field: str, unit: float | str) -> float:
    if isinstance(unit, str):
        if unit.lower() not in UNITS:
            raise MotionFormatError(
                where, field, f"unknown unit '{unit}' (expected one of {list(UNITS)} or metres per unit)"
            )
        return UNITS[unit.lower()]
    value = float(unit)
    if not (np.isfinite(value) and value > 0):
        raise MotionFormatError(where, field, f"expected metres per file unit > 0, got {unit}")
    return value


def _closest_unit(measured: float, reference_m: float) -> tuple[str, float]:
    """The unit in which `measured` file units are nearest (in ratio) to `reference_m` metres."""
    name = min(UNITS, key=lambda u: abs(np.log(max(measured, 1e-12) * UNITS[u] / reference_m)))
    return name, UNITS[name]


def detect_bvh_unit(bvh: bvh_mod.BvhData, canonical: dict[str, int], up_axis: int = 1) -> tuple[float, str]:
    """(metres per file unit, how it was decided), from the skeleton's size in file units.

    With hips, knees and ankles known: mean thigh + shin bone length against an adult's 0.85 m
    (bone lengths do not depend on the pose). Otherwise the rest pose's largest extent against
    1.5 m. Candidates: metres, centimetres, millimetres, inches, CMU units (0.0564 m); they are at
    least 2.2x apart, so a subject 30% off the typical size is still told apart.
    """
    roles = ("hip", "knee", "ankle")
    if all(f"{side}_{r}" in canonical for side in ("left", "right") for r in roles):
        rest = bvh_mod.rest_positions(bvh)
        legs = []
        for side in ("left", "right"):
            hip, knee, ankle = (rest[canonical[f"{side}_{r}"]] for r in roles)
            legs.append(np.linalg.norm(knee - hip) + np.linalg.norm(ankle - knee))
        measured = float(np.mean(legs))
        name, value = _closest_unit(measured, _LEG_LENGTH_M)
        return value, f"detected: thigh+shin {measured:.4g} file units -> '{name}' ({measured * value:.3f} m)"
    rest = bvh_mod.rest_positions(bvh)
    measured = float(np.max(rest.max(axis=0) - rest.min(axis=0)))
    name, value = _closest_unit(measured, _REST_EXTENT_M)
    return value, f"detected: rest pose extent {measured:.4g} file units -> '{name}' ({measured * value:.3f} m)"


def _bvh_canonical(
    path: str | Path, names: list[str], canonical: Mapping[str, str] | None
) -> tuple[dict[str, int], str]:
    if canonical is not None:
        return _roles_to_indices(path, "canonical", canonical, names), "given"
    skeleton = identify_skeleton(names)
    if skeleton is None:
        closest, lacks = closest_skeleton(names)
        raise MotionFormatError(
            path,
            "HIERARCHY",
            f"unknown skeleton (known: {list(SKELETONS)}; closest: {closest.name!r}, which would need joints "
            f"{lacks[:12]}); its joints are {names[:40]}: pass canonical={{role: joint name}} for at least "
            + ", ".join(REQUIRED_ROLES),
        )
    roles = skeleton.canonical_indices(names)
    bases = [base_name(n) for n in names]
    repeated = sorted({bases[i] for i in roles.values() if bases.count(bases[i]) > 1})
    if repeated:
        clash = [n for n in names if base_name(n) in repeated[:1]]
        raise MotionFormatError(
            path,
            "HIERARCHY",
            f"joints {clash} are the same {skeleton.name} joint under different namespaces (several characters "
            "in one file?): export one skeleton per file, or pass canonical={role: joint name}",
        )
    return roles, skeleton.name


UP_AXES = ("y", "z")


def detect_bvh_up(bvh: bvh_mod.BvhData, canonical: dict[str, int], path: str | Path) -> tuple[str, str]:
    """(the file's up axis, how it was decided) from the rest pose (all channels zero): the axis
    along which the head (or neck, or chest) sits above the pelvis. Only +y and +z are read; a
    rest pose standing along another axis is refused, naming the axis it found."""
    top = next((r for r in ("head", "neck", "spine") if r in canonical), None)
    if top is None:
        return "y", "default (no head, neck or chest role to measure)"
    rest = bvh_mod.rest_positions(bvh)
    v = rest[canonical[top]] - rest[canonical["pelvis"]]
    axis = int(np.argmax(np.abs(v)))
    name = ("-" if v[axis] < 0 else "+") + "xyz"[axis]
    if name not in ("+y", "+z"):
        raise MotionFormatError(
            path,
            "up",
            f"the rest pose stands along {name} ({top} - pelvis = {np.round(v, 3).tolist()} file units); only y-up "
            "and z-up files are read: pass up='y' or up='z' if the rest pose is not upright",
        )
    return name[1], f"detected: rest-pose {top} above the pelvis along {name}"


def read_bvh(
    path: str | Path,
    unit: float | str | None = None,
    up: str | None = None,
    canonical: Mapping[str, str] | None = None,
    limits: Limits = DEFAULT_LIMITS,
) -> HumanMotion:
    """A BVH file with global positions and orientations from forward kinematics.

    `unit`: metres per file unit (or a name in UNITS); None detects it from the skeleton's size.
    `up`: the file's up axis, "y" (almost every BVH) or "z"; None detects it from the rest pose
    (`detect_bvh_up`). `canonical`: role -> joint name for a skeleton not in
    `skeletons.SKELETONS`.
    """
    if up is not None and up not in UP_AXES:
        raise MotionFormatError(path, "up", f"expected 'y' or 'z' (or None: detect), got {up!r}")
    data = bvh_mod.parse_bvh(path, limits)
    if not 0 < data.fps <= limits.max_fps:
        raise MotionFormatError(
            path, "Frame Time", f"{data.frame_time:g} s is {data.fps:.6g} fps; expected at most {limits.max_fps:g} fps"
        )
    roles, skeleton = _bvh_canonical(path, data.joint_names, canonical)
    if up is None:
        up, up_source = detect_bvh_up(data, roles, path)
    else:
        up_source = "given"
    if unit is None:
        scale, unit_source = detect_bvh_unit(data, roles)
    else:
        scale, unit_source = _unit_value(path, "unit", unit), "given"
    positions, orientations = bvh_mod.forward_kinematics(data)
    positions *= scale
    if up == "y":
        # Joint frames are re-expressed like the positions (R' = M R M^T), so a rest pose stays
        # the identity: rotate(orientation, M v) is the world direction of a file-frame vector v.
        positions = y_up_to_z_up(positions)
        orientations = quat.mul(quat.mul(_Q_Y_UP_TO_Z_UP, orientations), quat.conj(_Q_Y_UP_TO_Z_UP))
    meta = {
        "format": "bvh", "up": up, "up_source": up_source, "unit_m": scale, "unit_source": unit_source,
        "skeleton": skeleton,
        "frame_time": data.frame_time, "channels": int(data.values.shape[1]),
    }  # fmt: skip
    return _finish(
        path, positions, data.joint_names, data.parents, roles, data.fps, meta, orientations=orientations, limits=limits
    )


# --- generic joint arrays with a mapping file ------------------------------------------------------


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


def _roles_to_indices(where: str | Path, field: str, roles: Any, names: list[str] | tuple[str, ...]) -> dict[str, int]:
    if not isinstance(roles, Mapping):
        raise MotionFormatError(where, field, f"expected a table {{role: joint name}}, got {type(roles).__name__}")
    index = {n: i for i, n in enumerate(names)}
    out: dict[str, int] = {}
    for role, joint in roles.items():
        if role not in CANONICAL:
            raise MotionFormatError(where, f"{field}.{role}", f"unknown role (expected one of {list(CANONICAL)})")
        if joint not in index:
            raise MotionFormatError(where, f"{field}.{role}", f"joint {joint!r} is not in joint_names")
        out[role] = index[joint]
    missing = [r for r in REQUIRED_ROLES if r not in out]
    if missing:
        raise MotionFormatError(where, field, f"missing roles {missing} (needed to find facing and the start)")
    return out


def _read_mapping_file(path: Path) -> dict:
    text = path.read_text(encoding="utf-8")
    if path.suffix.lower() == ".json":
        try:
            return json.loads(text)
        except json.JSONDecodeError as err:
            raise MotionFormatError(path, None, f"invalid JSON ({err})") from None
    try:
        try:  # Python 3.11+
            import tomllib
        except ImportError:  # pragma: no cover - Python 3.10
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
    unit_m = _unit_value(where, "unit", raw.get("unit", "m"))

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
    canonical = _roles_to_indices(where, "canonical", roles, names)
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
        field, arr = "array", _load_numeric_npy(path, "array", limits)
    elif head.startswith(_ZIP_MAGIC):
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
    arr = _float_array(path, field, arr, f"(T, {num_joints}, 3)")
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
    return _finish(path, positions, list(m.joint_names), list(m.parents), m.canonical, m.fps, meta, limits=limits)


# --- choosing the reader ------------------------------------------------------------------------

_OPTIONS: dict[str, tuple[str, ...]] = {
    "mdm": ("sample", "repetition", "limits"),
    "humanml3d": ("fps", "limits"),
    "bvh": ("unit", "up", "canonical", "limits"),
    "joint-array": ("mapping", "limits"),
}


def detect_human_format(path: str | Path, has_mapping: bool = False) -> str:
    """'mdm', 'humanml3d', 'bvh' or 'joint-array', from the first bytes, then the extension."""
    path = Path(path)
    with open(path, "rb") as fh:
        head = fh.read(HEAD_BYTES)
    if head.startswith(NPY_MAGIC):
        if read_npy_header(path, head).dtype.hasobject:
            return "mdm"
        return "joint-array" if has_mapping else "humanml3d"
    if head.lstrip(b"\xef\xbb\xbf \t\r\n").startswith(b"HIERARCHY") or path.suffix.lower() == ".bvh":
        return "bvh"
    if head.startswith(_ZIP_MAGIC) or path.suffix.lower() in (".npz", ".csv"):
        if not has_mapping:
            raise MotionFormatError(path, "mapping", "a .npz / .csv joint array needs a mapping file (mapping=...)")
        return "joint-array"
    raise MotionFormatError(
        path, None, "not a human motion file (expected MDM/HumanML3D .npy, .bvh, or .npz/.csv with a mapping)"
    )


def load_human(path: str | Path, **options: Any) -> HumanMotion:
    """Read any supported human motion file; `options` go to the chosen reader (see _OPTIONS)."""
    fmt = detect_human_format(path, options.get("mapping") is not None)
    unknown = sorted(set(options) - set(_OPTIONS[fmt]))
    if unknown:
        raise TypeError(f"{path}: option(s) {unknown} do not apply to {fmt} files (accepted: {list(_OPTIONS[fmt])})")
    reader = {"mdm": read_mdm, "humanml3d": read_humanml3d, "bvh": read_bvh, "joint-array": read_joint_array}[fmt]
    return reader(path, **options)


__all__ = [
    "UNITS", "MDM_FPS", "REQUIRED_ROLES", "JointMapping", "NpyHeader",
    "detect_bvh_unit", "detect_bvh_up", "detect_human_format", "load_human", "load_mapping", "normalise_start",
    "read_bvh", "read_humanml3d", "read_joint_array", "read_mdm", "read_npy_header",
]  # fmt: skip
