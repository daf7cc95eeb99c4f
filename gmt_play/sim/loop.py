"""The sim-to-sim loop: MuJoCo at the policy's physics rate, PD at every physics step, the policy
at its control rate, observations from a spec, and termination with a stated reason.

PD: with MuJoCo position actuators (the built-in model) the law torque = kp(target - q) - kd·qdot,
clipped to the torque limit, is evaluated by MuJoCo itself at every physics step; for models with
plain motors (e.g. GMT's g1.xml) the same law is computed here before every mj_step. With
`control = "torque"` the policy's command is the joint torque, held over the control period.

Joint orders: PD gains, targets and the records follow the config's `joint_names`; the observation
reads joints in `obs_joint_names` order and the policy writes `action_joint_names` order (both
default to joint_names); the reference is in the robot's joint order.

Per step the loop's own Python is what it costs beyond physics and inference (benchmarks/bench_sim.py
measures the ratio), so the step avoids work that cannot change a bit of its results: MjData views
made once, one reference query for many steps ahead (`elementwise` references), the failure check
cleared by cheap sums and bounds when far from every limit (the rule itself decides anything near
one). tests/test_loop_identity.py runs it against the plain per-step code, bit for bit.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, fields
from typing import cast

import mujoco
import numpy as np

from gmt_play import quat
from gmt_play.metrics import failure_reason, local_key_bodies
from gmt_play.motion.kinematics import lowest_geom_z
from gmt_play.motion.library import MotionState
from gmt_play.obs.context import ObsContext, Reference, prefetch_union
from gmt_play.obs.spec import ObsBuilder
from gmt_play.policy.control import action_map, load_normalizer
from gmt_play.policy.load import LoadedPolicy
from gmt_play.robot.mjcf import ModelOptions
from gmt_play.robot.robot import Robot, load_robot
from gmt_play.sim.imu import ImuReader
from gmt_play.sim.options import SimOptions

QUERY_AHEAD = 32  # policy steps of reference states queried at once (for `elementwise` references)
_STATE_FIELDS = [f.name for f in fields(MotionState)]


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
    """One robot, one policy, one reference. `reset()` then `step()` until `check()` gives a reason."""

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
        self._jlo, self._jhi = self.jrange[:, 0].copy(), self.jrange[:, 1].copy()  # contiguous, for the clip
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
        self._foot_rows = list(self._foot_vel)
        # The offset tuples one reference query answers per step: the observation's and the record's (0,);
        # with fewer than two distinct ones there is nothing to share (ref_state asks on demand).
        self._prefetch = [*dict.fromkeys([*self.builder.reference_offsets, (0,)])]
        self._share_query = len([o for o in self._prefetch if o]) >= 2
        self._union = prefetch_union(self._prefetch)
        self._ahead: tuple | None = None  # (reference, first step, end step, its query) of the steps ahead
        # Every actuator, in order: whole-array copies instead of gathers.
        self._all_actuators = np.array_equal(self.actuator_ids, np.arange(self.model.nu))
        self._warnings = self.data.warning.number  # a live view: MuJoCo's warning counters
        # Views of MjData's arrays, made once (each attribute access builds a new array object; the
        # buffers themselves never move).
        d = self.data
        self._qpos, self._qvel, self._ctrl, self._force = d.qpos, d.qvel, d.ctrl, d.actuator_force
        self._xpos, self._xquat, self._xmat = d.xpos, d.xquat, d.xmat
        self._rule_for: tuple | None = None  # (failure rule, check_tracking) the cached rule was made for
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
        self._ahead = None
        self._next_random_push = self.options.random_push_interval or np.inf
        self.last_record: StepRecord | None = None

    # -- one policy step ---------------------------------------------------------------------------

    @property
    def motion_time(self) -> float:
        """Reference time of the current step: the start time plus the steps taken."""
        return self.start_time + self.step_count * self.control_dt

    def context(self) -> ObsContext:
        """What the observation reads this step (and the record's present reference, prefetched)."""
        return self._context(self._qpos.copy(), self._qvel.copy())

    def _context(self, qpos: np.ndarray, qvel: np.ndarray) -> ObsContext:
        """context(), reading the state from copies of qpos and qvel (the step record keeps them)."""
        q_imu, gyro, vel = self.imu.read(self.data)
        poses = {}
        if self._body_names:
            # one gather each (copies); take gives fancy indexing's rows at half its cost
            pos, rot = self._xpos.take(self._body_ids, axis=0), self._xquat.take(self._body_ids, axis=0)
            poses = {b: (pos[k], rot[k]) for k, b in enumerate(self._body_names)}
        ctx = ObsContext(
            step=self.step_count,
            control_dt=self.control_dt,
            motion_time=self.start_time + self.step_count * self.control_dt,
            joint_pos=qpos.take(self._obs_qadr),  # copies
            joint_vel=qvel.take(self._obs_vadr),
            default_pos=self._obs_default,
            imu_quat=q_imu,
            imu_gyro=gyro,
            imu_lin_vel=vel,
            last_action=self.last_action,
            root_pos=qpos[:3],  # views of the copies
            root_quat=qpos[3:7],
            root_lin_vel=qvel[:3],
            body_pose=poses,
            key_body_pos=self.robot.key_body_positions_of(self._xpos, self._xmat),
            reference=self.reference,
            joint_names=self.obs_joint_names,
            ref_joint_index=self._ref_joint_index,
        )
        # One reference query for the observation's offsets and the step record's present (0,).
        if self._share_query:
            if getattr(self.reference, "elementwise", False):
                ctx.prefetch(self._prefetch, *self._query_ahead())
            else:
                ctx.prefetch(self._prefetch)
        return ctx

    def _query_ahead(self) -> tuple[MotionState, int]:
        """This step's prefetch query, as rows of one query for the next QUERY_AHEAD steps (and the
        first row): a reference whose `elementwise` is true answers each time alone and never changes,
        so these rows are what the step's own query gives. The times are the ones prefetch computes,
        on floats."""
        k, ahead = self.step_count, self._ahead
        if ahead is None or ahead[0] is not self.reference or not ahead[1] <= k < ahead[2]:
            t0, dt = self.start_time, self.control_dt
            times = [(t0 + j * dt) + dt * float(o) for j in range(k, k + QUERY_AHEAD) for o in self._union]
            state = self.reference.state(np.array(times))
            for f in _STATE_FIELDS:  # shared by QUERY_AHEAD steps: read only
                getattr(state, f).flags.writeable = False
            ahead = self._ahead = (self.reference, k, k + QUERY_AHEAD, state)
        return ahead[3], (k - ahead[1]) * len(self._union)

    def step(self, override_target=None) -> StepRecord:
        """Advance one policy step; returns its record (`check` says whether the episode ends)."""
        m, d = self.model, self.data
        qpos, qvel = self._qpos.copy(), self._qvel.copy()
        ctx = self._context(qpos, qvel)
        obs = self.builder.build(ctx)
        policy_input = obs if self.normalizer is None else self.normalizer(obs)
        # _context sets motion_time (and key_body_pos): never None here
        out = self.loaded.policy(policy_input, time_step=int(round(cast(float, ctx.motion_time) / self.control_dt)))
        self.builder.commit()
        action = np.asarray(out.actions, dtype=np.float32)
        self.last_action = action
        target = self.actions(action)  # joint_names order: PD target, or torque
        if override_target is not None:
            target = override_target(target)
        if self.cfg.clip_target_to_range:
            target = np.minimum(np.maximum(target, self._jlo), self._jhi)  # _clip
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
            if self._all_actuators:
                self._ctrl[:] = target
                mujoco.mj_step(m, d, nstep=self.cfg.decimation)
                torque = self._force.copy()
            else:
                d.ctrl[self.actuator_ids] = target
                mujoco.mj_step(m, d, nstep=self.cfg.decimation)
                torque = d.actuator_force[self.actuator_ids]  # a copy (index array)
        else:
            torque = self._physics_steps(target)
        self.step_count += 1
        o = self.options
        if o.pushes or o.random_push > 0:
            self._maybe_push()
        rec = self._record(ctx, qpos, qvel, obs, action, out.gating, target, torque)
        self.last_record = rec
        return rec

    def _foot_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Horizontal speed of each foot and whether it is in contact (ankle-roll origin below 6 cm:
        it sits ~4 cm above the sole). On floats: sqrt(vx*vx + vy*vy) is _row_norms' arithmetic."""
        m, d = self.model, self.data
        xpos, speed, contact = self._xpos, [], []
        for b, row in zip(self._foot_ids, self._foot_rows):
            mujoco.mj_objectVelocity(m, d, _OBJ_BODY, b, row, 0)
            _, _, _, vx, vy, _ = row.tolist()
            speed.append(math.sqrt(vx * vx + vy * vy))
            contact.append(xpos[b, 2] < 0.06)
        return np.array(speed), np.array(contact)

    def _record(self, ctx: ObsContext, qpos, qvel, obs, action, gating, target, torque) -> StepRecord:
        ref = ctx.ref_state((0,))
        foot_speed, foot_contact = self._foot_state()
        q, cols = ref.joint_pos[0], self._ref_record_cols
        return StepRecord(
            time=(self.step_count - 1) * self.control_dt,
            motion_time=cast(float, ctx.motion_time),
            qpos=qpos,
            qvel=qvel,
            imu_quat=ctx.imu_quat,
            imu_gyro=ctx.imu_gyro,
            obs=obs,
            action=action,
            gating=None if gating is None else np.asarray(gating),
            # Copies (astype copies): a view would keep the whole (prefetched, many-offset) reference query alive.
            ref_dof_pos=q.astype(np.float64) if cols is None else q.take(cols).astype(np.float64, copy=False),
            ref_root_pos=ref.root_pos[0].astype(np.float64),
            ref_root_quat=ref.root_quat_wxyz[0].astype(np.float64),
            ref_lin_vel=ref.root_lin_vel[0].astype(np.float64),
            # z of the reference angular velocity in its heading frame: a yaw-only rotation leaves z as it is
            ref_yaw_rate=float(ref.root_ang_vel[0, 2]),
            ref_key_body=ref.key_body_pos[0].astype(np.float64),
            key_body=cast(np.ndarray, ctx.key_body_pos),
            root_lin_vel=ctx.root_lin_vel,
            yaw_rate=_world_yaw_rate(self._qpos[3:7], self._qvel[3:6]),
            torque=torque,
            foot_speed=foot_speed,
            foot_contact=foot_contact,
            target=target,
        )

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
        o = self.options
        qpos, qvel, action = self._qpos, self._qvel, rec.action
        # One dot product each clears the usual step: a sum of squares is finite only when every entry
        # is, and below max_qvel² (with room for its rounding) only when every |qvel| is below
        # max_qvel. Anything else takes the checks one by one, which give the reason.
        if not (
            qpos.dot(qpos) < math.inf
            and qvel.dot(qvel) < o.max_qvel * abs(o.max_qvel) * (1.0 - 1e-9)
            and action.dot(action) < math.inf
            and self._warnings[_BADQACC] <= self._bad_qacc
        ):
            reason = self._diverged(rec)
            if reason is not None:
                return reason
        kept = self._rule_for
        if kept is None or kept[0] is not o.failure or kept[1] != o.check_tracking:
            kept = self._failure_rule()
        rule, cos_tilt = kept[2]
        pelvis_z, torso_quat = float(qpos[2]), self._xquat[self._torso]
        tracking = rule.max_key_body_error != math.inf  # an infinite bound: no key-body error can fail it
        # The usual step clears every bound by far: decide that on cheap math, with a margin far above
        # its rounding (1e-9 against ~1e-15), and leave anything closer to the exact rule below.
        _, x, y, _ = torso_quat.tolist()
        up_z = 1.0 - 2.0 * (x * x + y * y)  # tilt_angle's cosine, the same operations
        if pelvis_z >= rule.min_pelvis_height and up_z > cos_tilt + 1e-9:
            if not tracking:
                return None
            if o.failure.key_body_frame == "local":
                if _local_key_error_bound(rec, qpos) < rule.max_key_body_error - 1e-9:
                    return None
            else:
                key_err = float(_row_norms(rec.key_body - rec.ref_key_body).mean())
                return failure_reason(pelvis_z, torso_quat, key_err, rule)
        if not tracking:
            key_err = 0.0
        elif o.failure.key_body_frame == "local":
            robot = local_key_bodies(rec.key_body, qpos[:3], qpos[3:7])
            ref = local_key_bodies(rec.ref_key_body, rec.ref_root_pos, rec.ref_root_quat)
            key_err = float(_row_norms(robot - ref).mean())
        else:
            key_err = float(_row_norms(rec.key_body - rec.ref_key_body).mean())
        return failure_reason(pelvis_z, torso_quat, key_err, rule)

    def _diverged(self, rec: StepRecord) -> str | None:
        d, o = self.data, self.options
        if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
            return "diverged: NaN or inf in the state"
        if int(d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number) > self._bad_qacc:
            return "diverged: MuJoCo reported a bad acceleration and reset"
        if np.abs(d.qvel).max() > o.max_qvel:
            return f"diverged: velocity above {o.max_qvel:g}"
        if not np.isfinite(rec.action).all():
            return "diverged: policy output is NaN or inf"
        return None

    def _failure_rule(self) -> tuple:
        """(failure rule, check_tracking, (the rule in force, the cosine of its tilt bound)): the
        options' own rule, or the rule without the tracking bound when check_tracking is off. Kept
        until the options change."""
        o = self.options
        rule = o.failure if o.check_tracking else type(o.failure)(max_key_body_error=np.inf)
        # outside [0, pi] the cosine does not order tilts: leave every step to the exact rule
        cos_tilt = math.cos(rule.max_tilt) if 0.0 <= rule.max_tilt <= math.pi else math.inf
        self._rule_for = (o.failure, o.check_tracking, (rule, cos_tilt))
        return self._rule_for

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


_BADQACC = int(mujoco.mjtWarning.mjWARN_BADQACC)
_OBJ_BODY = mujoco.mjtObj.mjOBJ_BODY

# Small helpers for the per-step bookkeeping, where numpy's Python-level wrappers (np.clip,
# np.linalg.norm, quat.rotate on one vector) cost more than the arithmetic. Each computes exactly
# what the wrapper would, bit for bit.


def _clip(x: np.ndarray, low, high) -> np.ndarray:
    """np.clip(x, low, high)."""
    return np.minimum(np.maximum(x, low), high)


def _row_norms(v: np.ndarray) -> np.ndarray:
    """np.linalg.norm(v, axis=-1) for real arrays."""
    return np.sqrt(np.add.reduce(v * v, axis=-1))


def _local_key_error_bound(rec: StepRecord, qpos: np.ndarray) -> float:
    """An upper bound, to ~1e-15 m, of the mean key-body error as the failure rule measures it (each
    side relative to its root, in its heading frame): the root mean square of the same distances,
    with the reference side turned onto the robot's heading. On floats: a few dozen of them."""
    x0, x1, x2, w, x, y, z = qpos[:7].tolist()
    g0, g1, g2 = rec.ref_root_pos.tolist()
    gw, gx, gy, gz = rec.ref_root_quat.tolist()
    turn = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)) - math.atan2(
        2 * (gw * gz + gx * gy), 1 - 2 * (gy * gy + gz * gz)
    )
    c, s = math.cos(turn), math.sin(turn)
    # robot key - root - R (ref key - ref root) = robot key - R ref key - (root - R ref root)
    h0, h1, h2 = x0 - (c * g0 - s * g1), x1 - (s * g0 + c * g1), x2 - g2
    r, g = rec.key_body.ravel().tolist(), rec.ref_key_body.ravel().tolist()
    total = 0.0
    for i in range(0, len(r), 3):
        a, b = g[i], g[i + 1]
        d0, d1, d2 = r[i] - (c * a - s * b) - h0, r[i + 1] - (s * a + c * b) - h1, r[i + 2] - g[i + 2] - h2
        total += d0 * d0 + d1 * d1 + d2 * d2
    return math.sqrt(total / (len(r) // 3))


def _world_yaw_rate(q: np.ndarray, body_rate: np.ndarray) -> float:
    """z of quat.rotate(q, body_rate): the free joint's body-frame angular velocity in the world, on floats."""
    w, x, y, z = q.tolist()
    v0, v1, v2 = body_rate.tolist()
    t0, t1, t2 = 2.0 * (y * v2 - z * v1), 2.0 * (z * v0 - x * v2), 2.0 * (x * v1 - y * v0)  # t = 2 u x v
    return v2 + w * t2 + (x * t1 - y * t0)  # v + w t + u x t
