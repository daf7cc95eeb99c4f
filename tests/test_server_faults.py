"""The playground under faults and hostile input: oversized bodies, upload quotas, sessions whose
policy raises or whose process dies or hangs, bad control values, policy configs that name server
files, foreign Host headers, and what the server reports at start."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import threading
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from live_serve import endless_chunked_upload, upload_head
from readiness import wait_ready
from server_helpers import gating_policy, raising_policy
from starlette.websockets import WebSocketDisconnect

from gmt_play.server.app import create_app
from gmt_play.server.config import REPO, ServeConfig

WAVE = (REPO / "motions" / "wave.npz").read_bytes()
PATHLIKE = re.compile(r"(?<![\w.])/(?:[\w.-]+/)+")


@pytest.fixture(scope="module")
def gating_dir(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("gating")
    gating_policy(folder)
    return folder


@pytest.fixture(scope="module")
def boom_dir(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("boom")
    raising_policy(folder)
    return folder


def config(tmp_path: Path, policies: Path | None = None, **kw) -> ServeConfig:
    kw.setdefault("allowed_hosts", ["testserver"])  # the TestClient's Host
    return ServeConfig(data_dir=tmp_path / "data", policies_dir=policies or tmp_path / "no-policies", **kw)


def client(tmp_path: Path, policies: Path | None = None, **kw) -> TestClient:
    return TestClient(create_app(config(tmp_path, policies, **kw)))


def new_session(c: TestClient, **body) -> str:
    r = c.post("/api/sessions", json=body)
    assert r.status_code == 200, r.text
    return r.json()["id"]


def wait_for(predicate, timeout: float = 20.0, every: float = 0.1):
    deadline = time.time() + timeout
    while time.time() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(every)
    return predicate()


def upload(c: TestClient, sid: str, name: str, data: bytes):
    return c.post("/api/motions", data={"session_id": sid}, files={"file": (name, data)})


# -- 1. body size ------------------------------------------------------------------------------------


def test_an_oversized_body_of_unknown_length_is_refused_while_it_streams(tmp_path):
    sent = 0

    def body():  # a 5 MB file part in 64 KB pieces, made as they are sent (chunked: no Content-Length)
        nonlocal sent
        yield b'--x\r\nContent-Disposition: form-data; name="file"; filename="big.npz"\r\n\r\n'
        for _ in range(80):
            sent += 65536
            yield b"0" * 65536

    with client(tmp_path, upload_limit_mb=1.0) as c:
        r = c.post("/api/motions", content=body(), headers={"content-type": "multipart/form-data; boundary=x"})
        assert r.status_code == 413 and "upload limit of 1 MB" in r.json()["detail"], r.text
        assert c.get("/api/health").status_code == 200


def _serve(app) -> tuple[object, int, threading.Thread]:
    import uvicorn

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    wait_ready(lambda: server.started, thread.is_alive, "uvicorn")  # while it runs: a loaded machine is slow
    return server, port, thread


def _rest(sock: socket.socket, answer: bytes) -> bytes:
    """The rest of an answer: the server closes the connection after a 413."""
    sock.settimeout(5)
    try:
        while chunk := sock.recv(65536):
            answer += chunk
    except (ConnectionResetError, TimeoutError):
        pass
    return answer


def test_an_oversized_body_is_refused_before_it_is_read_on_a_real_server(tmp_path):
    server, port, thread = _serve(create_app(config(tmp_path, upload_limit_mb=1.0)))
    try:
        # Content-Length says 1.5 GB: the answer comes before a byte of the body is sent.
        with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
            t0 = time.perf_counter()
            sock.sendall(upload_head(port, "Content-Length: 1500000000\r\n"))
            answer = sock.recv(65536)
            declared_s = time.perf_counter() - t0
            answer = _rest(sock, answer)
        assert answer.startswith(b"HTTP/1.1 413"), answer[:200]
        assert b"upload limit" in answer and declared_s < 2.0

        # Chunked: the server stops at the limit; the client sees the 413 long before it would finish.
        # (a well-formed file part that never ends: the form parser would spool it all)
        part = b'--x\r\nContent-Disposition: form-data; name="file"; filename="big.npz"\r\n\r\n'
        with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
            t0 = time.perf_counter()
            sent, answer = endless_chunked_upload(sock, port, part, cap=64 * 2**20)
            chunked_s = time.perf_counter() - t0
            answer = _rest(sock, answer)
        assert answer.startswith(b"HTTP/1.1 413"), (sent, answer[:200])
        assert sent < 32 * 2**20, sent  # the limit (1 MB) plus what the socket buffers held
        print(f"413 after a declared 1.5 GB: {declared_s * 1e3:.1f} ms; chunked: {chunked_s * 1e3:.1f} ms, "
              f"{sent / 2**20:.1f} MB sent")  # fmt: skip
    finally:
        server.should_exit = True
        thread.join(10)


# -- 2. quota and freeing ----------------------------------------------------------------------------


@pytest.mark.slow  # a session process (spawned) or a live server
def test_upload_quota_per_session_and_uploads_freed_with_the_session(tmp_path):
    with client(tmp_path, session_processes=False, max_uploads_per_session=2) as c:
        catalog = c.app.state.catalog
        sid = new_session(c)
        first = upload(c, sid, "a.npz", WAVE)
        assert first.status_code == 200, first.text
        wave_frames = first.json()["frames"]
        assert upload(c, sid, "b.npz", WAVE).status_code == 200
        r = upload(c, sid, "c.npz", WAVE)
        assert r.status_code == 429 and "upload quota" in r.json()["detail"]
        assert "max_uploads_per_session" in r.json()["detail"] and "2 uploads" in r.json()["detail"]
        # deleting one frees its place
        assert c.delete(f"/api/motions/{first.json()['id']}", params={"session": sid}).status_code == 200
        assert upload(c, sid, "c.npz", WAVE).status_code == 200
        # the session's uploads go with it: lists, loaded clips (the memory) and files
        ids = {m.id for m in catalog.motions.values() if m.owner == sid}
        assert len(ids) == 2 and ids <= set(catalog._cache)
        assert c.delete(f"/api/sessions/{sid}").status_code == 200
        assert not ids & set(catalog._cache) and not (catalog.upload_dir / sid).exists()

    with client(tmp_path / "idle", session_processes=False, idle_timeout_s=2.0) as c:
        catalog = c.app.state.catalog  # an idle session is reaped with its uploads too
        other = new_session(c)
        ids = {upload(c, other, "d.npz", WAVE).json()["id"]}
        assert ids <= set(catalog._cache)
        assert wait_for(lambda: c.get("/api/health").json()["sessions"] == 0, 15)
        assert not ids & set(catalog._cache) and not (catalog.upload_dir / other).exists()

    with client(tmp_path / "frames", session_processes=False,
                max_upload_frames_per_session=int(wave_frames * 1.5)) as c:  # fmt: skip
        sid = new_session(c)
        assert upload(c, sid, "a.npz", WAVE).status_code == 200
        r = upload(c, sid, "b.npz", WAVE)
        detail = r.json()["detail"]
        assert r.status_code == 429 and "max_upload_frames_per_session" in detail and str(wave_frames) in detail
        assert len(list((tmp_path / "frames" / "data" / "uploads" / sid).iterdir())) == 1  # the refused file is gone


def test_the_upload_limits_reach_the_motion_readers(tmp_path, monkeypatch):
    from gmt_play.motion import validate

    seen = []

    def limits_for_upload(upload_limit_bytes: int):
        seen.append(upload_limit_bytes)
        return validate.Limits(max_frames=10)

    monkeypatch.setattr(validate, "limits_for_upload", limits_for_upload)
    with client(tmp_path, session_processes=False, upload_limit_mb=2.0) as c:
        sid = new_session(c)
        r = upload(c, sid, "wave.npz", WAVE)
        assert r.status_code == 400 and "limit 10" in r.json()["detail"], r.text
        assert seen == [2 * 2**20]


# -- 3. session faults -------------------------------------------------------------------------------


def _stream_until(c: TestClient, sid: str, action, accept, n: int = 200) -> dict:
    """Open the stream, run `action`, and return the first message that `accept` takes."""
    with c.websocket_connect(f"/api/sessions/{sid}/stream") as ws:
        action()
        for _ in range(n):
            msg = json.loads(ws.receive_text())
            if accept(msg):
                return msg
    raise AssertionError("no such stream message")


@pytest.mark.parametrize("processes", [True, False], ids=["process", "in-process"])
def test_a_raising_policy_fails_the_run_with_the_reason_and_the_session_stays(tmp_path, boom_dir, processes):
    with client(tmp_path, boom_dir, session_processes=processes, max_sessions=1) as c:
        sid = new_session(c)
        st = wait_for(lambda: (s := c.get(f"/api/sessions/{sid}").json())["status"] == "failed" and s)
        assert st and st["reason"].startswith("policy error: ") and "boom: the forward pass failed" in st["reason"]
        assert st["playing"] is False and "/" not in st["reason"]
        # play tries again at once and says why it cannot; the stream carries the same reason
        answers = []
        msg = _stream_until(
            c, sid, lambda: answers.append(c.post(f"/api/sessions/{sid}/control", json={"action": "play"})),
            lambda m: m["status"] == "failed",
        )  # fmt: skip
        assert msg["reason"] == st["reason"]
        assert answers[0].status_code == 409 and answers[0].json()["detail"] == st["reason"]
        r = c.post(f"/api/sessions/{sid}/control", json={"action": "step"})
        assert r.status_code == 409 and "boom" in r.json()["detail"]
        # the session stays (and holds its slot): another policy, or none, runs in it
        assert c.get("/api/health").json()["sessions"] == 1
        assert c.post("/api/sessions", json={}).status_code == 503
        st = c.post(f"/api/sessions/{sid}/control", json={"action": "policy", "policy_id": None}).json()
        assert st["mode"] == "kinematic" and st["status"] == "running" and st["reason"] is None
        assert c.post(f"/api/sessions/{sid}/control", json={"action": "play"}).status_code == 200
        if not processes:
            assert c.app.state.manager.sessions[sid]._thread.is_alive()


def test_a_session_thread_that_stops_frees_its_slot(tmp_path):
    with client(tmp_path, session_processes=False, max_sessions=1) as c:
        sid = new_session(c)
        s = c.app.state.manager.sessions[sid]

        def stop() -> None:
            raise SystemExit("stopped from outside")

        s._answer_commands = stop
        r = wait_for(lambda: (r := c.get(f"/api/sessions/{sid}")).status_code == 404 and r)
        assert r and "the session thread stopped" in r.json()["detail"]
        assert c.get("/api/health").json()["sessions"] == 0
        new_session(c)


@pytest.mark.slow  # a session process (spawned) or a live server
def test_a_killed_session_process_ends_its_stream_and_frees_its_slot(tmp_path):
    with client(tmp_path, max_sessions=1) as c:
        sid = new_session(c)
        pid = c.app.state.manager.sessions[sid].process.pid
        msg = _stream_until(c, sid, lambda: os.kill(pid, signal.SIGKILL), lambda m: m.get("ended"))
        assert msg["status"] == "ended" and "exit code -9" in msg["reason"]
        r = c.get(f"/api/sessions/{sid}")
        assert r.status_code == 404 and "exit code -9" in r.json()["detail"]
        assert wait_for(lambda: c.get("/api/health").json()["sessions"] == 0, 5)
        new_session(c)  # its slot is free
        r = c.get(f"/api/sessions/{sid}")  # and later requests still hear why it went
        assert r.status_code == 404 and "exit code -9" in r.json()["detail"]


@pytest.mark.slow  # a session process (spawned) or a live server
def test_a_hung_session_process_gives_503_with_the_reason_and_is_stopped(tmp_path):
    with client(tmp_path, max_sessions=1, session_grace_s=1.5) as c:
        sid = new_session(c)
        process = c.app.state.manager.sessions[sid].process
        os.kill(process.pid, signal.SIGSTOP)  # answers nothing, and never will
        try:
            t0 = time.perf_counter()
            r = c.get(f"/api/sessions/{sid}")
            waited = time.perf_counter() - t0
            assert r.status_code == 503, r.text
            assert "stopped answering" in r.json()["detail"] and "was stopped" in r.json()["detail"]
            assert waited < 5.0
            assert wait_for(lambda: not process.is_alive(), 5)
            r = c.get(f"/api/sessions/{sid}")
            assert r.status_code == 404 and "stopped answering" in r.json()["detail"]
            assert wait_for(lambda: c.get("/api/health").json()["sessions"] == 0, 5)
            new_session(c)
            print(f"hung session: 503 after {waited:.2f} s (grace 1.5 s)")
        finally:
            if process.is_alive():
                os.kill(process.pid, signal.SIGKILL)


def test_a_session_process_answers_queries_while_a_command_runs(monkeypatch):
    """A policy switch can take a minute (it may import torch): the worker's loop still answers
    state queries meanwhile, so the API does not take the process for hung; commands keep their
    order."""
    import multiprocessing
    import types

    from gmt_play.server import session as session_module
    from gmt_play.server import worker

    release, ran = threading.Event(), []

    class SlowSession:  # what the worker needs of a PlaygroundSession
        def __init__(self, *args, **kwargs):
            self.scene = types.SimpleNamespace(num_clients=lambda: 0)

        def state(self) -> dict:
            return {"ran": list(ran)}

        def command(self, action: str, **args) -> None:
            if action == "policy":
                release.wait(30)
            ran.append(action)

        def close(self) -> None:
            pass

    monkeypatch.setattr(session_module, "PlaygroundSession", SlowSession)
    api, child = multiprocessing.Pipe()
    loop = threading.Thread(target=worker._worker_main, args=(child, "a" * 32, "m", None, {}, 0, True, 1), daemon=True)
    loop.start()
    assert api.poll(10) and api.recv()[0] == "started"
    api.send(("cmd", 1, "policy", {"policy_id": None}, None))
    api.send(("cmd", 2, "speed", {"value": 1.0}, None))
    api.send(("cmd", 3, "state", {}, None))
    assert api.poll(10)
    assert api.recv() == ("ack", 3, None, {"ran": [], "view_clients": 0})  # while the switch runs
    release.set()
    assert [api.recv()[1] for _ in range(2)] == [1, 2] and ran == ["policy", "speed"]
    api.send(("cmd", 4, "close", {}, None))
    assert api.recv()[:2] == ("ack", 4)
    loop.join(10)
    assert not loop.is_alive()


# -- 4. control values -------------------------------------------------------------------------------


def _strict(text: str):
    def refuse(constant: str):
        raise ValueError(f"not JSON: {constant}")

    return json.loads(text, parse_constant=refuse)


def test_control_values_are_finite_and_in_range(tmp_path):
    with client(tmp_path, session_processes=False) as c:
        sid = new_session(c)
        url = f"/api/sessions/{sid}/control"
        raw = lambda text: c.post(url, content=text, headers={"content-type": "application/json"})  # noqa: E731
        r = raw('{"action": "speed", "value": NaN}')
        assert r.status_code == 422
        _strict(r.text)  # the refusal echoes the input, as JSON
        for text in ('{"action": "seek", "time": Infinity}', '{"action": "heading", "degrees": NaN}',
                     '{"action": "push", "direction": -Infinity}', '{"action": "override", "joints": {"a": NaN}}',
                     '{"action": "speed", "value": 1e400}'):  # fmt: skip
            assert raw(text).status_code == 422, text
        bad = [
            {"action": "speed", "value": 5}, {"action": "speed", "value": 0.05}, {"action": "speed", "value": True},
            {"action": "speed"}, {"action": "seek"}, {"action": "seek", "time": -1},
            {"action": "push", "strength": 6}, {"action": "push", "strength": -1},
            {"action": "random_push", "strength": 1, "interval": 0.05},
            {"action": "random_push", "strength": 1, "interval": 61},
            {"action": "override", "joints": {}, "weight": 1.5}, {"action": "motion", "motion_id": "x", "blend": 11},
            {"action": "queue", "motion_ids": ["m"] * 101}, {"action": "motion"}, {"action": "heading"},
        ]  # fmt: skip
        for body in bad:
            assert c.post(url, json=body).status_code == 422, body
        for body in ({"action": "speed", "value": 0.1}, {"action": "speed", "value": 2},
                     {"action": "push", "direction": 720, "strength": 5},
                     {"action": "random_push", "strength": 0, "interval": 60}, {"action": "heading", "degrees": -90},
                     {"action": "seek", "time": 0}, {"action": "play"}):  # fmt: skip
            assert c.post(url, json=body).status_code == 200, body
        st = c.get(f"/api/sessions/{sid}")
        assert st.status_code == 200 and st.json()["speed"] == 2.0  # the last speed that was accepted

        # a number that is not finite inside the session is null in the state and the stream, never an error
        s = c.app.state.manager.sessions[sid]
        s.speed = float("nan")
        st = c.get(f"/api/sessions/{sid}")
        assert st.status_code == 200 and st.json()["speed"] is None
        msg = _stream_until(c, sid, lambda: None, lambda m: True)
        assert msg["speed"] is None
        assert all(_strict(text) for _, text in list(s.messages)[-5:])
        s.speed = 1.0


# -- 5. policy configs -------------------------------------------------------------------------------


def _spec_file() -> bytes:
    """The built-in GMT spec in the file language, under another name."""
    from gmt_play.obs import GMT_OFFICIAL

    def term(t: dict) -> dict:
        return {k: v for k, v in t.items() if v is not None and v != {}}

    obs = []
    for item in GMT_OFFICIAL.to_dict()["items"]:
        kind = item.pop("kind")
        obs.append(term(item) if kind == "term" else {kind: {**item, "terms": [term(t) for t in item["terms"]]}})
    return json.dumps({"name": "my-spec", "obs": obs}).encode()


def test_an_uploaded_policy_config_names_only_files_uploaded_with_it(tmp_path, gating_dir, boom_dir, monkeypatch):
    monkeypatch.delenv("GMT_PLAY_G1_MESHES", raising=False)
    from gmt_play.robot.mjcf import ModelOptions, build_mjcf

    onnx = next(gating_dir.glob("*.onnx")).read_bytes()
    with client(tmp_path, session_processes=False, max_uploads_per_session=50) as c:
        sid = new_session(c)

        def up(config: str, extras=(), name="config.toml", policy=("mine.onnx", onnx)):
            files = [("file", policy), ("config_file", (name, config.encode()))]
            files += [("extra_files", e) for e in extras]
            return c.post("/api/policies", data={"session_id": sid}, files=files)

        expected = ("config.toml: spec: expected a built-in spec name (gmt-official, gmt-play, mjlab-tracking) "
                    "or a file uploaded with the config")  # fmt: skip
        # the same answer whether or not the path exists: no oracle, and nothing is opened
        for spec in ("/etc/passwd", "/no/such/file.toml", "../../../../etc/hostname", "spec.toml", "3"):
            r = up(f'base = "gmt"\nspec = "{spec}"\n')
            assert r.status_code == 400 and r.json()["detail"] == expected, (spec, r.text)
        r = up('base = "gmt"\nrobot_xml = "/etc/passwd"\n')
        assert r.status_code == 400 and "robot_xml: expected the name of a robot MJCF" in r.json()["detail"]
        r = up('{"base": "gmt", "spec": "/etc/passwd"}', name="c.json")
        assert r.status_code == 400 and r.json()["detail"] == expected.replace("config.toml", "c.json")
        assert "not valid TOML" in up("spec = ").json()["detail"]

        # built-in names and files uploaded with the config are fine
        assert up('base = "gmt"\nspec = "gmt-official"\n').status_code == 200
        r = up('base = "gmt"\nspec = "my spec.json"\n', extras=[("my spec.json", _spec_file())])
        assert r.status_code == 200 and r.json()["spec"] == "my-spec", r.text
        xml = build_mjcf(ModelOptions(variant="g1_23dof"))
        assert "file=" not in xml
        r = up('base = "gmt"\nrobot_xml = "g1.xml"\n', extras=[("g1.xml", xml.encode())])
        assert r.status_code == 200, r.text
        st = c.post(f"/api/sessions/{sid}/control", json={"action": "policy", "policy_id": r.json()["id"]})
        assert st.status_code == 200 and st.json()["mode"] == "sim"

        # an uploaded MJCF may name only files uploaded with it
        evil = xml.replace("<worldbody>", '<asset><mesh name="x" file="/etc/passwd"/></asset><worldbody>', 1)
        r = up('base = "gmt"\nrobot_xml = "g1.xml"\n', extras=[("g1.xml", evil.encode())])
        assert r.status_code == 400 and "expected the name of a file uploaded with the config" in r.json()["detail"]
        evil = xml.replace("<worldbody>", '<include file="../../../x.xml"/><worldbody>', 1)
        assert up('base = "gmt"\nrobot_xml = "g1.xml"\n', extras=[("g1.xml", evil.encode())]).status_code == 400
        at = xml.index(">", xml.index("<mujoco")) + 1
        evil = xml[:at] + '<compiler meshdir="/etc"/>' + xml[at:]
        r = up('base = "gmt"\nrobot_xml = "g1.xml"\n', extras=[("g1.xml", evil.encode())])
        assert r.status_code == 400 and "asset folders" in r.json()["detail"], r.text
        r = up('base = "gmt"\n', extras=[("tool.exe", b"MZ")])
        assert r.status_code == 400 and "unsupported file type" in r.json()["detail"]

        # a config in the policy file's own metadata is held to the same rule
        import onnx as onnx_lib

        model = onnx_lib.load(str(next(gating_dir.glob("*.onnx"))))
        prop = next(p for p in model.metadata_props if p.key == "gmt_play_config")
        meta = json.loads(prop.value)
        meta.pop("spec_inline")  # metadata naming a server file instead of carrying its spec
        meta["spec"] = "/etc/passwd"
        prop.value = json.dumps(meta)
        sneaky = tmp_path / "sneaky.onnx"
        onnx_lib.save(model, str(sneaky))
        r = c.post("/api/policies", data={"session_id": sid}, files={"file": ("sneaky.onnx", sneaky.read_bytes())})
        assert r.status_code == 400 and "spec: expected a built-in spec name" in r.json()["detail"], r.text

        # an extra file named like the policy is not taken for its config
        boom = (boom_dir / "boom.pt").read_bytes()
        r = c.post("/api/policies", data={"session_id": sid},
                   files=[("file", ("boom.pt", boom)), ("extra_files", ("boom.toml", b'spec = "/etc/passwd"'))])  # fmt: skip
        assert r.status_code == 400 and "metadata" in r.json()["detail"] and "passwd" not in r.json()["detail"]
        stored = list((c.app.state.catalog.upload_dir / sid / "policies").iterdir())
        assert len(stored) == 3  # the accepted uploads only: refused ones leave nothing behind


# -- 6. Host header ----------------------------------------------------------------------------------


def test_the_tokenless_local_playground_answers_only_to_local_host_names(tmp_path):
    with TestClient(create_app(ServeConfig(data_dir=tmp_path / "data", policies_dir=tmp_path / "none"))) as c:
        r = c.get("/api/health")  # Host: testserver, which is not allowed by default
        assert r.status_code == 421 and "--allowed-host" in r.json()["detail"] and "testserver" in r.json()["detail"]
        for host in ("127.0.0.1", "127.0.0.1:8000", "localhost:8000", "LOCALHOST", "[::1]:8000", "localhost."):
            assert c.get("/api/health", headers={"host": host}).status_code == 200, host
        for host in ("evil.example", "evil.example:8000", "127.0.0.1.evil.example", "localhost.evil.example:80",
                     "[::2]:8000", ""):  # fmt: skip
            assert c.get("/api/health", headers={"host": host}).status_code == 421, host
        assert c.get("/", headers={"host": "evil.example"}).status_code == 421
        with pytest.raises(WebSocketDisconnect):
            with c.websocket_connect("/api/sessions/x/stream", headers={"host": "evil.example:8000"}):
                pass
    cfg = ServeConfig(data_dir=tmp_path / "data", policies_dir=tmp_path / "none", allowed_hosts=["play.lan"])
    with TestClient(create_app(cfg)) as c:
        assert c.get("/api/health", headers={"host": "play.lan:8000"}).status_code == 200
        assert c.get("/api/health", headers={"host": "other.lan"}).status_code == 421
    # a public bind is guarded by its token instead
    cfg = ServeConfig(host="0.0.0.0", data_dir=tmp_path / "data", policies_dir=tmp_path / "none")
    with TestClient(create_app(cfg)) as c:
        assert c.get("/api/health", headers={"host": "playground.example.org"}).status_code == 200


# -- 7. start-up -------------------------------------------------------------------------------------


def test_start_up_reports_skipped_files_and_removes_orphaned_upload_folders(tmp_path, capsys, monkeypatch):
    policies, motions = tmp_path / "policies", tmp_path / "motions"
    policies.mkdir()
    motions.mkdir()
    (policies / "broken.onnx").write_bytes(b"not onnx")
    (motions / "good.npz").write_bytes(WAVE)
    (motions / "cut.npz").write_bytes(WAVE[: len(WAVE) // 2])
    uploads = tmp_path / "data" / "uploads"
    orphan, kept_file, not_a_session = uploads / ("a" * 32), uploads / ("b" * 32), uploads / "keep-me"
    (orphan / "policies").mkdir(parents=True)
    (orphan / "x.npz").write_bytes(b"x")
    kept_file.write_bytes(b"a file, not a folder")
    not_a_session.mkdir()
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "precious").write_text("keep")
    (uploads / ("c" * 32)).symlink_to(outside, target_is_directory=True)

    seen = {}
    monkeypatch.setattr("uvicorn.run", lambda app, **kw: seen.update(app=app, **kw))
    import tempfile

    monkeypatch.setenv("TMPDIR", str(tmp_path))  # serve moves it: restored after the test
    monkeypatch.setattr(tempfile, "tempdir", None)
    from gmt_play.cli import main

    args = ["serve", "--policies", str(policies), "--motions", str(motions), "--data-dir", str(tmp_path / "data"),
            "--allowed-host", "play.lan"]  # fmt: skip
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "skipped policy" in out and "broken.onnx" in out and "skipped motion" in out and "cut.npz" in out
    assert "removed 1 upload folder" in out
    assert not orphan.exists() and kept_file.exists() and not_a_session.exists()
    assert (outside / "precious").exists() and (uploads / ("c" * 32)).is_symlink()
    app = seen["app"]
    assert app.state.config.allowed_hosts == ["play.lan"]
    # temporary files (spooled uploads, libraries' scratch files) go under the data folder too
    assert os.environ["TMPDIR"] == str((tmp_path / "data" / "tmp").resolve()) == tempfile.gettempdir()

    with TestClient(app) as c:
        h = c.get("/api/health", headers={"host": "play.lan"}).json()
    assert h["motions"] == 1 and h["policies"] == 0
    files = sorted(s["file"] for s in h["skipped"])
    assert files == ["broken.onnx", "cut.npz"], h["skipped"]
    assert not any(str(tmp_path) in s["reason"] or PATHLIKE.search(s["reason"]) for s in h["skipped"]), h["skipped"]
