"""Playground benchmark: state-update rate and latency seen by connected clients (1 and 4), and
server CPU per session. Starts a real `gmt-play serve` with a GMT-sized test policy with gating
(1 kHz physics, 50 Hz control), so every session simulates. Each client creates a session, turns on
auto-reset (the untrained test policy falls within ~2 s) and reads the stream for --seconds.

Baselines in the same run: the control rate the stream should deliver (50 Hz) and the server's CPU
with no session. Latency = receive time - the server's publish time (same machine clock).

--ab: A/B mode instead (the same GMT-sized policy as A and B: the same work as two different
ones): one session with its 3D view and stream, alternately one policy alone (the baseline) and
A/B, --rounds times each, --seconds each. It counts, per simulation, the stream messages that carry
a new step of it (A's and B's steps travel in one message), and checks the goal of 30 per second
for each simulation.
Usage: python benchmarks/bench_playground.py [--seconds 10] [--ab [--rounds 2]] [--json]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cpu_seconds(pid: int) -> float:
    """User + system CPU of a process and all its descendants (session workers), from /proc (Linux)."""
    stats = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            # utime + stime + the CPU of children already reaped (session workers that have exited)
            ticks = int(fields[11]) + int(fields[12]) + int(fields[13]) + int(fields[14])
            stats[int(d.name)] = (int(fields[1]), ticks / os.sysconf("SC_CLK_TCK"))
    tree, frontier = {pid}, [pid]
    while frontier:
        parent = frontier.pop()
        for p, (ppid, _) in stats.items():
            if ppid == parent and p not in tree:
                tree.add(p)
                frontier.append(p)
    return sum(stats[p][1] for p in tree if p in stats)


def _camera_message() -> bytes:
    import msgspec
    from viser import _messages

    msg = _messages.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0), position=(3.0, 0.0, 1.0), fov=1.0, near=0.01, far=100.0,
        image_height=720, image_width=1280, look_at=(0.0, 0.0, 0.8), up_direction=(0.0, 0.0, 1.0),
    )  # fmt: skip
    return msgspec.msgpack.encode(msg.as_serializable_dict())


AB_GOAL_HZ = 30.0  # stream messages per second carrying a step, for each of the two simulations


async def _client(base: str, seconds: float, ab: bool = False) -> dict:
    """One session, its 3D view and its stream for `seconds`; with `ab`, in A/B mode with the same
    policy as B. Counts the messages and, per simulation, those that carry a new step of it."""
    import httpx
    import websockets

    async with httpx.AsyncClient(base_url=base, timeout=120) as http:
        r = await http.post("/api/sessions", json={})
        r.raise_for_status()
        sid = r.json()["id"]
        view_port = r.json()["viser_port"]
        await http.post(f"/api/sessions/{sid}/control", json={"action": "auto_reset", "value": True})
        if ab:
            pid = r.json()["policy"]["id"]
            r = await http.post(f"/api/sessions/{sid}/control", json={"action": "ab", "policy_id": pid})
            r.raise_for_status()
            await http.post(f"/api/sessions/{sid}/control", json={"action": "play"})
        lat, n = [], 0
        stepped = {"a": 0, "b": 0}
        last = {"a": None, "b": None}
        ws_base = base.replace("http", "ws")
        import viser

        # A 3D-view client too, connected the way the page connects it (its own port on a local
        # playground, else the proxy), so the scene is really drawn and sent.
        view_url = f"ws://127.0.0.1:{view_port}" if view_port else f"{ws_base}/viser/{sid}"
        async with websockets.connect(view_url, subprotocols=[f"viser-v{viser.__version__}"],
                                      max_size=None) as view:  # fmt: skip
            frames = 0
            await view.send(_camera_message())  # viser counts a client as connected after its first camera message

            async def read_view():
                nonlocal frames
                async for _ in view:
                    frames += 1

            reader = asyncio.create_task(read_view())
            async with websockets.connect(f"{ws_base}/api/sessions/{sid}/stream") as ws:
                t0 = time.time()
                while time.time() - t0 < seconds:
                    msg = json.loads(await ws.recv())
                    lat.append(time.time() - msg["wall"])
                    n += 1
                    b = (msg.get("ab") or {}).get("b") or {}
                    for side, step, errors in (
                        ("a", msg["step"], msg["errors"]),
                        ("b", b.get("step"), b.get("errors")),
                    ):
                        if errors is not None and step != last[side]:
                            stepped[side] += 1
                        last[side] = step
                el = time.time() - t0
            reader.cancel()
        state = (await http.get(f"/api/sessions/{sid}")).json()
        await http.delete(f"/api/sessions/{sid}")
    return {
        "rate_hz": n / el,
        "steps_hz": {side: k / el for side, k in stepped.items()},
        "latency_ms": np.array(lat) * 1e3,
        "rtf": state["rtf"],
        "mode": state["mode"],
        "ab": state["ab"] is not None,
        "view_frames_hz": frames / el,
    }


async def _run_clients(base: str, n: int, seconds: float) -> list[dict]:
    return await asyncio.gather(*[_client(base, seconds) for _ in range(n)])


def _ab_rounds(base: str, proc: subprocess.Popen, seconds: float, rounds: int, idle_cpu: float) -> dict:
    """One policy alone and A/B alternately, `rounds` times each, in one server."""
    out: dict = {"goal_hz_per_simulation": AB_GOAL_HZ, "one_policy": [], "ab": []}
    for i in range(rounds):
        for key, ab in (("one_policy", False), ("ab", True)):
            c0, t0 = _cpu_seconds(proc.pid), time.time()
            c = asyncio.run(_client(base, seconds, ab=ab))
            cpu = (_cpu_seconds(proc.pid) - c0) / (time.time() - t0)
            assert c["ab"] == ab, c
            row = {"messages_hz": round(c["rate_hz"], 1), "a_steps_hz": round(c["steps_hz"]["a"], 1),
                   "b_steps_hz": round(c["steps_hz"]["b"], 1), "latency_ms_p50": float(np.percentile(c["latency_ms"], 50)),
                   "latency_ms_p99": float(np.percentile(c["latency_ms"], 99)), "rtf": c["rtf"],
                   "view_frames_hz": round(c["view_frames_hz"], 1), "server_cpu_cores": round(cpu - idle_cpu, 2)}  # fmt: skip
            out[key].append(row)
            print(f"  round {i + 1}/{rounds} {key:<10}: {row['messages_hz']} msg/s, A {row['a_steps_hz']} / "
                  f"B {row['b_steps_hz']} steps/s, RTF {row['rtf']}", file=sys.stderr, flush=True)  # fmt: skip
    worst = min(min(r["a_steps_hz"], r["b_steps_hz"]) for r in out["ab"])
    out["ab_worst_per_simulation_hz"] = worst
    out["goal_met"] = worst >= AB_GOAL_HZ
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--ab", action="store_true", help="A/B mode beside the one-policy baseline")
    ap.add_argument("--rounds", type=int, default=2, help="--ab: rounds of (one policy, A/B)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    from server_helpers import gating_policy

    with tempfile.TemporaryDirectory() as tmp:
        gating_policy(Path(tmp) / "policies")
        port = _free_port()
        proc = subprocess.Popen(
            [sys.executable, "-m", "gmt_play.cli", "serve", "--port", str(port), "--policies", f"{tmp}/policies",
             "--data-dir", f"{tmp}/data"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        base = f"http://127.0.0.1:{port}"
        try:
            import httpx

            for _ in range(200):
                try:
                    if httpx.get(base + "/api/health", timeout=1).status_code == 200:
                        break
                except httpx.HTTPError:
                    time.sleep(0.1)
            c0, t0 = _cpu_seconds(proc.pid), time.time()
            time.sleep(3.0)
            idle_cpu = (_cpu_seconds(proc.pid) - c0) / (time.time() - t0)
            results = {"control_rate_hz": 50.0, "idle_server_cpu": idle_cpu, "runs": []}
            if args.ab:
                results["ab"] = _ab_rounds(base, proc, args.seconds, args.rounds, idle_cpu)
            for n in () if args.ab else (1, 4):
                c0, t0 = _cpu_seconds(proc.pid), time.time()
                clients = asyncio.run(_run_clients(base, n, args.seconds))
                cpu = (_cpu_seconds(proc.pid) - c0) / (time.time() - t0)
                lat = np.concatenate([c["latency_ms"] for c in clients])
                results["runs"].append({
                    "clients": n,
                    "rate_hz_per_client": [round(c["rate_hz"], 1) for c in clients],
                    "latency_ms_p50": float(np.percentile(lat, 50)),
                    "latency_ms_p99": float(np.percentile(lat, 99)),
                    "rtf_per_session": [c["rtf"] for c in clients],
                    "view_frames_hz_per_client": [round(c["view_frames_hz"], 1) for c in clients],
                    "server_cpu_cores": cpu,
                    "server_cpu_per_session": (cpu - idle_cpu) / n,
                })  # fmt: skip
        finally:
            proc.terminate()
            proc.wait(timeout=20)
    if args.json:
        print(json.dumps(results, indent=2))
        return
    if args.ab:
        ab = results["ab"]
        print(f"playground A/B (the same GMT-sized policy as A and B, 1 kHz physics, control {results['control_rate_hz']:g} Hz; "
              f"goal {ab['goal_hz_per_simulation']:g} steps/s per simulation)")  # fmt: skip
        for key in ("one_policy", "ab"):
            for r in ab[key]:
                print(f"  {key:<10}: {r['messages_hz']} msg/s; steps/s A {r['a_steps_hz']}, B {r['b_steps_hz']}; "
                      f"latency p50 {r['latency_ms_p50']:.1f} ms p99 {r['latency_ms_p99']:.1f} ms; RTF {r['rtf']}; "
                      f"3D-view frames {r['view_frames_hz']} Hz; server CPU {r['server_cpu_cores']:.2f} cores")  # fmt: skip
        print(
            f"  worst A/B simulation: {ab['ab_worst_per_simulation_hz']} steps/s: goal {'met' if ab['goal_met'] else 'NOT met'}"
        )
        return
    print(f"playground stream (GMT-sized policy, 1 kHz physics, target {results['control_rate_hz']:g} Hz); "
          f"idle server CPU {results['idle_server_cpu']:.2f} cores")  # fmt: skip
    for r in results["runs"]:
        print(f"  {r['clients']} client(s): rate {r['rate_hz_per_client']} Hz, latency p50 {r['latency_ms_p50']:.1f} ms "
              f"p99 {r['latency_ms_p99']:.1f} ms, real-time factor {r['rtf_per_session']}, "
              f"3D-view frames {r['view_frames_hz_per_client']} Hz, "
              f"server CPU {r['server_cpu_cores']:.2f} cores ({r['server_cpu_per_session']:.2f} per session)")  # fmt: skip


if __name__ == "__main__":
    main()
