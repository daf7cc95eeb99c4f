"""One playground session: a simulation (or kinematic playback) in its own thread, paced to real
time × speed, driven by commands, publishing a state message per control step.

Faults: an exception in a step (a policy whose forward pass raises, a simulation that breaks) ends
the run with status "failed" and the reason ("policy error: ..."), which the state and the stream
carry; the session lives on. Play, step, reset and start-here then try one step at once and raise
`SessionFailed` with the reason while the fault stays; choosing another policy clears it.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import queue
import re
import threading
import time
import uuid
from dataclasses import dataclass, field

import numpy as np

from gmt_play import quat
from gmt_play.motion.library import MotionState
from gmt_play.robot.robot import load_robot
from gmt_play.server.catalog import hide_paths, unrunnable_reason
from gmt_play.server.live_reference import LiveReference
from gmt_play.server.run_log import RunInfo, RunLog, StepMetrics, planned_steps, step_metrics
from gmt_play.server.scene import SessionScene
from gmt_play.sim.loop import Episode, Simulator, StepRecord, build_robot
from gmt_play.sim.options import SimOptions

HISTORY_STEPS = 3000  # 60 s at 50 Hz: what the CSV / rerun downloads hold
MESSAGE_BACKLOG = 500  # stream messages kept for clients that fall behind (then they skip ahead)
KINEMATIC_DT = 0.02
# viser flushes scene updates to browsers at about 30 Hz whatever we send, so drawing every control
# step (50 Hz) would only burn CPU; the state stream stays at the control rate.
VIEW_HZ = 30.0
COMMAND_TIMEOUT_S = 10.0  # how long a command waits for the session thread
# A policy switch loads a policy file and maybe its runtime (torch takes seconds to import, a minute
# on a loaded machine): a start-up, not a stuck session.
LOAD_TIMEOUT_S = 60.0
REASON_CHARS = 300

log = logging.getLogger("gmt_play.server")


class SessionFailed(ValueError):
    """A step of the session raised, and still does: the message is the reason, for the user."""


class PolicyError(RuntimeError):
    """The policy's forward pass raised (told apart from the simulation's own errors)."""


class _GuardedPolicy:
    """The loaded policy, whose exceptions come out as PolicyError; everything else passes through."""

    def __init__(self, policy):
        self._policy = policy

    def __call__(self, *args, **kwargs):
        try:
            return self._policy(*args, **kwargs)
        except Exception as err:
            raise PolicyError(_short(err)) from err

    def __getattr__(self, name):
        return getattr(self._policy, name)


def _short(err: BaseException) -> str:
    """One line of an exception: TorchScript puts the real error on the last of many lines."""
    lines = [ln.strip() for ln in str(err).splitlines() if ln.strip()]
    text = lines[-1] if lines else ""
    if not re.match(r"^[\w.]*(Error|Exception)\b", text):
        text = f"{type(err).__name__}: {text}" if text else type(err).__name__
    return text[:REASON_CHARS]


def command_timeout(action: str) -> float:
    """How long a command may keep the session thread busy before its caller gives up."""
    return LOAD_TIMEOUT_S if action == "policy" else COMMAND_TIMEOUT_S


def route_mujoco_warnings() -> None:
    """MuJoCo's own warning handler appends to MUJOCO_LOG.TXT in the working directory: a session
    that diverges (a policy gone unstable) would write outside the data folder, once per warning.
    The server's log gets them instead. Process-wide and idempotent."""
    import mujoco

    if getattr(mujoco.get_mju_user_warning(), "_gmt_play", False):
        return

    def warn(message: str) -> None:
        log.warning("mujoco: %s", message.strip())

    warn._gmt_play = True
    mujoco.set_mju_user_warning(warn)


def json_safe(value):
    """`value` with every NaN or infinity as None: JSON has no such numbers, and one of them in a
    state would make every later state request fail."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return json_safe(value.item())
    return value


@dataclass
class Command:
    action: str
    args: dict = field(default_factory=dict)
    done: threading.Event = field(default_factory=threading.Event)
    error: Exception | None = None


class PlaygroundSession:
    """Created by the SessionManager; everything that touches MuJoCo runs on the session thread."""

    def __init__(self, catalog, motion_id: str, policy_id: str | None, owner: str | None = None,
                 view_port: int = 0, direct_view: bool = True, on_message=None, on_upload=None,
                 upload_limit: int = 50 * 2**20):  # fmt: skip
        self.id = owner or uuid.uuid4().hex
        self.catalog = catalog
        self.created = time.time()
        self.last_seen = time.time()
        self.stream_clients = 0
        self.commands: queue.Queue[Command] = queue.Queue()
        self.messages: collections.deque[tuple[int, str]] = collections.deque(maxlen=MESSAGE_BACKLOG)
        self.records: collections.deque[StepRecord] = collections.deque(maxlen=HISTORY_STEPS)
        self.metric_rows: collections.deque[dict] = collections.deque(maxlen=HISTORY_STEPS)
        self.seq = 0
        self.new_message = threading.Condition()
        self.playing = True
        self.speed = 1.0
        self.status = "running"
        self.reason: str | None = None
        self.rtf = 0.0
        self.random_push = 0.0
        self.random_push_interval = 2.0
        self.queue_ids: list[str] = []
        self.auto_reset = False  # restart from the beginning after a fall instead of pausing
        self.fault: str | None = None  # why the last step raised; None while steps work
        self._died: str | None = None  # why the session thread stopped, when it stopped by itself
        self._rng = np.random.default_rng()
        self._stop = threading.Event()
        self._closed = False
        self.sim: Simulator | None = None
        self.policy_entry = None
        self.scene: SessionScene | None = None
        self._last_draw = 0.0
        self.view_port, self.direct_view = view_port, direct_view
        self.on_message = on_message  # called with (seq, json text) for every published message
        self.on_upload = on_upload  # (name, bytes) -> None: hands a 3D-view upload to the API process
        self.upload_limit = upload_limit
        route_mujoco_warnings()
        self._setup(motion_id, policy_id)
        self._start_run(0.0)  # the thread starts it again at its first reset; summary() works meanwhile
        self._thread = threading.Thread(target=self._run, name=f"session-{self.id[:6]}", daemon=True)
        self._thread.start()

    # -- set-up (also used when switching policies) -----------------------------------------------

    def _setup(self, motion_id: str, policy_id: str | None) -> None:
        from gmt_play.policy.load import load_policy

        # Everything that can fail comes before the first assignment: a policy that cannot run leaves
        # the running one (and what the page shows of it, such as the gating panel) as it was.
        entry, motion = self.catalog.get_motion(motion_id, self.id)
        loaded, policy_entry = None, None
        if policy_id is not None:
            policy_entry = self.catalog.get_policy(policy_id, self.id)
            loaded = load_policy(policy_entry.path, config=policy_entry.config)
            if loaded.kind == "mjlab":
                raise ValueError(unrunnable_reason(loaded.kind))
            loaded.policy = _GuardedPolicy(loaded.policy)
            robot = build_robot(loaded)
        else:
            robot = load_robot("g1_23dof")
        self.policy_entry = policy_entry
        if self.scene is None or self.scene.robot.variant != robot.variant:
            old, self.scene = self.scene, SessionScene(robot, f"gmt-play · {self.id[:6]}", self.view_port)
            self.scene.upload_button.on_upload(self._on_view_upload)
            if old is not None:
                old.close()
        self.robot = robot  # same joint layout as the scene's robot: the scene draws this robot's qpos
        self.motion_ids = [motion_id]
        self.reference = LiveReference([motion], robot)
        self.sim = None if loaded is None else Simulator(loaded, self.reference.policy_view(), robot, SimOptions())
        self.motion_entry = entry
        self.latest = {}  # no stale errors or gating from a previous policy
        self.motion_time = 0.0
        self.step_count = 0
        self.reason = None
        self.status = "running"
        self.fault = None

    def _on_view_upload(self, _event) -> None:
        f = self.scene.upload_button.value
        self.handle_view_upload(f.name, f.content)

    def handle_view_upload(self, name: str, content: bytes) -> None:
        """viser's thread: validate and store the file, then switch to it (never touching MuJoCo here)."""
        self.scene.upload_status.content = f"checking *{name}* …"
        if self.on_upload is not None:  # a session process: the API process owns the catalog
            self.on_upload(name, content)
            return
        from gmt_play.server.catalog import UploadError

        try:
            entry = self.catalog.upload_motion(self.id, name, content, self.upload_limit)
        except UploadError as err:
            self.scene.upload_status.content = f"**upload failed:** {err}"
            return
        self.commands.put(Command("motion", {"motion_id": entry.id, "blend": 1.0}))
        self.scene.upload_status.content = f"uploaded *{entry.name}*: playing it"

    @property
    def mode(self) -> str:
        return "sim" if self.sim is not None else "kinematic"

    @property
    def control_dt(self) -> float:
        return self.sim.control_dt if self.sim is not None else KINEMATIC_DT

    # -- commands (called from API threads) -----------------------------------------------------------

    @property
    def ended(self) -> str | None:
        """Why the session cannot go on (its thread is gone), or None while it can."""
        if self._closed:
            return None
        if self._died is None and not self._thread.is_alive():
            self._died = "the session thread stopped"
        return self._died

    def command(self, action: str, timeout: float | None = None, **args) -> None:
        """Queue a command for the session thread and wait for it (`timeout`: `command_timeout`);
        raises ValueError on failure (SessionFailed when the session's steps still raise),
        TimeoutError when it does not answer."""
        timeout = command_timeout(action) if timeout is None else timeout
        self.last_seen = time.time()
        if self.ended:
            raise SessionFailed(f"the session has ended: {self.ended}")
        cmd = Command(action, args)
        self.commands.put(cmd)
        if not cmd.done.wait(timeout):
            raise TimeoutError(f"the session did not answer {action!r} within {timeout:g} s")
        if isinstance(cmd.error, SessionFailed):
            raise SessionFailed(str(cmd.error))
        if cmd.error is not None:
            raise ValueError(str(cmd.error.args[0]) if isinstance(cmd.error, KeyError) else str(cmd.error))

    def _handle(self, cmd: Command) -> None:
        a, args = cmd.action, cmd.args
        faulted = self.fault is not None
        if a == "play":
            if self.status != "running":  # after a fall, a fault or the end: start over on the clip
                self.reference.restart()
                self._reset(0.0)
            self._retry(faulted)
            self.playing = True
        elif a == "pause":
            self.playing = False
        elif a == "step":
            self.playing = False
            if faulted:  # a failed step is not skipped: play or reset try it again
                raise SessionFailed(self.fault)
            self._advance_guarded()
        elif a == "reset":
            self.reference.restart()
            self._reset(0.0)
            self._retry(faulted)
            self.playing = True
        elif a == "seek":  # scrub while paused: move the reference (ghost) only
            self.playing = False
            self.motion_time = self.reference.time_at_clip_time(float(args["time"]), self.motion_time)
            self._draw()
        elif a == "start_here":
            self._reset(self.motion_time)
            self._retry(faulted)
            self.playing = True
        elif a == "speed":
            self.speed = float(np.clip(args["value"], 0.1, 2.0))
        elif a == "loop":
            self.reference.loop = bool(args["value"])
        elif a == "push":
            self._push(float(args.get("direction", 0.0)), float(args.get("strength", 0.5)))
        elif a == "random_push":
            self.random_push = float(args.get("strength", 0.0))
            self.random_push_interval = float(args.get("interval", 2.0))
            self._next_push = self.motion_time + self.random_push_interval
        elif a == "motion":
            self._switch(args["motion_id"], float(args.get("blend", 1.0)))
        elif a == "queue":
            for mid in args["motion_ids"]:
                self.catalog.get_motion(mid, self.id)  # validate now
            self.queue_ids = list(args["motion_ids"])
        elif a == "override":
            names = self.robot.joint_names
            joints = {}
            for name, v in args.get("joints", {}).items():
                if name not in names:
                    raise ValueError(f"override: unknown joint {name!r}")
                joints[names.index(name)] = float(v)
            self.reference.set_override(joints, float(args.get("weight", 1.0)))
        elif a == "heading":
            self.reference.set_heading(float(args["degrees"]))
        elif a == "upload_status":
            self.scene.upload_status.content = str(args.get("text", ""))
        elif a == "auto_reset":
            self.auto_reset = bool(args["value"])
        elif a == "camera":
            self.scene.set_follow(bool(args.get("follow", True)))
        elif a == "ghost":
            self.scene.set_ghost_visible(bool(args.get("visible", True)))
        elif a == "policy":
            pid = args.get("policy_id")
            self._setup(self.motion_entry.id, pid)
            self._reset(0.0)
        else:
            raise ValueError(f"unknown action {a!r}")

    # -- faults --------------------------------------------------------------------------------------

    def _retry(self, faulted: bool) -> None:
        """After a fault, one step now: the caller hears at once (SessionFailed) whether it still fails."""
        if faulted:
            self.playing = False
            self._advance_guarded()

    def _advance_guarded(self) -> None:
        """One step; an exception ends the run as failed, with the reason, instead of the thread."""
        try:
            self._advance()
        except Exception as err:
            raise self._fail(err) from None

    def _fail(self, err: Exception) -> SessionFailed:
        """Record a step that raised: the state and the stream say why; the caller raises the result."""
        what = "policy error" if isinstance(err, PolicyError) else "session error"
        detail = str(err) if isinstance(err, PolicyError) else _short(err)
        reason = hide_paths(f"{what}: {detail}")
        new = reason != self.fault  # a fault that repeats (a broken view) is logged and published once
        self.fault, self.status, self.reason, self.playing = reason, "failed", reason, False
        if new:
            log.error("session %s: %s", self.id[:6], reason, exc_info=err)
            try:
                self._publish(None)
            except Exception:  # the fault may be in what a message reads; the state still says it
                log.exception("session %s: could not publish the fault", self.id[:6])
        return SessionFailed(reason)

    # -- simulation ----------------------------------------------------------------------------------

    def _reset(self, start_time: float, new_run: bool = True) -> None:
        self._rtf_reset = True
        self.motion_time = float(start_time)
        self.status, self.reason, self.fault = "running", None, None
        if self.sim is not None:
            self.sim.reset(start_time=self.motion_time)
        if new_run:
            self._start_run(self.motion_time)
        self._next_push = self.motion_time + self.random_push_interval
        self._draw()

    def _start_run(self, start_time: float) -> None:
        """A new run (summary and per-step log) from `start_time` on the current clip."""
        ref = self.reference
        clip_t = ref.clip_time(start_time)
        info = RunInfo(
            mode=self.mode, policy=None if self.policy_entry is None else self.policy_entry.name,
            joint_names=tuple(self.sim.cfg.joint_names if self.sim is not None else self.robot.joint_names),
            key_body_names=tuple(self.robot.key_body_names), control_dt=self.control_dt,
            start_motion_time=float(start_time), start_clip_time=clip_t,
        )  # fmt: skip
        run = RunLog(info)
        run.begin_motion(self.motion_entry.name, planned_steps(self._clip_duration() - clip_t, self.control_dt))
        self.run = run

    def _clip_duration(self) -> float:
        return float(self.reference.lib.durations[self.reference.segment.clip])

    def _robot_state(self) -> MotionState:
        """The robot's current pose as a one-frame MotionState (for blends on motion switches)."""
        if self.sim is None:
            return self.reference.state(np.array([self.motion_time]))
        d = self.sim.data
        z3 = np.zeros((1, 3))
        return MotionState(
            root_pos=d.qpos[None, :3].copy(), root_quat_wxyz=d.qpos[None, 3:7].copy(),
            joint_pos=d.qpos[self.sim.qadr][None].copy(), root_lin_vel=z3, root_ang_vel=z3,
            joint_vel=np.zeros((1, len(self.sim.qadr))), key_body_pos=self.robot.key_body_positions(d)[None],
        )  # fmt: skip

    def _switch(self, motion_id: str, blend: float) -> None:
        entry, motion = self.catalog.get_motion(motion_id, self.id)
        if motion_id not in self.motion_ids:
            self.motion_ids.append(motion_id)
            self.reference.add_motion(motion)
        self.reference.switch(self.motion_ids.index(motion_id), self.motion_time, self._robot_state(), blend)
        self.motion_entry = entry
        self.run.begin_motion(entry.name, planned_steps(self._clip_duration(), self.control_dt))

    def _push(self, direction_deg: float, strength: float) -> None:
        if self.sim is None:
            return
        a = np.deg2rad(direction_deg)
        self.sim.push([strength * np.cos(a), strength * np.sin(a), 0.0])

    def _advance(self) -> None:
        """One control step: simulation or kinematic playback, then draw and publish."""
        if self.status != "running":
            return
        clip_end = self.reference.duration
        if self.motion_time >= clip_end - 1e-9 and self.queue_ids:
            self._switch(self.queue_ids.pop(0), 1.0)
        elif self.motion_time >= clip_end - 1e-9 and not self.reference.loop:
            self.status, self.reason, self.playing = "finished", "end of motion", False
            self._publish(None)
            return
        if self.sim is None:
            self.motion_time += KINEMATIC_DT
            self.step_count += 1
            self._draw(throttle=True)
            self._publish(None)
            return
        if self.random_push > 0 and self.motion_time >= self._next_push:
            self._push(self._rng.uniform(0, 360), self.random_push)
            self._next_push += self.random_push_interval
        rec = self.sim.step()
        self.motion_time = self.sim.motion_time
        self.step_count += 1
        self.records.append(rec)
        reason = self.sim.check(rec)
        m = step_metrics(rec, self.sim.qadr, self.sim.tau_max, self.sim.jrange)
        self.run.record(self.step_count, rec.motion_time, self.reference.clip_time(rec.motion_time), m, reason)
        if reason is not None:
            self.status, self.reason, self.playing = "failed", reason, False
        self._draw(throttle=reason is None)
        self._publish(m)
        if reason is not None and self.auto_reset:
            self.reference.restart()
            self._reset(0.0, new_run=False)  # the fall stays in this run, as one of its events
            self.playing = True

    def _ghost_qpos(self) -> np.ndarray:
        s = self.reference.state(np.array([self.motion_time]))
        q = np.zeros(self.robot.model.nq)
        q[:3], q[3:7] = s.root_pos[0], quat.normalize(s.root_quat_wxyz[0])
        q[self.robot.qpos_adr] = s.joint_pos[0]
        return q

    def _draw(self, throttle: bool = False) -> None:
        """Robot from the simulator and the ghost at the reference time (kinematic: the robot is the reference).
        With `throttle`, at most VIEW_HZ draws a second (wall clock)."""
        now = time.perf_counter()
        if throttle and now - self._last_draw < 1.0 / VIEW_HZ:
            return
        self._last_draw = now
        ghost = self._ghost_qpos()
        if self.sim is None:
            self.scene.update(ghost, None)
        else:
            self.scene.update(self.sim.data.qpos.copy(), ghost)

    def _publish(self, m: StepMetrics | None) -> None:
        msg = {
            "seq": self.seq + 1,
            "step": self.step_count,
            "motion_time": round(self.motion_time, 4),
            "clip_time": round(self.reference.clip_time(self.motion_time), 4),
            "motion": self.motion_entry.name,
            "mode": self.mode,
            "status": self.status,
            "reason": self.reason,
            "playing": self.playing,
            "speed": self.speed,
            "rtf": round(self.rtf, 3),
            "wall": time.time(),
        }
        if m is not None:
            errors = {k: round(v, 5) for k, v in m.error_dict().items()}
            msg.update(
                errors=errors,
                gating=None if m.gating is None else [round(float(g), 4) for g in m.gating],
                torque_ratio=[round(float(r), 3) for r in m.torque_ratio],
            )
            self.metric_rows.append({"step": self.step_count, "motion_time": self.motion_time,
                                     "motion": self.motion_entry.name, "clip_time": msg["clip_time"], **errors,
                                     "max_torque_ratio": float(m.torque_ratio.max()),
                                     **({f"gate_{i}": float(g) for i, g in enumerate(m.gating)} if m.gating is not None else {})})  # fmt: skip
        else:
            msg.update(errors=None, gating=None, torque_ratio=None)
        with self.new_message:
            self.seq += 1
            self.messages.append((self.seq, json.dumps(json_safe(msg), allow_nan=False)))
            self.latest = msg
            self.new_message.notify_all()
        if self.on_message is not None:
            self.on_message(self.seq, self.messages[-1][1])

    # -- the thread ----------------------------------------------------------------------------------

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as err:  # what the loop does not handle: the session is over, and says why
            self._died = hide_paths(f"the session thread stopped: {_short(err)}")
            log.error("session %s: %s", self.id[:6], self._died, exc_info=err)

    def _answer_commands(self) -> None:
        while True:
            try:
                cmd = self.commands.get_nowait()
            except queue.Empty:
                return
            try:
                self._handle(cmd)
            except Exception as err:  # a bad command never kills the session
                cmd.error = err
            finally:
                cmd.done.set()

    def _loop(self) -> None:
        try:
            self._reset(0.0)
        except Exception as err:
            self._fail(err)
        next_t = time.perf_counter()
        self._sim_clock = 0.0
        window: collections.deque[tuple[float, float]] = collections.deque(maxlen=50)
        while not self._stop.is_set():
            self._answer_commands()
            now = time.perf_counter()
            if not self.playing:
                next_t = now
                window.clear()  # the real-time factor measures playing time only
                try:
                    self.scene.redraw_if_needed()  # a view opened while paused gets the current pose
                except Exception as err:
                    self._fail(err)
                self._stop.wait(0.01)
                continue
            if now < next_t:
                self._stop.wait(min(next_t - now, 0.01))
                continue
            if getattr(self, "_rtf_reset", False):
                window.clear()
                self._rtf_reset = False
            try:
                self._advance_guarded()
            except SessionFailed:
                continue  # failed and paused: the state and the stream say why
            self._sim_clock += self.control_dt
            window.append((time.perf_counter(), self._sim_clock))
            if len(window) > 1 and window[-1][0] > window[0][0]:
                self.rtf = (window[-1][1] - window[0][1]) / (window[-1][0] - window[0][0])
            next_t += self.control_dt / self.speed
            if time.perf_counter() - next_t > 0.25:  # far behind (slow machine): do not try to catch up
                next_t = time.perf_counter()

    def state(self) -> dict:
        self.last_seen = time.time()
        latest = getattr(self, "latest", {})
        return json_safe({
            "id": self.id,
            "mode": self.mode,
            "policy": None if self.policy_entry is None else self.policy_entry.public(),
            "motion": self.motion_entry.public(),
            "queue": list(self.queue_ids),
            "loop": self.reference.loop,
            "auto_reset": self.auto_reset,
            "heading_deg": float(np.rad2deg(self.reference.heading)),
            "override_weight": self.reference.override_weight,
            "joint_names": list(self.robot.joint_names),
            "arm_joints": [self.robot.joint_names[i] for i in self.reference.arm_joints],
            "gating_message": None if (self.policy_entry and self.policy_entry.has_gating) else
            ("this policy has no gating output" if self.policy_entry else "no policy: kinematic playback"),
            "viser_path": f"/viser/{self.id}/",  # through the API server's port (always works)
            "viser_port": self.scene.port,  # the view's own port, on 127.0.0.1
            # On a local playground the page may embed the view straight from its port (cheaper).
            "viser_direct": self.direct_view,
            "status": self.status,
            "reason": self.reason,
            "playing": self.playing,
            "speed": self.speed,
            "rtf": round(self.rtf, 3),
            "motion_time": round(self.motion_time, 4),
            "clip_time": round(self.reference.clip_time(self.motion_time), 4),
            "duration": float(self.reference.lib.durations[self.reference.segment.clip]),
            **{k: latest.get(k) for k in ("seq", "step", "errors", "gating", "torque_ratio")},
        })  # fmt: skip

    def summary(self) -> dict:
        """The current run's summary (see run_log), with the session's status."""
        return json_safe({**self.run.summary(), "status": self.status, "reason": self.reason})

    def run_csv(self) -> str:
        """Every stored step of the current run as CSV."""
        return self.run.csv_text()

    def run_json(self) -> str:
        """The current run's summary and every stored step, as JSON text."""
        return self.run.json_text(self.summary())

    def episode(self) -> Episode:
        return Episode(records=list(self.records), reason=self.reason or "session")

    def recording_bytes(self, data_dir) -> bytes:
        """A rerun recording of the last HISTORY_STEPS simulated steps (written under data_dir, then read)."""
        import tempfile
        from pathlib import Path

        from gmt_play.sim.outputs import write_recording

        if self.sim is None or not self.records:
            raise ValueError("nothing simulated yet in this session (kinematic playback has no recording)")
        Path(data_dir).mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=data_dir) as tmp:
            path = Path(tmp) / "session.rrd"
            write_recording(self.episode(), self.sim, path, f"session-{self.id[:6]}")
            return path.read_bytes()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._thread.join(timeout=5.0)
        if self.scene is not None:
            self.scene.close()
