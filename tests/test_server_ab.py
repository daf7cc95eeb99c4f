"""A/B mode of a playground session: the same policy twice gives bit-identical runs (states,
gating, errors, stream), controls reach both sides at the same step, a B that cannot load or run
leaves A running and says why, a fallen side stops while the other goes on, and the API carries
both (state, stream, summary, run.csv, run.json)."""

from __future__ import annotations

import csv
import io
import json
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from server_helpers import gating_policy, raising_policy

from gmt_play.server.app import create_app
from gmt_play.server.catalog import Catalog
from gmt_play.server.config import REPO, ServeConfig
from gmt_play.server.session import PlaygroundSession

SHIPPED = REPO / "policies" / "gmt_g1_default.onnx"
STEPS = 50  # 1 s at 50 Hz: the zero-action test policy is still up (it falls at ~1.5 s)


def _other_rate_policy(folder: Path) -> Path:
    """The GMT-sized test policy, controlling at 25 Hz instead of 50."""
    from gmt_play.obs import GMT_OFFICIAL
    from gmt_play.policy.config import from_preset
    from gmt_play.policy.metadata import write_metadata

    path = gating_policy(folder, name="slow_rate")
    cfg = from_preset("gmt", "gmt-official")
    cfg.gating_output = "gating"
    cfg.decimation *= 2
    write_metadata(path, cfg, GMT_OFFICIAL)
    return path


@pytest.fixture(scope="module")
def policies_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("policies")
    gating_policy(folder)
    _other_rate_policy(folder)
    raising_policy(folder)
    return folder


@pytest.fixture
def catalog(tmp_path, policies_dir):
    return Catalog(policies_dir, [REPO / "motions"], tmp_path / "data")


def _ids(catalog: Catalog) -> dict[str, str]:
    return {p.name: p.id for p in catalog.list_policies(None)}


def _motion(catalog: Catalog, name: str) -> str:
    return next(m.id for m in catalog.list_motions(None) if m.name == name)


@pytest.fixture
def session(catalog):
    s = PlaygroundSession(catalog, _motion(catalog, "walk_forward"), _ids(catalog)["moe_test"])
    s.command("pause")
    yield s
    s.close()


def _stream_since(s: PlaygroundSession, seq: int) -> list[dict]:
    return [json.loads(text) for q, text in list(s.messages) if q > seq]


def test_the_same_policy_twice_gives_bit_identical_runs(session, catalog):
    s = session
    s.command("ab", policy_id=_ids(catalog)["moe_test"])
    st = s.state()
    assert st["ab"]["policy"]["name"] == "moe_test" and st["ab"]["show"] == "both" and st["ab"]["offset"] == 1.0
    assert st["motion_time"] == 0.0 and st["playing"] is False  # a comparison starts both from the clip's start
    assert (s.scene.ab.label_a.text, s.scene.ab.label_b.text) == ("A · moe_test", "B · moe_test")
    seq = s.seq
    wave = _motion(catalog, "wave")
    for i in range(STEPS):
        if i == 15:  # the same push, at the same step, for both
            s.command("push", direction=70, strength=0.3)
        if i == 30:  # a switch: each side blends from its own pose (identical here)
            s.command("motion", motion_id=wave, blend=0.5)
        if i == 40:
            s.command("heading", degrees=30)
            s.command("override", joints={"left_elbow_joint": 1.0}, weight=0.5)
        s.command("step")
    a, b = list(s.records)[-STEPS:], list(s.ab.records)
    assert len(b) == STEPS and [r.motion_time for r in a] == [r.motion_time for r in b]
    for ra, rb in zip(a, b):
        for key in ("qpos", "qvel", "action", "gating", "torque", "key_body", "ref_key_body", "obs"):
            assert np.array_equal(getattr(ra, key), getattr(rb, key)), key
    assert not np.array_equal(a[0].qpos, a[-1].qpos)  # they moved
    np.testing.assert_array_equal(s.sim.data.qpos, s.ab.sim.data.qpos)
    msgs = _stream_since(s, seq)
    stepped = [m for m in msgs if m["errors"] is not None]
    assert len(stepped) == STEPS
    for m in stepped:
        b_part = m["ab"]["b"]
        assert b_part["policy"] == "moe_test" and b_part["status"] == "running" and m["ab"]["a"]["status"] == "running"
        for key in ("errors", "gating", "torque_ratio"):
            assert b_part[key] == m[key], key
    sa, sb = s.summary(), s.summary()["ab"]
    assert sb is not None and sb["steps"] == sa["steps"] == STEPS and sb["motions"] == sa["motions"]
    for key in ("errors", "per_body", "peak_torque_ratio", "gating_mean", "completion", "foot_slip"):
        assert sb[key] == sa[key], key
    assert s.run_csv("b") == s.run_csv("a")  # same columns, same rows
    j = json.loads(s.run_json())
    assert j["ab"]["rows"] == j["rows"] and j["ab"]["columns"] == j["columns"] and j["summary"]["ab"]["steps"] == STEPS

    # off: back to A alone, where it is; B's part is gone from state, stream and summary
    seq, step = s.seq, s.state()["step"]
    s.command("ab")
    s.command("step")
    st = s.state()
    assert st["ab"] is None and s.summary()["ab"] is None and st["step"] == step + 1
    assert _stream_since(s, seq)[-1]["ab"] is None
    with pytest.raises(ValueError, match="A/B mode is off"):
        s.run_csv("b")


def test_a_b_that_cannot_load_or_keep_step_leaves_a_running(session, catalog, policies_dir, tmp_path):
    s = session
    ids = _ids(catalog)
    s.command("play")
    time.sleep(0.2)
    before = s.state()["step"] or 0
    with pytest.raises(ValueError, match="lockstep.*25 Hz.*50 Hz"):
        s.command("ab", policy_id=ids["slow_rate"])
    with pytest.raises(ValueError, match="no policy"):
        s.command("ab", policy_id="p-missing")
    # a listed policy whose file went away: the load fails, and says so
    gone = tmp_path / "gone"
    gating_policy(gone, name="gone_policy")
    entry = catalog.add_policy_file(gone / "gone_policy.onnx")
    (gone / "gone_policy.onnx").unlink()
    with pytest.raises(ValueError, match="'gone_policy' could not be loaded") as err:
        s.command("ab", policy_id=entry.id)
    assert str(tmp_path) not in str(err.value)  # no server paths
    time.sleep(0.3)
    st = s.state()
    assert st["ab"] is None and st["status"] == "running" and st["playing"] and st["step"] > before

    # B's policy raises on every step: B stops with the reason, A goes on
    s.command("ab", policy_id=ids["boom"])
    deadline = time.time() + 20
    while time.time() < deadline and s.state()["ab"]["b"]["status"] == "running":
        time.sleep(0.05)
    st = s.state()
    assert st["ab"]["b"]["status"] == "failed" and "policy error" in st["ab"]["b"]["reason"]
    assert "boom" in st["ab"]["b"]["reason"]
    assert st["status"] == "running" and st["ab"]["a"]["status"] == "running"
    step = st["step"]
    time.sleep(0.3)
    assert s.state()["step"] > step


@pytest.mark.slow  # a session process (spawned) or a live server
@pytest.mark.skipif(not SHIPPED.exists(), reason=f"{SHIPPED} is not there")
def test_a_fallen_side_stops_while_the_other_goes_on(tmp_path, policies_dir):
    folder = tmp_path / "policies"
    folder.mkdir()
    (folder / "moe_test.onnx").symlink_to(policies_dir / "moe_test.onnx")
    (folder / SHIPPED.name).symlink_to(SHIPPED)
    catalog = Catalog(folder, [REPO / "motions"], tmp_path / "data")
    ids = _ids(catalog)
    s = PlaygroundSession(catalog, _motion(catalog, "stand"), ids["moe_test"])  # A: zero actions, falls
    try:
        s.command("pause")
        s.command("ab", policy_id=ids["gmt_g1_default"])  # B: the shipped policy stands
        s.command("speed", value=2.0)
        s.command("play")
        deadline = time.time() + 60
        while time.time() < deadline and s.state()["ab"]["a"]["status"] == "running":
            time.sleep(0.05)
        st = s.state()
        assert st["ab"]["a"]["status"] == "failed" and st["ab"]["a"]["reason"].startswith("fall")
        assert st["status"] == "running" and st["playing"]  # B runs on
        a_steps, b_steps = s.summary()["steps"], s.summary()["ab"]["steps"]
        time.sleep(0.5)
        sa, sb = s.summary(), s.summary()["ab"]
        assert sa["steps"] == a_steps and sb["steps"] > b_steps  # A lies still, B steps
        assert len(sa["falls"]) == 1 and sa["completion"] < 1 and sa["status"] == "failed"
        assert sb["falls"] == [] and sb["status"] == "running" and sb["policy"] == "gmt_g1_default"
        s.command("ab")  # off: A alone, fallen, paused
        st = s.state()
        assert st["status"] == "failed" and st["reason"].startswith("fall") and st["playing"] is False
    finally:
        s.close()


@pytest.mark.slow  # a session process (spawned) or a live server
def test_the_api_carries_both_sides(tmp_path, policies_dir):
    """Through a session process: A/B on and off, the view settings, stream, state and exports."""
    cfg = ServeConfig(data_dir=tmp_path / "data", policies_dir=policies_dir, allowed_hosts=["testserver"])
    with TestClient(create_app(cfg)) as c:
        pols = {p["name"]: p["id"] for p in c.get("/api/policies").json()["policies"]}
        sid = c.post("/api/sessions", json={"policy_id": pols["moe_test"]}).json()["id"]
        ctl = lambda **b: c.post(f"/api/sessions/{sid}/control", json=b)  # noqa: E731
        r = ctl(action="ab", policy_id=pols["slow_rate"])
        assert r.status_code == 400 and "lockstep" in r.json()["detail"]
        assert ctl(action="ab", policy_id="p-missing").status_code == 404
        r = ctl(action="ab", policy_id=pols["moe_test"])
        assert r.status_code == 200, r.text
        st = r.json()
        assert st["ab"]["policy"]["id"] == pols["moe_test"] and st["ab"]["b"]["status"] == "running"
        assert ctl(action="ab_view", offset=2.5, show="b").status_code == 200
        st = c.get(f"/api/sessions/{sid}").json()
        assert st["ab"]["offset"] == 2.5 and st["ab"]["show"] == "b"
        for bad in ({"action": "ab_view"}, {"action": "ab_view", "offset": 9}, {"action": "ab_view", "show": "c"},
                    {"action": "ab_view", "offset": float("nan")}):  # fmt: skip
            assert c.post(f"/api/sessions/{sid}/control", content=json.dumps(bad)).status_code == 422, bad
        with c.websocket_connect(f"/api/sessions/{sid}/stream") as ws:
            msgs = [json.loads(ws.receive_text()) for _ in range(15)]
        both = [m for m in msgs if m["errors"] is not None and m["ab"]["b"]["errors"] is not None]
        assert both, msgs[-1]
        assert all(m["ab"]["b"]["errors"] == m["errors"] and m["ab"]["b"]["gating"] == m["gating"] for m in both)
        ctl(action="pause")
        s = c.get(f"/api/sessions/{sid}/summary").json()
        assert s["ab"]["policy"] == "moe_test" and s["ab"]["steps"] == s["steps"] > 0
        a_csv = c.get(f"/api/sessions/{sid}/run.csv").text
        r = c.get(f"/api/sessions/{sid}/run.csv", params={"side": "b"})
        assert r.status_code == 200 and "-b.csv" in r.headers["content-disposition"]
        assert list(csv.reader(io.StringIO(r.text))) == list(csv.reader(io.StringIO(a_csv)))
        j = c.get(f"/api/sessions/{sid}/run.json").json()
        assert j["ab"]["summary"]["steps"] == len(j["ab"]["rows"]) == len(j["rows"])
        assert ctl(action="ab").json()["ab"] is None
        assert c.get(f"/api/sessions/{sid}/run.csv", params={"side": "b"}).status_code == 400
        assert c.get(f"/api/sessions/{sid}/run.json").json()["ab"] is None
        assert c.get(f"/api/sessions/{sid}/run.csv", params={"side": "c"}).status_code == 422


def test_a_policy_switch_of_a_keeps_b_when_it_can_follow(session, catalog):
    s, ids = session, _ids(catalog)
    s.command("ab", policy_id=ids["moe_test"])
    s.command("policy", policy_id=ids["moe_test"])  # A anew: B follows it onto the new run
    st = s.state()
    assert st["ab"] is not None and st["ab_message"] is None and st["motion_time"] == 0.0
    for _ in range(5):
        s.command("step")
    np.testing.assert_array_equal(s.sim.data.qpos, s.ab.sim.data.qpos)
    assert s.scene.ab is not None and s.scene.ab.label_b.text == "B · moe_test"
    s.command("policy", policy_id=ids["slow_rate"])  # B cannot step in lockstep with it
    st = s.state()
    assert st["ab"] is None and "A/B turned off" in st["ab_message"] and "lockstep" in st["ab_message"]
    assert st["mode"] == "sim" and st["status"] == "running" and s.scene.ab is None
    s.command("policy", policy_id=ids["moe_test"])
    assert s.state()["ab_message"] is None
    s.command("ab", policy_id=ids["moe_test"])
    s.command("policy", policy_id=None)
    st = s.state()
    assert st["mode"] == "kinematic" and st["ab"] is None and "kinematically" in st["ab_message"]
    with pytest.raises(ValueError, match="kinematically"):
        s.command("ab", policy_id=ids["moe_test"])
