"""Observation specs: the gmt-official layout against an independent computation, and the file language."""

from __future__ import annotations

import json

import numpy as np
import pytest
from runtime_helpers import walking_motion

from gmt_play.motion.library import MotionLib
from gmt_play.obs import BUILTIN_SPECS, GMT_OFFICIAL, ObsBuilder, ObsContext, SpecError
from gmt_play.obs.spec import spec_from_dict, spec_from_json_dict
from gmt_play.robot import get_preset
from gmt_play.sim.reference import LibReference

DEFAULT = get_preset("gmt").array("default_pos")


# --- an independent implementation of the released GMT layout, from the reference facts --------


def _euler_rp(q):
    w, x, y, z = q
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
    return roll, pitch


def _qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])  # fmt: skip


def _rot_inv(q, v):
    w, x, y, z = q
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])  # fmt: skip
    return r.T @ v


def _reference_tables(m):
    """Velocities: finite differences, last repeating, 19-sample zero-padded moving average."""
    fps = m.fps

    def fd(x):
        d = (x[1:] - x[:-1]) * fps
        return np.vstack([d, d[-1:]])

    def ma(x):
        k = np.ones(19) / 19
        return np.stack([np.convolve(x[:, i], k, mode="same") for i in range(x.shape[1])], axis=1)

    ang = []
    for i in range(m.num_frames - 1):
        q0, q1 = m.root_quat_wxyz[i], m.root_quat_wxyz[i + 1]
        dq = _qmul(q1, q0 * np.array([1, -1, -1, -1]))
        if dq[0] < 0:
            dq = -dq
        s = np.linalg.norm(dq[1:])
        angle = 2 * np.arctan2(s, dq[0])
        ang.append(dq[1:] / s * angle * fps if s > 1e-12 else np.zeros(3))
    ang = np.array(ang + [ang[-1]])
    return ma(fd(m.root_pos)), ma(ang)


def _ref_frame(m, lin, ang, t):
    T = m.num_frames
    t = t % ((T - 1) / m.fps)
    ph = t * m.fps
    f0 = int(np.floor(ph))
    f1 = min(f0 + 1, T - 1)
    a = ph - f0
    pos = (1 - a) * m.root_pos[f0] + a * m.root_pos[f1]
    q0, q1 = m.root_quat_wxyz[f0], m.root_quat_wxyz[f1]
    if np.dot(q0, q1) < 0:
        q1 = -q1
    th = np.arccos(np.clip(np.dot(q0, q1), -1, 1))
    q = q0 if th < 1e-9 else (np.sin((1 - a) * th) * q0 + np.sin(a * th) * q1) / np.sin(th)
    q = q / np.linalg.norm(q)
    joints = (1 - a) * m.joint_pos[f0] + a * m.joint_pos[f1]
    roll, pitch = _euler_rp(q)
    lv = _rot_inv(q, lin[f0])
    av = _rot_inv(q, ang[f0])
    return np.concatenate([[pos[2], roll, pitch], lv, [av[2]], joints])


def _proprio(s):
    roll, pitch = _euler_rp(s["imu_quat"])
    qd = s["qd"] * 0.05
    qd[[4, 5, 10, 11]] = 0.0
    return np.concatenate([s["gyro"] * 0.25, [roll, pitch], s["q"] - DEFAULT, qd, s["last"]])


def _states(n, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        qv = rng.normal(size=4)
        out.append(dict(q=DEFAULT + 0.2 * rng.normal(size=23), qd=rng.normal(size=23), imu_quat=qv / np.linalg.norm(qv),
                        gyro=rng.normal(size=3), last=rng.normal(size=23).astype(np.float32)))  # fmt: skip
    return out


def _ctx(step, s, ref):
    return ObsContext(
        step=step, control_dt=0.02, joint_pos=s["q"], joint_vel=s["qd"], default_pos=DEFAULT,
        imu_quat=s["imu_quat"], imu_gyro=s["gyro"], imu_lin_vel=np.zeros(3), last_action=s["last"],
        root_pos=np.zeros(3), root_quat=np.array([1.0, 0, 0, 0]), root_lin_vel=np.zeros(3), reference=ref,
    )  # fmt: skip


def test_gmt_official_matches_independent_computation(robot23):
    m = walking_motion(seconds=2.0)  # 2 s: the 1.9 s look-ahead wraps around the clip end
    ref = LibReference(MotionLib([m], robot23, dtype=np.float64))
    builder = ObsBuilder(GMT_OFFICIAL, 23, 23)
    assert builder.size == 2154
    lin, ang = _reference_tables(m)
    offsets = [1] + list(range(5, 100, 5))
    history = [np.zeros(74)] * 20
    for step, s in enumerate(_states(30)):
        obs = builder.build(_ctx(step, s, ref))
        builder.commit()
        t = 0.02 * step
        mimic = np.concatenate([_ref_frame(m, lin, ang, t + 0.02 * k) for k in offsets])
        proprio = _proprio(s)
        expected = np.concatenate([mimic, proprio, np.concatenate(history)])
        np.testing.assert_allclose(obs, expected, atol=1e-5, err_msg=f"step {step}")
        history = history[1:] + [proprio]


def test_builtin_sizes():
    assert ObsBuilder(BUILTIN_SPECS["gmt-official"], 23, 23).size == 2154
    assert ObsBuilder(BUILTIN_SPECS["mjlab-tracking"], 29, 29).size == 160
    b = ObsBuilder(BUILTIN_SPECS["gmt-play"], 23, 23)
    assert b.size == 74 + 20 * 74 + 59 + 20 * 59


GMT_TOML = """
name = "gmt-official-from-file"
[[obs]]
reference = { name = "mimic", offsets = [1, 5, 10, 15, 20, 25, 30, 35, 40, 45, 50, 55, 60, 65, 70, 75, 80, 85, 90, 95], terms = [
  { term = "ref_root_height" }, { term = "ref_root_roll_pitch" }, { term = "ref_root_lin_vel_local" },
  { term = "ref_root_ang_vel_local", components = [2] }, { term = "ref_joint_pos" } ] }
[[obs]]
term = "base_ang_vel"
scale = 0.25
[[obs]]
term = "base_roll_pitch"
[[obs]]
term = "joint_pos_rel"
[[obs]]
term = "joint_vel"
scale = 0.05
params = { zero = [4, 5, 10, 11] }
[[obs]]
term = "last_action"
[[obs]]
history = { length = 20, terms = [ { term = "base_ang_vel", scale = 0.25 }, { term = "base_roll_pitch" },
  { term = "joint_pos_rel" }, { term = "joint_vel", scale = 0.05, params = { zero = [4, 5, 10, 11] } },
  { term = "last_action" } ] }
"""


def test_spec_file_reproduces_builtin(robot23, tmp_path):
    tomllib = pytest.importorskip("tomllib", reason="Python 3.11+ (the project reads TOML with tomli on 3.10)")

    from gmt_play.policy.load import load_spec

    path = tmp_path / "gmt.toml"
    path.write_text(GMT_TOML)
    spec = load_spec(str(path))
    ref = LibReference(MotionLib([walking_motion()], robot23))
    a, b = ObsBuilder(spec, 23, 23), ObsBuilder(GMT_OFFICIAL, 23, 23)
    for step, s in enumerate(_states(5, seed=1)):
        np.testing.assert_array_equal(a.build(_ctx(step, s, ref)), b.build(_ctx(step, s, ref)))
        a.commit()
        b.commit()
    assert tomllib.loads(GMT_TOML)["name"] == spec.name


def test_components_scales_repeats_and_history_order(robot23):
    spec = spec_from_dict(
        {
            "obs": [
                {"term": "base_ang_vel", "components": [0, 2], "scale": [2.0, 10.0]},
                {"term": "base_ang_vel"},  # the same term twice
                {"history": {"length": 3, "terms": [{"term": "base_ang_vel", "components": [1]}]}},
            ]
        }
    )
    b = ObsBuilder(spec, 23, 23)
    assert b.size == 2 + 3 + 3
    ref = LibReference(MotionLib([walking_motion()], robot23))
    outs = []
    for step in range(4):
        s = _states(1)[0]
        s["gyro"] = np.array([1.0, float(step + 1), 3.0])
        outs.append(b.build(_ctx(step, s, ref)))
        b.commit()
    np.testing.assert_allclose(outs[0][:5], [2.0, 30.0, 1.0, 1.0, 3.0])
    np.testing.assert_allclose(outs[0][5:], [0, 0, 0])  # zeros before there is history
    np.testing.assert_allclose(outs[3][5:], [1, 2, 3])  # oldest first; current step not included


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"obs": [{"term": "nope"}]}, "unknown term 'nope'"),
        ({"obs": [{"term": "base_ang_vel", "components": [5]}]}, "out of range"),
        ({"obs": [{"history": {"terms": []}}]}, "needs 'length'"),
        ({"obs": [{"reference": {"offsets": [1], "terms": [{"term": "joint_pos"}]}}]}, "not a reference term"),
        ({"obs": [{"history": {"length": 2, "terms": [{"history": {"length": 1}}]}}]}, "do not nest"),
        ({"obs": [{"history": {"length": 2, "layout": "rows", "terms": []}}]}, "layout = 'rows'"),
        ({"obs": [{"history": {"length": 2, "size": 3, "terms": []}}]}, r"unknown keys \['size'\]"),
        ({"obs": [{"term": "joint_vel", "params": {"zeros": [1]}}]}, r"unknown params \['zeros'\]"),
        ({"obs": [{"term": "robot_body_pos_b"}]}, r"needs params \['bodies'\]"),
        ({"obs": [{"term": "motion_anchor_pos_b", "params": {"frame": "world"}}]}, "frame = 'world'"),
        ({"obs": [{"term": "base_ang_vel", "clip": [1.0, -1.0]}]}, r"clip must be \[lo, hi\]"),
        ({"items": []}, "expected a list 'obs'"),
    ],
)
def test_spec_errors_are_clear(bad, match):
    with pytest.raises(SpecError, match=match):
        ObsBuilder(spec_from_dict(bad, "bad.toml"), 23, 23)


def test_spec_json_roundtrip():
    for spec in BUILTIN_SPECS.values():
        d = json.loads(spec.to_json())
        back = spec_from_json_dict(d)
        assert back == spec
        assert spec_from_json_dict(d) == spec  # parsing twice must not consume the dict
