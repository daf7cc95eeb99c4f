"""Spec layouts and policy-config conventions of other trainers, proven on synthetic ONNX policies.

Each test exports a small linear ONNX graph (actions = W·x + b), runs it for a few policy steps in
the Simulator, and checks the observation the runtime built, the policy's output and the command
sent to the actuators (to 1e-5) against a numpy computation written here from the recorded states:
qpos/qvel/IMU of each StepRecord, and the reference sampled by its documented rule (time modulo the
clip, linear blend between the two frames around it, velocities of the earlier frame, finite
differences smoothed by a 19-sample moving average).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from runtime_helpers import walking_motion

from gmt_play.motion.library import MotionLib
from gmt_play.motion.motion import to_dof
from gmt_play.obs.spec import HistoryGroup, ObsBuilder, ReferenceGroup, TermSpec, spec_from_json_dict
from gmt_play.policy.load import load_policy
from gmt_play.sim.loop import Simulator, build_robot
from gmt_play.sim.options import SimOptions
from gmt_play.sim.reference import LibReference

STEPS = 6

# --- small policies and runs -----------------------------------------------------------------------


def linear_onnx(path, n_in: int, n_out: int, seed: int = 0, weight=None) -> tuple[np.ndarray, np.ndarray]:
    """An ONNX graph computing actions = W·obs + b with known W, b (returned)."""
    import torch

    rng = np.random.default_rng(seed)
    w = rng.normal(scale=0.3 / math.sqrt(n_in), size=(n_out, n_in)) if weight is None else np.asarray(weight)
    b = rng.normal(scale=0.05, size=n_out)
    net = torch.nn.Linear(n_in, n_out)
    with torch.no_grad():
        net.weight.copy_(torch.from_numpy(w))
        net.bias.copy_(torch.from_numpy(b))
    torch.onnx.export(net, torch.zeros(1, n_in), str(path), input_names=["obs"], output_names=["actions"],
                      dynamo=False)  # fmt: skip
    return net.weight.detach().numpy().astype(np.float64), net.bias.detach().numpy().astype(np.float64)


def run(tmp_path, config: str, spec: str, n_in: int, n_out: int, weight=None, steps: int = STEPS, poses=None):
    """Write spec + config files, export the policy, run `steps` policy steps; (sim, records, W, b).
    With a list `poses`, each step's robot body frames (xpos, xquat) as the step starts are appended."""
    (tmp_path / "spec.toml").write_text(spec)
    (tmp_path / "policy.toml").write_text('spec = "spec.toml"\n' + config)
    w, b = linear_onnx(tmp_path / "policy.onnx", n_in, n_out, weight=weight)
    loaded = load_policy(tmp_path / "policy.onnx", config=str(tmp_path / "policy.toml"))
    robot = build_robot(loaded)
    ref = LibReference(MotionLib([walking_motion(fps=50.0)], robot, dtype=np.float64))
    sim = Simulator(loaded, ref, robot, SimOptions(check_tracking=False))
    records = []
    for _ in range(steps):
        if poses is not None:
            poses.append((sim.data.xpos.copy(), sim.data.xquat.copy()))
        records.append(sim.step())
    return sim, records, w, b


# --- the independent computation -------------------------------------------------------------------


def _rot(q) -> np.ndarray:
    """Rotation matrix of a unit quaternion w, x, y, z."""
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])  # fmt: skip


def _qmul(a, b) -> np.ndarray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])  # fmt: skip


def _roll_pitch(q) -> np.ndarray:
    r = _rot(q)
    return np.array([math.atan2(r[2, 1], r[2, 2]), math.asin(max(-1.0, min(1.0, -r[2, 0])))])


def _yaw_only(q) -> np.ndarray:
    w, x, y, z = q
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def _slerp(a, b, t) -> np.ndarray:
    d = float(np.dot(a, b))
    if d < 0:
        b, d = -b, -d
    theta = math.acos(min(d, 1.0))
    if theta < 1e-9:
        q = (1 - t) * a + t * b
    else:
        q = (math.sin((1 - t) * theta) * a + math.sin(t * theta) * b) / math.sin(theta)
    return q / np.linalg.norm(q)


def _rot6d(r) -> np.ndarray:
    return r[:, :2].reshape(6)


class Reference:
    """The reference motion sampled as documented, from the clip's frames."""

    def __init__(self, robot, motion):
        m = to_dof(motion, robot.nj)
        self.robot, self.m, self.fps, self.n = robot, m, m.fps, m.num_frames
        self.duration = (self.n - 1) / self.fps

        def smoothed_fd(x):
            d = (x[1:] - x[:-1]) * self.fps
            d = np.vstack([d, d[-1:]])
            k = np.ones(19) / 19
            return np.stack([np.convolve(d[:, i], k, mode="same") for i in range(d.shape[1])], axis=1)

        self.lin_vel, self.joint_vel = smoothed_fd(m.root_pos), smoothed_fd(m.joint_pos)
        self._fk: dict[int, mujoco.MjData] = {}

    def _frames(self, t: float):
        t = t % self.duration
        phase = t * self.fps
        f0 = min(int(math.floor(phase)), self.n - 1)
        return f0, min(f0 + 1, self.n - 1), phase - f0, t

    def at(self, t: float) -> dict:
        f0, f1, a, clip_t = self._frames(t)
        m = self.m
        q = _slerp(m.root_quat_wxyz[f0], m.root_quat_wxyz[f1], a)
        return {
            "root_pos": (1 - a) * m.root_pos[f0] + a * m.root_pos[f1],
            "quat": q,
            "joint_pos": (1 - a) * m.joint_pos[f0] + a * m.joint_pos[f1],
            "lin_vel": self.lin_vel[f0],
            "joint_vel": self.joint_vel[f0],
            "phase": clip_t / self.duration,
            "clip_time": clip_t,
        }

    def _frame_data(self, f: int) -> mujoco.MjData:
        if f not in self._fk:
            d = mujoco.MjData(self.robot.model)
            self.robot.set_qpos(d, self.m.root_pos[f], self.m.root_quat_wxyz[f], self.m.joint_pos[f])
            mujoco.mj_kinematics(self.robot.model, d)
            self._fk[f] = d
        return self._fk[f]

    def body(self, name: str, t: float) -> tuple[np.ndarray, np.ndarray]:
        """World pose of a body of the reference: forward kinematics of both frames, blended."""
        f0, f1, a, _ = self._frames(t)
        i = self.robot.model.body(name).id
        d0, d1 = self._frame_data(f0), self._frame_data(f1)
        return (1 - a) * d0.xpos[i] + a * d1.xpos[i], _slerp(d0.xquat[i], d1.xquat[i], a)


def robot_state(sim, rec, names) -> dict:
    """Observation-order joints and the IMU from a record."""
    r = sim.robot
    cols = [r.joint_names.index(n) for n in names]
    return {
        "q": rec.qpos[r.qpos_adr[cols]],
        "qd": rec.qvel[r.dof_adr[cols]],
        "gyro": rec.imu_gyro,
        "quat": rec.imu_quat,
    }


def check_actions(recs, obs_in, w, b):
    for k, (rec, x) in enumerate(zip(recs, obs_in)):
        np.testing.assert_allclose(rec.action, w @ x + b, atol=1e-5, err_msg=f"actions, step {k}")


def past(values: list, k: int, length: int, fill) -> list:
    """values[k - length .. k - 1], slots before the episode filled with `fill`."""
    return [values[i] if i >= 0 else fill for i in range(k - length, k)]


# --- the layouts ----------------------------------------------------------------------------------

GMT_LINEAGE_SPEC = """
name = "gmt-lineage-29"
[[obs]]
reference = { name = "mimic", offsets = [1, 5], terms = [
  { term = "ref_root_height" }, { term = "ref_root_roll_pitch" }, { term = "ref_root_lin_vel_local" },
  { term = "ref_joint_pos" } ] }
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
[[obs]]
term = "last_action"
[[obs]]
history = { name = "mimic_proprio_history", length = 3, terms = [
  { reference = { offsets = [0], terms = [ { term = "ref_root_lin_vel_local" }, { term = "ref_joint_pos" } ] } },
  { term = "ref_root_height" },
  { term = "base_ang_vel", scale = 0.25 }, { term = "base_roll_pitch" }, { term = "joint_pos_rel" },
  { term = "joint_vel", scale = 0.05 }, { term = "last_action" } ] }
"""

GMT_LINEAGE_CONFIG = """
base = "mjlab"
name = "gmt-lineage-29"
clip_target_to_range = false
action_scale = 0.25
action_clip = 10.0
"""


def test_step_history_of_reference_frames_and_proprioception(tmp_path):
    """A GMT-lineage history: per step [reference group at offset 0, a reference term, proprio], past only."""
    n = 70 + 92 + 3 * (32 + 1 + 92)
    sim, recs, w, b = run(tmp_path, GMT_LINEAGE_CONFIG, GMT_LINEAGE_SPEC, n, 29)
    assert sim.builder.size == n
    assert "mimic_proprio_history[3 x 125](375)" in sim.builder.layout()
    names = sim.cfg.joint_names
    default = np.asarray(sim.cfg.default_pos)
    ref = Reference(sim.robot, walking_motion(fps=50.0))
    dt = sim.control_dt

    def frame(t):
        s = ref.at(t)
        lv = _rot(s["quat"]).T @ s["lin_vel"]
        return np.concatenate([[s["root_pos"][2]], _roll_pitch(s["quat"]), lv, s["joint_pos"]])

    records, last = [], np.zeros(29)
    for k, rec in enumerate(recs):
        st, t = robot_state(sim, rec, names), rec.motion_time
        assert t == pytest.approx(k * dt)
        proprio = np.concatenate([st["gyro"] * 0.25, _roll_pitch(st["quat"]), st["q"] - default, st["qd"] * 0.05, last])
        s = ref.at(t)
        record = np.concatenate([_rot(s["quat"]).T @ s["lin_vel"], s["joint_pos"], [s["root_pos"][2]], proprio])
        history = past(records, k, 3, np.zeros_like(record))  # zeros, then the records of past steps
        expected = np.concatenate([frame(t + dt), frame(t + 5 * dt), proprio, *history])
        np.testing.assert_allclose(rec.obs, expected, atol=1e-5, err_msg=f"step {k}")
        records.append(record)
        last = rec.action
    assert np.abs(recs[-1].obs[-125:]).max() > 0.1  # the history is filled by now
    check_actions(recs, [r.obs for r in recs], w, b)
    for rec in recs:  # PD targets: default + 0.25 * clip(action, ±10), GMT's action map
        np.testing.assert_allclose(rec.target, default + 0.25 * np.clip(rec.action, -10, 10), atol=1e-6)
    np.testing.assert_allclose(sim.data.ctrl[sim.actuator_ids], recs[-1].target, atol=1e-12)


ISAAC_SPEC = """
name = "isaac-per-term"
[[obs]]
term = "ref_joint_pos"
[[obs]]
history = { name = "policy", length = 3, layout = "term", include_current = true, fill = "first", terms = [
  { term = "base_ang_vel", clip = [-0.05, 0.05], scale = 2.0 },
  { term = "projected_gravity" },
  { term = "joint_pos_rel" },
  { term = "joint_vel", clip = [-0.2, 0.2], scale = 0.5 },
  { term = "last_action" },
  { term = "motion_phase" } ] }
"""


def test_term_history_with_current_step_first_fill_and_clip_before_scale(tmp_path):
    """Isaac Lab: each term's 3 values oldest first including the present, the first record filling,
    and obs clip applied before scale."""
    n = 29 + 3 * (3 + 3 + 29 + 29 + 29 + 1)
    sim, recs, w, b = run(tmp_path, 'base = "mjlab"\nname = "isaac"\n', ISAAC_SPEC, n, 29)
    names, default = sim.cfg.joint_names, np.asarray(sim.cfg.default_pos)
    ref = Reference(sim.robot, walking_motion(fps=50.0))
    per_term: list[list[np.ndarray]] = [[] for _ in range(6)]
    last = np.zeros(29)
    clipped = False
    for k, rec in enumerate(recs):
        st = robot_state(sim, rec, names)
        s = ref.at(rec.motion_time)
        values = [
            np.clip(st["gyro"], -0.05, 0.05) * 2.0,
            _rot(st["quat"]).T @ np.array([0.0, 0.0, -1.0]),
            st["q"] - default,
            np.clip(st["qd"], -0.2, 0.2) * 0.5,
            last,
            np.array([s["phase"]]),
        ]
        clipped |= bool(np.any(np.abs(st["gyro"]) > 0.05))
        for hist, v in zip(per_term, values):
            hist.append(v)
        blocks = [np.concatenate([h[max(i, 0)] for i in range(k - 2, k + 1)]) for h in per_term]  # first fills
        expected = np.concatenate([s["joint_pos"], *blocks])
        np.testing.assert_allclose(rec.obs, expected, atol=1e-5, err_msg=f"step {k}")
        last = rec.action
    assert clipped, "the gyro never reached the clip: the clip-before-scale order went untested"
    check_actions(recs, [r.obs for r in recs], w, b)
    # mjlab's action map: default + per-joint scale * action, then the joint range (clip_target_to_range).
    lo, hi = sim.model.jnt_range[[sim.model.joint(j).id for j in names]].T
    for rec in recs:
        np.testing.assert_allclose(rec.target, np.clip(default + np.asarray(sim.cfg.action_scale) * rec.action, lo, hi),
                                   atol=1e-6)  # fmt: skip


HUMANOIDVERSE_SPEC = """
name = "humanoidverse"
[[obs]]
term = "motion_phase_sin_cos"
[[obs]]
history = { length = 2, layout = "term", order = "newest_first", terms = [
  { term = "base_ang_vel", scale = 0.25 }, { term = "joint_pos_rel" }, { term = "motion_phase" } ] }
"""


def test_term_history_newest_first_past_only(tmp_path):
    """HumanoidVerse: per-term history, newest first, only past steps, zeros before the episode."""
    n = 2 + 2 * (3 + 23 + 1)
    sim, recs, w, b = run(tmp_path, 'base = "gmt"\n', HUMANOIDVERSE_SPEC, n, 23)
    names, default = sim.cfg.joint_names, np.asarray(sim.cfg.default_pos)
    ref = Reference(sim.robot, walking_motion(fps=50.0))
    hist = [[], [], []]
    for k, rec in enumerate(recs):
        st, s = robot_state(sim, rec, names), ref.at(rec.motion_time)
        angle = 2 * math.pi * s["phase"]
        blocks = []
        for h, size in zip(hist, (3, 23, 1)):
            blocks += past(h, k, 2, np.zeros(size))[::-1]  # newest first
        np.testing.assert_allclose(rec.obs, np.concatenate([[math.sin(angle), math.cos(angle)], *blocks]), atol=1e-5,
                                   err_msg=f"step {k}")  # fmt: skip
        for h, v in zip(hist, (st["gyro"] * 0.25, st["q"] - default, [s["phase"]])):
            h.append(np.asarray(v))
    check_actions(recs, [r.obs for r in recs], w, b)


def test_separate_joint_orders_per_joint_scale_offset_and_clips(tmp_path):
    """Observation joints reversed, actions in another order, per-joint scale (by pattern) and
    offset, raw-output clip [lo, hi] and an Isaac Lab-style clip of the command."""
    from gmt_play.robot.g1_data import JOINTS_29

    names = list(JOINTS_29)
    obs_names = names[::-1]
    act_names = names[7:] + names[:7]
    offset = [0.01 * i for i in range(29)]
    spec = """
[[obs]]
term = "joint_pos_rel"
[[obs]]
term = "joint_vel"
[[obs]]
term = "ref_joint_pos"
[[obs]]
term = "joint_pos"
params = { joints = ["left_knee_joint", "right_elbow_joint"] }
[[obs]]
term = "ref_joint_vel"
params = { joints = ["waist_yaw_joint"] }
[[obs]]
term = "last_action"
"""
    config = f"""
base = "mjlab"
clip_target_to_range = false
obs_joint_names = {obs_names}
action_joint_names = {act_names}
action_scale = {{ ".*_knee_joint" = 0.5, ".*_hip_.*" = 0.3, "(?!.*_knee_joint|.*_hip_).*" = 0.2 }}
action_offset = {offset}
action_clip = [-0.8, 0.6]
target_clip = {{ "left_knee_joint" = [0.0, 0.9] }}
"""
    n = 29 * 3 + 2 + 1 + 29
    weight = np.zeros((29, n))
    weight[np.arange(29), 2 * 29 + np.arange(29)] = 3.0  # actions = 3 * reference joints (obs order) + b
    sim, recs, w, b = run(tmp_path, config, spec, n, 29, weight=weight)
    cfg = sim.cfg
    assert cfg.action_scale[names.index("left_knee_joint")] == 0.5
    assert cfg.action_scale[names.index("left_hip_roll_joint")] == 0.3
    assert cfg.action_scale[names.index("waist_yaw_joint")] == 0.2
    default = dict(zip(names, cfg.default_pos))
    ref = Reference(sim.robot, walking_motion(fps=50.0))
    robot_order = list(sim.robot.joint_names)
    last = np.zeros(29)
    for k, rec in enumerate(recs):
        st = robot_state(sim, rec, obs_names)
        s = ref.at(rec.motion_time)
        ref_q = s["joint_pos"][[robot_order.index(j) for j in obs_names]]
        knee = st["q"][obs_names.index("left_knee_joint")]
        elbow = st["q"][obs_names.index("right_elbow_joint")]
        expected = np.concatenate([
            st["q"] - np.array([default[j] for j in obs_names]), st["qd"], ref_q, [knee, elbow],
            [s["joint_vel"][robot_order.index("waist_yaw_joint")]], last,
        ])  # fmt: skip
        np.testing.assert_allclose(rec.obs, expected, atol=1e-5, err_msg=f"step {k}")
        last = rec.action
        # actions are in act_names order; the command for joint j takes the output for j
        a = {j: rec.action[act_names.index(j)] for j in names}
        target = np.array([offset[i] + cfg.action_scale[i] * np.clip(a[j], -0.8, 0.6) for i, j in enumerate(names)])
        i = names.index("left_knee_joint")
        target[i] = np.clip(target[i], 0.0, 0.9)
        np.testing.assert_allclose(rec.target, target, atol=1e-6, err_msg=f"target, step {k}")
    check_actions(recs, [r.obs for r in recs], w, b)
    assert any(np.any(r.action > 0.6) or np.any(r.action < -0.8) for r in recs), "the raw clip went untested"
    np.testing.assert_allclose(sim.data.ctrl[sim.actuator_ids], recs[-1].target, atol=1e-12)


def test_observation_normalizer_from_an_npz_next_to_the_config(tmp_path):
    spec = """
[[obs]]
term = "base_ang_vel"
[[obs]]
term = "joint_pos_rel"
[[obs]]
term = "ref_joint_pos"
"""
    n = 3 + 23 + 23
    rng = np.random.default_rng(4)
    mean, std = rng.normal(scale=0.1, size=n), rng.uniform(0.05, 0.5, size=n)
    np.savez(tmp_path / "normalizer.npz", mean=mean, std=std)
    config = 'base = "gmt"\nobs_normalizer = { file = "normalizer.npz", eps = 0.01, clip = 5.0 }\n'
    weight = np.zeros((23, n))
    weight[np.arange(23), 3 + np.arange(23)] = 1.0  # actions = the normalised joint_pos_rel + b
    sim, recs, w, b = run(tmp_path, config, spec, n, 23, weight=weight)
    names, default = sim.cfg.joint_names, np.asarray(sim.cfg.default_pos)
    ref = Reference(sim.robot, walking_motion(fps=50.0))
    inputs = []
    for k, rec in enumerate(recs):
        st, s = robot_state(sim, rec, names), ref.at(rec.motion_time)
        raw = np.concatenate([st["gyro"], st["q"] - default, s["joint_pos"]])
        np.testing.assert_allclose(rec.obs, raw, atol=1e-5, err_msg=f"step {k}")  # the spec's vector, as built
        inputs.append(np.clip((raw - mean) / (std + 0.01), -5.0, 5.0))  # rsl_rl's normaliser, clipped
    check_actions(recs, inputs, w, b)
    assert max(np.abs(x).max() for x in inputs) == 5.0, "the normaliser clip went untested"


def test_torque_control_sends_the_command_as_torque(tmp_path):
    config = 'base = "gmt"\ncontrol = "torque"\naction_scale = 20.0\naction_clip = 5.0\n'
    spec = '[[obs]]\nterm = "joint_pos_rel"\n[[obs]]\nterm = "joint_vel"\n'
    sim, recs, w, b = run(tmp_path, config, spec, 46, 23)
    tau_max = np.asarray(sim.cfg.torque_limit)
    for k, rec in enumerate(recs):
        command = 20.0 * np.clip(rec.action, -5, 5)  # the offset is zero for torques
        np.testing.assert_allclose(rec.target, command, atol=1e-5)
        np.testing.assert_allclose(rec.torque, np.clip(command, -tau_max, tau_max), atol=1e-5, err_msg=f"step {k}")
    assert any(np.any(np.abs(r.target) > tau_max) for r in recs), "the torque limit went untested"


# --- body, anchor and phase terms ---------------------------------------------------------------------

BODY_SPEC = """
[[obs]]
term = "base_rot6d"
params = { body = "torso_link" }
[[obs]]
term = "base_quat_xyzw"
[[obs]]
term = "robot_body_pos_b"
params = { bodies = ["left_ankle_roll_link", "right_wrist_yaw_link"], anchor = "pelvis" }
[[obs]]
term = "robot_body_ori_b"
params = { bodies = ["left_ankle_roll_link"] }
[[obs]]
term = "motion_anchor_pos_b"
params = { body = "torso_link", frame = "heading" }
[[obs]]
term = "motion_anchor_ori_b"
params = { body = "pelvis" }
[[obs]]
term = "motion_anchor_quat_b"
[[obs]]
term = "motion_body_pos_b"
params = { bodies = ["left_ankle_roll_link", "torso_link"] }
[[obs]]
term = "motion_body_ori_b"
params = { bodies = ["right_ankle_roll_link"], anchor = "pelvis" }
[[obs]]
term = "motion_body_pos_b"
params = { bodies = ["left_rubber_hand"], anchor = "pelvis", aligned = true }
[[obs]]
term = "motion_body_ori_b"
params = { bodies = ["torso_link"], anchor = "pelvis", aligned = true, frame = "heading" }
[[obs]]
term = "ref_body_pos_local"
params = { bodies = ["left_rubber_hand"] }
[[obs]]
history = { length = 2, terms = [ { term = "motion_time_left" }, { term = "motion_phase_sin_cos" } ] }
"""


@pytest.mark.parametrize("variant", ["gmt", "mjlab"])
def test_body_anchor_and_phase_terms_by_name(tmp_path, variant):
    n = 6 + 4 + 6 + 6 + 3 + 6 + 4 + 6 + 6 + 3 + 6 + 3 + 2 * 3
    nj = 23 if variant == "gmt" else 29
    frames: list = []
    sim, recs, w, b = run(tmp_path, f'base = "{variant}"\n', BODY_SPEC, n, nj, poses=frames)
    ref = Reference(sim.robot, walking_motion(fps=50.0))

    def unique(q):
        return -q if q[0] < 0 else q

    def robot_body(k, name):
        """World pose of a robot body as the step starts: MuJoCo's body frames, which (like its IMU
        sensor) are those of the last physics step's kinematics."""
        i = sim.model.body(name).id
        return frames[k][0][i], frames[k][1][i]

    def local(anchor, pos, q, full=True):
        r = _rot(q if full else _yaw_only(q))
        return r.T @ (pos - anchor)

    past_records = []
    for k, rec in enumerate(recs):
        t = rec.motion_time
        torso_p, torso_q = robot_body(k, "torso_link")
        pelvis_p, pelvis_q = robot_body(k, "pelvis")
        ankle_p, ankle_q = robot_body(k, "left_ankle_roll_link")
        wrist_p, _ = robot_body(k, "right_wrist_yaw_link")
        r_torso_p, r_torso_q = ref.body("torso_link", t)
        r_pelvis_p, r_pelvis_q = ref.body("pelvis", t)
        r_ankle_p, _ = ref.body("left_ankle_roll_link", t)
        _, r_rankle_q = ref.body("right_ankle_roll_link", t)
        r_hand_p, _ = ref.body("left_rubber_hand", t)
        # BeyondMimic's aligned reference: onto the robot's pelvis (x, y, heading), its own height
        turn = _rot(_yaw_only(_qmul(pelvis_q, r_pelvis_q * [1, -1, -1, -1])))
        shift = np.array([pelvis_p[0], pelvis_p[1], r_pelvis_p[2]])
        hand_aligned = shift + turn @ (r_hand_p - r_pelvis_p)
        torso_aligned = turn @ _rot(r_torso_q)
        w_, x, y, z = rec.imu_quat
        s = ref.at(t)
        record = np.array([ref.duration - s["clip_time"], math.sin(2 * math.pi * s["phase"]),
                           math.cos(2 * math.pi * s["phase"])])  # fmt: skip
        expected = np.concatenate([
            _rot6d(_rot(torso_q)),
            [x, y, z, w_],
            local(pelvis_p, ankle_p, pelvis_q), local(pelvis_p, wrist_p, pelvis_q),
            _rot6d(_rot(torso_q).T @ _rot(ankle_q)),
            local(torso_p, r_torso_p, torso_q, full=False),
            _rot6d(_rot(pelvis_q).T @ _rot(r_pelvis_q)),
            unique(_qmul(torso_q * [1, -1, -1, -1], r_torso_q)),  # the default body, torso_link
            local(torso_p, r_ankle_p, torso_q), local(torso_p, r_torso_p, torso_q),
            _rot6d(_rot(pelvis_q).T @ _rot(r_rankle_q)),
            local(pelvis_p, hand_aligned, pelvis_q),
            _rot6d(_rot(_yaw_only(pelvis_q)).T @ torso_aligned),
            local(r_pelvis_p, r_hand_p, r_pelvis_q, full=False),
            *past(past_records, k, 2, np.zeros(3)),
        ])  # fmt: skip
        np.testing.assert_allclose(rec.obs, expected, atol=1e-5, err_msg=f"step {k}")
        past_records.append(record)
    check_actions(recs, [r.obs for r in recs], w, b)


# --- the spec language ---------------------------------------------------------------------------------


def test_new_history_options_roundtrip_through_metadata_json():
    spec = load_spec_text(GMT_LINEAGE_SPEC)
    h = spec.items[-1]
    assert isinstance(h, HistoryGroup) and isinstance(h.terms[0], ReferenceGroup)
    assert (h.layout, h.include_current, h.fill, h.order) == ("step", False, "zeros", "oldest_first")
    isaac = load_spec_text(ISAAC_SPEC)
    assert isaac.items[-1].terms[0] == TermSpec("base_ang_vel", 2.0, None, {}, [-0.05, 0.05])
    for s in (spec, isaac, load_spec_text(HUMANOIDVERSE_SPEC), load_spec_text(BODY_SPEC)):
        assert spec_from_json_dict(s.to_dict()) == s


def test_history_records_are_kept_not_recomputed():
    """A term whose value depends only on the step counter shows each past step's own value."""
    from gmt_play.obs.context import ObsContext

    spec = load_spec_text(
        '[[obs]]\nhistory = { length = 3, include_current = true, terms = [ { term = "motion_phase" } ] }\n'
    )
    builder = ObsBuilder(spec, 1, 1)

    class Clip:
        duration, loop = 1.0, False

    seen = []
    for step in range(5):
        ctx = ObsContext(step, 0.1, np.zeros(1), np.zeros(1), np.zeros(1), np.array([1.0, 0, 0, 0]), np.zeros(3),
                         np.zeros(3), np.zeros(1, np.float32), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3),
                         reference=Clip())  # fmt: skip
        seen.append(builder.build(ctx))
        builder.commit()
    np.testing.assert_allclose(seen[0], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(seen[4], [0.2, 0.3, 0.4], atol=1e-7)


def load_spec_text(text: str):
    try:  # Python 3.11+
        import tomllib
    except ImportError:  # pragma: no cover - Python 3.10
        import tomli as tomllib

    from gmt_play.obs.spec import spec_from_dict

    return spec_from_dict(tomllib.loads(text), "test spec")


@pytest.mark.parametrize(
    "config, match",
    [
        (
            'action_joint_names = ["foo_joint"]',
            r"action_joint_names: 'foo_joint' is not a joint of the robot \(g1_29dof\)",
        ),
        ('obs_joint_names = ["left_hip_pitch_joint"]', "obs_joint_names: must order exactly the joints of joint_names"),
        ('control = "velocity"', "field 'control': 'velocity'"),
        ('action_scale = { ".*_hip_.*" = 0.3 }', "field 'action_scale': no entry matches joint 'left_knee_joint'"),
        ('action_scale = { ".*_joint" = 0.3, "left_.*" = 0.2 }', "matches both"),
        ("action_offset = [1, 2]", "field 'action_offset': expected 29 values"),
        ("action_clip = [1, -1]", "field 'action_clip': expected a number b"),
        ('target_clip = { "left_knee_joint" = [1.0] }', r"target_clip \(left_knee_joint\)"),
        ("obs_normalizer = { mean = [0.0] }", "field 'obs_normalizer': needs 'mean' and one of 'std' or 'var'"),
        ('obs_normalizer = { file = "n.npz", scale = 2 }', r"unknown keys \['scale'\]"),
    ],
)
def test_config_mismatches_name_the_field(tmp_path, config, match):
    from gmt_play.policy.config import load_config

    path = tmp_path / "policy.toml"
    path.write_text(f'base = "mjlab"\n{config}\n')
    with pytest.raises(ValueError, match=match):
        load_config(str(path))


def test_normalizer_size_and_missing_file_are_explained(tmp_path):
    spec = '[[obs]]\nterm = "joint_pos_rel"\n'
    with pytest.raises(ValueError, match=r"obs_normalizer': mean has 2 values, the observation has 23"):
        run(tmp_path, 'base = "gmt"\nobs_normalizer = { mean = [0.0, 0.0], std = [1.0, 1.0] }\n', spec, 23, 23, steps=0)
    with pytest.raises(ValueError, match="obs_normalizer': file .*missing.npz not found"):
        run(tmp_path, 'base = "gmt"\nobs_normalizer = { file = "missing.npz" }\n', spec, 23, 23, steps=0)


def _toml_after(doc: str, heading: str, nth: int = 0) -> str:
    """The nth ```toml block after a heading of a docs page."""
    from conftest import REPO

    text = (REPO / "docs" / doc).read_text()
    section = text[text.index(heading) :]
    return section.split("```toml\n")[nth + 1].split("```")[0]


@pytest.mark.parametrize(
    "spec_heading, config_heading, spec_file, size",
    [
        ("## Worked example: a per-step", "## Worked example: a GMT-lineage", "tracker_spec.toml", 1516),
        ("## Worked example: Isaac Lab per-term", "## Worked example: an Isaac Lab", "isaac_spec.toml", 523),
    ],
)
def test_docs_worked_examples_load_and_run(tmp_path, spec_heading, config_heading, spec_file, size):
    (tmp_path / spec_file).write_text(_toml_after("observation_specs.md", spec_heading))
    config = _toml_after("policy_config.md", config_heading)
    (tmp_path / "policy.toml").write_text(config)
    if "normalizer.npz" in config:
        np.savez(tmp_path / "normalizer.npz", mean=np.zeros(size), std=np.ones(size))
    linear_onnx(tmp_path / "policy.onnx", size, 29)
    loaded = load_policy(tmp_path / "policy.onnx", config=str(tmp_path / "policy.toml"))  # checks the size
    robot = build_robot(loaded)
    sim = Simulator(loaded, LibReference(MotionLib([walking_motion()], robot)), robot, SimOptions(check_tracking=False))
    assert sim.builder.size == size
    for _ in range(3):
        assert np.isfinite(sim.step().obs).all()


def test_joint_names_in_another_order_than_the_robot(tmp_path):
    """Per-joint lists, observation, targets and records follow joint_names; the reference (robot
    order) is read by name."""
    from gmt_play.robot import get_preset

    preset = get_preset("gmt")
    names = list(preset.joint_names)[::-1]
    lists = {k: [float(v) for v in preset.array(k, tuple(names))] for k in ("default_pos", "kp", "kd", "torque_limit")}
    config = f'base = "gmt"\njoint_names = {names}\n' + "".join(f"{k} = {v}\n" for k, v in lists.items())
    spec = '[[obs]]\nterm = "joint_pos_rel"\n[[obs]]\nterm = "ref_joint_pos"\n'
    sim, recs, w, b = run(tmp_path, config, spec, 46, 23)
    ref = Reference(sim.robot, walking_motion(fps=50.0))
    robot_order = list(sim.robot.joint_names)
    by_name = [robot_order.index(j) for j in names]
    default = np.array(lists["default_pos"])
    for k, rec in enumerate(recs):
        st, s = robot_state(sim, rec, names), ref.at(rec.motion_time)
        if k == 0:  # the start pose is the reference's, joint by joint
            np.testing.assert_allclose(st["q"], s["joint_pos"][by_name], atol=1e-9)
        np.testing.assert_allclose(rec.obs, np.concatenate([st["q"] - default, s["joint_pos"][by_name]]), atol=1e-5)
        np.testing.assert_allclose(rec.ref_dof_pos, s["joint_pos"][by_name], atol=1e-9)
        np.testing.assert_allclose(rec.target, default + 0.5 * np.clip(rec.action, -10, 10), atol=1e-6)
    check_actions(recs, [r.obs for r in recs], w, b)


def test_docs_term_table_is_current():
    from conftest import REPO

    from gmt_play.obs.terms import describe_terms

    assert describe_terms() in (REPO / "docs" / "observation_specs.md").read_text(), "regenerate the table"
