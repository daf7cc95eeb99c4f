"""Run one policy over many clips in worker processes; each worker loads the policy once."""

from __future__ import annotations

import multiprocessing as mp
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, fields, replace

import numpy as np

from gmt_play.sim.options import Push, SimOptions


@dataclass
class EvalJob:
    index: int
    motion: str | None  # motion file; None for a policy's baked motion
    options: SimOptions
    label: str = ""  # sweep setting, e.g. "friction=0.3"
    name: str | None = None  # the clip's name in the report (a manifest's); None: the motion's own
    steps: bool = False  # also return every step's gating and motion features (gmt-play atlas)
    physics_dt: float | None = None  # physics step instead of the policy's own; the control period is kept
    robot_xml: str | None = None  # robot MJCF for this job instead of the setup's
    # analyse(episode, simulator, probe) -> dict, kept as ClipResult.extra; the run then records every
    # physics step's torques, joint velocities and foot contact forces (PhysicsProbe). Module-level
    # functions only: jobs travel to worker processes by pickle.
    analyse: Callable | None = None


@dataclass
class EvalSetup:
    policy: str
    config: str | None = None
    spec: str | None = None
    robot_xml: str | None = None
    fps: float | None = None


@dataclass
class ClipResult:
    index: int
    motion: str
    label: str
    summary: dict
    series: dict = field(default_factory=dict)  # per-step arrays for plots (downsampled)
    error: str = ""  # why the clip could not be loaded or run; "" when it ran (fell or not)
    extra: dict = field(default_factory=dict)  # what the job's `analyse` returned


_WORKER: dict = {}


def _init(setup: EvalSetup) -> None:
    from gmt_play.policy.load import load_policy

    loaded = load_policy(setup.policy, setup.config, setup.spec)
    _WORKER.update(setup=setup, loaded=loaded, robot_xml=setup.robot_xml)


def run_job(job: EvalJob) -> ClipResult:
    from gmt_play.sim.loop import build_robot
    from gmt_play.sim.outputs import episode_errors, episode_summary
    from gmt_play.sim.setup import reference_for

    setup: EvalSetup = _WORKER["setup"]
    loaded = _job_policy(_WORKER["loaded"], job)
    robot = build_robot(loaded, job.robot_xml or setup.robot_xml)  # fresh model: randomisation edits it
    stage = "load"
    probe = None
    try:
        reference, name = reference_for(loaded, robot, job.motion, setup.fps)
        name = job.name or name
        stage = "run"
        sim = _simulator_class(job.options)(loaded, reference, robot, job.options)
        if job.analyse is None:
            ep = sim.run()
        else:
            with PhysicsProbe(sim) as probe:
                ep = sim.run(callback=probe.after_step)
    except Exception as err:  # a broken clip is a result, not a crash of the whole evaluation
        name = job.motion or "baked motion"
        summary = {"success": 0.0, "completion": 0.0, "reason": f"error: {err}", "steps": 0}
        return ClipResult(job.index, name, job.label, summary, error=f"could not {stage}: {err}")
    summary = episode_summary(ep, sim)
    series = {}
    if ep.records:
        errs = episode_errors(ep, sim)
        stride = max(1, len(ep.records) // 500)
        series = {
            "time": ep.stack("time")[::stride].tolist(),
            "E_mpkpe": errs.E_mpkpe[::stride].tolist(),
            "E_mpjpe": errs.E_mpjpe[::stride].tolist(),
        }
        if ep.records[0].gating is not None:
            g = ep.stack("gating")
            series["gating"] = g[::stride].tolist()
            # Which expert carries the clip, and how often each one is the strongest (model cards).
            summary["gating_mean"] = g.mean(axis=0).tolist()
            summary["gating_top_share"] = (np.bincount(g.argmax(axis=1), minlength=g.shape[1]) / len(g)).tolist()
    if job.steps and ep.records:
        from gmt_play.evaluation.atlas import step_features

        series["steps"] = step_features(ep, sim)
    extra = {}
    if job.analyse is not None:
        try:
            extra = job.analyse(ep, sim, probe)
        except Exception as err:
            return ClipResult(job.index, name, job.label, summary, series, error=f"could not analyse: {err!r}")
    return ClipResult(job.index, name, job.label, summary, series, extra=extra)


# --- settings applied around the simulator: physics step, PD gains, sensor noise ---------------


@dataclass
class RunOptions(SimOptions):
    """SimOptions plus what the runner sets around the simulator (apply_setting's kp, kd and noise)."""

    kp_scale: float = 1.0  # every joint's PD stiffness times this
    kd_scale: float = 1.0  # every joint's PD damping times this
    sensor_noise: float = 0.0  # observation noise, in multiples of SENSOR_NOISE (uniform, ± that bound)


# Uniform noise bounds at sensor_noise = 1: mjlab's G1 tracking training noise (joint positions ±0.01
# rad, joint velocities ±0.5 rad/s, IMU gyro ±0.2 rad/s, IMU linear velocity ±0.5 m/s) and a rotation
# of the IMU orientation by up to ±0.05 rad about each axis.
SENSOR_NOISE = {"joint_pos": 0.01, "joint_vel": 0.5, "imu_gyro": 0.2, "imu_lin_vel": 0.5, "imu_quat": 0.05}


def _job_policy(loaded, job: EvalJob):
    """The worker's policy, with the job's physics step and PD gain scales in its config (a copy)."""
    o = job.options
    kp, kd = getattr(o, "kp_scale", 1.0), getattr(o, "kd_scale", 1.0)
    if job.physics_dt is None and kp == 1.0 and kd == 1.0:
        return loaded
    cfg = loaded.config
    changes: dict = {}
    if job.physics_dt is not None:
        decimation = int(round(cfg.control_dt / job.physics_dt))
        if decimation < 1 or abs(decimation * job.physics_dt - cfg.control_dt) > 1e-9:
            raise ValueError(
                f"physics_dt {job.physics_dt:g} s does not divide the policy's control period {cfg.control_dt:g} s"
            )
        changes.update(physics_dt=float(job.physics_dt), decimation=decimation)
    if kp != 1.0:
        changes["kp"] = [float(v) * kp for v in cfg.kp]
    if kd != 1.0:
        changes["kd"] = [float(v) * kd for v in cfg.kd]
    return replace(loaded, config=replace(cfg, **changes))


_NOISY: list = []  # the noisy simulator class, made once per process (the loop is imported on use)


def _simulator_class(options: SimOptions):
    from gmt_play.sim.loop import Simulator

    if getattr(options, "sensor_noise", 0.0) <= 0.0:
        return Simulator
    if not _NOISY:

        class NoisySimulator(Simulator):
            """Adds uniform noise to what the observation reads of the robot's sensors (joint encoders,
            IMU); the state, the records and the metrics stay exact."""

            def _context(self, qpos, qvel):
                ctx = super()._context(qpos, qvel)
                rng = self.__dict__.setdefault("_noise_rng", np.random.default_rng(self.options.seed + 7919))
                level = float(getattr(self.options, "sensor_noise", 0.0))
                b = {k: v * level for k, v in SENSOR_NOISE.items()}
                # New arrays, never in place: the IMU readings may be views of MuJoCo's sensor data.
                ctx.joint_pos = ctx.joint_pos + rng.uniform(-b["joint_pos"], b["joint_pos"], ctx.joint_pos.shape)
                ctx.joint_vel = ctx.joint_vel + rng.uniform(-b["joint_vel"], b["joint_vel"], ctx.joint_vel.shape)
                ctx.imu_gyro = ctx.imu_gyro + rng.uniform(-b["imu_gyro"], b["imu_gyro"], 3)
                ctx.imu_lin_vel = ctx.imu_lin_vel + rng.uniform(-b["imu_lin_vel"], b["imu_lin_vel"], 3)
                ctx.imu_quat = _rotate_small(ctx.imu_quat, rng.uniform(-b["imu_quat"], b["imu_quat"], 3))
                return ctx

        _NOISY.append(NoisySimulator)
    return _NOISY[0]


def _rotate_small(q: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    """The w,x,y,z quaternion q turned by the rotation vector `rotvec` (radians, world frame)."""
    from gmt_play import quat

    return quat.normalize(quat.mul(quat.from_axis_angle(np.asarray(rotvec, dtype=np.float64)), np.asarray(q)))


# --- per-physics-step signals ---------------------------------------------------------------------

# Sensor types whose evaluation makes MuJoCo compute cfrc_ext (contact wrenches per body) every step.
_CFRC_SENSORS = ("ACCELEROMETER", "FORCE", "TORQUE", "FRAMELINACC", "FRAMEANGACC")
FOOT_BODIES = ("left_ankle_roll_link", "right_ankle_roll_link")


class PhysicsProbe:
    """Every physics step's applied joint torque (qfrc_actuator, after every force limit), joint
    velocity and foot contact force (norm of the contact force on each ankle-roll link), in the
    simulator's joint order.

    The loop steps physics inside MuJoCo (mj_step with nstep), so this reads MuJoCo's control callback,
    which runs at every physics step before the actuation stage: the torques and contact forces there
    are the previous physics step's (the values of the reset's forward pass are skipped, the final step's
    are read at the end), the velocities the current state. On a model without a sensor that makes MuJoCo
    compute contact wrenches every step, foot forces are read once per control step instead
    (`force_per_physics_step` False). Use as a context manager around `sim.run(callback=probe.after_step)`.
    """

    def __init__(self, sim):
        import mujoco

        self.sim = sim
        m, d = sim.model, sim.data
        self._mujoco = mujoco
        self._vadr = np.asarray(sim.vadr, dtype=np.intp)
        self._feet = np.array([m.body(b).id for b in FOOT_BODIES], dtype=np.intp)
        # Views made once: each MjData attribute access builds a new array object.
        self._qfrc, self._qvel, self._cfrc = d.qfrc_actuator, d.qvel, d.cfrc_ext
        kinds = {int(getattr(mujoco.mjtSensor, f"mjSENS_{k}")) for k in _CFRC_SENSORS}
        self.force_per_physics_step = any(int(t) in kinds for t in m.sensor_type)
        self.torque: list[np.ndarray] = []
        self.qvel: list[np.ndarray] = []
        self.foot_force: list[np.ndarray] = []
        self._start_time = float(d.time)
        self._previous = None

    @property
    def physics_dt(self) -> float:
        return float(self.sim.model.opt.timestep)

    def _control(self, m, d) -> None:
        self.qvel.append(self._qvel.take(self._vadr))
        if d.time > self._start_time:
            self.torque.append(self._qfrc.take(self._vadr))
            if self.force_per_physics_step:
                self.foot_force.append(self._foot_forces())

    def _foot_forces(self) -> np.ndarray:
        f = self._cfrc.take(self._feet, axis=0)[:, 3:6]
        return np.sqrt((f * f).sum(axis=1))

    def after_step(self, sim, rec) -> None:
        """Simulator.run's callback: the control-rate foot forces where the model gives no per-step ones."""
        if not self.force_per_physics_step:
            self._mujoco.mj_rnePostConstraint(sim.model, sim.data)
            self.foot_force.append(self._foot_forces())

    def __enter__(self) -> PhysicsProbe:
        self._previous = self._mujoco.get_mjcb_control()
        self._mujoco.set_mjcb_control(self._control)
        return self

    def __exit__(self, *exc) -> None:
        self._mujoco.set_mjcb_control(self._previous)
        if self.qvel:  # the last physics step's torque and force, which no callback saw
            self.torque.append(self._qfrc.take(self._vadr))
            if self.force_per_physics_step:
                self.foot_force.append(self._foot_forces())

    def arrays(self) -> dict[str, np.ndarray]:
        """torque (N, J), qvel (N, J), foot_force (N or control steps, 2), as arrays."""
        j = len(self._vadr)
        return {
            "torque": np.array(self.torque).reshape(-1, j),
            "qvel": np.array(self.qvel).reshape(-1, j),
            "foot_force": np.array(self.foot_force).reshape(-1, 2),
        }


def run_jobs(
    setup: EvalSetup,
    jobs: list[EvalJob],
    workers: int = 1,
    progress: bool | Callable[[ClipResult, int, int], None] = True,
) -> list[ClipResult]:
    """Run all jobs; workers > 1 uses separate processes (spawned: MuJoCo and onnxruntime are not fork-safe).
    `progress`: True prints a line per job, False nothing; a callable gets (result, done, total) instead."""
    results: list[ClipResult] = []
    start = time.perf_counter()

    def report(r: ClipResult) -> None:
        results.append(r)
        if callable(progress):
            progress(r, len(results), len(jobs))
            return
        if not progress:
            return
        done = len(results)
        el = time.perf_counter() - start
        rate = done / el * 60
        eta = (len(jobs) - done) / max(done / el, 1e-9)
        status = "ok" if r.summary.get("success") else f"FAIL ({r.summary.get('reason')})"
        err = r.summary.get("E_mpkpe", float("nan"))
        label = f" [{r.label}]" if r.label else ""
        print(
            f"[{done}/{len(jobs)}] {r.motion}{label}: {status}, E_mpkpe {err:.1f} mm | "
            f"{rate:.1f} clips/min | ETA {eta:.0f} s",
            file=sys.stderr,
            flush=True,
        )

    if workers <= 1:
        _init(setup)
        for j in jobs:
            report(run_job(j))
    else:
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init, initargs=(setup,)) as ex:
            for fut in as_completed([ex.submit(run_job, j) for j in jobs]):
                report(fut.result())
    return sorted(results, key=lambda r: r.index)


# --- sweeps ------------------------------------------------------------------------------------

SWEEP_KEYS = {"friction", "mass", "delay", "push", "motor", "kp", "kd", "noise"}


def parse_sweep(items: list[str]) -> dict[str, np.ndarray]:
    """`name=start:stop:count` -> values; names: friction, mass, delay, push, motor, kp, kd, noise."""
    out = {}
    for it in items:
        try:
            name, rng = it.split("=", 1)
            start, stop, count = rng.split(":")
            values = np.linspace(float(start), float(stop), int(count))
        except ValueError:
            raise ValueError(f"--sweep {it!r}: expected name=start:stop:count, e.g. friction=0.3:1.2:4") from None
        if name not in SWEEP_KEYS:
            raise ValueError(f"--sweep {it!r}: unknown parameter {name!r}; known: {sorted(SWEEP_KEYS)}")
        out[name] = values
    return out


def apply_setting(options: SimOptions, name: str, value: float) -> SimOptions:
    if name == "friction":
        return replace(options, friction=float(value))
    if name == "mass":
        return replace(options, mass_delta=float(value))
    if name == "delay":
        return replace(options, action_delay=float(value))
    if name == "motor":
        return replace(options, motor_strength=float(value))
    if name == "kp":  # PD stiffness scale
        return replace(_run_options(options), kp_scale=float(value))
    if name == "kd":  # PD damping scale
        return replace(_run_options(options), kd_scale=float(value))
    if name == "noise":  # sensor noise, multiples of SENSOR_NOISE
        return replace(_run_options(options), sensor_noise=float(value))
    # push: one push of this speed, sideways, 1 s into the clip
    return replace(options, pushes=[Push(time=1.0, velocity=(0.0, float(value), 0.0))] if value > 0 else [])


def _run_options(options: SimOptions) -> RunOptions:
    """The options as RunOptions (a copy when they are plain SimOptions)."""
    if isinstance(options, RunOptions):
        return options
    return RunOptions(**{f.name: getattr(options, f.name) for f in fields(SimOptions)})
