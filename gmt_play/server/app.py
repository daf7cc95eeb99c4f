"""The FastAPI application: the web page, a REST + WebSocket API, and each session's viser view
proxied under /viser/<session>/ so that everything is reachable through one port.

In front of it: a request body limit (the upload limit plus room for the form), and on a tokenless
loopback bind a Host check. Every JSON answer has NaN and infinities as null.
"""

from __future__ import annotations

import asyncio
import csv
import io
import json
import math
import time
from contextlib import asynccontextmanager
from typing import TYPE_CHECKING, Annotated, Literal, cast

from fastapi import FastAPI, File, Form, HTTPException, Request, UploadFile, WebSocket, WebSocketDisconnect
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, Field, model_validator

from gmt_play import __version__
from gmt_play.server.ab import MAX_OFFSET_M
from gmt_play.server.atlas import atlas_file
from gmt_play.server.catalog import Catalog, UploadError, hide_paths
from gmt_play.server.config import ServeConfig
from gmt_play.server.guards import BodyLimit, HostCheck
from gmt_play.server.jobs import JobBoard
from gmt_play.server.manager import SessionLimitError, SessionManager
from gmt_play.server.session import SessionFailed, json_safe, route_mujoco_warnings

if TYPE_CHECKING:
    from websockets.typing import Subprotocol

    from gmt_play.server.catalog import PolicyEntry

CHUNK = 1 << 20
FORM_ROOM = 256 * 1024  # what a request may carry beyond the upload limit: form fields, a config, part headers


class SafeJSONResponse(JSONResponse):
    """JSON without NaN or infinities (as null): one bad number must not make an endpoint fail."""

    def render(self, content) -> bytes:
        return json.dumps(json_safe(content), ensure_ascii=False, allow_nan=False, separators=(",", ":")).encode()


# Finite and at most a million either way: no control value means anything past that (the page's
# widest range is ±180°), and a 1e308 joint angle or heading turns the simulation into NaNs.
Finite = Annotated[float, Field(ge=-1e6, le=1e6, allow_inf_nan=False)]
# A joint angle past a full turn is no pose.
Angle = Annotated[float, Field(ge=-2 * math.pi, le=2 * math.pi, allow_inf_nan=False)]
Name = Annotated[str, Field(max_length=200)]


class SessionCreate(BaseModel):
    motion_id: str | None = None
    policy_id: str | None = None  # "none" for kinematic playback; omitted: the default policy


class Control(BaseModel):
    """One control action. Fields used per action: seek(time), speed(value), loop(value),
    push(direction deg, strength m/s), random_push(strength, interval s), motion(motion_id, blend s),
    queue(motion_ids), override(joints {name: rad}, weight 0-1), heading(degrees), camera(follow),
    ghost(visible), policy(policy_id or null), auto_reset(value), open(motion_id, time: clip seconds),
    ab(policy_id: B, or null to end A/B), ab_view(offset m, show both|a|b); play, pause, step, reset,
    start_here take none."""

    action: Literal["play", "pause", "step", "reset", "seek", "start_here", "speed", "loop", "push", "random_push",
                    "motion", "queue", "override", "heading", "camera", "ghost", "policy", "auto_reset", "upload_status",
                    "open", "ab", "ab_view"]  # fmt: skip
    # Every number finite and in range: a NaN would reach the simulation and every later state.
    time: Annotated[float, Field(ge=0, le=1e9, allow_inf_nan=False)] | None = None  # seconds of motion time
    value: bool | Finite | None = None  # speed 0.1-2, loop / auto_reset on or off (checked below)
    direction: Finite | None = None
    strength: Annotated[float, Field(ge=0, le=5, allow_inf_nan=False)] | None = None
    interval: Annotated[float, Field(ge=0.1, le=60, allow_inf_nan=False)] | None = None
    motion_id: Name | None = None
    blend: Annotated[float, Field(ge=0, le=10, allow_inf_nan=False)] | None = None
    motion_ids: Annotated[list[Name], Field(max_length=100)] | None = None
    joints: Annotated[dict[Annotated[str, Field(max_length=100)], Angle], Field(max_length=64)] | None = None
    weight: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] | None = None
    degrees: Finite | None = None
    follow: bool | None = None
    visible: bool | None = None
    policy_id: Name | None = None
    text: Annotated[str, Field(max_length=2000)] | None = None
    offset: Annotated[float, Field(ge=0, le=MAX_OFFSET_M, allow_inf_nan=False)] | None = None  # B beside A (m)
    show: Literal["both", "a", "b"] | None = None

    @model_validator(mode="after")
    def _fits_the_action(self) -> Control:
        needed = {"seek": ("time",), "speed": ("value",), "loop": ("value",), "auto_reset": ("value",),
                  "motion": ("motion_id",), "queue": ("motion_ids",), "heading": ("degrees",),
                  "open": ("motion_id", "time")}.get(self.action, ())  # fmt: skip
        for name in needed:
            if getattr(self, name) is None:
                raise ValueError(f"{self.action} needs {name!r}")
        if self.action == "ab_view" and self.offset is None and self.show is None:
            raise ValueError("ab_view needs 'offset' or 'show'")
        # speed needs a value (checked above)
        if self.action == "speed" and (isinstance(self.value, bool) or not 0.1 <= cast(float, self.value) <= 2.0):
            raise ValueError(f"speed: value must be a number from 0.1 to 2, got {self.value!r}")
        if self.action in ("loop", "auto_reset") and not isinstance(self.value, bool):
            raise ValueError(f"{self.action}: value must be true or false, got {self.value!r}")
        return self


async def _read_limited(upload: UploadFile, limit: int) -> bytes:
    """Read at most limit + 1 bytes: an oversized upload is refused without being held in memory."""
    buf = bytearray()
    while chunk := await upload.read(CHUNK):
        buf += chunk
        if len(buf) > limit:
            raise UploadError(f"{upload.filename!r} is over the upload limit of {limit / 1e6:.1f} MB", 413)
    return bytes(buf)


def create_app(config: ServeConfig, catalog: Catalog | None = None) -> FastAPI:
    route_mujoco_warnings()  # policies are loaded (and probed) here too
    catalog = catalog or Catalog(config.policies_dir, config.motions_dirs, config.data_dir, config.csv_fps,
                                 max_uploads=config.max_uploads_per_session,
                                 max_upload_frames=config.max_upload_frames_per_session,
                                 default_policy=config.default_policy)  # fmt: skip
    # At start no session exists: a session-id folder under uploads is a crashed server's leftover.
    orphans = catalog.remove_orphaned_uploads()
    jobs = JobBoard()
    manager = SessionManager(catalog, config.max_sessions, config.idle_timeout_s, config.viser_port,
                             direct_view=not config.public, processes=config.session_processes,
                             upload_limit=config.upload_limit_bytes, grace_s=config.session_grace_s,
                             on_close=jobs.forget_owner)  # fmt: skip

    @asynccontextmanager
    async def lifespan(_: FastAPI):
        yield
        manager.shutdown()

    app = FastAPI(title="gmt-play playground", version=__version__, lifespan=lifespan,
                  default_response_class=SafeJSONResponse,
                  description="Run G1 tracking policies in MuJoCo from the browser.")  # fmt: skip
    app.state.catalog, app.state.manager, app.state.config, app.state.jobs = catalog, manager, config, jobs
    app.state.orphans_removed = orphans
    limit_mb = config.upload_limit_bytes / 2**20
    app.add_middleware(BodyLimit, limit=config.upload_limit_bytes + FORM_ROOM,
                       detail=f"the request is over the upload limit of {limit_mb:g} MB (all its files together; "
                       "serve --upload-limit-mb sets it)")  # fmt: skip
    if config.host_checked:  # added last: the outermost guard, before anything reads the request
        app.add_middleware(HostCheck, allowed=config.host_names())

    # Every message the page shows goes through hide_paths: the server's file layout is not the user's business.
    @app.exception_handler(KeyError)
    async def _not_found(_: Request, err: KeyError):
        return JSONResponse({"detail": hide_paths(str(err.args[0]) if err.args else "not found")}, status_code=404)

    @app.exception_handler(UploadError)
    async def _bad_upload(_: Request, err: UploadError):
        return JSONResponse({"detail": hide_paths(str(err))}, status_code=err.status)

    @app.exception_handler(ValueError)
    async def _bad_request(_: Request, err: ValueError):
        return JSONResponse({"detail": hide_paths(str(err))}, status_code=400)

    @app.exception_handler(SessionFailed)
    async def _session_failed(_: Request, err: SessionFailed):
        """The session's steps raise (its policy, say): the request was fine, the session cannot do it."""
        return JSONResponse({"detail": hide_paths(str(err))}, status_code=409)

    @app.exception_handler(TimeoutError)
    async def _no_answer(_: Request, err: TimeoutError):
        """A session that does not answer (a hung one is stopped meanwhile): the reason, never a 500."""
        return JSONResponse({"detail": hide_paths(str(err))}, status_code=503)

    @app.exception_handler(RequestValidationError)
    async def _invalid(_: Request, err: RequestValidationError):
        # The refused input is echoed back: a NaN in it must not turn the 422 into a 500.
        return SafeJSONResponse({"detail": jsonable_encoder(err.errors())}, status_code=422)

    # -- page ----------------------------------------------------------------------------------------

    @app.get("/", include_in_schema=False)
    def index():
        return FileResponse(config.web_dir / "index.html")

    if config.web_dir.exists():
        app.mount("/static", StaticFiles(directory=config.web_dir), name="static")

    # -- catalog -------------------------------------------------------------------------------------

    @app.get("/api/health")
    def health():
        return {"status": "ok", "version": __version__, "sessions": manager.active(),
                "max_sessions": manager.max_sessions, "policies": len(catalog.list_policies(None)),
                "motions": len(catalog.list_motions(None)), "skipped": [s.public() for s in catalog.skipped]}  # fmt: skip

    def listed(p) -> dict:
        """A policy as the page lists it, with the address of its expert atlas when it has one."""
        return {**p.public(), "atlas": atlas_url(p)}

    def atlas_url(p) -> str | None:
        from urllib.parse import quote

        return f"/atlas/{quote(p.name)}/" if catalog.atlas_dir(p) is not None else None

    @app.get("/api/policies")
    def policies(session: str | None = None):
        return {"policies": [listed(p) for p in catalog.list_policies(session)],
                "default": None if catalog.default_policy() is None else cast("PolicyEntry", catalog.default_policy()).id,
                "message": None if catalog.default_policy() else
                "No trained policy is installed yet: motions play kinematically. Upload a policy to simulate."}  # fmt: skip

    @app.post("/api/policies")
    async def upload_policy(session_id: str = Form(...), file: UploadFile = File(...),
                            config_file: UploadFile | None = File(None),
                            extra_files: list[UploadFile] | None = File(None)):  # fmt: skip
        """`extra_files`: what the config names (an observation spec, a robot MJCF and its meshes),
        by the names it uses; a config may name nothing else but built-in names."""
        manager.get(session_id)
        data = await _read_limited(file, config.upload_limit_bytes)
        cfg = await _read_limited(config_file, config.upload_limit_bytes) if config_file else None
        extras = [(f.filename or "", await _read_limited(f, config.upload_limit_bytes)) for f in extra_files or []]
        entry = await asyncio.to_thread(catalog.upload_policy, session_id, file.filename or "", data,
                                        config.upload_limit_bytes, config_file.filename if config_file else None, cfg,
                                        extras)  # fmt: skip
        return entry.public()

    @app.get("/api/motions")
    def motions(session: str | None = None, q: str = "", category: str = ""):
        items = catalog.list_motions(session, q, category)
        return {"motions": [m.public() for m in items],
                "categories": sorted({m.category for m in catalog.list_motions(session)})}  # fmt: skip

    @app.get("/api/motions/{motion_id}")
    def motion(motion_id: str, session: str | None = None):
        entry, m = catalog.get_motion(motion_id, session)
        return {**entry.public(), "root_height": [float(m.root_pos[:, 2].min()), float(m.root_pos[:, 2].max())]}

    @app.post("/api/motions")
    async def upload_motion(session_id: str = Form(...), file: UploadFile = File(...), fps: float | None = Form(None),
                            job: str | None = Form(None)):  # fmt: skip
        """Human motion (.npy MDM/HumanML3D, .bvh) is retargeted here; poll /api/jobs/{job} meanwhile."""
        manager.get(session_id)
        progress = jobs.start(job, session_id, "upload")
        try:
            progress("receiving", 0.0)
            data = await _read_limited(file, config.upload_limit_bytes)
            entry = await asyncio.to_thread(catalog.upload_motion, session_id, file.filename or "", data,
                                            config.upload_limit_bytes, fps, progress)  # fmt: skip
        except Exception as err:
            jobs.finish(job, str(err))
            raise
        jobs.finish(job)
        return entry.public()

    @app.get("/api/jobs/{job_id}")
    def job_state(job_id: str, session: str):
        """Phase and percent of a long request this session started (upload, recording export)."""
        return jobs.get(job_id, session)

    @app.delete("/api/motions/{motion_id}")
    def delete_motion(motion_id: str, session: str):
        catalog.delete_motion(motion_id, session)
        return {"deleted": motion_id}

    # -- expert atlas ---------------------------------------------------------------------------------

    @app.get("/atlas/{name}", include_in_schema=False)
    def atlas_root(name: str):
        from urllib.parse import quote

        atlas_dir(name)  # 404 unless the policy has one
        return RedirectResponse(f"/atlas/{quote(name)}/", status_code=307)

    @app.get("/atlas/{name}/{path:path}", include_in_schema=False)
    def atlas(name: str, path: str):
        """A policy's expert atlas: static files of `<policies>/<name>.atlas/`, nothing outside it."""
        found = atlas_file(atlas_dir(name), path)
        if found is None:
            raise HTTPException(404, f"{path or 'index.html'!r} is not in the expert atlas of {name!r}")
        return FileResponse(found, headers={"x-content-type-options": "nosniff"})

    def atlas_dir(name: str):
        entry = next((p for p in catalog.list_policies(None) if p.name == name), None)
        folder = None if entry is None else catalog.atlas_dir(entry)
        if folder is None:
            raise HTTPException(404, f"policy {name!r} has no expert atlas")
        return folder

    # -- sessions ------------------------------------------------------------------------------------

    @app.post("/api/sessions")
    async def create_session(body: SessionCreate):
        motion_id = body.motion_id or next(iter(m.id for m in catalog.list_motions(None)), None)
        if motion_id is None:
            raise HTTPException(400, "no motions available: start serve with --motions DIR")
        policy_id = None if body.policy_id == "none" else body.policy_id
        if body.policy_id is None and catalog.default_policy() is not None:
            policy_id = cast("PolicyEntry", catalog.default_policy()).id
        try:
            s = await asyncio.to_thread(manager.create, motion_id, policy_id)
        except (SessionLimitError, TimeoutError) as err:  # all in use, or a session process that did not start
            return JSONResponse({"detail": hide_paths(str(err))}, status_code=503)
        return s.state()

    @app.get("/api/sessions/{sid}")
    def session_state(sid: str):
        return manager.get(sid).state()

    @app.post("/api/sessions/{sid}/control")
    async def control(sid: str, body: Control):
        s = manager.get(sid)
        args = body.model_dump(exclude_none=True)
        action = args.pop("action")
        await asyncio.to_thread(s.command, action, **args)
        return s.state()

    @app.delete("/api/sessions/{sid}")
    def delete_session(sid: str):
        manager.get(sid)
        manager.close(sid)  # its uploads and jobs go with it
        return {"closed": sid}

    @app.get("/api/sessions/{sid}/metrics.csv")
    async def metrics_csv(sid: str):
        rows = list(await asyncio.to_thread(lambda: manager.get(sid).metric_rows))
        buf = io.StringIO()
        first = ["step", "motion_time", "motion", "clip_time"]
        keys = first + sorted({k for r in rows for k in r} - set(first))
        w = csv.DictWriter(buf, fieldnames=keys or ["step"])
        w.writeheader()
        w.writerows(rows)
        return Response(buf.getvalue(), media_type="text/csv",
                        headers={"content-disposition": f'attachment; filename="gmt-play-{sid[:6]}.csv"'})  # fmt: skip

    @app.get("/api/sessions/{sid}/summary")
    async def run_summary(sid: str):
        """The current run (since the last reset, start-here, policy switch or replay): errors, falls,
        completion, per-body errors, peak torques, as `gmt-play eval` reports a clip."""
        return await asyncio.to_thread(lambda: manager.get(sid).summary())

    async def _export(sid: str, job: str | None, what: str, make) -> str | bytes:
        """Run an export off the event loop, reporting it as job `job` (the page polls it)."""
        s = manager.get(sid)
        progress = jobs.start(job, sid, what)
        progress(f"writing {what}", 0.1)
        try:
            out = await asyncio.to_thread(make, s)
        except Exception as err:
            jobs.finish(job, str(err))
            raise
        jobs.finish(job)
        return out

    @app.get("/api/sessions/{sid}/run.csv")
    async def run_csv(sid: str, job: str | None = None, side: Literal["a", "b"] = "a"):
        """Every step of the current run: motion, clip time, errors, torque ratios, gating, falls;
        `side=b`: B's run in A/B mode."""
        text = await _export(sid, job, "run.csv", lambda s: s.run_csv(side))
        name = f"gmt-play-run-{sid[:6]}{'-b' if side == 'b' else ''}.csv"
        return Response(text, media_type="text/csv", headers={"content-disposition": f'attachment; filename="{name}"'})

    @app.get("/api/sessions/{sid}/run.json")
    async def run_json(sid: str, job: str | None = None):
        """The summary and every step of the current run (columns + rows, as in run.csv)."""
        text = await _export(sid, job, "run.json", lambda s: s.run_json())
        return Response(text, media_type="application/json",
                        headers={"content-disposition": f'attachment; filename="gmt-play-run-{sid[:6]}.json"'})  # fmt: skip

    @app.get("/api/sessions/{sid}/recording.rrd")
    async def recording(sid: str, job: str | None = None):
        try:
            data = await _export(sid, job, "recording", lambda s: s.recording_bytes(config.data_dir / "recordings"))
        except ValueError as err:
            raise HTTPException(404, str(err)) from None
        return Response(data, media_type="application/octet-stream",
                        headers={"content-disposition": f'attachment; filename="gmt-play-{sid[:6]}.rrd"'})  # fmt: skip

    @app.websocket("/api/sessions/{sid}/stream")
    async def stream(ws: WebSocket, sid: str):
        try:
            s = manager.get(sid)
        except KeyError:
            await ws.close(code=1008)
            return
        await ws.accept()
        s.stream_clients += 1
        last = s.seq
        closed = asyncio.Event()

        async def watch() -> None:
            # The stream only sends; this notices a closed tab even while no messages flow.
            try:
                while (await ws.receive())["type"] != "websocket.disconnect":
                    pass
            finally:
                closed.set()

        def gone() -> str | None:
            """Why the session cannot stream any more (ended, or closed), or None."""
            if manager.sessions.get(sid) is not s:
                return manager.gone.get(sid, "closed")
            return getattr(s, "ended", None)

        watcher = asyncio.create_task(watch())
        try:
            while not closed.is_set():
                why = gone()
                if why is not None:  # the page is told why, then (1008) that the session is gone
                    await ws.send_text(json.dumps({"status": "ended", "reason": hide_paths(why), "ended": True}))
                    await ws.close(code=1008)
                    break
                pending = [(q, m) for q, m in list(s.messages) if q > last]
                if len(pending) > 50:  # far behind: skip ahead rather than replay a backlog
                    pending = pending[-1:]
                for q, m in pending:
                    await ws.send_text(m)
                    last = q
                if not pending:
                    await asyncio.sleep(0.005)
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            watcher.cancel()
            s.stream_clients -= 1
            s.last_seen = time.time()

    # -- viser proxy -------------------------------------------------------------------------------

    @app.get("/viser/{sid}/{path:path}", include_in_schema=False)
    async def viser_http(sid: str, path: str, request: Request):
        import httpx

        port = manager.get(sid).scene.port
        async with httpx.AsyncClient() as client:
            r = await client.get(f"http://127.0.0.1:{port}/{path}", params=dict(request.query_params))
        return Response(r.content, status_code=r.status_code,
                        media_type=r.headers.get("content-type"))  # fmt: skip

    @app.websocket("/viser/{sid}")
    async def viser_ws(ws: WebSocket, sid: str):
        import websockets

        try:
            port = manager.get(sid).scene.port
        except KeyError:
            await ws.close(code=1008)
            return
        protocols = [p.strip() for p in ws.headers.get("sec-websocket-protocol", "").split(",") if p.strip()]
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=cast("list[Subprotocol]", protocols) or None,
                                      max_size=None, compression=None) as upstream:  # fmt: skip
            await ws.accept(subprotocol=upstream.subprotocol)

            async def to_browser():
                async for msg in upstream:
                    if isinstance(msg, bytes):
                        await ws.send_bytes(msg)
                    else:
                        await ws.send_text(msg)

            async def to_viser():
                while True:
                    msg = await ws.receive()
                    if msg["type"] == "websocket.disconnect":
                        return
                    await upstream.send(msg["bytes"] if msg.get("bytes") is not None else msg["text"])

            tasks = [asyncio.create_task(to_browser()), asyncio.create_task(to_viser())]
            _, rest = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            for t in rest:
                t.cancel()

    return app
