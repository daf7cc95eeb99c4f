"""Settings of `gmt-play serve`."""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
LOOPBACK = {"127.0.0.1", "localhost", "::1"}


def default_data_dir() -> Path:
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "gmt-play"


@dataclass
class ServeConfig:
    host: str = "127.0.0.1"
    port: int = 8000
    viser_port: int = 8080  # first port tried for the sessions' viser servers (the rest follow)
    policies_dir: Path = REPO / "policies"
    # The policy a new session starts with: this name when the policies folder has it, else its first.
    default_policy: str = "gmt_g1_default"
    motions_dirs: list[Path] = field(default_factory=lambda: [REPO / "motions"])
    data_dir: Path = field(default_factory=default_data_dir)
    max_sessions: int = 4
    upload_limit_mb: float = 50.0
    token: str | None = None  # required on non-loopback hosts unless no_auth
    no_auth: bool = False
    idle_timeout_s: float = 30.0  # a session with no stream and no request for this long is closed
    csv_fps: float | None = None  # frame rate for dataset CSV files that do not say theirs
    web_dir: Path = REPO / "web"
    session_processes: bool = True  # each session in its own process (isolation, all cores)
    # Uploads a session may hold at once (motions and policies), and the frames of its motions in all:
    # an upload is read into memory and stays there while its session lives.
    max_uploads_per_session: int = 20
    max_upload_frames_per_session: int = 2_000_000
    # A session process that leaves a request unanswered this long is taken for hung: it is stopped
    # and its slot freed (commands get the session's own 10 s on top, a policy switch 60 s).
    session_grace_s: float = 10.0
    # Host names a tokenless loopback playground answers to besides 127.0.0.1, localhost, [::1] and
    # the bound host (any port): everything else is refused, which stops DNS rebinding.
    allowed_hosts: list[str] = field(default_factory=list)

    @property
    def public(self) -> bool:
        return self.host not in LOOPBACK

    @property
    def host_checked(self) -> bool:
        """Tokenless loopback: nothing but the Host header tells a local page from a rebinding one."""
        return self.host in LOOPBACK and not self.token

    def host_names(self) -> list[str]:
        return sorted({"127.0.0.1", "localhost", "::1", self.host, *self.allowed_hosts})

    @property
    def upload_limit_bytes(self) -> int:
        return int(self.upload_limit_mb * 1024 * 1024)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["token"] = "***" if self.token else None
        return {k: (str(v) if isinstance(v, Path) else v) for k, v in d.items()}
