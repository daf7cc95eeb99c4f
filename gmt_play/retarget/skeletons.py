"""Human skeletons as data: joint names, parents and which joint plays each canonical role.

The canonical roles are `gmt_play.retarget.human.CANONICAL`. The rules used to pick a skeleton's
joint for a role, so that every skeleton means the same thing by it:
  - `spine` is the chest: the joint the neck and the collars branch from (SMPL spine3, CMU Spine1,
    LAFAN1 Spine2);
  - `left_hip` / `left_shoulder` are the joints the thigh / upper arm rotate about, never a
    zero-length helper in front of them (CMU's LHipJoint, the collars);
  - `left_foot` is the toe / ball joint, `left_ankle` the ankle;
  - a joint whose OFFSET is zero sits exactly on its parent, so it is never given a role that its
    parent does not also play (CMU's `Neck` coincides with `Spine1`: the neck role goes to `Neck1`).

BVH files carry their own hierarchy; the tables here name the skeletons we know so that a file
can be recognised (`identify_skeleton`) and its roles filled in. The CMU mocap database circulates
in two BVH namings with the same 31 joints: the cgspeed release (LeftUpLeg, LeftLeg, ...) and the
ASF-style naming of the converted files in ../shared/data/human/bvh_cmu (LeftHip, LeftKnee, ...).
Names are compared without their namespace (`base_name`): Mixamo writes `mixamorig:LeftUpLeg`
(`mixamorig1:`, ... when a scene holds several characters, `mixamorig_` after some converters),
Maya and MotionBuilder `Character1:Hips`.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field

from gmt_play.retarget.human import CANONICAL


@dataclass(frozen=True)
class Skeleton:
    name: str
    joint_names: tuple[str, ...]
    parents: tuple[int, ...]  # -1 for the root
    canonical: dict[str, str] = field(default_factory=dict)  # role -> joint name
    description: str = ""

    def __post_init__(self) -> None:
        # The tables below are data typed by hand: catch a slip at import, not in a retarget.
        if len(self.parents) != len(self.joint_names):
            raise ValueError(f"skeleton {self.name}: {len(self.joint_names)} names but {len(self.parents)} parents")
        if any(not -1 <= p < i for i, p in enumerate(self.parents)):
            raise ValueError(f"skeleton {self.name}: every parent must come before its child")
        unknown = set(self.canonical) - set(CANONICAL)
        missing = set(self.canonical.values()) - set(self.joint_names)
        if unknown or missing:
            raise ValueError(f"skeleton {self.name}: unknown roles {unknown} / joints {missing}")

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    def canonical_indices(self, joint_names: Sequence[str] | None = None) -> dict[str, int]:
        """Role -> index into `joint_names` (default: this skeleton's own order), names compared
        without their namespace."""
        names = joint_names if joint_names is not None else self.joint_names
        index = {base_name(n): i for i, n in reversed(list(enumerate(names)))}  # the first of a repeated name
        return {role: index[j] for role, j in self.canonical.items() if j in index}

    def missing(self, joint_names: Sequence[str]) -> list[str]:
        """The joints this skeleton gives a role to that `joint_names` lacks (namespaces ignored)."""
        present = {base_name(n) for n in joint_names}
        return [j for j in dict.fromkeys(self.canonical.values()) if j not in present]

    def matches(self, joint_names: Sequence[str]) -> bool:
        """True when every joint this skeleton gives a role to is among `joint_names`."""
        return bool(self.canonical) and not self.missing(joint_names)


_NAMESPACE = re.compile(r"^(?:.*:|mixamorig\d*_)")


def base_name(name: str) -> str:
    """A joint name without its namespace: `mixamorig:LeftUpLeg`, `mixamorig1:LeftUpLeg`,
    `mixamorig_LeftUpLeg` and `Character1:LeftUpLeg` are all `LeftUpLeg`."""
    return _NAMESPACE.sub("", name)


def _sided(template: dict[str, str]) -> dict[str, str]:
    """Expand {'{side}_knee': '{Side}Leg'} into both sides; keys without {side} are kept as they are."""
    out: dict[str, str] = {}
    for role, joint in template.items():
        if "{side}" not in role:
            out[role] = joint
            continue
        for side, Side, s in (("left", "Left", "L"), ("right", "Right", "R")):
            out[role.format(side=side)] = joint.format(side=side, Side=Side, S=s)
    return out


SMPL22 = Skeleton(
    name="smpl22",
    joint_names=(
        "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
        "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
        "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
        "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    ),
    parents=(-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19),
    canonical=_sided(
        {
            "pelvis": "pelvis", "spine": "spine3", "neck": "neck", "head": "head",
            "{side}_hip": "{side}_hip", "{side}_knee": "{side}_knee",
            "{side}_ankle": "{side}_ankle", "{side}_foot": "{side}_foot",
            "{side}_shoulder": "{side}_shoulder", "{side}_elbow": "{side}_elbow",
            "{side}_wrist": "{side}_wrist",
        }
    ),
    description="SMPL's first 22 joints (MDM output, HumanML3D new_joints)",
)  # fmt: skip

# Both CMU namings share one hierarchy (31 joints, same order).
_CMU_PARENTS = (
    -1,
    0, 1, 2, 3, 4,
    0, 6, 7, 8, 9,
    0, 11, 12, 13, 14, 15,
    13, 17, 18, 19, 20, 21, 20,
    13, 24, 25, 26, 27, 28, 27,
)  # fmt: skip

CMU_CGSPEED = Skeleton(
    name="cmu_cgspeed",
    joint_names=(
        "Hips",
        "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase",
        "RHipJoint", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase",
        "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head",
        "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftFingerBase", "LeftHandIndex1", "LThumb",
        "RightShoulder", "RightArm", "RightForeArm", "RightHand", "RightFingerBase", "RightHandIndex1", "RThumb",
    ),
    parents=_CMU_PARENTS,
    canonical=_sided(
        {
            # Neck has a zero OFFSET (it sits on Spine1); Neck1 is the base of the neck.
            "pelvis": "Hips", "spine": "Spine1", "neck": "Neck1", "head": "Head",
            "{side}_hip": "{Side}UpLeg", "{side}_knee": "{Side}Leg",
            "{side}_ankle": "{Side}Foot", "{side}_foot": "{Side}ToeBase",
            "{side}_shoulder": "{Side}Arm", "{side}_elbow": "{Side}ForeArm", "{side}_wrist": "{Side}Hand",
        }
    ),
    description="CMU mocap, cgspeed BVH release (31 joints, 120 fps, y up, ~0.0564 m per unit)",
)  # fmt: skip

CMU_ASF = Skeleton(
    name="cmu_asf",
    joint_names=(
        "Hips",
        "LHipJoint", "LeftHip", "LeftKnee", "LeftAnkle", "LeftToe",
        "RHipJoint", "RightHip", "RightKnee", "RightAnkle", "RightToe",
        "lowerback", "Chest", "Chest2", "lowerneck", "Neck", "Head",
        "LeftCollar", "LeftShoulder", "LeftElbow", "LeftWrist", "lhand", "LFingers", "LThumb",
        "RightCollar", "RightShoulder", "RightElbow", "RightWrist", "rhand", "RFingers", "RThumb",
    ),
    parents=_CMU_PARENTS,
    canonical=_sided(
        {
            # lowerneck has a zero OFFSET (it sits on Chest2); Neck is the base of the neck.
            "pelvis": "Hips", "spine": "Chest2", "neck": "Neck", "head": "Head",
            "{side}_hip": "{Side}Hip", "{side}_knee": "{Side}Knee",
            "{side}_ankle": "{Side}Ankle", "{side}_foot": "{Side}Toe",
            "{side}_shoulder": "{Side}Shoulder", "{side}_elbow": "{Side}Elbow", "{side}_wrist": "{Side}Wrist",
        }
    ),
    description="CMU mocap converted from ASF/AMC with ASF-style names (31 joints, 120 fps, y up)",
)  # fmt: skip

LAFAN1 = Skeleton(
    name="lafan1",
    joint_names=(
        "Hips",
        "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToe",
        "RightUpLeg", "RightLeg", "RightFoot", "RightToe",
        "Spine", "Spine1", "Spine2", "Neck", "Head",
        "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
        "RightShoulder", "RightArm", "RightForeArm", "RightHand",
    ),
    parents=(-1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 12, 11, 14, 15, 16, 11, 18, 19, 20),
    canonical=_sided(
        {
            "pelvis": "Hips", "spine": "Spine2", "neck": "Neck", "head": "Head",
            "{side}_hip": "{Side}UpLeg", "{side}_knee": "{Side}Leg",
            "{side}_ankle": "{Side}Foot", "{side}_foot": "{Side}Toe",
            "{side}_shoulder": "{Side}Arm", "{side}_elbow": "{Side}ForeArm", "{side}_wrist": "{Side}Hand",
        }
    ),
    description="Ubisoft LAFAN1 BVH (22 joints, 30 fps, centimetres, y up)",
)  # fmt: skip

MIXAMO = Skeleton(
    name="mixamo",
    joint_names=(
        "Hips", "Spine", "Spine1", "Spine2", "Neck", "Head", "HeadTop_End",
        "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
        "RightShoulder", "RightArm", "RightForeArm", "RightHand",
        "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "LeftToe_End",
        "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase", "RightToe_End",
    ),
    parents=(-1, 0, 1, 2, 3, 4, 5, 3, 7, 8, 9, 3, 11, 12, 13, 0, 15, 16, 17, 18, 0, 20, 21, 22, 23),
    canonical=_sided(
        {
            # Spine2 is the chest: the neck and both shoulders branch from it.
            "pelvis": "Hips", "spine": "Spine2", "neck": "Neck", "head": "Head",
            "{side}_hip": "{Side}UpLeg", "{side}_knee": "{Side}Leg",
            "{side}_ankle": "{Side}Foot", "{side}_foot": "{Side}ToeBase",
            "{side}_shoulder": "{Side}Arm", "{side}_elbow": "{Side}ForeArm", "{side}_wrist": "{Side}Hand",
        }
    ),
    description="Adobe Mixamo (mixamorig: names, 30 fps, centimetres, y up; fingers under the hands)",
)  # fmt: skip

# No two tables' role joints are all in the other's names (e.g. LAFAN1 has LeftToe and Spine2,
# cgspeed LeftToeBase and Neck1, Mixamo LeftToeBase and Spine2 but no Neck1), so a file matches
# at most one unless it mixes namings.
SKELETONS: dict[str, Skeleton] = {s.name: s for s in (SMPL22, CMU_CGSPEED, CMU_ASF, LAFAN1, MIXAMO)}


def identify_skeleton(joint_names: Sequence[str]) -> Skeleton | None:
    """The known skeleton whose role joints are all among `joint_names` (namespaces ignored; the
    one sharing the most names with it when several qualify), or None."""
    present = {base_name(n) for n in joint_names}
    candidates = [s for s in SKELETONS.values() if s.matches(joint_names)]
    if not candidates:
        return None
    return max(candidates, key=lambda s: len(present & set(s.joint_names)))


def closest_skeleton(joint_names: Sequence[str]) -> tuple[Skeleton, list[str]]:
    """(the known skeleton missing the fewest of its role joints, those joints): for an error
    message that says what a nearly recognised file lacks."""
    present = {base_name(n) for n in joint_names}
    best = min(SKELETONS.values(), key=lambda s: (len(s.missing(joint_names)), -len(present & set(s.joint_names))))
    return best, best.missing(joint_names)
