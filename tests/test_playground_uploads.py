"""Playground uploads as a user makes them: human motion retargets on upload and plays in a session
process, progress is reported while it works, and errors speak of the page, not of the server."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from conftest import REPO, shared_path
from fastapi.testclient import TestClient

from gmt_play.motion.formats.native import read_native
from gmt_play.retarget.synthetic_human import humanml3d_bytes, mdm_results_bytes
from gmt_play.server.app import create_app
from gmt_play.server.catalog import Catalog, UploadError, user_message
from gmt_play.server.config import ServeConfig
from gmt_play.server.jobs import JobBoard

PATHLIKE = re.compile(r"(?<![\w.])/(?:[\w.-]+/)+")


def walk(seconds: float = 3.0):
    path = REPO / "motions" / "walk_forward.npz"
    motion = read_native(path, np.load(path, allow_pickle=False))
    n = min(motion.num_frames, int(seconds * motion.fps))
    return motion.copy(root_pos=motion.root_pos[:n], root_quat_wxyz=motion.root_quat_wxyz[:n],
                       joint_pos=motion.joint_pos[:n], body_pos=None, body_names=None)  # fmt: skip


def humanml3d(seconds: float = 3.0) -> bytes:
    return humanml3d_bytes(walk(seconds))


@pytest.fixture
def client(tmp_path):
    cfg = ServeConfig(
        data_dir=tmp_path / "data", policies_dir=tmp_path / "no-policies", max_sessions=2, allowed_hosts=["testserver"]
    )
    with TestClient(create_app(cfg)) as c:
        yield c


def _session(c: TestClient) -> str:
    r = c.post("/api/sessions", json={})
    assert r.status_code == 200, r.text
    return r.json()["id"]


def _play(c: TestClient, sid: str, motion_id: str, name: str) -> None:
    """Switch the session (its own process) to the upload and see it play there."""
    r = c.post(f"/api/sessions/{sid}/control", json={"action": "motion", "motion_id": motion_id, "blend": 0.2})
    assert r.status_code == 200, r.text
    assert r.json()["motion"]["name"] == name
    with c.websocket_connect(f"/api/sessions/{sid}/stream") as ws:
        msgs = [json.loads(ws.receive_text()) for _ in range(30)]
    assert msgs[-1]["motion"] == name and msgs[-1]["status"] == "running"
    assert msgs[-1]["clip_time"] > msgs[0]["clip_time"] or msgs[-1]["clip_time"] < 0.5


@pytest.mark.slow
def test_humanml3d_upload_retargets_reports_quality_and_plays(client):
    sid = _session(client)
    job = "upload-" + "a" * 12
    r = client.post("/api/motions", data={"session_id": sid, "fps": "50", "job": job},
                    files={"file": ("my walk.npy", humanml3d())})  # fmt: skip
    assert r.status_code == 200, r.text
    entry = r.json()
    assert entry["joint_set"] == "g1_23dof" and abs(entry["duration"] - 3.0) < 0.1
    q = entry["quality"]
    assert q["source_format"] == "humanml3d"
    assert 0.0 <= q["self_collision_percent"] <= 100.0 and q["foot_skating_cm_s"] >= 0.0
    assert {"source_foot_skating_cm_s", "joint_limit_hit_percent", "penetration_mm"} <= set(q)
    state = client.get(f"/api/jobs/{job}", params={"session": sid}).json()
    assert state["done"] and state["phase"] == "done" and state["percent"] == 100.0 and state["error"] is None
    # The job is this session's only.
    other = _session(client)
    assert client.get(f"/api/jobs/{job}", params={"session": other}).status_code == 404
    _play(client, sid, entry["id"], "my_walk")


@pytest.mark.slow
@pytest.mark.parametrize(
    "parts, name",
    [(("data", "human", "mdm", "toolbox_results.npy"), "toolbox_results"),
     (("data", "human", "bvh_cmu", "131_01.bvh"), "131_01"),
     (("data", "human", "bvh_cmu", "scaled_131_01.bvh"), "scaled_131_01")],
)  # fmt: skip
def test_every_shared_human_file_uploads_and_plays(client, parts, name):
    data = shared_path(*parts).read_bytes()
    sid = _session(client)
    r = client.post("/api/motions", data={"session_id": sid}, files={"file": (parts[-1], data)})
    assert r.status_code == 200, r.text
    assert r.json()["quality"]["frames"] > 50
    _play(client, sid, r.json()["id"], name)


@pytest.mark.slow
def test_mdm_results_made_from_a_clip_upload_and_play(client):
    sid = _session(client)
    data = mdm_results_bytes(walk(4.0), text="a person walks forward")
    r = client.post("/api/motions", data={"session_id": sid}, files={"file": ("results.npy", data)})
    assert r.status_code == 200, r.text
    assert r.json()["quality"]["source_format"] == "mdm" and r.json()["description"] == "a person walks forward"
    _play(client, sid, r.json()["id"], "results")


def test_upload_progress_phases_rise_to_done(tmp_path):
    catalog = Catalog(tmp_path / "none", [], tmp_path / "data")
    seen: list[tuple[str, float]] = []
    entry = catalog.upload_motion("0" * 32, "walk.npy", humanml3d(seconds=4.0), 50 * 2**20, fps=50.0,
                                  progress=lambda phase, f: seen.append((phase, f)))  # fmt: skip
    assert entry.frames == 200
    phases = [p for p, _ in seen]
    assert phases[0] == "reading" and {"preparing", "solving IK", "checking quality", "saving"} <= set(phases)
    fractions = [f for _, f in seen]
    assert fractions == sorted(fractions) and fractions[-1] < 1.0
    assert sum(p == "solving IK" for p in phases) >= 8  # the IK reports as it goes, not only at its ends
    # Stored as a G1 motion: what a session process reads back.
    stored = list((tmp_path / "data" / "uploads" / ("0" * 32)).iterdir())
    assert [p.suffix for p in stored] == [".npz"]


def test_job_board_ids_owners_and_bounds():
    board = JobBoard()
    with pytest.raises(ValueError, match="job"):
        board.start("../etc", "a" * 32, "upload")
    progress = board.start("job-12345678", "a" * 32, "upload")
    progress("solving IK", 0.5)
    assert board.get("job-12345678", "a" * 32)["percent"] == 50.0
    with pytest.raises(ValueError, match="in use"):
        board.start("job-12345678", "b" * 32, "upload")
    with pytest.raises(KeyError):
        board.get("job-12345678", "b" * 32)
    board.finish("job-12345678", "it broke")
    assert board.get("job-12345678", "a" * 32)["phase"] == "failed"
    board.forget_owner("a" * 32)
    with pytest.raises(KeyError):
        board.get("job-12345678", "a" * 32)
    assert board.start(None, "a" * 32, "upload")("x", 0.1) is None  # no id: nothing recorded


@pytest.mark.slow
def test_upload_errors_name_the_page_fields_never_server_paths(client, tmp_path):
    sid = _session(client)
    rows = "\n".join(",".join(["0.0"] * 2 + ["0.75", "1", "0", "0", "0"] + ["0.0"] * 23) for _ in range(10))
    r = client.post("/api/motions", data={"session_id": sid}, files={"file": ("moves.csv", rows.encode())})
    assert r.status_code == 400
    detail = r.json()["detail"]
    assert "fps field" in detail and "moves.csv" in detail and not PATHLIKE.search(detail), detail
    bad = client.post("/api/motions", data={"session_id": sid}, files={"file": ("x.bvh", b"HIERARCHY\nROOT")})
    assert bad.status_code == 400 and not PATHLIKE.search(bad.json()["detail"]), bad.json()
    pol = client.post("/api/policies", data={"session_id": sid}, files={"file": ("net.onnx", b"not onnx")})
    assert pol.status_code == 400 and not PATHLIKE.search(pol.json()["detail"]), pol.json()


def test_user_message_rewrites_cli_hints(tmp_path):
    stored = tmp_path / "uploads" / "f-1234.onnx"
    err = ValueError(f"{stored}: the file carries no gmt-play or mjlab metadata; give a policy config with "
                     "--config (a built-in name such as 'gmt', or a TOML/JSON file; see docs/policy_config.md)")  # fmt: skip
    text = user_message(err, stored, "mine.onnx")
    assert text.startswith("mine.onnx:") and "config field" in text and "--config" not in text
    assert user_message(ValueError("/srv/x/y/z.npz is broken"), stored, "a.npz") == "z.npz is broken"


@pytest.mark.slow
def test_mjlab_policy_is_refused_at_upload_with_the_reason(client):
    onnx = shared_path("data", "policies", "mjlab_B_Fence1", "B_Fence1.onnx").read_bytes()
    sid = _session(client)
    r = client.post("/api/policies", data={"session_id": sid}, files={"file": ("B_Fence1.onnx", onnx)})
    assert r.status_code == 400
    assert "baked" in r.json()["detail"] and not PATHLIKE.search(r.json()["detail"])
    listed = client.get("/api/policies", params={"session": sid}).json()["policies"]
    assert all(p["name"] != "B_Fence1" for p in listed)


def test_catalog_upload_error_is_an_upload_error(tmp_path):
    catalog = Catalog(tmp_path / "none", [], tmp_path / "data")
    with pytest.raises(UploadError, match="fps field"):
        catalog.upload_motion("0" * 32, "m.csv", b"0,0,0.75,1,0,0,0" + b",0" * 23 + b"\n", 1 << 20)
    assert not any((tmp_path / "data" / "uploads" / ("0" * 32)).iterdir())  # nothing left behind


@pytest.mark.slow
def test_a_policy_that_cannot_run_leaves_the_running_one_and_its_gating(tmp_path):
    """Switching to an mjlab policy (listed from a folder, not uploaded) fails with the reason, no path;
    the session keeps its policy, and the state's gating says what runs."""
    from server_helpers import gating_policy

    mjlab = shared_path("data", "policies", "mjlab_B_Fence1", "B_Fence1.onnx")
    policies = tmp_path / "policies"
    gating_policy(policies)
    cfg = ServeConfig(data_dir=tmp_path / "data", policies_dir=policies, max_sessions=1, allowed_hosts=["testserver"])
    app = create_app(cfg)
    ref = app.state.catalog.add_policy_file(mjlab)
    with TestClient(app) as c:
        st = c.post("/api/sessions", json={}).json()
        assert st["policy"]["has_gating"]
        r = c.post(f"/api/sessions/{st['id']}/control", json={"action": "policy", "policy_id": ref.id})
        assert r.status_code == 400 and "baked" in r.json()["detail"]
        assert not PATHLIKE.search(r.json()["detail"]), r.json()
        after = c.get(f"/api/sessions/{st['id']}").json()
        assert after["policy"]["id"] == st["policy"]["id"] and after["gating_message"] is None


def test_a_policy_folder_with_its_config_is_listed_with_spec_and_config(tmp_path):
    """A trainer's export folder (one ONNX file and its policy config) dropped into the policies folder."""
    import shutil

    from server_helpers import gating_policy

    policies = tmp_path / "policies"
    made = gating_policy(tmp_path / "made", name="exported")
    folder = policies / "my_tracker"
    folder.mkdir(parents=True)
    shutil.copy(made, folder / "policy.onnx")
    (folder / "policy.toml").write_text('base = "gmt"\nname = "my-tracker"\ngating_output = "gating"\n')
    (policies / "two_files").mkdir()  # ambiguous: two policy files, not listed
    shutil.copy(made, policies / "two_files" / "a.onnx")
    shutil.copy(made, policies / "two_files" / "b.onnx")
    catalog = Catalog(policies, [], tmp_path / "data")
    listed = {p.name: p.public() for p in catalog.list_policies(None)}
    assert set(listed) == {"my_tracker"}, (listed, catalog.skipped)
    assert listed["my_tracker"]["spec"] == "gmt-official" and listed["my_tracker"]["config_name"] == "policy.toml"
