"""Run summaries of playground sessions: the run log on made-up steps, the same numbers as
`gmt-play eval` for the shipped policy on a shipped clip, and the summary / run.csv / run.json API."""

from __future__ import annotations

import csv
import io
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from server_helpers import gating_policy

from gmt_play.metrics import METRIC_KEYS
from gmt_play.server.run_log import FIXED_COLUMNS, RunInfo, RunLog, StepMetrics, planned_steps

REPO = Path(__file__).resolve().parents[1]
POLICY = REPO / "policies" / "gmt_g1_default.onnx"
JOINTS = ("hip", "knee", "ankle")
BODIES = ("hand", "foot")


def _info(**kw) -> RunInfo:
    return RunInfo(mode="sim", policy="p", joint_names=JOINTS, key_body_names=BODIES, control_dt=0.02, **kw)


def _metrics(i: int, gating=True, errors=None) -> StepMetrics:
    """Step i of a made-up run: every value a simple function of i."""
    return StepMetrics(
        errors=np.array(errors if errors is not None else [10.0 + i, 0.1 * i, 0.01, 0.02, 20.0 + 2 * i]),
        local_mm=np.array([1.0 * i, 2.0]),
        global_mm=np.array([3.0, 4.0 * i]),
        torque_ratio=np.array([0.1, 0.2 + 0.1 * i, 0.995 if i == 2 else 0.3]),
        gating=np.array([0.25, 0.75]) if gating else None,
        at_torque_limit=i == 2,
        at_joint_limit=i in (0, 1),
        foot_speed=np.array([0.1, 0.3]),
        foot_contact=np.array([True, i % 2 == 0]),
    )


def _fill(log: RunLog, n: int, fall_at: int | None = None, **kw) -> None:
    for i in range(n):
        log.record(100 + i, 0.02 * i, 0.02 * i, _metrics(i, **kw), "fall: test" if i == fall_at else None)


def test_summary_means_maxima_per_body_torques_and_gating():
    log = RunLog(_info())
    log.begin_motion("wave", planned_steps(0.1, 0.02))  # 5 planned steps
    _fill(log, 4)
    s = log.summary()
    assert s["steps"] == 4 and s["planned_steps"] == 5 and s["motions"] == ["wave"]
    assert s["seconds"] == pytest.approx(0.08) and s["success"] == 1.0 and s["falls"] == []
    assert s["completion"] == pytest.approx(0.8)
    assert s["errors"]["E_mpkpe"] == {"mean": pytest.approx(11.5), "max": pytest.approx(13.0)}
    assert s["errors"]["global_mpkpe"]["mean"] == pytest.approx(23.0)
    assert s["per_body"] == {"hand": {"local_mm": pytest.approx(1.5), "global_mm": pytest.approx(3.0)},
                             "foot": {"local_mm": pytest.approx(2.0), "global_mm": pytest.approx(6.0)}}  # fmt: skip
    assert s["peak_torque_ratio"] == {
        "hip": pytest.approx(0.1),
        "knee": pytest.approx(0.5),
        "ankle": pytest.approx(0.995),
    }
    assert s["max_torque_ratio"] == pytest.approx(0.995)
    assert s["torque_limit_share"] == 0.25 and s["joint_limit_share"] == 0.5
    assert s["foot_slip"] == pytest.approx((4 * 0.1 + 2 * 0.3) / 6)  # mean speed of feet in contact
    assert s["gating_mean"] == [0.25, 0.75] and s["gating_top_share"] == [0.0, 1.0]
    assert s["truncated"] is False and s["stored_steps"] == 4
    json.dumps(s, allow_nan=False)


def test_falls_completion_and_motion_switches():
    log = RunLog(_info())
    log.begin_motion("walk", 10)
    _fill(log, 3, fall_at=1)  # the run goes on after the fall (an automatic restart)
    log.begin_motion("wave", 4)
    log.record(200, 0.1, 0.0, _metrics(3), "fall: again")
    s = log.summary()
    assert s["success"] == 0.0 and s["motions"] == ["walk", "wave"]
    assert s["completion"] == pytest.approx(2 / 10)  # tracked until the first fall, as Episode.completion
    assert s["planned_steps"] == 3 + 4
    assert [(f["step"], f["motion"], f["reason"]) for f in s["falls"]] == [(101, "walk", "fall: test"),
                                                                           (200, "wave", "fall: again")]  # fmt: skip
    assert s["falls"][0]["time"] == pytest.approx(0.02)
    rows = log.rows()
    assert [r["motion"] for r in rows] == ["walk"] * 3 + ["wave"]
    assert [r["fall"] for r in rows] == [None, "fall: test", None, "fall: again"]


def test_cap_keeps_the_summary_exact_and_marks_truncation():
    log = RunLog(_info(), max_rows=5, chunk_rows=2)
    log.begin_motion("wave", 100)
    _fill(log, 12, fall_at=9)
    s = log.summary()
    assert s["steps"] == 12 and s["stored_steps"] == 5 and s["truncated"] is True
    assert s["errors"]["E_mpkpe"]["mean"] == pytest.approx(np.mean(10.0 + np.arange(12)))
    assert s["errors"]["E_mpkpe"]["max"] == pytest.approx(21.0)  # a step past the cap
    assert s["per_body"]["foot"]["global_mm"] == pytest.approx(4.0 * np.mean(np.arange(12)))
    assert s["falls"][0]["step"] == 109  # events past the cap are kept
    lines = log.csv_text().splitlines()
    assert len(lines) == 1 + 5
    assert [int(line.split(",")[0]) for line in lines[1:]] == [100, 101, 102, 103, 104]
    assert len(json.loads(log.json_text())["rows"]) == 5


def test_csv_and_json_columns_and_no_nan():
    log = RunLog(_info())
    log.begin_motion('odd, "name"', 10)
    _fill(log, 2)
    log.record(102, 0.04, 0.04, _metrics(2, errors=[np.nan, np.inf, 0.0, 0.0, 1.0]), "diverged: NaN")
    header, *rows = list(csv.reader(io.StringIO(log.csv_text())))
    assert header[: len(FIXED_COLUMNS)] == list(FIXED_COLUMNS)
    assert header[len(FIXED_COLUMNS) :] == [
        "torque_ratio/hip", "torque_ratio/knee", "torque_ratio/ankle", "gate_0", "gate_1",
        "local_mm/hand", "local_mm/foot", "global_mm/hand", "global_mm/foot", "fall",
    ]  # fmt: skip
    assert [r[1] for r in rows] == ['odd, "name"'] * 3  # quoted, read back whole
    assert [r[-1] for r in rows] == ["", "", "diverged: NaN"]
    first = dict(zip(header, rows[0]))
    assert float(first["E_mpkpe"]) == 10.0 and float(first["gate_1"]) == 0.75 and float(first["clip_time"]) == 0.0
    assert rows[2][header.index("E_mpkpe")] == "nan"

    def no_constants(name):
        raise AssertionError(f"non-standard JSON constant {name}")

    j = json.loads(log.json_text(), parse_constant=no_constants)
    assert j["columns"] == header and len(j["rows"]) == 3
    assert j["rows"][2][header.index("E_mpkpe")] is None and j["rows"][0][-1] is None
    assert j["rows"][2][-1] == "diverged: NaN" and j["rows"][1][0] == 101
    assert j["summary"]["errors"]["E_mpkpe"]["mean"] is None  # a NaN step: undefined, as in eval
    assert j["summary"]["errors"]["global_mpkpe"]["mean"] == pytest.approx((20 + 22 + 1) / 3)


def test_kinematic_and_empty_runs():
    log = RunLog(RunInfo("kinematic", None, ("a",), BODIES, 0.02))
    log.begin_motion("stand", 225)
    s = log.summary()
    assert s["mode"] == "kinematic" and s["steps"] == 0 and s["completion"] == 0.0 and s["success"] is None
    assert all(v == {"mean": None, "max": None} for v in s["errors"].values()) and "gating_mean" not in s
    json.dumps(s, allow_nan=False)
    assert log.csv_text().splitlines()[0].endswith("global_mm/foot,fall") and len(log.csv_text().splitlines()) == 1
    assert json.loads(log.json_text())["rows"] == []


# -- the same numbers as `gmt-play eval` --------------------------------------------------------


@pytest.mark.slow
def test_a_session_played_to_the_end_scores_as_gmt_play_eval(tmp_path):
    """The shipped policy on a shipped clip, once from 0 with loop off: eval's per-clip numbers."""
    if not POLICY.exists():
        pytest.skip(f"{POLICY} is not there")
    from gmt_play.evaluation.runner import EvalJob, EvalSetup, _init, run_job
    from gmt_play.server.catalog import Catalog
    from gmt_play.server.session import PlaygroundSession
    from gmt_play.sim.options import SimOptions

    motion = REPO / "motions" / "wave.npz"
    _init(EvalSetup(str(POLICY)))
    expected = run_job(EvalJob(0, str(motion), SimOptions())).summary

    catalog = Catalog(REPO / "policies", [REPO / "motions"], tmp_path)
    mid = next(m.id for m in catalog.list_motions(None) if m.name == "wave")
    pid = next(p.id for p in catalog.list_policies(None) if Path(p.path).name == POLICY.name)
    s = PlaygroundSession(catalog, mid, pid)
    try:
        s.command("pause")
        s.command("loop", value=False)
        s.command("speed", value=2.0)
        s.command("reset")  # a new run from 0
        deadline = time.time() + 60
        while s.status == "running" and time.time() < deadline:
            time.sleep(0.05)
        assert s.status == "finished", (s.status, s.reason)
        got = s.summary()
    finally:
        s.close()
    assert got["steps"] == expected["steps"] and got["motions"] == ["wave"] and got["falls"] == []
    assert got["success"] == expected["success"]
    assert got["completion"] == pytest.approx(expected["completion"], rel=0.01)
    for k in METRIC_KEYS:
        tol = {"abs": 1.0} if k in ("E_mpkpe", "global_mpkpe") else {"rel": 0.01}
        assert got["errors"][k]["mean"] == pytest.approx(expected[k], **tol), k
    for k in ("torque_limit_share", "joint_limit_share", "foot_slip"):
        assert got[k] == pytest.approx(expected[k], rel=0.01, abs=1e-9), k
    np.testing.assert_allclose(got["gating_mean"], expected["gating_mean"], rtol=0.01)


# -- the API -------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def policies_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("policies")
    gating_policy(folder)  # zero actions: it falls within about 1.5 s
    return folder


@pytest.mark.slow
def test_summary_run_csv_and_run_json_endpoints(tmp_path, policies_dir):
    from gmt_play.server.app import create_app
    from gmt_play.server.config import ServeConfig

    cfg = ServeConfig(data_dir=tmp_path / "data", policies_dir=policies_dir, allowed_hosts=["testserver"])
    with TestClient(create_app(cfg)) as c:
        sid = c.post("/api/sessions", json={}).json()["id"]
        ctl = lambda **b: c.post(f"/api/sessions/{sid}/control", json=b)  # noqa: E731
        ctl(action="auto_reset", value=True)
        deadline = time.time() + 30
        while time.time() < deadline and len(c.get(f"/api/sessions/{sid}/summary").json()["falls"]) < 2:
            time.sleep(0.2)
        ctl(action="pause")
        r = c.get(f"/api/sessions/{sid}/summary")
        assert r.status_code == 200 and r.headers["content-type"] == "application/json"
        s = r.json()
        for key in ("mode", "policy", "motions", "steps", "seconds", "completion", "success", "falls", "errors",
                    "per_body", "peak_torque_ratio", "torque_limit_share", "gating_mean", "truncated", "status"):  # fmt: skip
            assert key in s, key
        assert s["mode"] == "sim" and s["policy"] == "moe_test" and s["motions"] == ["stand"]
        assert len(s["falls"]) >= 2 and s["success"] == 0.0 and s["steps"] > 100  # auto-restarts: one run
        assert 0 < s["completion"] < 1 and set(s["per_body"]) >= {"left_hand", "head"}
        assert len(s["peak_torque_ratio"]) == 23 and len(s["gating_mean"]) == 3

        r = c.get(f"/api/sessions/{sid}/run.csv")
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
        assert "attachment" in r.headers["content-disposition"]
        header, *rows = list(csv.reader(io.StringIO(r.text)))
        for col in ("step", "motion", "clip_time", "motion_time", *METRIC_KEYS, "max_torque_ratio",
                    "torque_ratio/left_knee_joint", "gate_2", "fall"):  # fmt: skip
            assert col in header, col
        assert len(rows) == s["steps"] and {r[1] for r in rows} == {"stand"}
        assert sum(bool(r[-1]) for r in rows) >= 2

        r = c.get(f"/api/sessions/{sid}/run.json")
        assert r.status_code == 200 and r.headers["content-type"] == "application/json"
        j = r.json()
        assert j["columns"] == header and len(j["rows"]) == len(rows) and j["summary"]["steps"] == len(rows)
        assert not any(isinstance(v, float) and not math.isfinite(v) for row in j["rows"] for v in row)

        m = c.get(f"/api/sessions/{sid}/metrics.csv").text.splitlines()[0]
        assert m.startswith("step,motion_time,motion,clip_time")

        ctl(action="reset")  # an explicit reset starts a new run
        s = c.get(f"/api/sessions/{sid}/summary").json()
        assert s["falls"] == [] and s["steps"] < 100
        ctl(action="policy", policy_id=None)
        s = c.get(f"/api/sessions/{sid}/summary").json()
        assert s["mode"] == "kinematic" and s["steps"] == 0 and s["policy"] is None
        assert c.get(f"/api/sessions/{sid}/run.csv").text.count("\n") == 1
        assert c.get("/api/sessions/deadbeef/summary").status_code == 404
