"""Sessions: at most `max_sessions`, closed when their client has been gone for `idle_timeout_s`."""

from __future__ import annotations

import threading
import time

from gmt_play.server.session import PlaygroundSession


class SessionLimitError(RuntimeError):
    pass


class SessionManager:
    def __init__(self, catalog, max_sessions: int = 4, idle_timeout_s: float = 30.0, view_port: int = 0,
                 direct_view: bool = True):  # fmt: skip
        self.catalog = catalog
        self.max_sessions = max_sessions
        self.idle_timeout_s = idle_timeout_s
        self.sessions: dict[str, PlaygroundSession] = {}
        self._lock = threading.Lock()
        self._starting = 0
        self.view_port, self.direct_view = view_port, direct_view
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
            s = PlaygroundSession(
                self.catalog, motion_id, policy_id, view_port=self.view_port, direct_view=self.direct_view
            )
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
                if s.stream_clients > 0 or s.scene.num_clients() > 0:
                    continue
                if now - s.last_seen > self.idle_timeout_s:
                    self.close(sid)

    def shutdown(self) -> None:
        self._stop.set()
        for sid in list(self.sessions):
            self.close(sid)
