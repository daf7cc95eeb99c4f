"""The sim-to-sim loop: MuJoCo at the policy's physics rate, PD at every physics step, the policy
at its control rate, observations from a spec, and termination with a stated reason.

PD: with MuJoCo position actuators (the built-in model) the law torque = kp(target - q) - kd·qdot,
clipped to the torque limit, is evaluated by MuJoCo itself at every physics step; for models with
plain motors (e.g. GMT's g1.xml) the same law is computed here before every mj_step. With
`control = "torque"` the policy's command is the joint torque, held over the control period.

Joint orders: PD gains, targets and the records follow the config's `joint_names`; the observation
reads joints in `obs_joint_names` order and the policy writes `action_joint_names` order (both
default to joint_names); the reference is in the robot's joint order.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import mujoco
import numpy as np

from gmt_play import quat
from gmt_play.metrics import failure_reason, local_key_bodies
from gmt_play.motion.kinematics import lowest_geom_z
from gmt_play.obs.context import ObsContext, Reference
from gmt_play.obs.spec import ObsBuilder
from gmt_play.policy.control import action_map, load_normalizer
from gmt_play.policy.load import LoadedPolicy
from gmt_play.robot.mjcf import ModelOptions
from gmt_play.robot.robot import Robot, load_robot
from gmt_play.sim.imu import ImuReader
from gmt_play.sim.options import SimOptions


@dataclass
class StepRecord:
    """Everything one policy step produced (see `gmt-play play --dump`)."""

    time: float
    motion_time: float
    qpos: np.ndarray
    qvel: np.ndarray
    imu_quat: np.ndarray
    imu_gyro: np.ndarray
    obs: np.ndarray
    action: np.ndarray
    gating: np.ndarray | None
    ref_dof_pos: np.ndarray  # joint_names order, like qpos[qadr]
    ref_root_pos: np.ndarray
    ref_root_quat: np.ndarray
    ref_lin_vel: np.ndarray
    ref_yaw_rate: float
    ref_key_body: np.ndarray
    key_body: np.ndarray
    root_lin_vel: np.ndarray  # world
    yaw_rate: float
    torque: np.ndarray  # applied joint torque at the end of the control period
    foot_speed: np.ndarray  # (2,) horizontal speed of each foot
    foot_contact: np.ndarray  # (2,) bool
    target: np.ndarray | None = None  # the command sent, joint_names order: PD target (or torque, control = "torque")


@dataclass
class Episode:
    records: list[StepRecord] = field(default_factory=list)
    reason: str = "end of motion"
    failed: bool = False
    planned_steps: int = 0

    @property
    def completion(self) -> float:
        return min(1.0, len(self.records) / max(self.planned_steps, 1))

    def stack(self, key: str) -> np.ndarray:
        return np.stack([getattr(r, key) for r in self.records])


def build_robot(loaded: LoadedPolicy, robot_xml: str | None = None) -> Robot:
    cfg = loaded.config
    xml = robot_xml or cfg.robot_xml
    if xml:
        return load_robot(cfg.robot_variant, xml)
    return load_robot(
        cfg.robot_variant, options=ModelOptions(variant=cfg.robot_variant, preset=cfg.preset, actuators="position")
    )


class Simulator:
    """One robot, one policy, one reference. `reset()` then `step()` until it returns None."""

    def __init__(self, loaded: LoadedPolicy, reference: Reference, robot: Robot, options: SimOptions | None = None):
        self.loaded, self.reference, self.robot = loaded, reference, robot
        self.options = options or SimOptions()
        cfg = loaded.config
        self.cfg = cfg
        self.model = robot.model
        self.model.opt.timestep = cfg.physics_dt
        self.data = mujoco.MjData(self.model)
        names = list(cfg.joint_names)
        obs_names = list(cfg.obs_joint_names or names)
        act_names = list(cfg.action_joint_names or names)
        for field_name, listed in (("joint_names", names), ("obs_joint_names", obs_names),
                                   ("action_joint_names", act_names)):  # fmt: skip
            missing = [n for n in listed if n not in robot.joint_names]
            if missing:
                raise ValueError(f"{field_name}: {missing[0]!r} is not a joint of the robot ({robot.source})")
        idx = [robot.joint_names.index(n) for n in names]
        self.qadr = robot.qpos_adr[idx]
        self.vadr = robot.dof_adr[idx]
        self.jrange = robot.joint_ranges[idx]
        self.default = np.asarray(cfg.default_pos, dtype=np.float64)
        self.kp = np.asarray(cfg.kp, dtype=np.float64)
        self.kd = np.asarray(cfg.kd, dtype=np.float64)
        self.tau_max = np.asarray(cfg.torque_limit, dtype=np.float64)
        self.scale = np.asarray(cfg.action_scale, dtype=np.float64)
        self.actions = action_map(cfg)
        self.torque_control = cfg.control == "torque"
        # The observation's joints, in its order; the reference (robot order) columns they read.
        oidx = [robot.joint_names.index(n) for n in obs_names]
        self.obs_joint_names = tuple(obs_names)
        self._obs_qadr, self._obs_vadr = robot.qpos_adr[oidx], robot.dof_adr[oidx]
        self._obs_default = self.default[[names.index(n) for n in obs_names]]
        self._ref_joint_index = None if oidx == list(range(robot.nj)) else np.array(oidx, dtype=np.intp)
        self._ref_qadr, self._ref_vadr, self._ref_range = robot.qpos_adr, robot.dof_adr, robot.joint_ranges
        # The reference's columns for joint_names (the records' order), None when it is the robot's.
        self._ref_record_cols = None if idx == list(range(robot.nj)) else np.array(idx, dtype=np.intp)
        self.builder = ObsBuilder(loaded.spec, len(obs_names), len(act_names))
        self.normalizer = (
            None
            if cfg.obs_normalizer is None
            else load_normalizer(cfg.obs_normalizer, self.builder.size, cfg.name or "policy config")
        )
        self.imu = ImuReader(self.model)
        self.actuator_ids, self.position_mode = self._actuators(names)
        self._apply_randomisation()
        self.control_dt = cfg.control_dt
        delay_steps = int(round(self.options.action_delay / cfg.physics_dt))
        self._delay = delay_steps
        self._torso = self.model.body("torso_link").id
        self._pelvis = self.model.body("pelvis").id
        self._feet = np.array([self.model.body(b).id for b in ("left_ankle_roll_link", "right_ankle_roll_link")])
        self._collision_geoms = np.nonzero((self.model.geom_bodyid > 0) & (self.model.geom_contype > 0))[0]
        # Robot bodies the observation reads (anchors, named bodies), gathered once per step.
        self._body_names = list(self.builder.robot_bodies)
        ids = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, b) for b in self._body_names]
        unknown = [b for b, i in zip(self._body_names, ids) if i < 0]
        if unknown:
            raise ValueError(
                f"observation spec {loaded.spec.name!r}: the robot ({robot.source}) has no body {unknown[0]!r}"
            )
        self._body_ids = np.array(ids, dtype=np.intp)
        self._foot_ids = [int(b) for b in self._feet]
        self._foot_vel = np.zeros((len(self._foot_ids), 6))  # scratch for mj_objectVelocity
        self._rng = np.random.default_rng(self.options.seed)
        self.reset()

    # -- set-up ------------------------------------------------------------------------------------

    def _actuators(self, names: list[str]) -> tuple[np.ndarray, bool]:
        m = self.model
        by_joint = {}
        for a in range(m.nu):
            if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT:
                by_joint[m.joint(m.actuator_trnid[a, 0]).name] = a
        missing = [n for n in names if n not in by_joint]
        if missing:
            raise ValueError(f"robot model {self.robot.source} has no actuator for joints {missing}")
        ids = np.array([by_joint[n] for n in names])
        position = bool(np.all(m.actuator_biastype[ids] == mujoco.mjtBias.mjBIAS_AFFINE))
        return ids, position

    def _apply_randomisation(self) -> None:
        m, o = self.model, self.options
        s = o.motor_strength
        if self.torque_control:
            # The command is the torque: force = ctrl, the actuator's PD terms (if any) zeroed.
            m.actuator_gainprm[self.actuator_ids, 0] = 1.0
            m.actuator_biasprm[self.actuator_ids, :3] = 0.0
            m.actuator_ctrlrange[self.actuator_ids] = np.stack([-self.tau_max, self.tau_max], axis=1)
            m.actuator_ctrllimited[self.actuator_ids] = 1
            m.actuator_forcelimited[self.actuator_ids] = 0
        elif self.position_mode:
            # MuJoCo position actuator: force = kp*ctrl - kp*q - kd*qdot, clipped to forcerange.
            m.actuator_gainprm[self.actuator_ids, 0] = self.kp * s
            m.actuator_biasprm[self.actuator_ids, 1] = -self.kp * s
            m.actuator_biasprm[self.actuator_ids, 2] = -self.kd * s
            m.actuator_forcerange[self.actuator_ids] = np.stack([-self.tau_max, self.tau_max], axis=1) * s
            m.actuator_forcelimited[self.actuator_ids] = 1
            m.actuator_ctrllimited[self.actuator_ids] = 0
        else:
            m.actuator_ctrlrange[self.actuator_ids] = np.stack([-self.tau_max, self.tau_max], axis=1) * s
        if o.friction is not None:
            m.geom_friction[:, 0] = o.friction
        if o.mass_delta:
            m.body_mass[self.model.body("pelvis").id] += o.mass_delta

    def reset(self, start_time: float = 0.0) -> None:
        """Put the robot on the reference at `start_time` (seconds into the motion) and clear history."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        self.start_time = float(start_time)
        s = self.reference.state(np.array([self.start_time]))
        d.qpos[:3] = s.root_pos[0]
        d.qpos[3:7] = quat.normalize(s.root_quat_wxyz[0])
        # The reference is in the robot's joint order.
        d.qpos[self._ref_qadr] = np.clip(s.joint_pos[0], self._ref_range[:, 0], self._ref_range[:, 1])
        d.qvel[:3] = s.root_lin_vel[0]
        d.qvel[3:6] = quat.rotate_inv(d.qpos[3:7], s.root_ang_vel[0])  # free joint: body-frame rates
        d.qvel[self._ref_vadr] = s.joint_vel[0]
        mujoco.mj_kinematics(m, d)
        if self.options.adjust_height:
            low = lowest_geom_z(m, d, self._collision_geoms)
            if low < 0:
                d.qpos[2] -= low
        mujoco.mj_forward(m, d)
        self.step_count = 0
        self.last_action = np.zeros(self.builder.na, dtype=np.float32)
        self.builder.reset()
        self._pending = deque()
        # What the actuators get until a (delayed) first command arrives: hold the pose, or no torque.
        self._target = np.zeros(len(self.qadr)) if self.torque_control else d.qpos[self.qadr].copy()
        self._bad_qacc = int(d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number)
        self._next_random_push = self.options.random_push_interval or np.inf
        self.last_record: StepRecord | None = None

    # -- one policy step ---------------------------------------------------------------------------

    @property
    def motion_time(self) -> float:
        """Reference time of the current step: the start time plus the steps taken."""
        return self.start_time + self.step_count * self.control_dt

    def context(self) -> ObsContext:
        d = self.data
        q_imu, gyro, vel = self.imu.read(d)
        poses = {}
        if self._body_names:
            pos, rot = d.xpos[self._body_ids], d.xquat[self._body_ids]  # one gather each (copies)
            poses = {b: (pos[k], rot[k]) for k, b in enumerate(self._body_names)}
        ctx = ObsContext(
            step=self.step_count,
            control_dt=self.control_dt,
            motion_time=self.motion_time,
            joint_pos=d.qpos[self._obs_qadr],  # indexing with an index array copies
            joint_vel=d.qvel[self._obs_vadr],
            default_pos=self._obs_default,
            imu_quat=q_imu,
            imu_gyro=gyro,
            imu_lin_vel=vel,
            last_action=self.last_action,
            root_pos=d.qpos[:3].copy(),
            root_quat=d.qpos[3:7].copy(),
            root_lin_vel=d.qvel[:3].copy(),
            body_pose=poses,
            key_body_pos=self.robot.key_body_positions(d),
            reference=self.reference,
            joint_names=self.obs_joint_names,
            ref_joint_index=self._ref_joint_index,
        )
        # One reference query for the observation's offsets and the step record's present (0,).
        ctx.prefetch([*self.builder.reference_offsets, (0,)])
        return ctx

    def step(self, override_target=None) -> StepRecord | None:
        """Advance one policy step; returns the record, or None when the episode has ended."""
        m, d = self.model, self.data
        ctx = self.context()
        qpos, qvel = d.qpos.copy(), d.qvel.copy()
        obs = self.builder.build(ctx)
        policy_input = obs if self.normalizer is None else self.normalizer(obs)
        out = self.loaded.policy(policy_input, time_step=int(round(ctx.time / self.control_dt)))
        self.builder.commit()
        action = np.asarray(out.actions, dtype=np.float32)
        self.last_action = action
        target = self.actions(action)  # joint_names order: PD target, or torque
        if override_target is not None:
            target = override_target(target)
        if self.cfg.clip_target_to_range:
            target = _clip(target, self.jrange[:, 0], self.jrange[:, 1])
        ref = ctx.ref_state((0,))
        if self.torque_control:
            tau = _clip(target * self.options.motor_strength, -self.tau_max, self.tau_max)
            if self._delay == 0:
                d.ctrl[self.actuator_ids] = tau
                mujoco.mj_step(m, d, nstep=self.cfg.decimation)
                torque = d.actuator_force[self.actuator_ids]
            else:
                torque = self._physics_steps(tau)
        elif self.position_mode and self._delay == 0:
            # Fast path: MuJoCo evaluates the PD law itself at every physics step.
            d.ctrl[self.actuator_ids] = target
            mujoco.mj_step(m, d, nstep=self.cfg.decimation)
            torque = d.actuator_force[self.actuator_ids]  # a copy (index array)
        else:
            torque = self._physics_steps(target)
        self.step_count += 1
        self._maybe_push()

        foot_vel = self._foot_vel
        for i, b in enumerate(self._foot_ids):
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, b, foot_vel[i], 0)
        foot_z = d.xpos[self._feet, 2]
        rec = StepRecord(
            time=(self.step_count - 1) * self.control_dt,
            motion_time=ctx.time,
            qpos=qpos,
            qvel=qvel,
            imu_quat=ctx.imu_quat,
            imu_gyro=ctx.imu_gyro,
            obs=obs,
            action=action,
            gating=None if out.gating is None else np.asarray(out.gating),
            # Copies: a view would keep the whole (prefetched, many-offset) reference query alive.
            ref_dof_pos=np.array(
                ref.joint_pos[0] if self._ref_record_cols is None else ref.joint_pos[0][self._ref_record_cols],
                dtype=np.float64,
            ),
            ref_root_pos=np.array(ref.root_pos[0], dtype=np.float64),
            ref_root_quat=np.array(ref.root_quat_wxyz[0], dtype=np.float64),
            ref_lin_vel=np.array(ref.root_lin_vel[0], dtype=np.float64),
            # z of the reference angular velocity in its heading frame: a yaw-only rotation leaves z as it is
            ref_yaw_rate=float(ref.root_ang_vel[0][2]),
            ref_key_body=np.array(ref.key_body_pos[0], dtype=np.float64),
            key_body=ctx.key_body_pos,
            root_lin_vel=ctx.root_lin_vel,
            yaw_rate=_world_yaw_rate(d.qpos[3:7], d.qvel[3:6]),
            torque=torque,
            foot_speed=_row_norms(foot_vel[:, 3:5]),
            foot_contact=foot_z < 0.06,  # ankle-roll origin sits ~4 cm above the sole
            target=target,
        )
        self.last_record = rec
        return rec

    def _physics_steps(self, target: np.ndarray) -> np.ndarray:
        """Physics steps one at a time: action delay and/or PD computed here for motor actuators.
        `target` is the PD target, or with torque control the (limited) torque itself."""
        m, d = self.model, self.data
        for _ in range(self.cfg.decimation):
            self._pending.append(target)
            applied = self._pending.popleft() if len(self._pending) > self._delay else self._target
            self._target = applied
            if self.position_mode or self.torque_control:
                d.ctrl[self.actuator_ids] = applied
            else:
                tau = self.kp * (applied - d.qpos[self.qadr]) - self.kd * d.qvel[self.vadr]
                d.ctrl[self.actuator_ids] = _clip(tau * self.options.motor_strength, -self.tau_max, self.tau_max)
            mujoco.mj_step(m, d)
        return d.actuator_force[self.actuator_ids]  # a copy (index array)

    def _maybe_push(self) -> None:
        o, d = self.options, self.data
        t = self.step_count * self.control_dt
        for p in o.pushes:
            if abs(p.time - t) < self.control_dt / 2:
                d.qvel[:3] += p.velocity
        if o.random_push > 0 and t >= self._next_random_push:
            ang = self._rng.uniform(0, 2 * np.pi)
            d.qvel[:2] += o.random_push * np.array([np.cos(ang), np.sin(ang)])
            self._next_random_push += o.random_push_interval

    def push(self, velocity) -> None:
        """Add a velocity to the pelvis now (interactive pushes)."""
        self.data.qvel[:3] += np.asarray(velocity, dtype=np.float64)

    def check(self, rec: StepRecord) -> str | None:
        """Why the episode must end after this step, or None."""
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
            key_err = float(_row_norms(robot - ref).mean())
        else:
            key_err = float(_row_norms(rec.key_body - rec.ref_key_body).mean())
        torso_quat = d.xquat[self._torso]
        rule = o.failure if o.check_tracking else type(o.failure)(max_key_body_error=np.inf)
        return failure_reason(float(d.qpos[2]), torso_quat, key_err, rule)

    def run(self, steps: int | None = None, callback=None) -> Episode:
        """Run to the end of the reference (or `steps`), stopping early on failure."""
        duration = self.options.duration if self.options.duration is not None else self.reference.duration
        planned = int(steps if steps is not None else np.floor(duration / self.control_dt + 1e-9))
        ep = Episode(planned_steps=planned)
        for _ in range(planned):
            rec = self.step()
            ep.records.append(rec)
            if callback is not None:
                callback(self, rec)
            reason = self.check(rec)
            if reason is not None:
                ep.reason, ep.failed = reason, True
                break
        return ep


# Small helpers for the per-step bookkeeping, where numpy's Python-level wrappers (np.clip,
# np.linalg.norm, quat.rotate on one vector) cost more than the arithmetic. Each computes exactly
# what the wrapper would, bit for bit.


def _clip(x: np.ndarray, low, high) -> np.ndarray:
    """np.clip(x, low, high)."""
    return np.minimum(np.maximum(x, low), high)


def _row_norms(v: np.ndarray) -> np.ndarray:
    """np.linalg.norm(v, axis=-1) for real arrays."""
    return np.sqrt(np.add.reduce(v * v, axis=-1))


def _world_yaw_rate(q: np.ndarray, body_rate: np.ndarray) -> float:
    """z of quat.rotate(q, body_rate): the free joint's body-frame angular velocity in the world, on floats."""
    w, x, y, z = q.tolist()
    v0, v1, v2 = body_rate.tolist()
    t0, t1, t2 = 2.0 * (y * v2 - z * v1), 2.0 * (z * v0 - x * v2), 2.0 * (x * v1 - y * v0)  # t = 2 u x v
    return v2 + w * t2 + (x * t1 - y * t0)  # v + w t + u x t
