"""One playground session: a simulation (or kinematic playback) in its own thread, paced to real
time × speed, driven by commands, publishing a state message per control step.

Faults: an exception in a step (a policy whose forward pass raises, a simulation that breaks) ends
the run with status "failed" and the reason ("policy error: ..."), which the state and the stream
carry; the session lives on. Play, step, reset and start-here then try one step at once and raise
`SessionFailed` with the reason while the fault stays; choosing another policy clears it.

A/B mode (see ab.py): a second policy, B, runs beside the session's own, A, in lockstep; its policy
is loaded in the caller's thread, so A keeps running meanwhile, and one that cannot load or cannot
run in lockstep with A leaves A as it was. An exception in B's step stops B alone.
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
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from gmt_play import quat
from gmt_play.motion.library import MotionState
from gmt_play.robot.robot import load_robot
from gmt_play.server.ab import Contender, Side, metrics_message, offset_value
from gmt_play.server.catalog import hide_paths, unrunnable_reason
from gmt_play.server.live_reference import LiveReference
from gmt_play.server.run_log import RunInfo, RunLog, StepMetrics, planned_steps, step_metrics
from gmt_play.server.scene import SessionScene
from gmt_play.sim.loop import Episode, Simulator, StepRecord, build_robot
from gmt_play.sim.options import SimOptions

if TYPE_CHECKING:
    from gmt_play.policy.base import Policy
    from gmt_play.robot.robot import Robot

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
    return LOAD_TIMEOUT_S if action in ("policy", "ab") else COMMAND_TIMEOUT_S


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


def json_safe(value: Any) -> Any:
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
        # None only until _setup below makes the view, which is before anything else reads it
        self.scene: SessionScene = cast("SessionScene", None)
        self._last_draw = 0.0
        self.view_port, self.direct_view = view_port, direct_view
        self.on_message = on_message  # called with (seq, json text) for every published message
        self.on_upload = on_upload  # (name, bytes) -> None: hands a 3D-view upload to the API process
        self.upload_limit = upload_limit
        self.ab: Contender | None = None  # B, in A/B mode
        self.side_a = Side()  # A's own status in A/B mode (the session's is that of both)
        self.ab_message: str | None = None  # why A/B mode was turned off by a policy switch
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
            loaded.policy = cast("Policy", _GuardedPolicy(loaded.policy))  # a Policy: it passes the rest through
            robot = build_robot(loaded)
        else:
            robot = load_robot("g1_23dof")
        self.policy_entry = policy_entry
        if self.scene is None or self.scene.robot.variant != robot.variant:
            old, self.scene = self.scene, SessionScene(robot, f"gmt-play · {self.id[:6]}", self.view_port)
            self.scene.upload_button.on_upload(self._on_view_upload)
            if old is not None:
                self.scene.set_ab_view(old.ab_offset, old.ab_show)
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
        if self.ab is not None:
            self._reattach_b()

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
        if action == "ab":  # loaded here: the session thread (A) runs on meanwhile
            pid = args.get("policy_id")
            args = {} if pid is None else {"contender": self._load_contender(pid)}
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
                self._restart_references()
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
            self._restart_references()
            self._reset(0.0)
            self._retry(faulted)
            self.playing = True
        elif a == "seek":  # scrub while paused: move the reference (ghost) only
            self.playing = False
            self.motion_time = self.reference.time_at_clip_time(float(args["time"]), self.motion_time)
            self._draw()
        elif a == "open":
            self._open(args["motion_id"], float(args["time"]))
        elif a == "start_here":
            self._reset(self.motion_time)
            self._retry(faulted)
            self.playing = True
        elif a == "speed":
            self.speed = float(np.clip(args["value"], 0.1, 2.0))
        elif a == "loop":
            for ref in self._references():
                ref.loop = bool(args["value"])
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
            given = args.get("joints", {})
            for name in given:
                if name not in names:
                    raise ValueError(f"override: unknown joint {name!r}")
            for ref in self._references():  # B's robot may name fewer joints (another variant)
                own = ref.robot.joint_names
                ref.set_override({own.index(n): float(v) for n, v in given.items() if n in own},
                                 float(args.get("weight", 1.0)))  # fmt: skip
        elif a == "heading":
            for ref in self._references():
                ref.set_heading(float(args["degrees"]))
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
            self.ab_message = None
            self._setup(self.motion_entry.id, pid)
            self._reset(0.0)
        elif a == "ab":
            if args.get("contender") is None:
                self._ab_off()
            else:
                self._ab_on(args["contender"])
        elif a == "ab_view":
            self.scene.set_ab_view(offset_value(args["offset"]) if args.get("offset") is not None else None,
                                   args.get("show"))  # fmt: skip
            self._draw()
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
        if self.ab is not None:
            self.side_a = Side("failed", reason, fault=True)
        if new:
            log.error("session %s: %s", self.id[:6], reason, exc_info=err)
            try:
                self._publish(None)
            except Exception:  # the fault may be in what a message reads; the state still says it
                log.exception("session %s: could not publish the fault", self.id[:6])
        return SessionFailed(reason)

    # -- A/B -----------------------------------------------------------------------------------------

    def _load_contender(self, policy_id: str) -> Contender:
        """B's policy and robot, loaded in the calling thread; raises ValueError saying why it cannot be B."""
        from gmt_play.policy.load import load_policy

        try:
            entry = self.catalog.get_policy(policy_id, self.id)
        except KeyError as err:
            raise ValueError(f"A/B: {err.args[0] if err.args else 'no such policy'}") from None
        try:
            loaded = load_policy(entry.path, config=entry.config)
            if loaded.kind == "mjlab":
                raise ValueError(unrunnable_reason(loaded.kind))
            robot = build_robot(loaded)
        except Exception as err:
            raise ValueError(hide_paths(f"A/B: policy {entry.name!r} could not be loaded: {_short(err)}")) from None
        loaded.policy = cast("Policy", _GuardedPolicy(loaded.policy))  # a Policy: it passes the rest through
        return Contender(entry, loaded, robot)

    def _lockstep_problem(self, c: Contender) -> str | None:
        """Why B cannot run in lockstep with A, or None."""
        if self.sim is None:
            return "A plays kinematically: choose a policy for A first"
        if not math.isclose(c.control_dt, self.sim.control_dt, rel_tol=1e-9):
            return (f"both policies step in lockstep, and {c.entry.name!r} runs at {1 / c.control_dt:g} Hz, "
                    f"A at {1 / self.sim.control_dt:g} Hz")  # fmt: skip
        return None

    def _ab_labels(self) -> tuple[str, str]:
        a = self.policy_entry.name if self.policy_entry is not None else "kinematic"
        ab = cast(Contender, self.ab)  # called in A/B mode only
        return f"A · {a}", f"B · {ab.entry.name}"

    def _ab_on(self, c: Contender) -> None:
        """Start comparing A with `c` as B: a new run of both from the start of the current clip."""
        why = self._lockstep_problem(c)
        if why is not None:
            raise ValueError(f"A/B: {why}")
        c.attach(self.reference)  # everything that can fail comes first: A stays as it was
        self.ab, self.ab_message = c, None
        self.scene.set_ab(c.robot, *self._ab_labels())
        self.reference.restart()
        self._reset(0.0)

    def _ab_off(self, why: str | None = None) -> None:
        """Back to A alone, where it is (a fallen A stays down, paused)."""
        if self.ab is None:
            return
        self.ab, self.ab_message = None, why
        self.scene.set_ab(None)
        if self.fault is None:
            self.status, self.reason = self.side_a.status, self.side_a.reason
            if self.status != "running":
                self.playing = False
        self.side_a = Side()
        self._draw()

    def _reattach_b(self) -> None:
        """After A's policy switch: B on A's new reference, or A/B off when B cannot follow."""
        ab = cast(Contender, self.ab)  # called in A/B mode only
        why = self._lockstep_problem(ab)
        if why is None:
            try:
                ab.attach(self.reference)
                self.scene.set_ab(ab.robot, *self._ab_labels())
                return
            except Exception as err:
                why = hide_paths(_short(err))
        self.side_a = Side()  # A is a new policy: the old one's fall is not its own
        self._ab_off(f"A/B turned off: {why}")

    def _references(self) -> list[LiveReference]:
        return [self.reference] if self.ab is None else [self.reference, self.ab.reference]

    def _restart_references(self, clip: int | None = None) -> None:
        for ref in self._references():
            ref.restart(clip)

    def _step_b(self, step_no: int) -> StepMetrics | None:
        """B's step; an exception stops B alone (failed, with the reason) and A goes on."""
        ab = cast(Contender, self.ab)  # called in A/B mode only
        try:
            rec = ab.sim.step()
            fall = ab.sim.check(rec)
            m = step_metrics(rec, ab.sim.qadr, ab.sim.tau_max, ab.sim.jrange)
        except Exception as err:
            what = "policy error" if isinstance(err, PolicyError) else "session error"
            reason = hide_paths(f"{what}: {err if isinstance(err, PolicyError) else _short(err)}")
            log.error("session %s: B: %s", self.id[:6], reason, exc_info=err)
            ab.side = Side("failed", reason, fault=True)
            return None
        ab.record(step_no, rec, m, fall)
        return m

    def _settle(self) -> None:
        """The session's status in A/B mode: running while either side runs, then why both stopped."""
        sides = (("A", self.side_a), ("B", cast(Contender, self.ab).side))  # called in A/B mode only
        if any(s.running for _, s in sides):
            return
        failed = [f"{name}: {s.reason}" for name, s in sides if s.status == "failed"]
        self.status = "failed" if failed else "finished"
        self.reason = "; ".join(failed) if failed else "end of motion"
        self.playing = False

    # -- simulation ----------------------------------------------------------------------------------

    def _reset(self, start_time: float, new_run: bool = True) -> None:
        self._rtf_reset = True
        self.motion_time = float(start_time)
        self.status, self.reason, self.fault = "running", None, None
        self.side_a = Side()
        if self.sim is not None:
            self.sim.reset(start_time=self.motion_time)
        if self.ab is not None:
            self.ab.reset(self.motion_time)
        if new_run:
            self._start_run(self.motion_time)
        self._next_push = self.motion_time + self.random_push_interval
        self._draw()

    def _start_run(self, start_time: float) -> None:
        """A new run (summary and per-step log) from `start_time` on the current clip (B's too)."""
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
        if self.ab is not None:
            self.ab.start_run(start_time, self.motion_entry.name, self._clip_duration())

    def _clip_duration(self) -> float:
        return float(self.reference.lib.durations[self.reference.segment.clip])

    def _robot_state(self, sim: Simulator | None = None, robot: Robot | None = None) -> MotionState:
        """A robot's current pose as a one-frame MotionState (for blends on motion switches): A's
        unless `sim` and `robot` are given."""
        sim, robot = (self.sim, self.robot) if sim is None else (sim, cast("Robot", robot))
        if sim is None:
            return self.reference.state(np.array([self.motion_time]))
        d = sim.data
        z3 = np.zeros((1, 3))
        return MotionState(
            root_pos=d.qpos[None, :3].copy(), root_quat_wxyz=d.qpos[None, 3:7].copy(),
            joint_pos=d.qpos[sim.qadr][None].copy(), root_lin_vel=z3, root_ang_vel=z3,
            joint_vel=np.zeros((1, len(sim.qadr))), key_body_pos=robot.key_body_positions(d)[None],
        )  # fmt: skip

    def _switch(self, motion_id: str, blend: float) -> None:
        entry, motion = self.catalog.get_motion(motion_id, self.id)
        ab = self.ab
        if motion_id not in self.motion_ids:
            self.motion_ids.append(motion_id)
            for ref in self._references():  # B's library holds A's clips in A's order
                ref.add_motion(motion)
        clip = self.motion_ids.index(motion_id)
        self.reference.switch(clip, self.motion_time, self._robot_state(), blend)
        if ab is not None:  # B's clip starts where B stands
            ab.reference.switch(clip, self.motion_time, self._robot_state(ab.sim, ab.robot), blend)
        self.motion_entry = entry
        self.run.begin_motion(entry.name, planned_steps(self._clip_duration(), self.control_dt))
        if ab is not None:
            ab.run.begin_motion(entry.name, planned_steps(self._clip_duration(), self.control_dt))

    def _open(self, motion_id: str, clip_time: float) -> None:
        """Play `motion_id` from clip time `clip_time`, paused: the references restart on that clip
        and the robots are reset onto it there (a new run)."""
        entry, motion = self.catalog.get_motion(motion_id, self.id)
        if motion_id not in self.motion_ids:
            self.motion_ids.append(motion_id)
            for ref in self._references():
                ref.add_motion(motion)
        self._restart_references(self.motion_ids.index(motion_id))
        self.motion_entry = entry
        # past the end: the clip's last instant (its end itself is the start of a looping clip's next pass)
        end = float(np.nextafter(self._clip_duration(), 0.0))
        self._reset(min(max(clip_time, 0.0), end))
        self.playing = False

    def _push(self, direction_deg: float, strength: float) -> None:
        """The same push to A and B, at the same step."""
        if self.sim is None:
            return
        a = np.deg2rad(direction_deg)
        velocity = [strength * np.cos(a), strength * np.sin(a), 0.0]
        self.sim.push(velocity)
        if self.ab is not None:
            self.ab.sim.push(velocity)

    def _advance(self) -> None:
        """One control step: simulation (A and B in A/B mode) or kinematic playback, then draw and publish."""
        if self.status != "running":
            return
        clip_end = self.reference.duration
        if self.motion_time >= clip_end - 1e-9 and self.queue_ids:
            self._switch(self.queue_ids.pop(0), 1.0)
        elif self.motion_time >= clip_end - 1e-9 and not self.reference.loop:
            self.status, self.reason, self.playing = "finished", "end of motion", False
            if self.ab is not None:
                for side in (self.side_a, self.ab.side):
                    if side.running:
                        side.status, side.reason = "finished", "end of motion"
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
        ab, step_no = self.ab, self.step_count + 1
        m = mb = fall = None
        if ab is None or self.side_a.running:  # a fallen A lies still while B goes on
            rec = self.sim.step()
            self.motion_time = self.sim.motion_time
            self.step_count = step_no
            self.records.append(rec)
            fall = self.sim.check(rec)
            m = step_metrics(rec, self.sim.qadr, self.sim.tau_max, self.sim.jrange)
            self.run.record(step_no, rec.motion_time, self.reference.clip_time(rec.motion_time), m, fall)
        if ab is None:
            if fall is not None:
                self.status, self.reason, self.playing = "failed", fall, False
        else:
            if fall is not None:
                self.side_a = Side("failed", fall)
            if ab.side.running:
                mb = self._step_b(step_no)
                if m is None:
                    self.motion_time = ab.sim.motion_time
            self.step_count = step_no
            self._settle()
        stopped = self.status != "running"
        self._draw(throttle=not stopped)
        self._publish(m, mb)
        # after a fall (not a policy that raises): both start over, the falls staying in the runs
        faulted = ab is not None and (self.side_a.fault or ab.side.fault)
        if stopped and self.status == "failed" and self.auto_reset and not faulted:
            self._restart_references()
            self._reset(0.0, new_run=False)
            self.playing = True

    def _ghost_qpos(self, reference: LiveReference | None = None, robot: Robot | None = None) -> np.ndarray:
        """The reference pose now as a full qpos: A's, or that of `reference` on `robot`."""
        reference, robot = (self.reference, self.robot) if reference is None else (reference, cast("Robot", robot))
        s = reference.state(np.array([self.motion_time]))
        q = np.zeros(robot.model.nq)
        q[:3], q[3:7] = s.root_pos[0], quat.normalize(s.root_quat_wxyz[0])
        q[robot.qpos_adr] = s.joint_pos[0]
        return q

    def _draw(self, throttle: bool = False) -> None:
        """Robot from the simulator and the ghost at the reference time (kinematic: the robot is the reference);
        in A/B mode both robots and both ghosts. With `throttle`, at most VIEW_HZ draws a second (wall clock)."""
        now = time.perf_counter()
        if throttle and now - self._last_draw < 1.0 / VIEW_HZ:
            return
        self._last_draw = now
        ghost = self._ghost_qpos()
        ab = self.ab
        if self.sim is None:
            self.scene.update(ghost, None)
        elif ab is not None:
            self.scene.update_ab(self.sim.data.qpos, ghost, ab.sim.data.qpos, self._ghost_qpos(ab.reference, ab.robot))
        else:
            self.scene.update(self.sim.data.qpos.copy(), ghost)

    def _publish(self, m: StepMetrics | None, mb: StepMetrics | None = None) -> None:
        """One stream message: A's step (`m`) and, in A/B mode, B's (`mb`) in the same message."""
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
            **metrics_message(m),
        }
        if m is not None:
            self.metric_rows.append({"step": self.step_count, "motion_time": self.motion_time,
                                     "motion": self.motion_entry.name, "clip_time": msg["clip_time"], **msg["errors"],
                                     "max_torque_ratio": float(m.torque_ratio.max()),
                                     **({f"gate_{i}": float(g) for i, g in enumerate(m.gating)} if m.gating is not None else {})})  # fmt: skip
        ab = self.ab
        msg["ab"] = None if ab is None else {
            "a": self.side_a.public(),
            "b": {"policy": ab.entry.name, **ab.side.public(), "step": ab.steps, **metrics_message(mb)},
        }  # fmt: skip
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
            "ab": self._ab_state(latest.get("ab")),
            "ab_message": self.ab_message,
        })  # fmt: skip

    def _ab_state(self, latest: dict | None) -> dict | None:
        """A/B mode in the state: B's policy, the view's settings, each side's status and B's last step."""
        ab = self.ab
        if ab is None:
            return None
        last = (latest or {}).get("b") or {}
        return {
            "policy": ab.entry.public(), "offset": self.scene.ab_offset, "show": self.scene.ab_show,
            "a": self.side_a.public(),
            "b": {**ab.side.public(), "step": ab.steps, **{k: last.get(k) for k in ("errors", "gating", "torque_ratio")}},
            "joint_names": list(ab.sim.cfg.joint_names),
        }  # fmt: skip

    def summary(self) -> dict:
        """The current run's summary (see run_log), with the session's status; in A/B mode with A's
        own status and B's run summary under `ab`."""
        ab = self.ab
        status, reason = (self.status, self.reason) if ab is None else (self.side_a.status, self.side_a.reason)
        return json_safe({**self.run.summary(), "status": status, "reason": reason,
                          "ab": None if ab is None else ab.summary()})  # fmt: skip

    def _side_run(self, side: str):
        if side == "a":
            return self.run
        if side == "b" and self.ab is not None:
            return self.ab.run
        raise ValueError("side b: A/B mode is off" if side == "b" else f"side must be a or b, got {side!r}")

    def run_csv(self, side: str = "a") -> str:
        """Every stored step of the current run as CSV: A's, or B's (`side` "b") in A/B mode."""
        return self._side_run(side).csv_text()

    def run_json(self) -> str:
        """The current run's summary and every stored step, as JSON text; B's the same way under `ab`."""
        summary = self.summary()
        text = self.run.json_text(summary)
        ab = self.ab
        b_text = "null" if ab is None else ab.run.json_text(summary["ab"])
        return text[:-1] + ', "ab": ' + b_text + "}"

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
