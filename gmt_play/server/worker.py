"""Sessions in their own processes: a crash or a slow simulation in one session cannot take the
server or the other sessions with it, and sessions use all cores (no shared GIL).

The API process talks to a worker through a duplex pipe: commands go in and are answered with the
session state; stream messages come out as they are published. `RemoteSession` offers the same
interface the API uses on an in-process `PlaygroundSession`.

A worker answers every query at once: commands run one by one beside its loop, in the order they
came, and exports beside it too, so a policy switch that takes a minute to load leaves the loop
free. One that leaves a request unanswered for the grace period is hung: it is killed, the request
gets `SessionHung` (503 with the reason) and the session has ended (the manager frees its slot). A
worker that dies ends its session the same way, with its exit code as the reason.
"""

from __future__ import annotations

import collections
import itertools
import multiprocessing as mp
import queue
import threading
import time
from dataclasses import asdict
from pathlib import Path

from gmt_play.server.catalog import MotionEntry, PolicyEntry
from gmt_play.server.session import HISTORY_STEPS, MESSAGE_BACKLOG, SessionFailed, command_timeout

START_TIMEOUT_S = 60.0
GRACE_S = 10.0
QUERIES = {"state", "metrics", "summary"}  # answered from the worker's loop at once (no session thread)
EXPORTS = {"run_csv", "run_json", "recording"}  # may take a while: run beside the worker's loop


class SessionEnded(KeyError):
    pass


class SessionHung(TimeoutError):
    """The session's process stopped answering and was stopped: the message is the reason."""


def _error_kind(err: Exception) -> tuple[str, str]:
    """An exception as it crosses the pipe: (kind, message); see `_remote_error`."""
    if isinstance(err, SessionFailed):
        return "failed", str(err)
    if isinstance(err, TimeoutError):
        return "timeout", str(err)
    if isinstance(err, ValueError):
        return "value", str(err)
    return "value", f"{type(err).__name__}: {err}"


def _remote_error(kind: str, message: str) -> Exception:
    return {"failed": SessionFailed, "timeout": TimeoutError, "hung": SessionHung,
            "ended": SessionEnded}.get(kind, ValueError)(message)  # fmt: skip


class _WorkerCatalog:
    """The catalog as seen inside a worker: entries the API process sent, motions loaded from their files."""

    def __init__(self):
        self.motions: dict[str, MotionEntry] = {}
        self.policies: dict[str, PolicyEntry] = {}
        self._cache: dict = {}

    def add(self, entries: dict) -> None:
        for d in entries.get("motions", []):
            self.motions[d["id"]] = MotionEntry(**d)
        for d in entries.get("policies", []):
            self.policies[d["id"]] = PolicyEntry(**d)

    def get_motion(self, motion_id: str, owner=None):
        from gmt_play.motion.io import load_motion

        e = self.motions.get(motion_id)
        if e is None:
            raise KeyError(f"no motion {motion_id!r}")
        if motion_id not in self._cache:
            self._cache[motion_id] = load_motion(e.path, fps=e.fps if e.path.endswith(".csv") else None, name=e.name)
        return e, self._cache[motion_id]

    def get_policy(self, policy_id: str, owner=None):
        e = self.policies.get(policy_id)
        if e is None:
            raise KeyError(f"no policy {policy_id!r}")
        return e


def _worker_main(conn, sid: str, motion_id: str, policy_id: str | None, entries: dict, view_port: int,
                 direct_view: bool, upload_limit: int) -> None:  # fmt: skip
    from gmt_play.server.session import PlaygroundSession

    lock = threading.Lock()

    def send(msg) -> None:
        with lock:
            conn.send(msg)

    catalog = _WorkerCatalog()
    catalog.add(entries)
    try:
        session = PlaygroundSession(catalog, motion_id, policy_id, owner=sid, view_port=view_port,
                                    direct_view=direct_view, on_message=lambda seq, text: send(("msg", seq, text)),
                                    on_upload=lambda name, data: send(("upload", name, data)), upload_limit=upload_limit)  # fmt: skip
    except Exception as err:
        send(("started", str(err), None))
        return
    send(("started", None, session.state()))

    def answer(rid: int, action: str, args: dict) -> None:
        try:
            send(("ack", rid, None, _answer(session, action, args)))
        except Exception as err:  # reported to the caller; the session lives on
            send(("ack", rid, _error_kind(err), None))

    commands: queue.Queue = queue.Queue()

    def run_commands() -> None:
        while (item := commands.get()) is not None:
            try:
                answer(*item)
            except OSError:  # the pipe closed: the session is closing
                return

    threading.Thread(target=run_commands, name="session-commands", daemon=True).start()
    while True:
        try:
            kind, rid, action, args, more = conn.recv()
        except (EOFError, OSError):
            break
        catalog.add(more or {})
        if action == "close":
            session.close()
            send(("ack", rid, None, None))
            break
        # The loop keeps answering queries meanwhile: silence then means a hung process.
        if action in EXPORTS:
            threading.Thread(target=answer, args=(rid, action, args), daemon=True).start()
        elif action in QUERIES:
            answer(rid, action, args)
        else:
            commands.put((rid, action, args))
    commands.put(None)
    session.close()


def _answer(session, action: str, args: dict):
    if action == "state":
        return {**session.state(), "view_clients": session.scene.num_clients()}
    if action == "metrics":
        return list(session.metric_rows)
    if action == "summary":
        return session.summary()
    if action == "run_csv":
        return session.run_csv(args.get("side", "a"))
    if action == "run_json":
        return session.run_json()
    if action == "recording":
        return session.recording_bytes(args["data_dir"])
    session.command(action, **args)
    return session.state()


class _SceneInfo:
    """What the API needs of a remote session's 3D view."""

    def __init__(self, remote: RemoteSession):
        self._remote = remote

    @property
    def port(self) -> int:
        return self._remote._view_port

    def num_clients(self) -> int:
        return int(self._remote.call("state").get("view_clients", 0))


class RemoteSession:
    def __init__(self, catalog, sid: str, motion_id: str, policy_id: str | None, view_port: int, direct_view: bool,
                 upload_limit: int = 50 * 2**20, grace_s: float = GRACE_S):  # fmt: skip
        self.upload_limit = upload_limit
        self.grace_s = float(grace_s)
        self.id = sid
        self.catalog = catalog
        self.created = self.last_seen = time.time()
        self.stream_clients = 0
        self.messages: collections.deque[tuple[int, str]] = collections.deque(maxlen=MESSAGE_BACKLOG)
        self.seq = 0
        self.ended: str | None = None
        self._hung = False  # ended because it stopped answering (then pending calls get SessionHung)
        self._end_lock = threading.Lock()
        self._pending: dict[int, list] = {}
        self._ids = itertools.count()
        self._send_lock = threading.Lock()
        ctx = mp.get_context("spawn")  # MuJoCo, onnxruntime and viser threads are not fork-safe
        self._conn, child = ctx.Pipe()
        entries = self._entries(motion_ids=[motion_id], policy_ids=[policy_id] if policy_id else [])
        self.process = ctx.Process(
            target=_worker_main, args=(child, sid, motion_id, policy_id, entries, view_port, direct_view, upload_limit),
            name=f"gmt-play-session-{sid[:6]}", daemon=True,
        )  # fmt: skip
        self.process.start()
        child.close()
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:  # the session thread may publish before the worker reports that it started
            try:
                if not self._conn.poll(max(deadline - time.monotonic(), 0.0)):
                    raise TimeoutError(f"the session process did not start within {START_TIMEOUT_S:g} s")
                msg = self._conn.recv()
            except (EOFError, OSError, TimeoutError) as err:
                self.process.kill()
                self.process.join(5)
                why = (
                    str(err)
                    if isinstance(err, TimeoutError)
                    else (f"the session process stopped while starting (exit code {self.process.exitcode})")
                )
                raise SessionHung(why) from None
            if msg[0] == "started":
                _, error, state = msg
                break
            if msg[0] == "msg":
                self.messages.append((msg[1], msg[2]))
                self.seq = msg[1]
        if error:
            self.process.join(5)
            raise ValueError(error)
        self._state = state
        self._view_port = int(state["viser_port"])
        self.scene = _SceneInfo(self)
        self._reader = threading.Thread(target=self._read, name=f"session-reader-{sid[:6]}", daemon=True)
        self._reader.start()
        self.last_seen = time.time()  # starting a process takes seconds: idle time counts from now

    def _view_upload(self, name: str, data: bytes) -> None:
        from gmt_play.server.catalog import UploadError

        try:
            entry = self.catalog.upload_motion(self.id, name, data, self.upload_limit)
            self.command("motion", motion_id=entry.id, blend=1.0)
            self.call("upload_status", text=f"uploaded *{entry.name}*: playing it")
        except (UploadError, ValueError, TimeoutError, SessionEnded) as err:
            try:
                self.call("upload_status", text=f"**upload failed:** {err}")
            except (ValueError, TimeoutError, SessionEnded):
                pass

    def _entries(self, motion_ids=(), policy_ids=()) -> dict:
        out: dict = {"motions": [], "policies": []}
        for mid in motion_ids:
            e, _ = self.catalog.get_motion(mid, self.id)
            out["motions"].append(asdict(e))
        for pid in policy_ids:
            out["policies"].append(asdict(self.catalog.get_policy(pid, self.id)))
        return out

    def _read(self) -> None:
        while True:
            try:
                msg = self._conn.recv()
            except (EOFError, OSError):
                break
            if msg[0] == "msg":
                self.messages.append((msg[1], msg[2]))
                self.seq = msg[1]
            elif msg[0] == "upload":  # from the 3D view's upload button: store here, then play it there
                threading.Thread(target=self._view_upload, args=(msg[1], msg[2]), daemon=True).start()
            elif msg[0] == "ack":
                slot = self._pending.get(msg[1])
                if slot is not None:
                    slot[1], slot[2] = msg[2], msg[3]
                    slot[0].set()
        self.process.join(1.0)
        code = self.process.exitcode
        self._end("closed" if code == 0 else f"the simulation process stopped (exit code {code})")
        kind = "hung" if self._hung else "ended"
        for slot in list(self._pending.values()):
            slot[1] = (kind, f"session {self.id!r} has ended: {self.ended}")
            slot[0].set()

    def _end(self, reason: str, hung: bool = False) -> bool:
        """Record why the session ended; the first reason stays (a kill is not an ordinary exit)."""
        with self._end_lock:
            if self.ended is not None:
                return False
            self.ended, self._hung = reason, hung
            return True

    def _stop_hung(self, action: str, waited: float) -> SessionHung:
        """The process left a request unanswered past the grace period: kill it (a stopped or stuck
        process answers nothing, ever) so that its slot is freed."""
        reason = (f"the simulation process stopped answering (no answer to {action!r} in {waited:g} s) "
                  "and was stopped")  # fmt: skip
        if self._end(reason, hung=True):
            self.process.kill()
        return SessionHung(f"session {self.id!r} has ended: {self.ended}")

    def call(self, action: str, timeout: float | None = None, entries: dict | None = None, **args):
        """Send a request and wait for its answer. `timeout` None: answered at once by a live process
        (commands: within the session's own command time), so waiting past the grace period means the
        process is hung, and it is stopped. A given `timeout` (exports): only this request gives up."""
        if self.ended:
            raise (SessionHung if self._hung else SessionEnded)(f"session {self.id!r} has ended: {self.ended}")
        rid = next(self._ids)
        slot = [threading.Event(), None, None]
        self._pending[rid] = slot
        wait = timeout if timeout is not None else self.grace_s + (0 if action in QUERIES else command_timeout(action))
        try:
            try:
                with self._send_lock:
                    self._conn.send(("cmd", rid, action, args, entries))
            except OSError as e:  # the process died before the reader noticed (BrokenPipeError)
                self._reader.join(3.0)  # it records how the process ended (its exit code)
                why = self.ended or f"the simulation process stopped ({e})"
                raise SessionEnded(f"session {self.id!r} has ended: {why}") from e
            if not slot[0].wait(wait):
                if timeout is None:
                    raise self._stop_hung(action, wait)
                raise TimeoutError(f"the session did not answer {action!r} within {wait:g} s")
        finally:
            self._pending.pop(rid, None)
        if slot[1]:
            raise _remote_error(*slot[1])
        return slot[2]

    # -- the interface app.py uses ---------------------------------------------------------------

    def command(self, action: str, **args) -> None:
        self.last_seen = time.time()
        ids = args.get("motion_ids") or ([args["motion_id"]] if args.get("motion_id") else [])
        pol = [args["policy_id"]] if action in ("policy", "ab") and args.get("policy_id") else []
        self._state = self.call(action, entries=self._entries(ids, pol), **args)
        self._view_port = int(self._state["viser_port"])  # a policy of another robot variant gets a new view

    def state(self) -> dict:
        self.last_seen = time.time()
        s = self.call("state")
        s.pop("view_clients", None)
        return s

    @property
    def metric_rows(self) -> list[dict]:
        return self.call("metrics")

    def summary(self) -> dict:
        return self.call("summary")

    # An hour-long run formats for seconds: the exports get the recording's time limit.
    def run_csv(self, side: str = "a") -> str:
        return self.call("run_csv", timeout=120, side=side)

    def run_json(self) -> str:
        return self.call("run_json", timeout=120)

    def recording_bytes(self, data_dir: Path) -> bytes:
        return self.call("recording", timeout=120, data_dir=str(data_dir))

    def close(self) -> None:
        if not self.ended:
            try:
                self.call("close", timeout=self.grace_s)
            except (ValueError, TimeoutError, SessionEnded):
                pass
        self.process.join(5)
        if self.process.is_alive():
            self.process.kill()


__all__ = ["RemoteSession", "SessionEnded", "SessionHung", "HISTORY_STEPS"]
