"""BVH mocap as `HumanMotion`: skeleton, unit and up axis found, joint positions and frames from FK.

The file is parsed and its forward kinematics computed by `gmt_play.retarget.bvh`; this reader
names the roles (a known skeleton of `skeletons.SKELETONS`, or a given mapping), decides the
unit and the up axis, and turns the result into the robot frame.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from gmt_play import quat
from gmt_play.motion.errors import MotionFormatError
from gmt_play.motion.validate import DEFAULT_LIMITS, Limits
from gmt_play.retarget import bvh as bvh_mod
from gmt_play.retarget.formats.common import REQUIRED_ROLES, UNITS, finish_human, roles_to_indices, unit_value
from gmt_play.retarget.human import HumanMotion, y_up_to_z_up
from gmt_play.retarget.skeletons import SKELETONS, base_name, closest_skeleton, identify_skeleton

# Quaternion of Y_UP_TO_Z_UP (120 degrees about (1,1,1)): turns y-up joint frames into z-up ones.
_Q_Y_UP_TO_Z_UP = np.array([0.5, 0.5, 0.5, 0.5])
# Typical adult proportions used to guess a BVH file's unit: thigh + shin bone length, and the
# rest pose's largest extent when the skeleton is unknown.
_LEG_LENGTH_M = 0.85
_REST_EXTENT_M = 1.5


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
        return roles_to_indices(path, "canonical", canonical, names), "given"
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
        scale, unit_source = unit_value(path, "unit", unit), "given"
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
    return finish_human(
        path, positions, data.joint_names, data.parents, roles, data.fps, meta, orientations=orientations, limits=limits
    )
