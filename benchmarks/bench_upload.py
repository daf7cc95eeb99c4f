"""Upload to playable: how soon a human-motion upload shows progress, and how soon it plays.

    .venv/bin/python benchmarks/bench_upload.py [--seconds 10] [--json]

Through the real app (FastAPI, session in its own process): a 10 s MDM results.npy (made from the
shipped walk by gmt_play.retarget.synthetic_human) is POSTed with a job id while the job is polled
every 20 ms; then the session switches to it and waits for the first stream message that plays it.
The baseline, measured in the same run, uploads the same clip already as a G1 .npz (no retargeting).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def clip(seconds: float):
    from gmt_play.motion.formats.native import read_native
    from gmt_play.retarget.synthetic_human import resample

    path = REPO / "motions" / "walk_forward.npz"
    m = read_native(path, np.load(path, allow_pickle=False))
    # The walk repeated (each pass from its own start: enough for timing) to the asked length.
    idx = np.arange(int(seconds * m.fps) + 1) % m.num_frames
    long = m.copy(root_pos=m.root_pos[idx], root_quat_wxyz=m.root_quat_wxyz[idx], joint_pos=m.joint_pos[idx],
                  body_pos=None, body_names=None)  # fmt: skip
    return resample(long, m.fps)


def measure(c, sid: str, filename: str, data: bytes) -> dict:
    job = f"bench-{int(time.time() * 1e6):012x}"
    out: dict = {}

    def post() -> None:
        out["response"] = c.post("/api/motions", data={"session_id": sid, "job": job},
                                 files={"file": (filename, data)})  # fmt: skip
        out["uploaded_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    worker = threading.Thread(target=post)
    worker.start()
    phases = []
    while worker.is_alive():
        r = c.get(f"/api/jobs/{job}", params={"session": sid})
        if r.status_code == 200:
            j = r.json()
            if not phases or phases[-1][0] != j["phase"]:
                phases.append((j["phase"], round(time.perf_counter() - t0, 3), j["percent"]))
        time.sleep(0.02)
    worker.join()
    r = out["response"]
    if r.status_code != 200:
        raise SystemExit(f"upload failed: {r.text}")
    entry = r.json()
    c.post(f"/api/sessions/{sid}/control", json={"action": "motion", "motion_id": entry["id"], "blend": 0.2})
    with c.websocket_connect(f"/api/sessions/{sid}/stream") as ws:
        while json.loads(ws.receive_text())["motion"] != entry["name"]:
            pass
    playable = time.perf_counter() - t0
    return {
        "file": filename,
        "bytes": len(data),
        "frames": entry["frames"],
        "first_progress_s": phases[0][1] if phases else None,
        "phases": phases,
        "uploaded_s": round(out["uploaded_s"], 3),
        "playable_s": round(playable, 3),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="clip length")
    ap.add_argument("--json", action="store_true", help="print the result as JSON only")
    args = ap.parse_args(argv)
    # Session processes and viser print to file descriptor 1: with --json that goes to stderr, so
    # stdout carries the JSON alone.
    stdout_fd = os.dup(1)
    if args.json:
        os.dup2(2, 1)
    try:
        result = run(args.seconds)
    finally:
        sys.stdout.flush()
        os.dup2(stdout_fd, 1)
    if args.json:
        print(json.dumps(result))
        return 0
    rows = [result["baseline_g1_npz"], result["mdm"]]
    for label, r in (("G1 .npz (baseline)", rows[0]), ("MDM results.npy", rows[1])):
        print(f"{label:20s} {r['frames']:5d} frames | first progress {r['first_progress_s']} s | "
              f"uploaded {r['uploaded_s']:.2f} s | playable {r['playable_s']:.2f} s")  # fmt: skip
    print("phases (MDM):", ", ".join(f"{p} @{t:.2f}s" for p, t, _ in rows[1]["phases"]))
    print(f"retargeting adds {result['retarget_overhead_s']:.2f} s")
    return 0


def run(seconds: float) -> dict:
    from fastapi.testclient import TestClient

    from gmt_play.motion.formats.native import write_native
    from gmt_play.retarget.synthetic_human import mdm_results_bytes
    from gmt_play.server.app import create_app
    from gmt_play.server.config import ServeConfig

    motion = clip(seconds)
    mdm = mdm_results_bytes(motion, text="a person walks forward")
    buf = io.BytesIO()
    with tempfile.TemporaryDirectory() as tmp:
        write_native(motion.copy(name="walk_g1"), Path(tmp) / "walk_g1.npz")
        buf.write((Path(tmp) / "walk_g1.npz").read_bytes())
        cfg = ServeConfig(
            data_dir=Path(tmp) / "data", policies_dir=REPO / "policies", max_sessions=1, allowed_hosts=["testserver"]
        )  # the TestClient's Host
        with TestClient(create_app(cfg)) as c:
            sid = c.post("/api/sessions", json={}).json()["id"]
            rows = [measure(c, sid, "walk_g1.npz", buf.getvalue()), measure(c, sid, "results.npy", mdm)]
    return {"clip_seconds": seconds, "baseline_g1_npz": rows[0], "mdm": rows[1],
            "retarget_overhead_s": round(rows[1]["playable_s"] - rows[0]["playable_s"], 3)}  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
