"""Human motion readers: MDM, HumanML3D, BVH (parser + FK), generic joint arrays, and their errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import shared_path
from hostile_pickles import Evil, EvilOpen

from gmt_play import quat
from gmt_play.motion.errors import MotionFormatError
from gmt_play.retarget import bvh as bvh_mod
from gmt_play.retarget.formats import (
    UNITS,
    detect_human_format,
    load_human,
    read_bvh,
    read_humanml3d,
    read_joint_array,
    read_mdm,
)
from gmt_play.retarget.human import CANONICAL, Y_UP_TO_Z_UP
from gmt_play.retarget.skeletons import CMU_ASF, LAFAN1, SKELETONS, SMPL22, identify_skeleton

MDM_PROMPT = "the person walked forward and is picking up his toolbox."


def _heading(motion) -> float:
    """Heading (radians) of `left x up` from the hips at frame 0: 0 means facing +x."""
    left = motion.joint("left_hip")[0] - motion.joint("right_hip")[0]
    return float(np.arctan2(-left[0], left[1]))


def _check_normalised(motion) -> None:
    assert abs(_heading(motion)) < 1e-9
    np.testing.assert_allclose(motion.joint("pelvis")[0, :2], 0.0, atol=1e-12)


# --- skeleton tables -----------------------------------------------------------------------------


def test_skeleton_tables():
    assert SMPL22.joint_names[:4] == ("pelvis", "left_hip", "right_hip", "spine1")
    assert SMPL22.parents == (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)
    for skeleton in SKELETONS.values():
        assert set(skeleton.canonical) == set(CANONICAL), skeleton.name
        assert identify_skeleton(skeleton.joint_names) is skeleton
    assert SMPL22.canonical["left_shoulder"] == "left_shoulder"  # the upper-arm root, not the collar
    assert SKELETONS["cmu_cgspeed"].num_joints == 31 and LAFAN1.num_joints == 22
    assert LAFAN1.canonical["left_foot"] == "LeftToe" and SKELETONS["cmu_cgspeed"].canonical["left_hip"] == "LeftUpLeg"


# --- MDM -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("repetition", [0, 1, 2])
def test_mdm_samples(repetition):
    path = shared_path("data", "human", "mdm", "toolbox_results.npy")
    m = read_mdm(path, sample=0, repetition=repetition)
    assert m.positions.shape == (60, 22, 3) and m.fps == 20.0
    assert m.description == MDM_PROMPT
    assert m.meta["index"] == repetition and m.orientations is None
    assert (m.joint("head")[:, 2] > m.joint("pelvis")[:, 2]).all()  # y up became z up
    _check_normalised(m)
    # "walked forward": facing +x at frame 0, the pelvis travels towards +x.
    assert m.joint("pelvis")[-1, 0] > 0.5
    assert m.joint("left_wrist")[0, 1] > m.joint("right_wrist")[0, 1]  # left is +y


def test_mdm_bad_sample_and_load_human():
    path = shared_path("data", "human", "mdm", "toolbox_results.npy")
    assert detect_human_format(path) == "mdm"
    m = load_human(path, repetition=1)
    assert m.name.endswith("_s0_r1")
    with pytest.raises(MotionFormatError, match="num_samples"):
        read_mdm(path, sample=1)
    with pytest.raises(TypeError, match="unit"):
        load_human(path, unit="cm")


@pytest.mark.parametrize("payload", [Evil, EvilOpen])
def test_malicious_npy_is_refused_and_runs_nothing(tmp_path, payload):
    marker = tmp_path / "pwned"
    path = tmp_path / "results.npy"
    evil = {"motion": np.zeros((1, 22, 3, 5), np.float32), "text": [payload(marker)], "lengths": np.array([5])}
    np.save(path, np.array(evil, dtype=object), allow_pickle=True)  # pickling runs nothing; loading would
    for read in (read_mdm, load_human):
        with pytest.raises(MotionFormatError, match="not allowed") as err:
            read(path)
        assert str(path) in str(err.value)
    with pytest.raises(MotionFormatError, match="object array"):
        read_humanml3d(path)
    assert not marker.exists()


def test_humanml3d_matches_mdm(tmp_path):
    mdm = read_mdm(shared_path("data", "human", "mdm", "toolbox_results.npy"), repetition=2)
    path = tmp_path / "000021.npy"
    np.save(path, (mdm.positions + [0.3, -0.2, 0.0]) @ Y_UP_TO_Z_UP)  # back to y up, moved
    h = load_human(path)
    assert h.meta["format"] == "humanml3d" and h.fps == 20.0
    np.testing.assert_allclose(h.positions, mdm.positions, atol=1e-9)


def test_wrong_shape_arrays(tmp_path):
    path = tmp_path / "bad.npy"
    np.save(path, np.zeros((10, 21, 3)))
    with pytest.raises(MotionFormatError, match=r"field 'array'.*\(T, 22, 3\)"):
        read_humanml3d(path)
    np.save(path, np.zeros((10, 263)))
    with pytest.raises(MotionFormatError, match="new_joint_vecs"):
        load_human(path)
    mdm = tmp_path / "mdm.npy"
    np.save(mdm, np.array({"motion": np.zeros((2, 22, 6, 9))}, dtype=object), allow_pickle=True)
    with pytest.raises(MotionFormatError, match=r"field 'motion'.*\(N, 22, 3, T\)"):
        read_mdm(mdm)


# --- BVH -----------------------------------------------------------------------------------------


def test_cmu_raw_and_scaled_agree():
    raw = read_bvh(shared_path("data", "human", "bvh_cmu", "131_01.bvh"))
    scaled = read_bvh(shared_path("data", "human", "bvh_cmu", "scaled_131_01.bvh"))
    for m in (raw, scaled):
        assert len(m.joint_names) == 31 and m.fps == 120.0
        assert m.joint_names == list(CMU_ASF.joint_names) and m.parents == list(CMU_ASF.parents)
        assert m.meta["skeleton"] == "cmu_asf"
        assert (m.joint("head")[:, 2] > m.joint("pelvis")[:, 2]).all()
        _check_normalised(m)
    assert raw.meta["unit_m"] == pytest.approx(0.0564, abs=1e-4) and scaled.meta["unit_m"] == 1.0
    n = min(raw.num_frames, scaled.num_frames)  # the scaled export has one extra frame at the end
    assert np.abs(raw.positions[:n] - scaled.positions[:n]).max() < 0.01
    assert raw.joint("pelvis")[-1, 0] > 1.0  # walks forward, the way it faced at frame 0
    # Orientations and positions tell the same story: child - parent = R_parent · (offset, z up).
    data = bvh_mod.parse_bvh(shared_path("data", "human", "bvh_cmu", "scaled_131_01.bvh"))
    j = CMU_ASF.joint_names.index("LeftKnee")
    p = CMU_ASF.parents[j]
    bone = scaled.positions[:, j] - scaled.positions[:, p]
    np.testing.assert_allclose(bone, quat.rotate(scaled.orientations[:, p], Y_UP_TO_Z_UP @ data.offsets[j]), atol=1e-9)
    assert read_bvh(shared_path("data", "human", "bvh_cmu", "131_01.bvh"), unit="cm").meta["unit_m"] == UNITS["cm"]


SYNTHETIC = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT Spine
  {
    OFFSET 0 2 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Head
    {
      OFFSET 0 1 0
      CHANNELS 3 Zrotation Yrotation Xrotation
      End Site
      {
        OFFSET 0 1 0
      }
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
1 2 3 0 0 0 0 0 0 0 0 0
0 0 0 90 0 0 0 0 0 0 0 0
0 0 0 0 0 0 90 90 0 0 0 0
"""


def test_synthetic_bvh_fk(tmp_path):
    path = tmp_path / "chain.bvh"
    path.write_text(SYNTHETIC)
    data = bvh_mod.parse_bvh(path)
    assert data.joint_names == ["Hips", "Spine", "Head"] and data.parents == [-1, 0, 1]
    assert data.fps == 30.0 and data.channels[1] == ("Zrotation", "Xrotation", "Yrotation")
    assert len(data.end_sites[2]) == 1
    pos, rot = bvh_mod.forward_kinematics(data)
    # Frame 0: translated root, straight chain up y.
    np.testing.assert_allclose(pos[0], [[1, 2, 3], [1, 4, 3], [1, 5, 3]], atol=1e-12)
    # Frame 1: root Zrotation 90 turns +y into -x.
    np.testing.assert_allclose(pos[1], [[0, 0, 0], [-2, 0, 0], [-3, 0, 0]], atol=1e-12)
    # Frame 2: Spine "Zrotation Xrotation Yrotation" = 90, 90: intrinsic Rz·Rx takes +y to +z
    # (extrinsic order would give -x).
    np.testing.assert_allclose(pos[2], [[0, 0, 0], [0, 2, 0], [0, 2, 1]], atol=1e-12)
    np.testing.assert_allclose(quat.rotate(rot[2, 1], [0, 1, 0]), [0, 0, 1], atol=1e-12)


BAD_BVH = {
    "missing MOTION": (SYNTHETIC.split("MOTION")[0], "MOTION", "missing"),
    "short frame": (SYNTHETIC.replace("0 0 0 90 0 0 0 0 0 0 0 0", "0 0 0 90 0 0"), "frame 1 (line 25)", "expected 12 values"),
    "unknown channel": (SYNTHETIC.replace("Zrotation Xrotation Yrotation", "Zrotation Xrotation Wrotation"), "CHANNELS (line 9)", "unknown channel 'Wrotation'"),
    "truncated frames": (SYNTHETIC.rsplit("0 0 0 0 0 0 90", 1)[0], "Frames", "header says 3 frames but 2"),
    "truncated hierarchy": (SYNTHETIC.split("JOINT Head")[0], "line 10", "ends inside HIERARCHY; expected '}' closing joint 'Spine'"),
    "bad number": (SYNTHETIC.replace("1 2 3 0", "1 2 x 0"), "frame 0 (line 24)", "found 'x'"),
    "bad frame time": (SYNTHETIC.replace("0.0333333", "0"), "Frame Time (line 23)", "> 0"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(BAD_BVH))
def test_malformed_bvh(tmp_path, case):
    text, field, problem = BAD_BVH[case]
    path = tmp_path / "bad.bvh"
    path.write_text(text)
    with pytest.raises(MotionFormatError) as err:
        bvh_mod.parse_bvh(path)
    assert err.value.path == str(path) and err.value.field == field
    assert problem in err.value.problem


def test_bvh_unknown_skeleton_needs_canonical(tmp_path):
    path = tmp_path / "chain.bvh"
    path.write_text(SYNTHETIC)
    with pytest.raises(MotionFormatError, match="unknown skeleton.*canonical"):
        read_bvh(path)


# --- generic joint arrays ---------------------------------------------------------------------------


def _generic_clip(frames: int = 12) -> np.ndarray:
    """(T, 22, 3) SMPL-shaped joints, z up, facing +x with the pelvis at the origin at frame 0."""
    rest = np.zeros((22, 3))
    rest[:, 2] = 0.9
    for name, (x, y, z) in {
        "left_hip": (0, 0.1, 0.85), "right_hip": (0, -0.1, 0.85), "head": (0, 0, 1.55),
        "left_shoulder": (0, 0.18, 1.35), "right_shoulder": (0, -0.18, 1.35), "left_foot": (0.1, 0.1, 0.0),
    }.items():  # fmt: skip
        rest[SMPL22.joint_names.index(name)] = (x, y, z)
    walk = np.zeros((frames, 1, 3))
    walk[:, 0, 0] = np.linspace(0, 0.6, frames)
    return rest[None] + walk


def test_joint_array_round_trip(tmp_path):
    clip = _generic_clip()
    yaw = 0.7  # stored turned and shifted, in centimetres, y up: the reader must undo all of it
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    stored = ((clip @ rz.T + [2.0, -1.0, 0.0]) @ Y_UP_TO_Z_UP) * 100.0
    mapping = {"fps": 50, "up": "y", "unit": "cm", "joint_names": list(SMPL22.joint_names),
               "parents": list(SMPL22.parents), "canonical": dict(SMPL22.canonical)}  # fmt: skip
    toml = tmp_path / "map.toml"
    toml.write_text(
        f'fps = 50\nup = "y"\nunit = 0.01\njoint_names = {json.dumps(mapping["joint_names"])}\n'
        f"parents = {mapping['parents']}\n[canonical]\n"
        + "".join(f'{k} = "{v}"\n' for k, v in mapping["canonical"].items())
    )
    (tmp_path / "map.json").write_text(json.dumps(mapping))
    np.save(tmp_path / "a.npy", stored)
    np.savez(tmp_path / "a.npz", joints=stored)
    header = ",".join(f"{n}_{a}" for n in SMPL22.joint_names for a in "xyz")
    np.savetxt(tmp_path / "a.csv", stored.reshape(len(stored), -1), delimiter=",", header=header, comments="")
    for data, m in [("a.npy", "map.toml"), ("a.npz", "map.json"), ("a.csv", "map.toml"), ("a.csv", mapping)]:
        mapping_arg = m if isinstance(m, dict) else tmp_path / m
        motion = load_human(tmp_path / data, mapping=mapping_arg)
        assert motion.fps == 50.0 and motion.meta["format"] == "joint-array"
        assert motion.parents == list(SMPL22.parents) and motion.canonical == SMPL22.canonical_indices()
        np.testing.assert_allclose(motion.positions, clip, atol=1e-9)
        assert motion.meta["facing_yaw_applied"] == pytest.approx(-yaw)
    # The skeleton shortcut fills names, parents and roles.
    short = read_joint_array(tmp_path / "a.npy", {"fps": 50, "up": "y", "unit": "cm", "skeleton": "smpl22"})
    np.testing.assert_allclose(short.positions, clip, atol=1e-9)


def test_joint_array_errors(tmp_path):
    clip = _generic_clip()
    base = {"fps": 30, "up": "z", "joint_names": list(SMPL22.joint_names), "canonical": dict(SMPL22.canonical)}
    np.savez(tmp_path / "a.npz", positions=clip[:, :20])
    with pytest.raises(MotionFormatError, match="field 'mapping'"):
        load_human(tmp_path / "a.npz")
    with pytest.raises(MotionFormatError, match=r"field 'positions'.*\(T, 22, 3\)"):
        read_joint_array(tmp_path / "a.npz", base)
    np.save(tmp_path / "b.npy", clip)
    cases = {
        "fps": {k: v for k, v in base.items() if k != "fps"},
        "up": {**base, "up": "x"},
        "canonical.left_hip": {**base, "canonical": {**base["canonical"], "left_hip": "LeftUpLeg"}},
        "canonical.left_hand": {**base, "canonical": {**base["canonical"], "left_hand": "pelvis"}},
        "parents": {**base, "parents": [0] * 22},
        "unit": {**base, "unit": "furlong"},
    }
    for field, mapping in cases.items():
        with pytest.raises(MotionFormatError) as err:
            read_joint_array(tmp_path / "b.npy", mapping)
        assert err.value.field == field, (field, err.value)
    missing = tmp_path / "nope.toml"
    with pytest.raises(MotionFormatError, match="mapping file not found") as err:
        read_joint_array(tmp_path / "b.npy", missing)
    assert str(missing) in str(err.value)
