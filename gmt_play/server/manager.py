"""Sessions: at most `max_sessions`, closed when their client has been gone for `idle_timeout_s`.

A session that has ended by itself (its process died or was stopped as hung, its thread stopped)
no longer counts against the limit: it is closed at once, and requests for it are answered with
the reason it ended.
"""

from __future__ import annotations

import collections
import threading
import time
import uuid
from collections.abc import Callable
from typing import cast

from gmt_play.server.session import PlaygroundSession
from gmt_play.server.worker import GRACE_S, RemoteSession

GONE_KEPT = 1024  # closed sessions whose reason is kept for the requests that still come


class SessionLimitError(RuntimeError):
    pass


class SessionManager:
    def __init__(self, catalog, max_sessions: int = 4, idle_timeout_s: float = 30.0, view_port: int = 0,
                 direct_view: bool = True, processes: bool = True, upload_limit: int = 50 * 2**20,
                 grace_s: float = GRACE_S, on_close: Callable[[str], None] | None = None):  # fmt: skip
        self.catalog = catalog
        self.max_sessions = max_sessions
        self.idle_timeout_s = idle_timeout_s
        self.sessions: dict[str, PlaygroundSession] = {}
        self.gone: collections.OrderedDict[str, str] = collections.OrderedDict()  # sid -> why it is gone
        self._lock = threading.Lock()
        self._starting = 0
        self.view_port, self.direct_view, self.processes = view_port, direct_view, processes
        self.upload_limit = upload_limit
        self.grace_s = grace_s
        self.on_close = on_close  # called with the id of every closed session (closed by anyone)
        self._stop = threading.Event()
        self._reaper = threading.Thread(target=self._reap, name="session-reaper", daemon=True)
        self._reaper.start()

    def create(self, motion_id: str, policy_id: str | None) -> PlaygroundSession:
        self._close_ended()  # a dead session's slot is free now, not at the reaper's next round
        with self._lock:
            if self.active() + self._starting >= self.max_sessions:
                raise SessionLimitError(
                    f"all {self.max_sessions} simulation sessions are in use; try again when one is free"
                )
            self._starting += 1  # holds the slot during the (slow) start: two requests cannot both take it
        try:
            if self.processes:
                # a PlaygroundSession run in a process of its own, behind the same API
                remote = RemoteSession(self.catalog, uuid.uuid4().hex, motion_id, policy_id, self.view_port,
                                       self.direct_view, upload_limit=self.upload_limit, grace_s=self.grace_s)  # fmt: skip
                s = cast(PlaygroundSession, remote)
            else:
                s = PlaygroundSession(self.catalog, motion_id, policy_id, view_port=self.view_port,
                                      direct_view=self.direct_view, upload_limit=self.upload_limit)  # fmt: skip
        finally:
            with self._lock:
                self._starting -= 1
        with self._lock:
            self.sessions[s.id] = s
        return s

    def get(self, sid: str) -> PlaygroundSession:
        s = self.sessions.get(sid)
        if s is None:
            why = self.gone.get(sid)
            raise KeyError(
                f"session {sid!r} has ended: {why}" if why else f"no session {sid!r} (closed, or never created)"
            )
        if getattr(s, "ended", None):
            raise KeyError(f"session {sid!r} has ended: {s.ended}")
        s.last_seen = time.time()
        return s

    def close(self, sid: str, why: str = "closed") -> None:
        with self._lock:
            s = self.sessions.pop(sid, None)
        if s is None:
            return
        self._remember(sid, getattr(s, "ended", None) or why)
        try:
            s.close()
        finally:
            self.catalog.forget_owner(sid)
            if self.on_close is not None:
                self.on_close(sid)

    def _remember(self, sid: str, why: str) -> None:
        with self._lock:
            self.gone[sid] = why
            while len(self.gone) > GONE_KEPT:
                self.gone.popitem(last=False)

    def active(self) -> int:
        """Sessions that can still run: an ended one holds no slot."""
        return sum(1 for s in list(self.sessions.values()) if not getattr(s, "ended", None))

    def _close_ended(self) -> None:
        for sid, s in list(self.sessions.items()):
            if getattr(s, "ended", None):
                self.close(sid)

    def _reap(self) -> None:
        while not self._stop.wait(1.0):
            now = time.time()
            self._close_ended()  # its process died or was stopped: nothing to wait for
            for sid, s in list(self.sessions.items()):
                try:
                    # For a session process this is a request: one that hangs is found (and stopped) here.
                    watched = s.stream_clients > 0 or s.scene.num_clients() > 0
                except (KeyError, ValueError, TimeoutError):
                    watched = False
                if getattr(s, "ended", None):
                    self.close(sid)
                elif not watched and now - s.last_seen > self.idle_timeout_s:
                    self.close(sid, f"closed after {self.idle_timeout_s:g} s without a client")

    def shutdown(self) -> None:
        self._stop.set()
        for sid in list(self.sessions):
            self.close(sid, "the server stopped")
