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
measures the ratio), and at a few dozen numbers per call numpy's per-call cost, not arithmetic, is
what counts; so the step avoids work that cannot change a bit of its results: what it reads of MjData
in a few gathers of one `take` each (the observation's share into one buffer whose views are made
once), small sums on Python floats, one reference query for many steps ahead (`elementwise`
references), the failure check cleared by cheap sums and bounds when far from every limit (the rule
itself decides anything near one). tests/test_loop_identity.py runs it against the plain per-step
code, bit for bit.
"""

from __future__ import annotations

import functools
import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields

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

try:  # what np.einsum calls when not optimising, without its Python-level dispatch
    from numpy._core.multiarray import c_einsum as _einsum
except ImportError:  # pragma: no cover - other numpy layouts
    _einsum = np.einsum
try:  # the ufunc np.clip computes with (min(max(x, low), high), NaNs and signed zeros as np.clip)
    from numpy._core.umath import clip as _clip_ufunc  # pyright: ignore[reportAttributeAccessIssue]
except ImportError:  # pragma: no cover - other numpy layouts
    _clip_ufunc = None

_F32, _F64 = np.dtype(np.float32), np.dtype(np.float64)
QUERY_AHEAD = 32  # policy steps of reference states queried at once (for `elementwise` references)
_STATE_FIELDS = [f.name for f in fields(MotionState)]


@dataclass
class StepRecord:
    """Everything one policy step produced (see `gmt-play play --dump`). The feet's speed and contact
    and the world yaw rate are computed from `kinematics` when first asked for (for a whole episode at
    once by `Episode.stack`), not inside the step."""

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
    torque: np.ndarray  # applied joint torque at the end of the control period
    # (31,) after the physics step: the root's quaternion and body-frame angular velocity, then per
    # foot its spatial velocity (angular, linear x and y), centre of mass, its subtree's centre of mass
    # and its origin's height (see _foot_pieces); what foot_speed, foot_contact and yaw_rate come from
    kinematics: np.ndarray
    target: np.ndarray | None = None  # the command sent, joint_names order: PD target (or torque, control = "torque")

    @functools.cached_property
    def _derived(self) -> tuple[np.ndarray, np.ndarray, float]:
        speed, contact, yaw = _feet_and_yaw(self.kinematics[None])
        return speed[0], contact[0], float(yaw[0])

    @property
    def foot_speed(self) -> np.ndarray:
        """(2,) horizontal speed of each foot (m/s)."""
        return self._derived[0]

    @property
    def foot_contact(self) -> np.ndarray:
        """(2,) bool: the ankle-roll origin below 6 cm (it sits ~4 cm above the sole)."""
        return self._derived[1]

    @property
    def yaw_rate(self) -> float:
        """The root's world yaw rate (rad/s)."""
        return self._derived[2]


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
        if key in _DERIVED and self.records:  # the whole episode in one pass, the same values as each record's
            speed, contact, yaw = _feet_and_yaw(np.stack([r.kinematics for r in self.records]))
            return {"foot_speed": speed, "foot_contact": contact, "yaw_rate": yaw}[key]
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
        self._key_offsets = robot.key_body_offsets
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
        self._xquat = d.xquat
        # What the step's metrics and the check read of the state after the physics step, one gather each.
        root = [int(self.model.body_rootid[b]) for b in self._foot_ids]
        self._metrics_gather = _gather(
            d,
            [(d.qpos, range(3, 7)), (d.qvel, range(3, 6))]
            + [piece for b, r in zip(self._foot_ids, root) for piece in _foot_pieces(d, b, r)],
        )
        self._check_gather = _gather(d, [(d.qpos, range(7)), (d.xquat, [4 * self._torso + 1, 4 * self._torso + 2])])
        self._sensing()
        self._rule_for: tuple | None = None  # what check compares with, and the options it was made for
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

    def _sensing(self) -> None:
        """What _context reads of MjData, in one gather into one buffer, overwritten every step, whose
        views are made here once: the IMU's sensors (when the model has all three), the observed
        bodies' poses, the key bodies' positions and frames, the observed joints and the root's pose.
        What the step record keeps of it is copied out (the IMU) or computed into a new array (the key
        bodies)."""
        d, imu = self.data, self.imu
        keys = self.robot.key_body_ids.tolist()
        pieces: list[tuple[np.ndarray, Sequence[int]]] = []
        named = [a for a in (imu.quat, imu.gyro, imu.vel) if a is not None]  # the IMU's sensors in sensordata
        sensors = len(named) == 3
        if sensors:
            pieces += [(d.sensordata, range(a.start, a.stop)) for a in named]
        for b in self._body_ids.tolist():
            pieces += [(d.xpos, range(3 * b, 3 * b + 3)), (d.xquat, range(4 * b, 4 * b + 4))]
        pieces += [(d.xpos, [3 * b + j for b in keys for j in range(3)])]
        pieces += [(d.xmat, [9 * b + j for b in keys for j in range(9)])]
        pieces += [(d.qpos, self._obs_qadr.tolist()), (d.qvel, self._obs_vadr.tolist()), (d.qpos, range(7))]
        buffer = np.zeros(sum(len(i) for _, i in pieces))
        self._sense_gather = _gather(d, pieces, out=buffer)
        views = [buffer[part] for part in _parts(pieces)]
        self._imu_views = (views.pop(0), views.pop(0), views.pop(0)) if sensors else None  # else ImuReader
        self._body_views = {name: (views.pop(0), views.pop(0)) for name in self._body_names}
        key_pos, key_frames, self._joint_pos, self._joint_vel, root = views
        self._key_pos, self._key_frames = key_pos.reshape(len(keys), 3), key_frames.reshape(len(keys), 3, 3)
        self._root_pos, self._root_quat = root[:3], root[3:]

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
        """What the observation reads this step (and the record's present reference, prefetched), in
        arrays of its own: the contexts of the steps themselves share one buffer, overwritten every step."""
        ctx = self._context(self._qpos.copy(), self._qvel.copy())
        ctx.joint_pos, ctx.joint_vel, ctx.imu_lin_vel = (
            ctx.joint_pos.copy(),
            ctx.joint_vel.copy(),
            ctx.imu_lin_vel.copy(),
        )
        ctx.root_pos, ctx.root_quat = ctx.root_pos.copy(), ctx.root_quat.copy()
        ctx.body_pose = {b: (p.copy(), q.copy()) for b, (p, q) in ctx.body_pose.items()}
        return ctx

    def _context(self, qpos: np.ndarray, qvel: np.ndarray) -> ObsContext:
        """context() for step(): qpos and qvel are the copies the step record keeps (the root's velocity
        is a view of qvel); what only the observation reads stays in the shared buffer (see _sensing)."""
        self._sense_gather()
        if self._imu_views is not None:
            quat, gyro, vel = self._imu_views
            q_imu, gyro = quat.copy(), gyro.copy()  # the step record keeps them
        else:
            q_imu, gyro, vel = self.imu.read(self.data)
        # Robot.key_body_positions_of on the gathered rows, position + frame · offset, into a new array
        key = _einsum("kij,kj->ki", self._key_frames, self._key_offsets)
        np.add(self._key_pos, key, out=key)
        # Positional, in the fields' order (keyword arguments cost a dict per step).
        ctx = ObsContext(
            self.step_count,  # step
            self.control_dt,  # control_dt
            self._joint_pos,
            self._joint_vel,
            self._obs_default,  # default_pos
            q_imu,
            gyro,
            vel,
            self.last_action,
            self._root_pos,
            self._root_quat,
            qvel[:3],  # root_lin_vel
            dict(self._body_views),  # body_pose
            key,  # key_body_pos
            self.reference,
            self.start_time + self.step_count * self.control_dt,  # motion_time
            self.obs_joint_names,  # joint_names
            self._ref_joint_index,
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
        t = ctx.motion_time / self.control_dt  # pyright: ignore[reportOptionalOperand] (set, see above)
        out = self.loaded.policy(policy_input, time_step=int(round(t)))
        self.builder.commit()
        action = out.actions
        if type(action) is not np.ndarray or action.dtype is not _F32:
            action = np.asarray(action, dtype=np.float32)
        self.last_action = action
        target = self.actions(action)  # joint_names order: PD target, or torque (a new array)
        if override_target is not None:
            target = override_target(target)
            if self.cfg.clip_target_to_range:
                target = _clip(target, self._jlo, self._jhi)
        elif self.cfg.clip_target_to_range:
            _clip(target, self._jlo, self._jhi, out=target)  # in place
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

    def _record(self, ctx: ObsContext, qpos, qvel, obs, action, gating, target, torque) -> StepRecord:
        ref = ctx.ref_state((0,))
        q, pos, rot, vel, cols = (
            ref.joint_pos,
            ref.root_pos,
            ref.root_quat_wxyz,
            ref.root_lin_vel,
            self._ref_record_cols,
        )
        # Positional, in the fields' order (keyword arguments cost a dict per step).
        return StepRecord(
            (self.step_count - 1) * self.control_dt,  # time
            ctx.motion_time,  # pyright: ignore[reportArgumentType] (motion_time: set by _context)
            qpos,
            qvel,
            ctx.imu_quat,
            ctx.imu_gyro,
            obs,
            action,
            None if gating is None else np.asarray(gating),
            # The reference's row (1, n) as float64 copies (flatten always copies; others are converted): a
            # view would keep the whole (prefetched, many-offset) reference query alive.
            (q.flatten() if q.dtype is _F64 else q[0].astype(np.float64))
            if cols is None
            else q[0].take(cols).astype(np.float64, copy=False),  # ref_dof_pos
            pos.flatten() if pos.dtype is _F64 else pos[0].astype(np.float64),  # ref_root_pos
            rot.flatten() if rot.dtype is _F64 else rot[0].astype(np.float64),  # ref_root_quat
            vel.flatten() if vel.dtype is _F64 else vel[0].astype(np.float64),  # ref_lin_vel
            # ref_yaw_rate: z of the reference angular velocity in its heading frame (a yaw-only rotation
            # leaves z as it is), as a float
            ref.root_ang_vel.item(0, 2),
            ref.key_body_pos[0].astype(np.float64),  # ref_key_body
            ctx.key_body_pos,  # pyright: ignore[reportArgumentType] (key_body: set by _context)
            ctx.root_lin_vel,
            torque,
            self._metrics_gather(),  # kinematics
            target,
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
        kept = self._rule_for
        if kept is None or kept[0] is not o.failure or kept[1] != o.check_tracking or kept[2] != o.max_qvel:
            kept = self._failure_rule()
        rule, max_qvel_sq, min_up, max_err = kept[3]
        qpos, qvel, action = self._qpos, self._qvel, rec.action
        # One dot product each clears the usual step: a sum of squares is finite only when every entry
        # is, and below max_qvel² (with room for its rounding) only when every |qvel| is below
        # max_qvel. Anything else takes the checks one by one, which give the reason.
        if not (
            qpos.dot(qpos) < math.inf
            and qvel.dot(qvel) < max_qvel_sq
            and action.dot(action) < math.inf
            and self._warnings[_BADQACC] <= self._bad_qacc
        ):
            reason = self._diverged(rec)
            if reason is not None:
                return reason
        root = self._check_gather().tolist()  # the root's position and quaternion, the torso's x and y
        pelvis_z, x, y = root[2], root[7], root[8]
        # The usual step clears every bound by far: decide that on cheap math, with a margin far above
        # its rounding (1e-9 against ~1e-15), and leave anything closer to the exact rule below.
        if pelvis_z >= rule.min_pelvis_height and 1.0 - 2.0 * (x * x + y * y) > min_up:  # tilt_angle's cosine
            if max_err is None:  # no tracking bound
                return None
            if o.failure.key_body_frame == "local":
                if _local_key_error_bound(rec, root) < max_err:
                    return None
            else:
                key_err = float(_row_norms(rec.key_body - rec.ref_key_body).mean())
                return failure_reason(pelvis_z, self._xquat[self._torso], key_err, rule)
        if max_err is None:
            key_err = 0.0
        elif o.failure.key_body_frame == "local":
            robot = local_key_bodies(rec.key_body, qpos[:3], qpos[3:7])
            ref = local_key_bodies(rec.ref_key_body, rec.ref_root_pos, rec.ref_root_quat)
            key_err = float(_row_norms(robot - ref).mean())
        else:
            key_err = float(_row_norms(rec.key_body - rec.ref_key_body).mean())
        return failure_reason(pelvis_z, self._xquat[self._torso], key_err, rule, lambda: self._ref_torso_quat(rec))

    def _ref_torso_quat(self, rec: StepRecord) -> np.ndarray | None:
        """The reference torso's orientation at the record's motion time (None: the reference has no
        body poses): asked for only when the robot's torso is past the tilt bound."""
        pose = getattr(self.reference, "body_pose", None)
        try:
            return None if pose is None else pose("torso_link", np.array([rec.motion_time]))[1][0]
        except ValueError:  # a baked reference without the torso among its bodies
            return None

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
        """(failure rule, check_tracking, max_qvel, what check compares with): the rule in force (the
        options' own, or without the tracking bound when check_tracking is off), max_qvel² less room
        for its rounding, the torso's least upright cosine (the tilt bound's cosine, with a margin) and
        the key-body error bound less a margin (None: no tracking bound). Kept until the options change."""
        o = self.options
        rule = o.failure if o.check_tracking else type(o.failure)(max_key_body_error=np.inf)
        # outside [0, pi] the cosine does not order tilts: leave every step to the exact rule
        cos_tilt = math.cos(rule.max_tilt) if 0.0 <= rule.max_tilt <= math.pi else math.inf
        # an infinite bound: no key-body error can fail it
        max_err = None if rule.max_key_body_error == math.inf else rule.max_key_body_error - 1e-9
        limits = (rule, o.max_qvel * abs(o.max_qvel) * (1.0 - 1e-9), cos_tilt + 1e-9, max_err)
        self._rule_for = (o.failure, o.check_tracking, o.max_qvel, limits)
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
_DERIVED = ("foot_speed", "foot_contact", "yaw_rate")


def _feet_and_yaw(k: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row of StepRecord.kinematics (N, 31): each foot's horizontal speed, whether it is in contact
    (origin below 6 cm) and the world yaw rate. A foot's velocity is mj_objectVelocity's for the body
    (flg_local = 0): its spatial velocity cvel, at the subtree's centre of mass, moved to the body's
    centre of mass by v - (xipos - com) x w, the same operations in the same order; the speed is
    sqrt(vx*vx + vy*vy). The yaw rate is z of the body-frame angular velocity rotated by the root's
    quaternion (quat.rotate's operations). Elementwise, so a row gives the same bits alone or in a batch."""
    w, x, y, z, v0, v1, v2 = k[:, 0], k[:, 1], k[:, 2], k[:, 3], k[:, 4], k[:, 5], k[:, 6]
    speeds, heights = [], []
    for f in (7, 19):  # each foot: angular (3), linear x y (2), centre of mass (3), subtree com (3), height
        w0, w1, w2, l0, l1 = k[:, f], k[:, f + 1], k[:, f + 2], k[:, f + 3], k[:, f + 4]
        d0, d1, d2 = k[:, f + 5] - k[:, f + 8], k[:, f + 6] - k[:, f + 9], k[:, f + 7] - k[:, f + 10]
        vx, vy = l0 - (d1 * w2 - d2 * w1), l1 - (d2 * w0 - d0 * w2)
        speeds.append(np.sqrt(vx * vx + vy * vy))
        heights.append(k[:, f + 11])
    t0, t1, t2 = 2.0 * (y * v2 - z * v1), 2.0 * (z * v0 - x * v2), 2.0 * (x * v1 - y * v0)
    return np.stack(speeds, axis=1), np.stack(heights, axis=1) < 0.06, v2 + w * t2 + (x * t1 - y * t0)


# Small helpers for the per-step bookkeeping, where numpy's Python-level wrappers (np.clip,
# np.linalg.norm, quat.rotate on one vector) cost more than the arithmetic. Each computes exactly
# what the wrapper would, bit for bit.


def _clip(x: np.ndarray, low, high, out: np.ndarray | None = None) -> np.ndarray:
    """np.clip(x, low, high): the ufunc np.clip calls, without its wrapper."""
    if _clip_ufunc is not None:
        return _clip_ufunc(x, low, high, out=out)
    return np.minimum(np.maximum(x, low, out=out), high, out=out)  # pragma: no cover - other numpy layouts


def _row_norms(v: np.ndarray) -> np.ndarray:
    """np.linalg.norm(v, axis=-1) for real arrays."""
    return np.sqrt(np.add.reduce(v * v, axis=-1))


def _local_key_error_bound(rec: StepRecord, root: list[float]) -> float:
    """An upper bound, to ~1e-15 m, of the mean key-body error as the failure rule measures it (each
    side relative to its root, in its heading frame): the root mean square of the same distances,
    with the reference side turned onto the robot's heading. `root`: the robot root's position and
    quaternion (qpos[:7]) as floats. On floats: a few dozen of them (a few numpy calls cost more)."""
    x0, x1, x2, w, x, y, z = root[:7]
    g0, g1, g2 = rec.ref_root_pos.tolist()
    gw, gx, gy, gz = rec.ref_root_quat.tolist()
    turn = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)) - math.atan2(
        2 * (gw * gz + gx * gy), 1 - 2 * (gy * gy + gz * gz)
    )
    c, s = math.cos(turn), math.sin(turn)
    # robot key - root - R (ref key - ref root) = robot key - R ref key - (root - R ref root)
    h0, h1, h2 = x0 - (c * g0 - s * g1), x1 - (s * g0 + c * g1), x2 - g2
    robot, ref = rec.key_body.tolist(), rec.ref_key_body.tolist()
    total = 0.0
    for (r0, r1, r2), (a, b, gz) in zip(robot, ref):
        d0, d1, d2 = r0 - (c * a - s * b) - h0, r1 - (s * a + c * b) - h1, r2 - gz - h2
        total += d0 * d0 + d1 * d1 + d2 * d2
    return math.sqrt(total / len(robot))


def _foot_pieces(d: mujoco.MjData, body: int, root: int) -> list[tuple[np.ndarray, Sequence[int]]]:
    """What _step_metrics reads of one foot: its spatial velocity (angular, then x and y of linear),
    its centre of mass, the centre of mass of its subtree's root and the height of its origin."""
    return [
        (d.cvel, range(6 * body, 6 * body + 5)),
        (d.xipos, range(3 * body, 3 * body + 3)),
        (d.subtree_com, range(3 * root, 3 * root + 3)),
        (d.xpos, [3 * body + 2]),
    ]


def _parts(pieces: Sequence[tuple[np.ndarray, Sequence[int]]]) -> list[slice]:
    """Where each piece's entries sit in what _gather reads."""
    ends = np.cumsum([len(i) for _, i in pieces]).tolist()
    return [slice(end - len(i), end) for end, (_, i) in zip(ends, pieces)]


def _gather(
    data: mujoco.MjData, pieces: Sequence[tuple[np.ndarray, Sequence[int]]], out: np.ndarray | None = None
) -> Callable[[], np.ndarray]:
    """A function reading entries scattered over several of `data`'s arrays (each piece: an array and
    flat indices into it) with one `take`, into a new array (or into `out`, which it returns). MuJoCo
    keeps every array of mjData in one buffer (MjData.nbuffer bytes) whose place never changes, so
    one flat read-only view spanning the arrays involved, indexed at each entry's own address, reads
    them all at once; it only ever reads those entries. Pieces that are not C-contiguous float64
    arrays, or that span more than that buffer, are read one by one (the same values)."""
    index = [np.asarray(i, dtype=np.intp) for _, i in pieces]
    arrays = [a for a, _ in pieces]
    addresses = [a.__array_interface__["data"][0] for a in arrays]
    low = min(addresses)
    span = max(adr + a.nbytes for adr, a in zip(addresses, arrays)) - low
    if span > data.nbuffer or not all(
        a.dtype == np.float64 and a.flags.c_contiguous and (adr - low) % 8 == 0 for a, adr in zip(arrays, addresses)
    ):

        def one_by_one() -> np.ndarray:
            values = np.concatenate([a.take(i) for a, i in zip(arrays, index)])
            if out is None:
                return values
            out[...] = values
            return out

        return one_by_one
    first = arrays[addresses.index(low)].reshape(-1)
    view = np.lib.stride_tricks.as_strided(first, shape=(span // 8,), strides=(8,), writeable=False)
    at = np.concatenate([(adr - low) // 8 + i for adr, i in zip(addresses, index)])
    # called from C: no Python frame per read
    return functools.partial(view.take, at) if out is None else functools.partial(view.take, at, None, out)
