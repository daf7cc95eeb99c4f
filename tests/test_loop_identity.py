"""The optimised simulation loop against the loop as first written, bit for bit.

`PlainSimulator` below is the straightforward per-step code: every quantity by its plain numpy
expression (fancy indexing, np.einsum, one copy per sensor), the observation item by item
(`PlainBuilder`), the reference queried afresh every time (no frame table, no queries ahead), the
policy through `session.run`, and the failure check as the rule reads. Both loops run the same
scenarios side by side (a GMT-sized ONNX MLP at 1 kHz, its disturbance and motor-PD paths, torque
control, mjlab's B_Fence1 at 200 Hz and past the end of its clip); every field of every step record
and every check reason must be equal, bit for bit, signs of zeros included.
"""

from __future__ import annotations

from dataclasses import fields, replace

import mujoco
import numpy as np
import pytest
from conftest import shared_path
from runtime_helpers import FnPolicy, walking_motion
from test_obs_fastpath import PlainBuilder, _rotate

from gmt_play.metrics import FailureRule, failure_reason, local_key_bodies
from gmt_play.motion.library import MotionLib
from gmt_play.obs import GMT_OFFICIAL
from gmt_play.policy.base import PolicyOutput
from gmt_play.policy.config import from_preset
from gmt_play.policy.load import LoadedPolicy, load_policy
from gmt_play.sim.loop import QUERY_AHEAD, Simulator, StepRecord, build_robot
from gmt_play.sim.options import Push, SimOptions
from gmt_play.sim.reference import BakedReference, LibReference

MJLAB_POLICY = ("data", "policies", "mjlab_B_Fence1", "B_Fence1.onnx")

# --- the plain loop -------------------------------------------------------------------------------


class PlainReference:
    """A reference queried afresh each time: no frame table, no memo, never queried ahead."""

    def __init__(self, ref):
        self.ref, self.duration, self.loop = ref, ref.duration, getattr(ref, "loop", False)

    def state(self, times):
        r = self.ref
        if isinstance(r, BakedReference):
            f = np.clip(np.rint(np.asarray(times) / r.control_dt).astype(np.int64), 0, r.num_frames - 1)
            return r._state(f)
        times = np.asarray(times, dtype=np.float64)
        return r.lib.query(np.full(times.shape, r.clip), times, loop=r.loop)

    def body_pose(self, body, times):
        r = self.ref
        if isinstance(r, BakedReference):
            f = np.clip(np.rint(np.asarray(times) / r.control_dt).astype(np.int64), 0, r.num_frames - 1)
            i = r.body_names.index(body)
            return r.frames["body_pos_w"][f, i], r.frames["body_quat_w"][f, i]
        return r.body_pose(body, times)


class SessionRunPolicy:
    """An ONNX policy called through `session.run` with a fresh feed."""

    def __init__(self, policy):
        self.p = policy
        self.path, self.input_size, self.metadata = policy.path, policy.input_size, policy.metadata

    def __call__(self, obs, time_step=None):
        p = self.p
        feed = {p.obs_name: np.asarray(obs, dtype=np.float32)[None]}
        if p.time_input:
            feed[p.time_input] = np.full((1, 1), 0 if time_step is None else time_step, dtype=np.float32)
        names = [p.action_name] + ([p.gating_name] if p.gating_name else [])
        out = p.session.run(names, feed)
        return PolicyOutput(actions=out[0][0].copy(), gating=out[1][0].copy() if p.gating_name else None)


class PlainSimulator(Simulator):
    def __init__(self, loaded: LoadedPolicy, reference, robot, options=None):
        policy = SessionRunPolicy(loaded.policy) if hasattr(loaded.policy, "session") else loaded.policy
        super().__init__(replace(loaded, policy=policy), PlainReference(reference), robot, options)
        self.plain_builder = PlainBuilder(loaded.spec)

    def reset(self, start_time: float = 0.0) -> None:
        super().reset(start_time)
        if hasattr(self, "plain_builder"):
            self.plain_builder.reset()

    def context(self):
        from gmt_play.obs.context import ObsContext

        d, m = self.data, self.model
        imu = self.imu
        q_imu = d.sensordata[imu.quat].copy()
        gyro, vel = d.sensordata[imu.gyro].copy(), d.sensordata[imu.vel].copy()
        poses = {}
        if self._body_names:
            pos, rot = d.xpos[self._body_ids], d.xquat[self._body_ids]
            poses = {b: (pos[k], rot[k]) for k, b in enumerate(self._body_names)}
        ids = self.robot.key_body_ids
        key = d.xpos[ids] + np.einsum("kij,kj->ki", d.xmat[ids].reshape(-1, 3, 3), self.robot.key_body_offsets)
        assert m.nsensor > 0
        ctx = ObsContext(
            step=self.step_count, control_dt=self.control_dt, motion_time=self.motion_time,
            joint_pos=d.qpos[self._obs_qadr], joint_vel=d.qvel[self._obs_vadr], default_pos=self._obs_default,
            imu_quat=q_imu, imu_gyro=gyro, imu_lin_vel=vel, last_action=self.last_action,
            root_pos=d.qpos[:3].copy(), root_quat=d.qpos[3:7].copy(), root_lin_vel=d.qvel[:3].copy(),
            body_pose=poses, key_body_pos=key, reference=self.reference, joint_names=self.obs_joint_names,
            ref_joint_index=self._ref_joint_index,
        )  # fmt: skip
        ctx.prefetch([*self.builder.reference_offsets, (0,)])
        return ctx

    def step(self, override_target=None) -> StepRecord:
        m, d = self.model, self.data
        ctx = self.context()
        qpos, qvel = d.qpos.copy(), d.qvel.copy()
        obs = self.plain_builder.build(ctx)
        policy_input = obs if self.normalizer is None else self.normalizer(obs)
        out = self.loaded.policy(policy_input, time_step=int(round(ctx.time / self.control_dt)))
        self.plain_builder.commit()
        action = np.asarray(out.actions, dtype=np.float32)
        self.last_action = action
        target = self.actions(action)
        if self.cfg.clip_target_to_range:
            target = np.clip(target, self.jrange[:, 0], self.jrange[:, 1])
        ref = ctx.ref_state((0,))
        if self.torque_control:
            tau = np.clip(target * self.options.motor_strength, -self.tau_max, self.tau_max)
            if self._delay == 0:
                d.ctrl[self.actuator_ids] = tau
                mujoco.mj_step(m, d, nstep=self.cfg.decimation)
                torque = d.actuator_force[self.actuator_ids]
            else:
                torque = self._physics_steps(tau)
        elif self.position_mode and self._delay == 0:
            d.ctrl[self.actuator_ids] = target
            mujoco.mj_step(m, d, nstep=self.cfg.decimation)
            torque = d.actuator_force[self.actuator_ids]
        else:
            torque = self._physics_steps(target)
        self.step_count += 1
        self._maybe_push()
        foot_vel = np.zeros((2, 6))
        for i, b in enumerate(self._foot_ids):
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, b, foot_vel[i], 0)
        # What the record's foot speed, contact and yaw rate must come out as (compared in _run_both)...
        self.derived = {"foot_speed": np.linalg.norm(foot_vel[:, 3:5], axis=-1),
                        "foot_contact": d.xpos[self._feet, 2] < 0.06,
                        "yaw_rate": float(_rotate(d.qpos[3:7], d.qvel[3:6])[2])}  # fmt: skip
        # ...and what it keeps to compute them from, read field by field
        pieces = [d.qpos[3:7], d.qvel[3:6]]
        for b in self._foot_ids:
            root = m.body_rootid[b]
            pieces += [d.cvel[b, :5], d.xipos[b], d.subtree_com[root], d.xpos[b, 2:]]
        cols = self._ref_record_cols
        return StepRecord(
            time=(self.step_count - 1) * self.control_dt, motion_time=ctx.time, qpos=qpos, qvel=qvel,
            imu_quat=ctx.imu_quat, imu_gyro=ctx.imu_gyro, obs=obs, action=action,
            gating=None if out.gating is None else np.asarray(out.gating),
            ref_dof_pos=np.array(ref.joint_pos[0] if cols is None else ref.joint_pos[0][cols], dtype=np.float64),
            ref_root_pos=np.array(ref.root_pos[0], dtype=np.float64),
            ref_root_quat=np.array(ref.root_quat_wxyz[0], dtype=np.float64),
            ref_lin_vel=np.array(ref.root_lin_vel[0], dtype=np.float64),
            ref_yaw_rate=float(ref.root_ang_vel[0][2]), ref_key_body=np.array(ref.key_body_pos[0], dtype=np.float64),
            key_body=ctx.key_body_pos, root_lin_vel=ctx.root_lin_vel, torque=torque,
            kinematics=np.concatenate(pieces), target=target,
        )  # fmt: skip

    def check(self, rec: StepRecord) -> str | None:
        d, o = self.data, self.options
        if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
            return "diverged: NaN or inf in the state"
        if int(d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number) > self._bad_qacc:
            return "diverged: MuJoCo reported a bad acceleration and reset"
        if np.abs(d.qvel).max() > o.max_qvel:
            return f"diverged: velocity above {o.max_qvel:g}"
        if not np.isfinite(rec.action).all():
            return "diverged: policy output is NaN or inf"
        if o.failure.key_body_frame == "local":
            robot = local_key_bodies(rec.key_body, d.qpos[:3], d.qpos[3:7])
            ref = local_key_bodies(rec.ref_key_body, rec.ref_root_pos, rec.ref_root_quat)
            key_err = float(np.linalg.norm(robot - ref, axis=-1).mean())
        else:
            key_err = float(np.linalg.norm(rec.key_body - rec.ref_key_body, axis=-1).mean())
        rule = o.failure if o.check_tracking else type(o.failure)(max_key_body_error=np.inf)
        ref_torso = lambda: self.reference.body_pose("torso_link", np.array([rec.motion_time]))[1][0]  # noqa: E731
        return failure_reason(float(d.qpos[2]), d.xquat[self._torso], key_err, rule, ref_torso)


# --- comparing the two ----------------------------------------------------------------------------


def _same(a, b, what: str) -> None:
    if a is None or b is None or isinstance(a, (float, int, np.floating)):
        assert (a is None and b is None) or (a == b or (a != a and b != b)), what
        return
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape, (what, a.dtype, b.dtype, a.shape, b.shape)
    assert a.tobytes() == b.tobytes(), what  # bit for bit: NaNs and signs of zeros too


def _run_both(make, steps: int, start_time: float = 0.0, push_at: int | None = None) -> tuple[int, set]:
    """Step a fast and a plain simulator side by side, comparing every record field and reason."""
    fast, plain = make(Simulator), make(PlainSimulator)
    for sim in (fast, plain):
        sim.reset(start_time)
    reasons = set()
    for k in range(steps):
        if k == push_at:
            for sim in (fast, plain):
                sim.push([0.3, -0.2, 0.0])
        a, b = fast.step(), plain.step()
        for f in fields(StepRecord):
            _same(getattr(a, f.name), getattr(b, f.name), f"step {k}: {f.name}")
        for name, value in plain.derived.items():
            _same(getattr(a, name), value, f"step {k}: {name}")
        ra, rb = fast.check(a), plain.check(b)
        assert ra == rb, (k, ra, rb)
        reasons.add(ra)
    return steps, reasons


@pytest.fixture(scope="module")
def gmt_onnx(tmp_path_factory):
    """A GMT-official-sized ONNX MLP with small random outputs (so the robot moves, then falls)."""
    import torch

    from gmt_play.policy.metadata import write_metadata

    path = tmp_path_factory.mktemp("policy") / "gmt_sized.onnx"
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(2154, 256), torch.nn.ELU(), torch.nn.Linear(256, 23))
    with torch.no_grad():
        net[-1].weight.mul_(0.05)
    torch.onnx.export(net, torch.zeros(1, 2154), str(path), input_names=["obs"], output_names=["actions"], dynamo=False)
    write_metadata(path, from_preset("gmt", "gmt-official"), GMT_OFFICIAL)
    return load_policy(path)


def _lib_maker(loaded, options: SimOptions, robot=None):
    robot = robot or build_robot(loaded)
    ref = LibReference(MotionLib([walking_motion()], robot))
    return lambda cls: cls(loaded, ref, robot, options)


def test_gmt_onnx_at_1khz(gmt_onnx):
    _, reasons = _run_both(_lib_maker(gmt_onnx, SimOptions()), 60)
    assert None in reasons and any(r and r.startswith("fall") for r in reasons)  # both branches of the check


def test_gmt_onnx_without_tracking_check_and_with_a_strict_rule(gmt_onnx):
    _run_both(_lib_maker(gmt_onnx, SimOptions(check_tracking=False)), 40)
    strict = FailureRule(min_pelvis_height=0.6, max_tilt=0.2, max_key_body_error=0.05)
    _, reasons = _run_both(_lib_maker(gmt_onnx, SimOptions(failure=strict)), 40)
    assert any(r and r.startswith("tracking") for r in reasons) or any(r and r.startswith("fall") for r in reasons)


def test_gmt_onnx_delay_pushes_and_randomisation(gmt_onnx):
    opts = SimOptions(action_delay=0.007, pushes=[Push(0.3, (0.2, 0.1, 0.0))], random_push=0.3,
                      random_push_interval=0.4, motor_strength=0.9, friction=0.8, mass_delta=1.0, seed=3)  # fmt: skip
    _run_both(_lib_maker(gmt_onnx, opts), 60, push_at=20)


def test_gmt_onnx_started_late_in_a_looping_clip(gmt_onnx):
    _run_both(_lib_maker(gmt_onnx, SimOptions(check_tracking=False)), QUERY_AHEAD + 10, start_time=3.5)


def test_motor_pd_on_gmts_own_model():
    from gmt_play.robot import load_robot

    robot = load_robot("g1_23dof", shared_path("robots", "g1_gmt", "g1.xml"))
    fn = LoadedPolicy(FnPolicy(lambda obs, t: 0.3 * np.sin(0.1 * t + np.arange(23)) + 0.01 * obs[600:623], 2154),
                      from_preset("gmt", "gmt-official"), GMT_OFFICIAL, "config")  # fmt: skip
    _, reasons = _run_both(_lib_maker(fn, SimOptions(failure=FailureRule(key_body_frame="global")), robot), 60)
    assert any(r and r.startswith("tracking") for r in reasons)


def test_torque_control():
    cfg = from_preset("gmt", "gmt-official")
    cfg.control = "torque"
    fn = LoadedPolicy(FnPolicy(lambda obs, t: 20 * np.sin(0.2 * t + np.arange(23)), 2154), cfg, GMT_OFFICIAL, "config")
    _run_both(_lib_maker(fn, SimOptions()), 30)
    _run_both(_lib_maker(fn, SimOptions(action_delay=0.004)), 20)


@pytest.fixture(scope="module")
def mjlab():
    from gmt_play.sim.setup import reference_for

    loaded = load_policy(shared_path(*MJLAB_POLICY))
    robot = build_robot(loaded)
    return loaded, robot, reference_for(loaded, robot, None)[0]


def test_mjlab_b_fence1_at_200hz(mjlab):
    loaded, robot, ref = mjlab
    _, reasons = _run_both(lambda cls: cls(loaded, ref, robot, SimOptions()), 150)
    assert reasons == {None}


def test_mjlab_past_the_end_of_its_clip(mjlab):
    loaded, robot, ref = mjlab
    _run_both(lambda cls: cls(loaded, ref, robot, SimOptions(check_tracking=False)), 80, start_time=ref.duration - 1)


# --- the pieces the loop relies on ----------------------------------------------------------------


def test_baked_reference_table_rows_are_single_frame_queries(mjlab):
    _, _, ref = mjlab
    for k in range(ref.num_frames):
        t = np.array([k * ref.control_dt])
        fast, plain = ref.state(t), ref._state(np.array([k]))
        for f in fields(fast):
            _same(getattr(fast, f.name), getattr(plain, f.name), f"frame {k}: {f.name}")
        for body in ("torso_link", "pelvis"):
            for a, b in zip(ref.body_pose(body, t), PlainReference(ref).body_pose(body, t)):
                _same(a, b, f"frame {k}: {body}")
    # off-grid, negative, past the end and multi-time queries take the general path
    for t in ([-0.3], [1e9], [0.0137], [0.1, 0.5, 99.0]):
        for f in fields(ref.state(np.array(t))):
            _same(
                getattr(ref.state(np.array(t)), f.name), getattr(PlainReference(ref).state(np.array(t)), f.name), str(t)
            )


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_queries_ahead_are_the_steps_own_queries(robot23, dtype):
    ref = LibReference(MotionLib([walking_motion()], robot23, dtype=dtype))
    offsets = np.array([0, 1, 5, 10, 95], dtype=np.float64)
    t0, dt = 0.37, 0.02
    ahead = ref.state(np.array([(t0 + j * dt) + dt * o for j in range(QUERY_AHEAD) for o in offsets]))
    for j in range(QUERY_AHEAD):
        own = ref.state((t0 + j * dt) + dt * offsets)
        for f in fields(own):
            _same(getattr(ahead, f.name)[j * 5 : (j + 1) * 5], getattr(own, f.name), f"step {j}: {f.name}")


def test_bound_onnx_calls_match_session_run(mjlab, tmp_path):
    import torch

    from gmt_play.policy.onnx_policy import OnnxPolicy

    class Net(torch.nn.Module):  # actions and gating, as a mixture-of-experts student exports them
        def __init__(self):
            super().__init__()
            self.body, self.gate = torch.nn.Linear(40, 7), torch.nn.Linear(40, 3)

        def forward(self, obs):
            return self.body(obs), torch.softmax(self.gate(obs), dim=-1)

    path = tmp_path / "moe.onnx"
    torch.onnx.export(Net(), torch.zeros(1, 40), str(path), input_names=["obs"], output_names=["actions", "gating"],
                      dynamo=False)  # fmt: skip
    rng = np.random.default_rng(0)
    for policy, gating in ((mjlab[0].policy, None), (OnnxPolicy(path, gating_output="gating"), "gating")):
        plain = SessionRunPolicy(policy)
        for k in range(50):
            x = rng.normal(size=policy.input_size).astype(np.float32)
            a, b = policy(x, time_step=7 * k), plain(x, time_step=7 * k)
            _same(a.actions, b.actions, f"{policy.path} actions {k}")
            _same(a.gating, b.gating, f"{policy.path} gating {k}")
        assert policy._bound([policy.action_name] + ([gating] if gating else []))[1] is not None  # the bound path ran


def test_check_decides_as_the_rule_near_every_bound(gmt_onnx):
    """The check's shortcuts (sums of squares, the cosine of the tilt, a root-mean-square bound on the
    key-body error) against the rule itself, on states placed at and around each bound."""
    fast, plain = (_lib_maker(gmt_onnx, SimOptions())(cls) for cls in (Simulator, PlainSimulator))
    for sim in (fast, plain):
        sim.reset()
        for _ in range(5):
            rec = sim.step()
    d = fast.data
    saved = [a.copy() for a in (d.qpos, d.qvel, d.xquat)]
    rule, rng = FailureRule(), np.random.default_rng(4)
    half_tilt = np.sin(rule.max_tilt / 2)  # x of a quaternion tilted by exactly the bound about x
    reasons = set()
    for k in range(600):
        r = replace(rec, action=rec.action.copy(), key_body=rec.key_body.copy())
        qpos, qvel, xquat = (a.copy() for a in saved)
        warnings = 0
        case = k % 8
        if case == 0:  # the pelvis at the height bound, give or take an ulp
            qpos[2] = np.nextafter(rule.min_pelvis_height, [-1.0, 0.3, 1.0][k % 3])
        elif case == 1:  # the torso at the tilt bound
            x = half_tilt * (1 + rng.choice([-1, 1]) * 10.0 ** rng.uniform(-16, -8))
            xquat[fast._torso] = [np.sqrt(1 - x * x), x, 0.0, 0.0]
        elif case == 2:  # a velocity at its bound
            qvel[rng.integers(qvel.size)] = SimOptions().max_qvel * (1 + rng.choice([-1e-15, 0.0, 1e-15, 1e-9]))
        elif case == 3:  # a non-finite state
            (qpos if k % 2 else qvel)[rng.integers(6)] = [np.nan, np.inf, -np.inf][k % 3]
        elif case == 4:  # key bodies shifted to about the tracking bound
            shift = rng.normal(size=3)
            r.key_body[:] += shift / np.linalg.norm(shift) * rule.max_key_body_error * (1 + rng.normal(scale=1e-6))
        elif case == 5:  # finite values whose squares overflow
            qpos[0] = 1e200 * (-1) ** k
        elif case == 6:  # an action that is not finite, or whose float32 square overflows
            r.action[rng.integers(r.action.size)] = [np.nan, np.inf, 3e38, 2e19][k % 4]
        else:  # MuJoCo flagged a bad acceleration
            warnings = 1
        for sim in (fast, plain):
            sim.data.qpos[:], sim.data.qvel[:], sim.data.xquat[:] = qpos, qvel, xquat
            sim.data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number = sim._bad_qacc + warnings
        reason = fast.check(r)
        assert reason == plain.check(r), (k, case)
        reasons.add(reason.split(":")[0] + ":" + reason.split(":")[1][:6] if reason else None)
    assert len(reasons) >= 7, reasons  # every outcome was reached: none, each fall, tracking, each divergence


def test_an_episodes_stacked_foot_and_yaw_values_are_its_records(gmt_onnx):
    sim = _lib_maker(gmt_onnx, SimOptions())(Simulator)
    sim.reset()
    ep = sim.run(steps=60)
    for name in ("foot_speed", "foot_contact", "yaw_rate"):
        whole = ep.stack(name)
        each = np.array([getattr(r, name) for r in ep.records])
        assert whole.dtype == each.dtype and whole.tobytes() == each.tobytes(), name
    assert ep.stack("foot_contact").any() and ep.stack("foot_speed").shape == (len(ep.records), 2)
