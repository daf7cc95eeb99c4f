"""N G1 tracking environments stepped in one batched, multi-threaded MuJoCo rollout.

Per control step: actions -> PD targets (with per-env action delay) -> `mujoco.rollout` over all
envs for `decimation` physics steps -> states and sensors as arrays -> rewards, terminations,
resets and observations, all vectorised with numpy. It implements rsl-rl's `VecEnv` interface
(observations are a TensorDict with groups "teacher", "student" and "critic").
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import torch
from mujoco import rollout

from gmt_play import quat
from gmt_play.metrics import tilt_angle
from gmt_play.motion.library import MotionLib
from gmt_play.motion.motion import Motion
from gmt_play.robot.presets import get_preset
from gmt_play.sim.reference import body_tables
from gmt_train.env import observations as obs
from gmt_train.env.adaptive_sampling import AdaptiveSampler
from gmt_train.env.config import EnvConfig
from gmt_train.env.rewards import compute_rewards
from gmt_train.env.robot_model import ModelPool

STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS

try:  # the learner's interface; the environment works without rsl-rl installed too
    from rsl_rl.env import VecEnv as _VecEnvBase
except ImportError:  # pragma: no cover
    _VecEnvBase = object


@dataclass
class StepInfo:
    rewards: np.ndarray
    terms: dict[str, np.ndarray]
    dones: np.ndarray
    time_outs: np.ndarray
    fell: np.ndarray
    tracking_failed: np.ndarray


class TrackingEnv(_VecEnvBase):
    def __init__(self, motions: list[Motion], config: EnvConfig | None = None, device: str = "cpu"):
        self.cfg = config or EnvConfig()
        c = self.cfg
        self.rng = np.random.default_rng(c.seed)
        self.pool = ModelPool(c, self.rng)
        self.robot = self.pool.robot
        m = self.pool.base
        self.lib = MotionLib(motions, self.robot)
        self.sampler = AdaptiveSampler(self.lib.durations, c.sampling, self.rng)
        self._ref_tilt = self._reference_torso_tilt() if c.fall_tilt_over_reference_deg is not None else None
        self.num_envs = c.num_envs
        self.num_actions = 23
        self.device = device
        self.max_episode_length = int(round(c.episode_s / c.control_dt))
        self.default = get_preset("gmt").array("default_pos")
        self.action_scale, self.action_clip = 0.5, 10.0
        self.qadr, self.vadr = self.robot.qpos_adr, self.robot.dof_adr
        self.jrange = self.robot.joint_ranges
        mid, half = self.jrange.mean(axis=1), 0.5 * (self.jrange[:, 1] - self.jrange[:, 0])
        soft = c.rewards.joint_limit_soft * half
        self.soft_jrange = np.stack([mid - soft, mid + soft], axis=1)
        self.sens = self.pool.sensor_slices()
        # Per-variant privileged values as arrays, gathered by env each step (no per-env Python).
        variants = self.pool.variants
        self._variant_params = np.stack([v.params for v in variants])
        self._variant_strength = np.stack([np.concatenate([v.kp_scale, v.kd_scale]) for v in variants])
        self.nstate = mujoco.mj_stateSize(m, STATE_SPEC)
        self.nq, self.nv = m.nq, m.nv
        self.offsets = np.array(([1] if c.obs.next_frame else []) + c.obs.window_offsets())
        self.roller = rollout.Rollout(nthread=c.threads)
        self.datas = [mujoco.MjData(m) for _ in range(max(1, c.threads))]
        n = self.num_envs
        self.state = np.zeros((n, self.nstate))
        self.sensordata = np.zeros((n, m.nsensordata))
        self._ctrl = np.zeros((n, c.decimation, m.nu))
        self._out_state = np.zeros((n, c.decimation, self.nstate))
        self._out_sens = np.zeros((n, c.decimation, m.nsensordata))
        self.env_model = np.zeros(n, dtype=np.int64)
        self.sub = np.zeros(n, dtype=np.int64)
        self.clip = np.zeros(n, dtype=np.int64)
        self.t0 = np.zeros(n)  # motion time at episode start
        self.t_end = np.zeros(n)  # end of the sub-clip
        self.episode_length_buf = torch.zeros(n, dtype=torch.long)
        self.last_action = np.zeros((n, 23), dtype=np.float32)
        self.prev_action = np.zeros((n, 23), dtype=np.float32)
        self.prev_target = np.tile(self.default, (n, 1))
        self.prev_qd = np.zeros((n, 23))
        self.delay_steps = np.zeros(n, dtype=np.int64)
        self.next_push = np.zeros(n)
        self.max_key_err = np.zeros(n)
        self.history = np.zeros((n, c.obs.history, obs.PROPRIO_DIM), dtype=np.float32)
        self.episode_sums: dict[str, np.ndarray] = {}
        self.reset_envs(np.arange(n))
        self._obs = self._observations()

    def _reference_torso_tilt(self) -> np.ndarray:
        """The reference torso's tilt from vertical (rad) at every frame of the library, packed like
        its frames: forward kinematics once per frame at start-up (~5 µs a frame)."""
        torso = self.robot.model.body("torso_link").id
        return np.concatenate([tilt_angle(body_tables(self.robot, m)[1][:, torso]) for m in self.lib.motions])

    def _tilt_fell(self, torso_quat: np.ndarray) -> np.ndarray:
        """Past fall_tilt_deg, and (with fall_tilt_over_reference_deg) past the reference's tilt plus
        that margin too; the reference's tilt blended linearly between its two frames."""
        c = self.cfg
        up = quat.rotate(torso_quat, np.broadcast_to([0.0, 0.0, 1.0], (self.num_envs, 3)))
        over = up[:, 2] < np.cos(np.deg2rad(c.fall_tilt_deg))
        margin = c.fall_tilt_over_reference_deg
        if self._ref_tilt is None or margin is None or not over.any():
            return over
        i0, i1, a = self.lib.frame_index(self.clip, self.motion_time, loop=False)
        ref = self._ref_tilt[i0] + a * (self._ref_tilt[i1] - self._ref_tilt[i0])
        return over & (tilt_angle(torso_quat) > ref + np.deg2rad(margin))

    # -- state access ------------------------------------------------------------------------------

    @property
    def qpos(self) -> np.ndarray:
        return self.state[:, 1 : 1 + self.nq]

    @property
    def qvel(self) -> np.ndarray:
        return self.state[:, 1 + self.nq : 1 + self.nq + self.nv]

    def sensor(self, name: str) -> np.ndarray:
        return self.sensordata[:, self.sens[name]]

    def key_bodies(self) -> np.ndarray:
        return np.stack([self.sensor(f"kb_{k}") for k in self.robot_key_names()], axis=1)

    @staticmethod
    def robot_key_names() -> tuple[str, ...]:
        from gmt_play.robot.g1_data import KEY_BODY_NAMES

        return KEY_BODY_NAMES

    @property
    def motion_time(self) -> np.ndarray:
        return self.t0 + self.episode_length_buf.numpy() * self.cfg.control_dt

    # -- resets ---------------------------------------------------------------------------------------

    def reset_envs(self, ids: np.ndarray, sub: np.ndarray | None = None) -> None:
        """Reference state initialisation: each env starts on a sub-clip's first frame (sampled, or
        `sub` when given), with noise."""
        if len(ids) == 0:
            return
        c, r = self.cfg, self.cfg.randomization
        k = len(ids)
        cuts = self.sampler.cuts
        sub = self.sampler.sample(k) if sub is None else np.asarray(sub)
        if self.sampler.cuts != cuts:  # re-cut: running episodes move to the new piece they are in
            others = np.setdiff1d(np.arange(self.num_envs), ids)
            self.sub[others] = self.sampler.locate(self.clip[others], self.motion_time[others])
        self.sub[ids] = sub
        self.clip[ids] = self.sampler.clip[sub]
        self.t0[ids] = self.sampler.start[sub]
        self.t_end[ids] = np.minimum(self.sampler.end[sub], self.sampler.start[sub] + c.episode_s)
        self.env_model[ids] = self.rng.integers(0, len(self.pool.variants), k)
        s = self.lib.query(self.clip[ids], self.t0[ids], loop=False)
        st = np.zeros((k, self.nstate))
        qpos = st[:, 1 : 1 + self.nq]
        qvel = st[:, 1 + self.nq : 1 + self.nq + self.nv]
        qpos[:, :3] = s.root_pos
        qpos[:, :2] += self.rng.normal(scale=c.init_noise_root_xy, size=(k, 2))
        if r.terrain:
            qpos[:, 2] += r.terrain_height[1]  # bumps reach this high: start above them
        qpos[:, 3:7] = quat.normalize(s.root_quat_wxyz.astype(np.float64))
        joints = s.joint_pos + self.rng.normal(scale=c.init_noise_joint, size=(k, 23))
        qpos[:, self.qadr] = np.clip(joints, self.jrange[:, 0], self.jrange[:, 1])
        qvel[:, :3] = s.root_lin_vel
        qvel[:, 3:6] = quat.rotate_inv(qpos[:, 3:7], s.root_ang_vel)  # free joint: body-frame rates
        qvel[:, self.vadr] = s.joint_vel
        self.state[ids] = st
        self.episode_length_buf[torch.as_tensor(ids)] = 0
        self.last_action[ids] = 0.0
        self.prev_action[ids] = 0.0
        self.prev_target[ids] = qpos[:, self.qadr]
        self.prev_qd[ids] = s.joint_vel
        self.history[ids] = 0.0
        self.max_key_err[ids] = 0.0
        if r.action_delay:
            delay_s = self.rng.uniform(*r.action_delay_range, size=k)
            self.delay_steps[ids] = np.minimum(np.round(delay_s / c.physics_dt).astype(np.int64), c.decimation - 1)
        self.next_push[ids] = r.push_interval_s * self.rng.uniform(0.5, 1.5, size=k)
        self._refresh_sensors(ids)

    def restore_sampler(self, state: dict) -> bool:
        """Continue a checkpoint's Adaptive Sampling curriculum: every env restarts on a sub-clip drawn
        from it (the episodes begun at construction were drawn from a fresh one). False: not restored."""
        if not self.sampler.load_state_dict(state):
            return False
        self.reset_envs(np.arange(self.num_envs))
        self._obs = self._observations()
        return True

    def _refresh_sensors(self, ids: np.ndarray) -> None:
        """Sensors for freshly reset states: one kinematics pass per reset env (resets are a few a step)."""
        d = self.datas[0]
        for i in ids:
            m = self.pool.variants[self.env_model[i]].model
            mujoco.mj_setState(m, d, self.state[i], STATE_SPEC)
            mujoco.mj_forward(m, d)
            self.sensordata[i] = d.sensordata

    # -- stepping --------------------------------------------------------------------------------------

    def step(self, actions):
        a = actions.detach().cpu().numpy() if isinstance(actions, torch.Tensor) else np.asarray(actions)
        a = a.astype(np.float32)
        c = self.cfg
        target = self.default + self.action_scale * np.clip(a, -self.action_clip, self.action_clip)
        # Action delay: the first `delay` physics steps still see the previous target.
        delayed = np.arange(c.decimation)[None, :] < self.delay_steps[:, None]
        self._ctrl[:] = np.where(delayed[..., None], self.prev_target[:, None, :], target[:, None, :])
        models = [self.pool.variants[k].model for k in self.env_model]
        self.roller.rollout(models, self.datas, self.state, self._ctrl, nstep=c.decimation, state=self._out_state,
                            sensordata=self._out_sens, skip_checks=True)  # fmt: skip
        self.state[:] = self._out_state[:, -1]
        self.sensordata[:] = self._out_sens[:, -1]
        self.prev_target = target
        self.prev_action, self.last_action = self.last_action, a
        self.episode_length_buf += 1
        info = self._evaluate()
        self._push()
        done_ids = np.nonzero(info.dones)[0]
        if len(done_ids):
            completed = info.time_outs[done_ids]
            self.sampler.update(self.sub[done_ids], completed, self.max_key_err[done_ids])
            self.reset_envs(done_ids)
        self.prev_qd = self.qvel[:, self.vadr].copy()
        self._obs = self._observations()
        extras = {"time_outs": torch.from_numpy(info.time_outs), "log": self._log(info)}
        return self._obs, torch.from_numpy(info.rewards.astype(np.float32)), torch.from_numpy(info.dones), extras

    def _log(self, info: StepInfo) -> dict[str, float]:
        """Per-term rewards, episode outcomes, the randomisation in effect and the sampling distribution."""
        log = {f"/reward/{k}": float(v.mean()) for k, v in info.terms.items()}
        log["/episode/fall_rate"] = float(info.fell.mean())
        log["/episode/tracking_fail_rate"] = float(info.tracking_failed.mean())
        params = self._variant_params[self.env_model]
        for i, name in enumerate(
            ("base_mass_delta", "base_com_x", "base_com_y", "base_com_z", "friction", "gravity_z")
        ):
            log[f"/dr/{name}"] = float(params[:, i].mean())
        log["/dr/action_delay_steps"] = float(self.delay_steps.mean())
        if self.episode_length_buf[0] % 50 == 0:  # the distribution changes slowly; log it once a second
            st = self.sampler.stats()
            log["/sampling/entropy"] = st["entropy"]
            log["/sampling/mean_level"] = st["mean_level"]
            log["/sampling/mastered"] = float(st["mastered"])
        return log

    def _reference(self, offsets: np.ndarray | None = None):
        t = self.motion_time
        if offsets is None:
            return self.lib.query(self.clip, t, loop=False)
        return self.lib.query(self.clip, t[:, None] + self.cfg.control_dt * offsets[None, :], loop=False, reuse=True)

    def _evaluate(self) -> StepInfo:
        c = self.cfg
        ref = self._reference()
        q = self.qpos[:, self.qadr]
        qd = self.qvel[:, self.vadr]
        root_q = self.qpos[:, 3:7]
        keys = self.key_bodies()
        local = obs.local_key_bodies(keys, self.qpos[:, :3], root_q)
        ref_local = ref.key_body_pos_local()
        key_err = np.linalg.norm(local - ref_local, axis=-1)  # (N, 9)
        self.max_key_err = np.maximum(self.max_key_err, key_err.max(axis=1))
        foot_vel = np.stack([self.sensor("foot0_vel"), self.sensor("foot1_vel")], axis=1)
        foot_z = np.stack([self.sensor("foot0_pos")[:, 2], self.sensor("foot1_pos")[:, 2]], axis=1)
        contact = foot_z < 0.06 + (c.randomization.terrain_height[1] if c.randomization.terrain else 0.0)
        rewards, terms = compute_rewards(
            c.rewards, q=q, qd=qd, ref_q=ref.joint_pos, ref_qd=ref.joint_vel, root_quat=root_q, ref_root_quat=ref.root_quat_wxyz,
            height=self.qpos[:, 2], ref_height=ref.root_pos[:, 2], lin_vel=self.qvel[:, :3], ref_lin_vel=ref.root_lin_vel,
            key_sq_err=(key_err**2).mean(axis=1), foot_speed=np.linalg.norm(foot_vel[..., :2], axis=-1), contact=contact,
            qdd=(qd - self.prev_qd) / c.control_dt, action=self.last_action, prev_action=self.prev_action,
            q_soft_limits=self.soft_jrange, root_xy=self.qpos[:, :2], ref_root_xy=ref.root_pos[:, :2],
        )  # fmt: skip
        fell = (self.qpos[:, 2] < c.fall_height) | self._tilt_fell(self.sensor("torso_quat"))
        fell |= ~np.all(np.isfinite(self.state), axis=1)
        tracking_failed = key_err.max(axis=1) > self.sampler.thresholds(self.sub)
        if c.max_root_drift > 0:
            tracking_failed |= np.linalg.norm(self.qpos[:, :2] - ref.root_pos[:, :2], axis=1) > c.max_root_drift
        steps = self.episode_length_buf.numpy()
        time_outs = (self.motion_time >= self.t_end - 1e-6) | (steps >= self.max_episode_length)
        dones = fell | tracking_failed | time_outs
        time_outs &= ~(fell | tracking_failed)
        for k, v in terms.items():
            self.episode_sums[k] = v
        if np.any(~np.isfinite(self.state)):
            self.state[~np.all(np.isfinite(self.state), axis=1)] = 0.0  # reset below replaces them
        return StepInfo(rewards, terms, dones, time_outs, fell, tracking_failed)

    def _push(self) -> None:
        r = self.cfg.randomization
        if not r.push:
            return
        t = self.episode_length_buf.numpy() * self.cfg.control_dt
        due = np.nonzero(t >= self.next_push)[0]
        if len(due):
            speed = self.rng.uniform(*r.push_velocity, size=len(due))
            ang = self.rng.uniform(0, 2 * np.pi, size=len(due))
            self.state[due, 1 + self.nq] += speed * np.cos(ang)
            self.state[due, 2 + self.nq] += speed * np.sin(ang)
            self.next_push[due] = t[due] + r.push_interval_s * self.rng.uniform(0.5, 1.5, size=len(due))

    # -- observations ----------------------------------------------------------------------------------

    def _observations(self):
        from tensordict import TensorDict

        q = self.qpos[:, self.qadr]
        qd = self.qvel[:, self.vadr]
        prop = obs.proprio(self.sensor("imu_ang_vel"), self.sensor("imu_quat"), q, self.default, qd,
                           self.last_action).astype(np.float32)  # fmt: skip
        targets = np.zeros((self.num_envs, 0), np.float32)
        if len(self.offsets):
            targets = obs.motion_targets(self._reference(self.offsets)).reshape(self.num_envs, -1).astype(np.float32)
        root_q = self.qpos[:, 3:7]
        local = obs.local_key_bodies(self.key_bodies(), self.qpos[:, :3], root_q).reshape(self.num_envs, -1)
        foot_z = np.stack([self.sensor("foot0_pos")[:, 2], self.sensor("foot1_pos")[:, 2]], axis=1)
        privileged = obs.privileged(root_q, self.qvel[:, :3], self.qpos[:, 2:3], local, foot_z,
                                    self._variant_params[self.env_model],
                                    self._variant_strength[self.env_model]).astype(np.float32)  # fmt: skip
        history = self.history.reshape(self.num_envs, -1)
        student = np.concatenate([prop, history, targets], axis=1)
        teacher = np.concatenate([prop, privileged, targets], axis=1)
        # GMT's convention: this step's proprio joins the history after the policy has seen it.
        self.history[:, :-1] = self.history[:, 1:]
        self.history[:, -1] = prop
        t_teacher = torch.from_numpy(teacher)
        return TensorDict(
            {"teacher": t_teacher, "critic": t_teacher, "student": torch.from_numpy(student)},
            batch_size=[self.num_envs],
        )

    def get_observations(self):
        return self._obs

    @property
    def obs_sizes(self) -> dict[str, int]:
        return {k: int(v.shape[1]) for k, v in self._obs.items()}
