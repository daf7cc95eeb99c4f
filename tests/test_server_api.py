"""Playground API: catalog, sessions, controls, stream, uploads (bad and hostile), access, proxy."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from server_helpers import gating_policy

from gmt_play.server.app import create_app
from gmt_play.server.config import REPO, ServeConfig

EVIL = b'\x80\x04cos\nsystem\n(S"touch MARKER"\ntR.'


@pytest.fixture(scope="module")
def policies_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("policies")
    gating_policy(folder)
    return folder


def make_client(tmp_path, policies: Path | None = None, **kw) -> TestClient:
    # The TestClient's requests say Host "testserver": allowed here, as a playground would allow a name.
    kw.setdefault("allowed_hosts", ["testserver"])
    cfg = ServeConfig(data_dir=tmp_path / "data", policies_dir=policies or tmp_path / "no-policies", **kw)
    return TestClient(create_app(cfg))


@pytest.fixture
def client(tmp_path):
    with make_client(tmp_path, max_sessions=3, upload_limit_mb=1.0) as c:
        yield c


def new_session(c: TestClient, **body) -> str:
    r = c.post("/api/sessions", json=body)
    assert r.status_code == 200, r.text
    return r.json()["id"]


def stream(c: TestClient, sid: str, n: int) -> list[dict]:
    with c.websocket_connect(f"/api/sessions/{sid}/stream") as ws:
        return [json.loads(ws.receive_text()) for _ in range(n)]


def test_health_catalog_and_openapi(client):
    h = client.get("/api/health").json()
    assert h["status"] == "ok" and h["max_sessions"] == 3 and h["motions"] == 7
    p = client.get("/api/policies").json()
    assert p["policies"] == [] and "kinematically" in p["message"]
    m = client.get("/api/motions").json()
    assert m["motions"][0]["name"] == "stand" and m["categories"] == ["shipped"]
    assert [x["name"] for x in client.get("/api/motions", params={"q": "walk"}).json()["motions"]] == ["walk_forward"]
    one = client.get(f"/api/motions/{m['motions'][0]['id']}").json()
    assert one["duration"] > 4 and len(one["root_height"]) == 2
    spec = client.get("/openapi.json").json()
    for path in ("/api/health", "/api/policies", "/api/motions", "/api/sessions", "/api/sessions/{sid}/control",
                 "/api/sessions/{sid}/metrics.csv", "/api/sessions/{sid}/recording.rrd"):  # fmt: skip
        assert path in spec["paths"], path
    assert client.get("/").status_code == 200


@pytest.mark.slow  # a session process (spawned) or a live server
def test_kinematic_session_streams_and_obeys_controls(client):
    sid = new_session(client)
    st = client.get(f"/api/sessions/{sid}").json()
    assert st["mode"] == "kinematic" and st["gating_message"].startswith("no policy")
    msgs = stream(client, sid, 10)
    assert all(m["mode"] == "kinematic" and m["errors"] is None for m in msgs)
    assert msgs[-1]["clip_time"] > msgs[0]["clip_time"]
    ctl = lambda **b: client.post(f"/api/sessions/{sid}/control", json=b)  # noqa: E731
    assert ctl(action="pause").json()["playing"] is False
    assert ctl(action="seek", time=2.0).json()["motion_time"] == pytest.approx(2.0)
    assert ctl(action="speed", value=2.0).json()["speed"] == 2.0
    assert ctl(action="speed", value=5.0).status_code == 422  # 0.1-2
    walk = client.get("/api/motions", params={"q": "walk"}).json()["motions"][0]["id"]
    assert ctl(action="motion", motion_id=walk, blend=0.5).json()["motion"]["name"] == "walk_forward"
    assert ctl(action="queue", motion_ids=[walk, walk]).json()["queue"] == [walk, walk]
    assert ctl(action="heading", degrees=90).json()["heading_deg"] == pytest.approx(90)
    arm = st["arm_joints"][0]
    assert ctl(action="override", joints={arm: 1.0}, weight=0.5).json()["override_weight"] == 0.5
    for body in ({"action": "camera", "follow": False}, {"action": "ghost", "visible": False},
                 {"action": "loop", "value": False}, {"action": "step"}, {"action": "reset"}, {"action": "play"}):  # fmt: skip
        assert ctl(**body).status_code == 200, body
    assert ctl(action="override", joints={"nope": 1.0}).status_code == 400
    assert ctl(action="motion", motion_id="m-missing").status_code == 404
    assert ctl(action="fly").status_code == 422
    assert client.post("/api/sessions/deadbeef/control", json={"action": "play"}).status_code == 404


@pytest.mark.slow  # a session process (spawned) or a live server
def test_simulated_session_streams_errors_gating_and_downloads(tmp_path, policies_dir):
    with make_client(tmp_path, policies_dir) as c:
        p = c.get("/api/policies").json()
        assert p["default"] and p["policies"][0]["has_gating"]
        sid = new_session(c)
        st = c.get(f"/api/sessions/{sid}").json()
        assert st["mode"] == "sim" and st["gating_message"] is None
        msgs = stream(c, sid, 20)
        sim = [m for m in msgs if m["errors"] is not None]
        assert sim, msgs[-1]
        assert set(sim[-1]["errors"]) == {"E_mpkpe", "E_mpjpe", "E_vel", "E_yaw_vel", "global_mpkpe"}
        assert sum(sim[-1]["gating"]) == pytest.approx(1.0, abs=1e-3) and len(sim[-1]["gating"]) == 3
        assert len(sim[-1]["torque_ratio"]) == 23
        r = c.post(f"/api/sessions/{sid}/control", json={"action": "push", "direction": 90, "strength": 0.5})
        assert r.status_code == 200
        csv_text = c.get(f"/api/sessions/{sid}/metrics.csv").text
        assert csv_text.splitlines()[0].startswith("step,motion_time") and "gate_0" in csv_text
        rrd = c.get(f"/api/sessions/{sid}/recording.rrd")
        assert rrd.status_code == 200 and len(rrd.content) > 1000
        # switch to kinematic playback and back
        assert (
            c.post(f"/api/sessions/{sid}/control", json={"action": "policy", "policy_id": None}).json()["mode"]
            == "kinematic"
        )
        pid = p["policies"][0]["id"]
        assert (
            c.post(f"/api/sessions/{sid}/control", json={"action": "policy", "policy_id": pid}).json()["mode"] == "sim"
        )


@pytest.mark.slow  # a session process (spawned) or a live server
def test_uploads_good_bad_and_hostile(client, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the evil pickle would create MARKER here
    sid = new_session(client)
    before = client.get(f"/api/sessions/{sid}").json()["seq"]

    def up(name, data, **form):
        return client.post("/api/motions", data={"session_id": sid, **form}, files={"file": (name, data)})

    wave = (REPO / "motions" / "wave.npz").read_bytes()

    r = up("evil.pkl", EVIL)
    assert r.status_code == 400 and "os.system" in r.json()["detail"] and "nothing was run" in r.json()["detail"]
    assert not (tmp_path / "MARKER").exists()
    r = up("big.npz", b"0" * (2 * 1024 * 1024))
    assert r.status_code == 413 and "limit" in r.json()["detail"]
    assert up("tool.exe", b"MZ").status_code == 400
    assert "empty" in up("empty.npz", b"").json()["detail"]
    r = up("cut.npz", wave[: len(wave) // 2])
    assert r.status_code == 400 and "cut.npz" in r.json()["detail"] and str(tmp_path) not in r.json()["detail"]
    csv = "\n".join(",".join(["0"] * 2 + ["0.79", "0", "0", "0", "1"] + ["0"] * 29) for _ in range(10))
    r = up("clip.csv", csv.encode())
    assert r.status_code == 400 and "fps" in r.json()["detail"]
    assert up("clip.csv", csv.encode(), fps="30").status_code == 200

    # a hostile name is only a prefix of a generated name inside this session's folder
    r = up("../../../../escape.npz", wave)
    assert r.status_code == 200
    data_dir = tmp_path / "data" / "uploads" / sid
    stored = sorted(p.name for p in data_dir.iterdir())
    assert len(stored) == 2 and all(n.endswith((".npz", ".csv")) and "/" not in n for n in stored)
    assert not any(p.name.startswith("escape") for p in tmp_path.rglob("*") if data_dir not in p.parents)

    # the running session was never disturbed
    time.sleep(0.3)
    assert client.get(f"/api/sessions/{sid}").json()["seq"] > before

    # uploads are private to their session
    mine = client.get("/api/motions", params={"session": sid}).json()["motions"]
    uploaded = [m for m in mine if m["source"] == "uploaded"]
    assert len(uploaded) == 2
    other = new_session(client)
    theirs = client.get("/api/motions", params={"session": other}).json()["motions"]
    assert not any(m["source"] == "uploaded" for m in theirs)
    assert client.get(f"/api/motions/{uploaded[0]['id']}", params={"session": other}).status_code == 404
    assert client.delete(f"/api/motions/{uploaded[0]['id']}", params={"session": other}).status_code == 404
    assert client.delete(f"/api/motions/{uploaded[0]['id']}", params={"session": sid}).status_code == 200
    # an upload can be played by its session
    r = client.post(f"/api/sessions/{sid}/control", json={"action": "motion", "motion_id": uploaded[1]["id"]})
    assert r.status_code == 200
    assert (
        client.post("/api/motions", data={"session_id": "0" * 32}, files={"file": ("a.npz", wave)}).status_code == 404
    )


@pytest.mark.slow  # a session process (spawned) or a live server
def test_policy_upload(client, policies_dir):
    sid = new_session(client)
    onnx = next(policies_dir.glob("*.onnx")).read_bytes()
    r = client.post("/api/policies", data={"session_id": sid}, files={"file": ("mine.onnx", onnx)})
    assert r.status_code == 200 and r.json()["has_gating"]
    assert len(client.get("/api/policies", params={"session": sid}).json()["policies"]) == 1
    assert client.get("/api/policies").json()["policies"] == []
    r = client.post("/api/policies", data={"session_id": sid}, files={"file": ("junk.onnx", b"not onnx")})
    assert r.status_code == 400 and "junk.onnx" in r.json()["detail"]


@pytest.mark.slow  # a session process (spawned) or a live server
def test_session_cap_and_cleanup(tmp_path):
    # The idle timeout leaves room for spawning two session processes on a busy machine (seconds
    # each at a load of 8 or more) before the third request, which must find both alive.
    with make_client(tmp_path, max_sessions=2, idle_timeout_s=20.0) as c:
        a, b = new_session(c), new_session(c)
        r = c.post("/api/sessions", json={})
        assert r.status_code == 503 and "in use" in r.json()["detail"]
        assert c.delete(f"/api/sessions/{a}").status_code == 200
        new_session(c)
        # nobody streams or asks: both are reaped after the idle timeout
        deadline = time.time() + 90
        while time.time() < deadline and c.get("/api/health").json()["sessions"] > 0:
            time.sleep(0.3)
        assert c.get("/api/health").json()["sessions"] == 0
        assert c.get(f"/api/sessions/{b}").status_code == 404


@pytest.mark.slow  # a session process (spawned) or a live server
def test_slow_stream_client_does_not_stall_others(client):
    a, b = new_session(client), new_session(client)
    with client.websocket_connect(f"/api/sessions/{a}/stream"):
        # client of A never reads; B keeps flowing at the control rate
        t = time.time()
        msgs = stream(client, b, 25)
        assert time.time() - t < 5.0 and msgs[-1]["seq"] > msgs[0]["seq"]


@pytest.mark.slow  # a session process (spawned) or a live server
def test_viser_view_is_proxied(client):
    import viser

    sid = new_session(client)
    r = client.get(f"/viser/{sid}/")
    assert r.status_code == 200 and b"<html" in r.content[:200].lower()
    with client.websocket_connect(f"/viser/{sid}", subprotocols=[f"viser-v{viser.__version__}"]) as ws:
        msg = ws.receive_bytes()
        assert len(msg) > 0


def test_token_access(tmp_path):
    from gmt_play.server.auth import TokenAuth

    cfg = ServeConfig(host="0.0.0.0", data_dir=tmp_path / "data", policies_dir=tmp_path / "none")
    assert cfg.public
    app = TokenAuth(create_app(cfg), "s3cret")
    with TestClient(app) as c:
        assert c.get("/api/health").status_code == 401
        assert c.get("/").status_code == 401
        r = c.get("/", params={"token": "s3cret"})
        assert r.status_code == 200 and "gmt_play_token" in r.headers.get("set-cookie", "")
        assert c.get("/api/health").status_code == 200  # the cookie now authenticates
    with TestClient(app) as c:
        assert c.get("/api/health", headers={"Authorization": "Bearer s3cret"}).status_code == 200
        assert c.get("/api/health", headers={"Authorization": "Bearer wrong"}).status_code == 401
        from starlette.websockets import WebSocketDisconnect

        with pytest.raises(WebSocketDisconnect):
            with c.websocket_connect("/api/sessions/x/stream"):
                pass


def test_serve_refuses_nothing_silently_on_public_hosts(capsys, monkeypatch, tmp_path):
    """`serve` on a public host prints a token; --no-auth is needed to go without one."""
    import tempfile

    import gmt_play.server.cli as serve_cli

    seen = {}
    monkeypatch.setattr("uvicorn.run", lambda app, **kw: seen.update(app=app, **kw))
    # serve makes its data folder (the default one: here under tmp_path) and moves $TMPDIR into it
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr(tempfile, "tempdir", None)
    from gmt_play.cli import main

    assert main(["serve", "--host", "0.0.0.0", "--port", "8123"]) == 0
    out = capsys.readouterr().out
    assert "?token=" in out and seen["host"] == "0.0.0.0"
    from gmt_play.server.auth import TokenAuth

    assert isinstance(seen["app"], TokenAuth)
    assert main(["serve", "--host", "0.0.0.0", "--no-auth"]) == 0
    assert "WARNING" in capsys.readouterr().out and not isinstance(seen["app"], TokenAuth)
    assert main(["serve"]) == 0
    assert "token" not in capsys.readouterr().out and seen["host"] == "127.0.0.1"
    assert serve_cli is not None
    np.testing.assert_equal(seen["port"], 8000)


@pytest.mark.slow  # a session process (spawned) or a live server
def test_a_crashed_session_process_leaves_the_server_and_other_sessions_running(client):
    import os
    import signal

    a, b = new_session(client), new_session(client)
    manager = client.app.state.manager
    os.kill(manager.sessions[a].process.pid, signal.SIGKILL)  # e.g. a segfault inside MuJoCo
    deadline = time.time() + 10
    while time.time() < deadline and client.get(f"/api/sessions/{a}").status_code == 200:
        time.sleep(0.1)
    r = client.get(f"/api/sessions/{a}")
    assert r.status_code == 404 and "exit code -9" in r.json()["detail"]
    assert client.get("/api/health").status_code == 200
    msgs = stream(client, b, 5)
    assert msgs[-1]["seq"] > msgs[0]["seq"]


@pytest.mark.slow  # a session process (spawned) or a live server
def test_a_command_to_a_process_that_just_died_is_a_404_not_a_crash(client):
    """The pipe can break before the reader thread sees the process go (seen under load in CI)."""
    sid = new_session(client)
    session = client.app.state.manager.sessions[sid]
    real = session._conn

    class Broken:  # the real connection, except that writing to it fails as a dead peer's does
        def __getattr__(self, name):
            return getattr(real, name)

        def send(self, obj):
            raise BrokenPipeError(32, "Broken pipe")

    session._conn = Broken()
    try:
        r = client.get(f"/api/sessions/{sid}")
        assert r.status_code == 404 and "has ended" in r.json()["detail"] and "Broken pipe" in r.json()["detail"]
        assert client.get("/api/health").status_code == 200
    finally:
        session._conn = real


@pytest.mark.slow  # a session process (spawned) or a live server
def test_a_closed_stream_is_noticed_while_nothing_flows(client):
    sid = new_session(client)
    client.post(f"/api/sessions/{sid}/control", json={"action": "pause"})
    session = client.app.state.manager.sessions[sid]
    with client.websocket_connect(f"/api/sessions/{sid}/stream"):
        deadline = time.time() + 5
        while time.time() < deadline and session.stream_clients == 0:
            time.sleep(0.05)
        assert session.stream_clients == 1
    deadline = time.time() + 5
    while time.time() < deadline and session.stream_clients > 0:
        time.sleep(0.05)
    assert session.stream_clients == 0  # the reaper may now close the session when it goes idle


@pytest.mark.slow  # a session process (spawned) or a live server
def test_seek_after_a_loop_and_play_after_a_fall(tmp_path, policies_dir):
    with make_client(tmp_path, policies_dir) as c:
        sid = new_session(c)
        deadline = time.time() + 20
        while time.time() < deadline and c.get(f"/api/sessions/{sid}").json()["status"] == "running":
            time.sleep(0.2)
        st = c.get(f"/api/sessions/{sid}").json()
        assert st["status"] == "failed" and st["playing"] is False  # the zero-action policy falls
        st = c.post(f"/api/sessions/{sid}/control", json={"action": "play"}).json()
        assert st["status"] == "running" and st["motion_time"] < 0.1  # restarted upright on the clip
        c.post(f"/api/sessions/{sid}/control", json={"action": "policy", "policy_id": None})
        st = c.get(f"/api/sessions/{sid}").json()
        assert st["mode"] == "kinematic" and st["errors"] is None and st["gating"] is None
        c.post(f"/api/sessions/{sid}/control", json={"action": "speed", "value": 2.0})
        time.sleep(st["duration"] / 2 + 1.0)  # at 2x the first pass is over: the clip has looped
        st = c.post(f"/api/sessions/{sid}/control", json={"action": "seek", "time": 1.0}).json()
        assert st["clip_time"] == pytest.approx(1.0, abs=1e-6) and st["motion_time"] > st["duration"]


@pytest.mark.slow  # a session process (spawned) or a live server
def test_uploads_from_the_3d_view(tmp_path):
    """viser's upload button: stored and validated like POST uploads, then played; bad files are reported."""
    wave = (REPO / "motions" / "wave.npz").read_bytes()
    for processes in (True, False):
        with make_client(tmp_path / str(processes), session_processes=processes) as c:
            sid = new_session(c)
            s = c.app.state.manager.sessions[sid]
            if processes:
                s._view_upload("my wave.npz", wave)  # what the worker hands over from its viser thread
                s._view_upload("evil.pkl", EVIL)
            else:
                s.handle_view_upload("my wave.npz", wave)
                s.handle_view_upload("evil.pkl", EVIL)
            deadline = time.time() + 10
            while time.time() < deadline and c.get(f"/api/sessions/{sid}").json()["motion"]["name"] != "my_wave":
                time.sleep(0.1)
            assert c.get(f"/api/sessions/{sid}").json()["motion"]["name"] == "my_wave"
            names = [m["name"] for m in c.get("/api/motions", params={"session": sid}).json()["motions"]]
            assert "my_wave" in names and "evil" not in names


@pytest.mark.slow  # a session process (spawned) or a live server
def test_human_motion_uploads_are_retargeted(client):
    from conftest import shared_path

    bvh = shared_path("data", "human", "bvh_cmu", "scaled_131_01.bvh").read_bytes()
    sid = new_session(client)
    r = client.post("/api/motions", data={"session_id": sid}, files={"file": ("cmu walk.bvh", bvh)})
    assert r.status_code == 200, r.text
    assert r.json()["joint_set"] == "g1_23dof" and r.json()["frames"] > 100
    bad = client.post(
        "/api/motions", data={"session_id": sid}, files={"file": ("broken.bvh", b"HIERARCHY\nROOT Hips\n{")}
    )
    assert bad.status_code == 400 and "broken.bvh" in bad.json()["detail"]


@pytest.mark.slow  # a session process (spawned) or a live server
def test_open_puts_the_clip_paused_at_a_time(tmp_path, policies_dir):
    """`open` (the page's deep links): that clip, paused, the robot reset onto it at that clip time."""
    with make_client(tmp_path, policies_dir) as c:
        sid = new_session(c)
        walk = c.get("/api/motions", params={"q": "walk"}).json()["motions"][0]
        ctl = lambda **b: c.post(f"/api/sessions/{sid}/control", json=b)  # noqa: E731
        st = ctl(action="open", motion_id=walk["id"], time=1.5).json()
        assert st["motion"]["name"] == "walk_forward" and st["playing"] is False and st["status"] == "running"
        assert st["clip_time"] == pytest.approx(1.5) and st["motion_time"] == pytest.approx(1.5)
        s = c.get(f"/api/sessions/{sid}/summary").json()
        assert s["start"]["clip_time"] == pytest.approx(1.5) and s["steps"] == 0 and s["motions"] == ["walk_forward"]
        time.sleep(0.3)
        assert c.get(f"/api/sessions/{sid}").json()["clip_time"] == pytest.approx(1.5)  # stays paused
        st = ctl(action="open", motion_id=walk["id"], time=1e6).json()  # past the end: the end
        assert st["clip_time"] == pytest.approx(walk["duration"])
        assert ctl(action="open", motion_id="m-missing", time=1.0).status_code == 404
        assert ctl(action="open", motion_id=walk["id"]).status_code == 422  # needs a time
        assert ctl(action="open", motion_id=walk["id"], time=-1).status_code == 422


def _atlas_policies(tmp_path: Path, policies_dir: Path) -> Path:
    """The test policy with an expert atlas beside it (and a secret outside it)."""
    folder = tmp_path / "atlas-policies"
    folder.mkdir()
    (folder / "moe_test.onnx").symlink_to(next(policies_dir.glob("*.onnx")))
    atlas = folder / "moe_test.atlas"
    (atlas / "experts").mkdir(parents=True)
    (atlas / "index.html").write_text("<html><body>expert atlas of moe_test</body></html>")
    (atlas / "experts" / "e0.json").write_text('{"expert": 0}')
    (atlas / ".hidden").write_text("hidden")
    (tmp_path / "secret.txt").write_text("SECRET")
    (atlas / "out.txt").symlink_to(tmp_path / "secret.txt")  # a symlink out of the folder
    (atlas / "up").symlink_to(tmp_path)  # a folder symlink out of it
    (atlas / "inside.html").symlink_to(atlas / "index.html")  # one that stays inside
    return folder


@pytest.mark.slow  # a session process (spawned) or a live server
def test_expert_atlas_is_served_confined_to_its_folder(tmp_path, policies_dir):
    folder = _atlas_policies(tmp_path, policies_dir)
    gating_policy(folder, name="no_atlas")
    with make_client(tmp_path, folder) as c:
        listed = {p["name"]: p for p in c.get("/api/policies").json()["policies"]}
        assert set(listed) == {"moe_test", "no_atlas"}  # the atlas folder is no policy
        assert listed["moe_test"]["atlas"] == "/atlas/moe_test/" and listed["no_atlas"]["atlas"] is None
        r = c.get("/atlas/moe_test/")
        assert (
            r.status_code == 200
            and "expert atlas of moe_test" in r.text
            and r.headers["content-type"].startswith("text/html")
        )
        assert c.get("/atlas/moe_test/index.html").text == r.text
        assert c.get("/atlas/moe_test/inside.html").text == r.text
        assert c.get("/atlas/moe_test/experts/e0.json").json() == {"expert": 0}
        r = c.get("/atlas/moe_test", follow_redirects=False)
        assert r.status_code == 307 and r.headers["location"] == "/atlas/moe_test/"
        for path in ("out.txt", "up/secret.txt", ".hidden", "%2e%2e/secret.txt", "experts/%2e%2e/%2e%2e/secret.txt",
                     "..%2fsecret.txt", "experts//e0.json", "nope.html", "experts", "experts/..%5c..%5csecret.txt"):  # fmt: skip
            r = c.get(f"/atlas/moe_test/{path}")
            assert r.status_code == 404 and "SECRET" not in r.text, path
        for name in ("no_atlas", "nobody", "..", "moe_test.atlas"):
            assert c.get(f"/atlas/{name}/index.html").status_code == 404, name
        # uploads have no atlas, even one named like a shipped policy
        sid = new_session(c)
        onnx = (folder / "moe_test.onnx").read_bytes()
        up = c.post("/api/policies", data={"session_id": sid}, files={"file": ("moe_test.onnx", onnx)}).json()
        mine = [p for p in c.get("/api/policies", params={"session": sid}).json()["policies"] if p["id"] == up["id"]]
        assert mine[0]["atlas"] is None
    # a foreign Host (DNS rebinding) gets nothing; on a public bind the token is needed
    with make_client(tmp_path / "b", folder, allowed_hosts=[]) as c:
        assert c.get("/atlas/moe_test/").status_code == 421
    from gmt_play.server.auth import TokenAuth

    cfg = ServeConfig(host="0.0.0.0", data_dir=tmp_path / "data-public", policies_dir=folder)
    with TestClient(TokenAuth(create_app(cfg), "s3cret")) as c:
        assert c.get("/atlas/moe_test/").status_code == 401
        assert c.get("/atlas/moe_test/", headers={"Authorization": "Bearer s3cret"}).status_code == 200
