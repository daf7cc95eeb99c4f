"""Sessions: at most `max_sessions`, closed when their client has been gone for `idle_timeout_s`."""

from __future__ import annotations

import threading
import time
import uuid

from gmt_play.server.session import PlaygroundSession
from gmt_play.server.worker import RemoteSession


class SessionLimitError(RuntimeError):
    pass


class SessionManager:
    def __init__(self, catalog, max_sessions: int = 4, idle_timeout_s: float = 30.0, view_port: int = 0,
                 direct_view: bool = True, processes: bool = True, upload_limit: int = 50 * 2**20):  # fmt: skip
        self.catalog = catalog
        self.max_sessions = max_sessions
        self.idle_timeout_s = idle_timeout_s
        self.sessions: dict[str, PlaygroundSession] = {}
        self._lock = threading.Lock()
        self._starting = 0
        self.view_port, self.direct_view, self.processes = view_port, direct_view, processes
        self.upload_limit = upload_limit
        self._stop = threading.Event()
        self._reaper = threading.Thread(target=self._reap, name="session-reaper", daemon=True)
        self._reaper.start()

    def create(self, motion_id: str, policy_id: str | None) -> PlaygroundSession:
        with self._lock:
            if len(self.sessions) + self._starting >= self.max_sessions:
                raise SessionLimitError(
                    f"all {self.max_sessions} simulation sessions are in use; try again when one is free"
                )
            self._starting += 1  # holds the slot during the (slow) start: two requests cannot both take it
        try:
            if self.processes:
                s = RemoteSession(
                    self.catalog, uuid.uuid4().hex, motion_id, policy_id, self.view_port, self.direct_view
                )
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
            raise KeyError(f"no session {sid!r} (closed, or never created)")
        if getattr(s, "ended", None):
            raise KeyError(f"session {sid!r} has ended: {s.ended}")
        s.last_seen = time.time()
        return s

    def close(self, sid: str) -> None:
        with self._lock:
            s = self.sessions.pop(sid, None)
        if s is not None:
            s.close()
            self.catalog.forget_owner(sid)

    def active(self) -> int:
        return len(self.sessions)

    def _reap(self) -> None:
        while not self._stop.wait(1.0):
            now = time.time()
            for sid, s in list(self.sessions.items()):
                if getattr(s, "ended", None):  # its process died: nothing to wait for
                    self.close(sid)
                    continue
                try:
                    watched = s.stream_clients > 0 or s.scene.num_clients() > 0
                except (KeyError, ValueError, TimeoutError):
                    watched = False
                if watched:
                    continue
                if now - s.last_seen > self.idle_timeout_s:
                    self.close(sid)

    def shutdown(self) -> None:
        self._stop.set()
        for sid in list(self.sessions):
            self.close(sid)
