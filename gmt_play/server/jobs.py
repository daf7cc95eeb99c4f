"""Progress of long requests (uploads that retarget, recording exports), polled by the page.

The page names the job (a random id) in the request that does the work and polls
`GET /api/jobs/{id}?session=...` while that request is in flight, so the work itself stays one
plain request and needs no background queue. A job is visible only to the session that started it.
"""

from __future__ import annotations

import re
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

JOB_ID = re.compile(r"[A-Za-z0-9_-]{8,64}")
KEEP_S = 600.0  # finished jobs stay readable this long
MAX_JOBS = 512  # the board never grows past this: the oldest finished jobs go first


@dataclass
class Job:
    id: str
    owner: str
    kind: str  # "upload", "recording", ...
    phase: str = "starting"
    percent: float = 0.0
    done: bool = False
    error: str | None = None
    started: float = field(default_factory=time.time)
    updated: float = field(default_factory=time.time)

    def public(self) -> dict:
        d = asdict(self)
        d.pop("owner")
        d["elapsed_s"] = round(self.updated - self.started, 3)
        return d


class JobBoard:
    def __init__(self) -> None:
        self._jobs: dict[str, Job] = {}
        self._lock = threading.Lock()

    def start(self, job_id: str | None, owner: str, kind: str) -> Callable[[str, float], None]:
        """Register a job and return its `progress(phase, fraction)`; no id: a progress that records nothing."""
        if not job_id:
            return lambda phase, fraction: None
        if not JOB_ID.fullmatch(job_id):
            raise ValueError("job: expected 8 to 64 letters, digits, '-' or '_'")
        with self._lock:
            self._prune()
            old = self._jobs.get(job_id)
            if old is not None and (old.owner != owner or not old.done):
                raise ValueError("job: this id is in use; pick a new random id")
            self._jobs[job_id] = Job(job_id, owner, kind)

        def progress(phase: str, fraction: float) -> None:
            with self._lock:
                job = self._jobs.get(job_id)
                if job is not None and not job.done:
                    job.phase = phase
                    job.percent = round(100.0 * min(max(float(fraction), 0.0), 1.0), 1)
                    job.updated = time.time()

        return progress

    def finish(self, job_id: str | None, error: str | None = None) -> None:
        if not job_id:
            return
        with self._lock:
            job = self._jobs.get(job_id)
            if job is None:
                return
            job.done, job.error, job.updated = True, error, time.time()
            if error is None:
                job.phase, job.percent = "done", 100.0
            else:
                job.phase = "failed"

    def get(self, job_id: str, owner: str | None) -> dict:
        with self._lock:
            job = self._jobs.get(job_id)
            if job is None or job.owner != owner:
                raise KeyError(f"no job {job_id!r} of this session")
            return job.public()

    def forget_owner(self, owner: str) -> None:
        with self._lock:
            for k in [k for k, j in self._jobs.items() if j.owner == owner]:
                del self._jobs[k]

    def _prune(self) -> None:
        now = time.time()
        for k in [k for k, j in self._jobs.items() if j.done and now - j.updated > KEEP_S]:
            del self._jobs[k]
        if len(self._jobs) >= MAX_JOBS:
            finished = sorted((j.updated, k) for k, j in self._jobs.items() if j.done)
            for _, k in finished[: len(self._jobs) - MAX_JOBS + 1]:
                del self._jobs[k]
            if len(self._jobs) >= MAX_JOBS:
                raise ValueError("job: too many jobs in progress; try again shortly")
