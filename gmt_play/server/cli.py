"""`gmt-play serve`: the playground on its built-in defaults."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub) -> None:
    from gmt_play.server.config import ServeConfig

    d = ServeConfig()
    p = sub.add_parser("serve", help="the playground: FastAPI + viser, live simulation in the browser")
    p.add_argument("--host", default=d.host, help="bind address (default 127.0.0.1; others need the printed token)")
    p.add_argument("--port", type=int, default=d.port)
    p.add_argument("--viser-port", type=int, default=d.viser_port, help="unused ports are picked for session views")
    p.add_argument("--policies", default=str(d.policies_dir), help="folder of trained policies")
    p.add_argument("--default-policy", default=d.default_policy,
                   help=f"name of the policy new sessions start with (default {d.default_policy}; else the first)")  # fmt: skip
    p.add_argument("--motions", action="append", default=None, help="motion folder or manifest (repeatable)")
    p.add_argument("--data-dir", default=str(d.data_dir), help="where uploads are stored")
    p.add_argument("--max-sessions", type=int, default=d.max_sessions)
    p.add_argument("--upload-limit-mb", type=float, default=d.upload_limit_mb)
    p.add_argument("--csv-fps", type=float, default=None, help="frame rate of dataset CSV files")
    p.add_argument("--token", default=None, help="access token for non-loopback binds (default: generated)")
    p.add_argument("--no-auth", action="store_true", help="allow a non-loopback bind without a token")
    p.add_argument("--allowed-host", action="append", default=[], metavar="NAME",
                   help="a further host name the tokenless local playground answers to (repeatable; "
                   "127.0.0.1, localhost and [::1] always work)")  # fmt: skip
    p.add_argument("--max-uploads", type=int, default=d.max_uploads_per_session,
                   help=f"uploads a session may hold (default {d.max_uploads_per_session})")  # fmt: skip
    p.add_argument("--max-upload-frames", type=int, default=d.max_upload_frames_per_session,
                   help=f"frames a session's uploaded motions may hold in all (default {d.max_upload_frames_per_session})")  # fmt: skip
    p.set_defaults(func=_serve)


def _serve(args: argparse.Namespace) -> int:
    import secrets

    import uvicorn

    from gmt_play.server.app import create_app
    from gmt_play.server.config import ServeConfig

    cfg = ServeConfig(
        host=args.host, port=args.port, viser_port=args.viser_port, policies_dir=Path(args.policies),
        default_policy=args.default_policy,
        motions_dirs=[Path(m) for m in args.motions] if args.motions else ServeConfig().motions_dirs,
        data_dir=Path(args.data_dir), max_sessions=args.max_sessions, upload_limit_mb=args.upload_limit_mb,
        csv_fps=args.csv_fps, no_auth=args.no_auth, allowed_hosts=list(args.allowed_host),
        max_uploads_per_session=args.max_uploads, max_upload_frames_per_session=args.max_upload_frames,
    )  # fmt: skip
    if cfg.public and not cfg.no_auth:
        cfg.token = args.token or secrets.token_urlsafe(24)
    _scratch_in(cfg.data_dir)
    api = create_app(cfg)
    app = api
    if cfg.token:
        from gmt_play.server.auth import TokenAuth

        app = TokenAuth(api, cfg.token)
    state = api.state
    catalog = state.catalog
    n_pol = len(catalog.list_policies(None))
    url = f"http://{'127.0.0.1' if cfg.host in ('0.0.0.0', '::') else cfg.host}:{cfg.port}/"
    print(f"gmt-play serve: {url}{'?token=' + cfg.token if cfg.token else ''}", flush=True)
    print(f"  {n_pol} polic{'y' if n_pol == 1 else 'ies'} in {cfg.policies_dir}"
          + ("" if n_pol else " — none trained yet: motions play kinematically")
          + f"; {len(catalog.list_motions(None))} motions; uploads under {cfg.data_dir}", flush=True)  # fmt: skip
    if cfg.public and cfg.no_auth:
        print("  WARNING: listening on a public address without a token (--no-auth)", flush=True)
    _report_start(catalog.skipped, state.orphans_removed, catalog.upload_dir)
    # Open WebSockets (streams, 3D views) must not hold a shutdown forever.
    uvicorn.run(
        app, host=cfg.host, port=cfg.port, log_level="warning", ws="websockets-sansio", timeout_graceful_shutdown=3
    )
    return 0


def _scratch_in(data_dir: Path) -> None:
    """Temporary files under the data folder, like everything else the server writes: spooled
    uploads, and what libraries put in $TMPDIR (onnxruntime's telemetry keeps a `.ses` file there
    from its import on). Before anything imports them; session processes inherit it."""
    import os
    import tempfile

    scratch = data_dir / "tmp"
    scratch.mkdir(parents=True, exist_ok=True)
    os.environ["TMPDIR"] = str(scratch.resolve())
    tempfile.tempdir = None  # read $TMPDIR again


def _report_start(skipped: list, orphans: list[str], upload_dir: Path) -> None:
    """What the server left out, and why: a file that is not listed is otherwise a silent mystery."""
    for s in skipped:
        print(f"  skipped {s.kind}: {s}", flush=True)
    if orphans:
        print(f"  removed {len(orphans)} upload folder{'' if len(orphans) == 1 else 's'} of sessions that no "
              f"longer exist (a previous server's) from {upload_dir}", flush=True)  # fmt: skip
