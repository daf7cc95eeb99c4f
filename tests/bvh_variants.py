"""BVH files as users have them, made from one clip: written back out (`format_bvh`), renamed
(Mixamo's `mixamorig:` names), turned z-up, rescaled (centimetres), resampled (30/60/120 fps), and
a synthetic Mixamo-skeleton walk for tests that must not need ../shared.

Every transform keeps the motion itself: reading a variant gives back the same joint positions
(after the readers' start normalisation), which is what the tests check.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from gmt_play.retarget.bvh import BvhData
from gmt_play.retarget.skeletons import CMU_ASF, MIXAMO

# CMU (ASF names) -> Mixamo names: the role joints take Mixamo's names (the collar becomes
# Mixamo's "Shoulder", the upper arm its "Arm"); the helpers Mixamo does not have keep theirs.
CMU_TO_MIXAMO = {
    "Hips": "Hips", "lowerback": "Spine", "Chest": "Spine1", "Chest2": "Spine2", "lowerneck": "LowerNeck",
    "Neck": "Neck", "Head": "Head",
    **{
        f"{cmu}": f"{mix}"
        for side in ("Left", "Right")
        for cmu, mix in (
            (f"{side}Hip", f"{side}UpLeg"), (f"{side}Knee", f"{side}Leg"), (f"{side}Ankle", f"{side}Foot"),
            (f"{side}Toe", f"{side}ToeBase"), (f"{side}Collar", f"{side}Shoulder"), (f"{side}Shoulder", f"{side}Arm"),
            (f"{side}Elbow", f"{side}ForeArm"), (f"{side}Wrist", f"{side}Hand"),
        )
    },
}  # fmt: skip
assert set(CMU_TO_MIXAMO) <= set(CMU_ASF.joint_names)


def format_bvh(bvh: BvhData, decimals: int = 6) -> str:
    """BVH text of `bvh` (the inverse of `bvh.parse_bvh_text`, to `decimals` places)."""
    children: dict[int, list[int]] = {}
    for j, p in enumerate(bvh.parents):
        children.setdefault(p, []).append(j)
    lines = ["HIERARCHY"]

    def numbers(v) -> str:
        return " ".join(f"{x:.{decimals}f}" for x in v)

    def joint(j: int, depth: int) -> None:
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if bvh.parents[j] < 0 else 'JOINT'} {bvh.joint_names[j]}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {numbers(bvh.offsets[j])}")
        if bvh.channels[j]:
            lines.append(f"{pad}  CHANNELS {len(bvh.channels[j])} {' '.join(bvh.channels[j])}")
        for site in bvh.end_sites.get(j, []):
            lines.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET {numbers(site)}", f"{pad}  }}"])
        for c in children.get(j, []):
            joint(c, depth + 1)
        lines.append(pad + "}")

    for root in children.get(-1, []):
        joint(root, 0)
    lines += ["MOTION", f"Frames: {bvh.num_frames}", f"Frame Time: {bvh.frame_time:.7f}"]
    lines += [numbers(row) for row in bvh.values]
    return "\n".join(lines) + "\n"


def renamed(bvh: BvhData, names: dict[str, str], prefix: str = "") -> BvhData:
    """Joints renamed by `names` (others kept), every name given `prefix` (e.g. "mixamorig:")."""
    return dataclasses.replace(bvh, joint_names=[prefix + names.get(n, n) for n in bvh.joint_names])


def rescaled(bvh: BvhData, factor: float) -> BvhData:
    """Lengths times `factor` (OFFSETs, End Sites, position channels): another unit."""
    values = bvh.values.copy()
    for j, column in enumerate(bvh.columns()):
        for k, name in enumerate(bvh.channels[j]):
            if name.endswith("position"):
                values[:, column + k] *= factor
    sites = {j: [s * factor for s in v] for j, v in bvh.end_sites.items()}
    return dataclasses.replace(bvh, offsets=bvh.offsets * factor, values=values, end_sites=sites)


# y-up -> z-up: M = Rx(+90°) takes (x, y, z) to (x, -z, y). A joint's local rotation R becomes
# M R Mᵀ, i.e. each Euler channel turns into the channel about M's image of its axis:
# X -> X, Y -> Z, Z -> -Y; position channels likewise (Y -> Z, Z -> -Y).
_Z_UP = {"X": ("X", 1.0), "Y": ("Z", 1.0), "Z": ("Y", -1.0)}


def z_up(bvh: BvhData) -> BvhData:
    """The same motion in a z-up file: every joint's global position is M times the original's."""
    values = bvh.values.copy()
    channels = []
    for j, column in enumerate(bvh.columns()):
        names = []
        for k, name in enumerate(bvh.channels[j]):
            axis, sign = _Z_UP[name[0]]
            names.append(axis + name[1:])
            values[:, column + k] *= sign
        channels.append(tuple(names))

    def turn(v: np.ndarray) -> np.ndarray:
        return np.array([v[0], -v[2], v[1]])

    sites = {j: [turn(s) for s in v] for j, v in bvh.end_sites.items()}
    offsets = np.array([turn(o) for o in bvh.offsets])
    return dataclasses.replace(bvh, offsets=offsets, channels=channels, values=values, end_sites=sites)


def resampled(bvh: BvhData, step: int) -> BvhData:
    """Every `step`-th frame: 120 fps -> 60 (step 2) or 30 (step 4)."""
    return dataclasses.replace(bvh, values=bvh.values[::step].copy(), frame_time=bvh.frame_time * step)


# --- a synthetic Mixamo skeleton ------------------------------------------------------------

# Rest offsets in cm, y up, facing +z (Mixamo's convention), an adult of about 1.75 m.
_MIXAMO_OFFSETS = {
    "Hips": (0, 100, 0), "Spine": (0, 10, 0), "Spine1": (0, 12, 0), "Spine2": (0, 13, 0),
    "Neck": (0, 15, 0), "Head": (0, 10, 0), "HeadTop_End": (0, 18, 0),
    "LeftShoulder": (6, 10, 0), "LeftArm": (12, 0, 0), "LeftForeArm": (28, 0, 0), "LeftHand": (26, 0, 0),
    "RightShoulder": (-6, 10, 0), "RightArm": (-12, 0, 0), "RightForeArm": (-28, 0, 0), "RightHand": (-26, 0, 0),
    "LeftUpLeg": (9, -6, 0), "LeftLeg": (0, -44, 0), "LeftFoot": (0, -42, 0), "LeftToeBase": (0, -7, 13),
    "LeftToe_End": (0, 0, 8),
    "RightUpLeg": (-9, -6, 0), "RightLeg": (0, -44, 0), "RightFoot": (0, -42, 0), "RightToeBase": (0, -7, 13),
    "RightToe_End": (0, 0, 8),
}  # fmt: skip


def mixamo_walk(fps: float = 30.0, seconds: float = 2.0, prefix: str = "mixamorig:") -> BvhData:
    """A Mixamo-skeleton BVH (cm, y up, facing +z) of a slow walk in place: legs swing about the
    hips (knees bending on the way forward), arms hang a little out from the sides and swing in
    opposition, the pelvis bobs. Joint angles are smooth in time, so every frame rate samples one
    and the same motion."""
    names = MIXAMO.joint_names
    t = np.arange(int(round(seconds * fps)) + 1) / fps
    phase = 2 * np.pi * 0.8 * t  # 0.8 strides/s
    # Rotation channels in the order X, Z, Y (R = Rx Rz Ry): an arm swings about the body's
    # left-right axis after hanging down about its forward axis.
    rot = {"X": 0, "Z": 1, "Y": 2}
    channels, columns = [], []
    for name in names:
        root = name == "Hips"
        channels.append(("Xposition", "Yposition", "Zposition") * root + ("Xrotation", "Zrotation", "Yrotation"))
        columns.append(np.zeros((t.size, len(channels[-1]))))
    col = dict(zip(names, columns))
    col["Hips"][:, 1] = 100.0 + 1.5 * np.cos(2 * phase)
    hips = col.pop("Hips")
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        swing = sign * np.sin(phase)  # > 0: this leg swings forward
        col[f"{side}UpLeg"][:, rot["X"]] = -25.0 * swing  # negative X takes the foot forward (+z)
        col[f"{side}Leg"][:, rot["X"]] = 30.0 * np.maximum(swing, 0.0)  # the knee bends on the way forward
        col[f"{side}Arm"][:, rot["Z"]] = -sign * 75.0  # the T-pose arm hangs down, a little out
        col[f"{side}Arm"][:, rot["X"]] = 20.0 * swing  # ... and swings back while its leg goes forward
        col[f"{side}ForeArm"][:, rot["Y"]] = -sign * 15.0 * (1.0 + swing)  # the elbow bends forward
    col["Hips"] = hips
    columns = [col[n] for n in names]
    values = np.concatenate(columns, axis=1)
    return BvhData(
        path="<mixamo walk>",
        joint_names=[prefix + n for n in names],
        parents=list(MIXAMO.parents),
        offsets=np.array([_MIXAMO_OFFSETS[n] for n in names], dtype=np.float64),
        channels=channels,
        frame_time=1.0 / fps,
        values=values,
    )
