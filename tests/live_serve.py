"""A real `gmt-play serve` in a subprocess, its memory, and the hostile requests sent to it: shared by
tests/test_fuzz_faults.py (which asserts the goals) and benchmarks/bench_hostile.py (which reports
the numbers).

The server runs in a folder of its own: `data/` (its --data-dir), `cwd/` (its working directory)
and `tmp/` (its TMPDIR), so that anything it writes outside its data folder can be found there.
Memory is the API process's resident set (sessions run in child processes; `tree_rss_mb` adds
them): /proc/<pid>/status, whose peak (VmHWM) is reset before each measured request.
"""

from __future__ import annotations

import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np
from readiness import READY_CEILING_S, wait_ready

REPO = Path(__file__).resolve().parents[1]
WAVE = REPO / "motions" / "wave.npz"

try:
    import psutil

    GONE = (OSError, psutil.Error)
except ImportError:  # /proc does the same on Linux
    psutil = None
    GONE = (OSError, ValueError)


# -- memory ------------------------------------------------------------------------------------------


def _status_kb(pid: int, key: str) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    return 0


def rss_mb(pid: int) -> float:
    if psutil is not None:
        return psutil.Process(pid).memory_info().rss / 2**20
    return _status_kb(pid, "VmRSS") / 1024


def peak_mb(pid: int) -> float:
    """The process's peak resident set since it started, or since `reset_peak`."""
    return _status_kb(pid, "VmHWM") / 1024


def reset_peak(pid: int) -> bool:
    """Reset the peak resident set to the current one (Linux: clear_refs 5); False where not allowed."""
    try:
        with open(f"/proc/{pid}/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def children(pid: int) -> list[int]:
    """Direct child processes (the session processes, multiprocessing's resource tracker)."""
    if psutil is not None:
        try:
            return [c.pid for c in psutil.Process(pid).children()]
        except psutil.NoSuchProcess:
            return []
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    stat = f.read()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry))
    return out


def tree_rss_mb(pid: int) -> float:
    """Resident set of the process and all its descendants."""
    total, todo = 0.0, [pid]
    while todo:
        p = todo.pop()
        try:
            total += rss_mb(p)
        except GONE:  # it ended meanwhile
            continue
        todo += children(p)
    return total


@dataclass
class Measured:
    seconds: float
    growth_mb: float  # peak resident set during the request, over the one before it
    value: object = None


def measure(pid: int, fn: Callable[[], object]) -> Measured:
    """Run `fn` (a request to the server `pid`) and measure its wall time and the server's memory
    growth: the peak from VmHWM when it can be reset, else from sampling every 5 ms."""
    before = rss_mb(pid)
    exact = reset_peak(pid)
    sampled, stop = [before], threading.Event()

    def sample() -> None:
        while not stop.wait(0.005):
            try:
                sampled.append(rss_mb(pid))
            except GONE:
                return

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    t0 = time.perf_counter()
    try:
        value = fn()
    finally:
        seconds = time.perf_counter() - t0
        stop.set()
        sampler.join()
    peak = max(max(sampled), peak_mb(pid) if exact else 0.0)
    return Measured(seconds, max(peak - before, 0.0), value)


# -- the server --------------------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Serve:
    """`gmt-play serve` on a free port, in `root` (data/, cwd/, tmp/); `args` are further CLI flags."""

    def __init__(self, root: Path, log: Path, *args: str, policies: Path | None = None):
        self.root, self.log_path = Path(root), Path(log)
        self.data_dir, self.cwd, self.tmp = self.root / "data", self.root / "cwd", self.root / "tmp"
        self.policies = policies if policies is not None else self.root / "no-policies"
        self.args = list(args)
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen | None = None
        self.client = httpx.Client(base_url=self.url, timeout=httpx.Timeout(120.0, connect=10.0))

    def start(self, ceiling: float = READY_CEILING_S) -> Serve:
        for d in (self.data_dir, self.cwd, self.tmp):
            d.mkdir(parents=True, exist_ok=True)
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-m", "gmt_play.cli", "serve", "--port", str(self.port), "--data-dir",
               str(self.data_dir), "--policies", str(self.policies), *self.args]  # fmt: skip
        # The repository on the path (the server runs outside it); TMPDIR so that a temporary file it
        # leaves behind shows up in its own folder.
        env = {**os.environ, "TMPDIR": str(self.tmp), "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}  # fmt: skip
        with self.log_path.open("w") as out:
            self.proc = subprocess.Popen(cmd, cwd=self.cwd, stdout=out, stderr=subprocess.STDOUT, env=env)
        wait_ready(self._answers, self.alive, "gmt-play serve", ceiling, output=self.log)
        return self

    def _answers(self) -> dict | None:
        try:
            r = self.client.get("/api/health", timeout=5.0)
        except httpx.HTTPError:
            return None
        return r.json() if r.status_code == 200 else None

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    @property
    def pid(self) -> int:
        return self.proc.pid

    def health(self) -> dict:
        r = self.client.get("/api/health", timeout=30.0)
        assert r.status_code == 200, r.text
        return r.json()

    def session(self, policy_id: str | None = "none", motion_id: str | None = None) -> str:
        body = {"policy_id": policy_id} if policy_id is not None else {}
        if motion_id is not None:
            body["motion_id"] = motion_id
        r = self.client.post("/api/sessions", json=body)
        assert r.status_code == 200, r.text
        return r.json()["id"]

    def policy_ids(self) -> dict[str, str]:
        return {p["name"]: p["id"] for p in self.client.get("/api/policies").json()["policies"]}

    def upload(self, sid: str, name: str, data: bytes, fps: float | None = None) -> httpx.Response:
        form = {"session_id": sid, **({"fps": str(fps)} if fps is not None else {})}
        return self.client.post("/api/motions", data=form, files={"file": (name, data)})

    def session_pids(self) -> set[int]:
        """The session processes (multiprocessing's spawned children; not its resource tracker)."""
        out = set()
        for pid in children(self.pid):
            try:
                with open(f"/proc/{pid}/cmdline", "rb") as f:
                    if b"spawn_main" in f.read():
                        out.add(pid)
            except OSError:  # ended meanwhile
                continue
        return out

    def rss_mb(self) -> float:
        return rss_mb(self.pid)

    def tree_rss_mb(self) -> float:
        return tree_rss_mb(self.pid)

    def stop(self) -> None:
        self.client.close()
        if self.proc is None or self.proc.poll() is not None:
            return
        kids = children(self.proc.pid)
        self.proc.send_signal(signal.SIGINT)
        try:  # an idle stream handler can hold up uvicorn's graceful shutdown: do not wait long for it
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)
        for pid in kids:  # session processes end with the server; one that hangs is ended here
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass

    def __enter__(self) -> Serve:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


# -- hostile requests --------------------------------------------------------------------------------


@dataclass
class Case:
    name: str
    what: str  # for the table
    send: Callable[[Serve, str], int]  # (server, session id) -> HTTP status
    size: int = 0  # bytes of the hostile file, where there is one
    max_s: float = 5.0
    max_mb: float = 300.0
    statuses: tuple[int, ...] = ()  # the status expected; empty: any 4xx
    check: Callable[[Serve, str], None] | None = None  # after the request: what else must hold


def _motion(name: str, data: bytes, fps: float | None = None) -> Callable[[Serve, str], int]:
    def send(server: Serve, sid: str) -> int:
        return server.upload(sid, name, data, fps).status_code

    return send


def _policy(config_name: str, config: str, policy: bytes, extras: list[tuple[str, bytes]] = ()) -> Callable:
    def send(server: Serve, sid: str) -> int:
        files = [("file", ("mine.onnx", policy)), ("config_file", (config_name, config.encode()))]
        files += [("extra_files", e) for e in extras]
        return server.client.post("/api/policies", data={"session_id": sid}, files=files).status_code

    return send


def upload_head(port: int, extra: str) -> bytes:
    """The head of a multipart POST /api/motions (boundary `x`), with the `extra` header lines."""
    return (f"POST /api/motions HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
            f"Content-Type: multipart/form-data; boundary=x\r\n{extra}\r\n").encode()  # fmt: skip


def _status(answer: bytes) -> int:
    line = answer.split(b"\r\n", 1)[0].split()
    return int(line[1]) if len(line) > 1 and line[1].isdigit() else 0


def declared_huge_body(server: Serve, sid: str) -> int:
    """Content-Length says 1.5 GB and nothing follows: the answer must not wait for the body."""
    with socket.create_connection(("127.0.0.1", server.port), timeout=10) as sock:
        sock.sendall(upload_head(server.port, "Content-Length: 1500000000\r\n"))
        return _status(sock.recv(65536))


def chunked_endless_body(server: Serve, sid: str, cap: int = 256 * 2**20) -> int:
    """A chunked file part that never ends: refused once past the limit (0: sent `cap` unanswered)."""
    part = (f'--x\r\nContent-Disposition: form-data; name="session_id"\r\n\r\n{sid}\r\n'
            '--x\r\nContent-Disposition: form-data; name="file"; filename="big.npz"\r\n\r\n').encode()  # fmt: skip
    with socket.create_connection(("127.0.0.1", server.port), timeout=10) as sock:
        _, answer = endless_chunked_upload(sock, server.port, part, cap)
    return _status(answer)


def endless_chunked_upload(sock: socket.socket, port: int, part: bytes, cap: int) -> tuple[int, bytes]:
    """A chunked POST /api/motions whose body starts with `part` and never ends: 64 KB chunks of zeros
    until the server answers or `cap` bytes of them are sent. Returns the bytes sent and the answer's
    first bytes (empty: none came)."""
    chunk = b"%x\r\n%s\r\n" % (65536, b"0" * 65536)
    sent, answer = 0, b""
    sock.sendall(upload_head(port, "Transfer-Encoding: chunked\r\n") + b"%x\r\n%s\r\n" % (len(part), part))
    while sent < cap and not answer:
        readable, writable, _ = select.select([sock], [sock], [], 5.0)
        if readable:
            answer = sock.recv(65536)
        elif writable:
            try:
                sent += sock.send(chunk)
            except (BrokenPipeError, ConnectionResetError):
                answer = sock.recv(65536)
    return sent, answer


TRAVERSAL_NAMES = ("../../../../../tmp/gmt-evil.npz", "..\\..\\..\\gmt-evil.npz", "/etc/cron.d/gmt-evil.npz",
                   "uploads/../../../gmt-evil.npz", "....//....//gmt-evil.npz", "%2e%2e%2fgmt-evil.npz")  # fmt: skip


def _traversal(data: bytes) -> Callable[[Serve, str], int]:
    """Every name in turn: the worst status (a 4xx over a 200), each accepted upload deleted again."""

    def send(server: Serve, sid: str) -> int:
        worst = 0
        for name in TRAVERSAL_NAMES:
            r = server.upload(sid, name, data)
            if r.status_code == 200:
                stored = [p for p in (server.data_dir / "uploads").rglob("*") if p.is_file()]
                assert all("gmt-evil" in p.name and p.is_relative_to(server.data_dir / "uploads" / sid)
                           for p in stored), (name, stored)  # fmt: skip
                assert not any(".." in p.name for p in stored), stored
                server.client.delete(f"/api/motions/{r.json()['id']}", params={"session": sid})
            worst = max(worst, r.status_code)
        return worst

    return send


def _nothing_outside(server: Serve, sid: str) -> None:
    # The names a traversal could have reached; the folder checks of the suite cover the rest.
    for p in (Path("/tmp/gmt-evil.npz"), Path("/etc/cron.d/gmt-evil.npz"), server.data_dir.parent / "gmt-evil.npz"):
        assert not p.exists(), p


def valid_npz_bytes(frames: int) -> bytes:
    """A valid native .npz of `frames` frames (the shipped wave repeated), stored uncompressed."""
    import tempfile

    from gmt_play.motion.formats.native import write_native
    from gmt_play.motion.io import load_motion

    m = load_motion(WAVE)
    idx = np.arange(frames) % m.num_frames
    m = m.copy(root_pos=m.root_pos[idx], root_quat_wxyz=m.root_quat_wxyz[idx], joint_pos=m.joint_pos[idx],
               body_pos=None, body_names=None)  # fmt: skip
    with tempfile.TemporaryDirectory() as d:
        return write_native(m, Path(d) / "valid.npz").read_bytes()


def hostile_cases(folder: Path, policy_onnx: bytes) -> list[Case]:
    """The hostile uploads and requests, built in `folder` from the readers' own hostile files."""
    import test_hostile_readers as h
    from hostile_pickles import ForgedArray

    folder.mkdir(parents=True, exist_ok=True)

    def file_case(name: str, filename: str, build, what: str, fps=None, **kw) -> Case:
        data = build(folder / filename).read_bytes()
        return Case(name, what, _motion(filename, data, fps), size=len(data), **kw)

    wave = WAVE.read_bytes()
    # fmt: off
    cases = [
        file_case("zip_bomb", "bomb.npz", h.zip_bomb, "npz: 20 M frames of zeros, really deflated (4.6 GB)",
                  max_s=10.0, max_mb=500.0),
        file_case("claimed_frames", "claim.npz", h.claimed_frames, "npz: header claims 10^12 frames"),
        file_case("size_lie", "size_lie.npz", h.size_lie, "npz: zip entry claims 10 GB for a (10, 29) array"),
        file_case("inflated_claim", "inflated.npz", h.inflated_claim, "npz: 1 M frames claimed, 4 KB of zeros"),
        file_case("many_members", "many.npz", h.many_members, "npz: 2000 members"),
        file_case("range_pickle", "range.pkl", h.range_pickle, "pkl: list(range(5e7))"),
        file_case("memo_bomb", "memo.pkl", h.memo_bomb, "pkl: memo slot 2^28"),
        file_case("forged_array", "forged.pkl", lambda p: h.gmt_pickle(p, dof_pos=ForgedArray((10**9, 23), "<f8", b"")),
                  "pkl: array state declaring (10^9, 23)"),
        file_case("short_object_array", "short.pkl",
                  lambda p: h.gmt_pickle(p, link_body_list=ForgedArray((10**6,), object, [0])),
                  "pkl: object array of 10^6 holding 1"),
        file_case("mdm_forged", "results.npy", h.mdm_forged, "npy (MDM): motion declares 10^9 frames"),
        file_case("npy_claim", "claim.npy", lambda p: h.npy_claim(p, (10**9, 22, 3), "<f8", 64),
                  "npy (HumanML3D): header claims 10^9 frames"),
        file_case("bvh_frames", "frames.bvh", lambda p: h.bvh(p, 1_000_000_000, 2), "bvh: Frames: 10^9 over 2 lines"),
        file_case("bvh_lie", "lie.bvh", lambda p: h.bvh(p, 900_000, 3), "bvh: Frames: 900000 over 3 lines"),
        file_case("csv_rows", "rows.csv", h.csv_rows, "csv: 1.2 M rows (2.4 MB)", fps=30.0),
        Case("traversal_names", f"{len(TRAVERSAL_NAMES)} path-like file names (valid .npz): stored under generated names",
             _traversal(wave), size=len(wave), statuses=(200, 400), check=_nothing_outside),
        Case("traversal_no_ext", "file name ../../../../etc/passwd", _motion("../../../../etc/passwd", wave),
             size=len(wave)),
        Case("config_spec_passwd", "policy config: spec = /etc/passwd",
             _policy("config.toml", 'base = "gmt"\nspec = "/etc/passwd"\n', policy_onnx)),
        Case("config_spec_dotdot", "policy config: spec = ../../../../etc/passwd",
             _policy("config.toml", 'base = "gmt"\nspec = "../../../../etc/passwd"\n', policy_onnx)),
        Case("config_robot_xml_passwd", "policy config: robot_xml = /etc/passwd",
             _policy("config.json", '{"base": "gmt", "robot_xml": "/etc/passwd"}', policy_onnx)),
        Case("body_declared_1_5_GB", "Content-Length: 1.5 GB, no body", declared_huge_body, statuses=(413,)),
        Case("body_chunked_endless", "chunked body that never ends", chunked_endless_body, statuses=(413,)),
    ]
    # fmt: on
    return cases


def baseline_cases() -> list[Case]:
    """Valid uploads beside the hostile ones: what an ordinary upload of that size costs."""
    wave = WAVE.read_bytes()
    big = valid_npz_bytes(19_000)  # the zip bomb's size (4.6 MB)
    # fmt: off
    return [
        Case("valid_small", f"valid .npz ({len(wave) // 1000} KB)", _motion("wave.npz", wave), size=len(wave),
             statuses=(200,)),
        Case("valid_4_6_MB", f"valid .npz, 19000 frames ({len(big) / 1e6:.1f} MB)", _motion("long.npz", big),
             size=len(big), statuses=(200,)),
    ]
    # fmt: on


@dataclass
class Result:
    name: str
    what: str
    status: int
    seconds: float
    growth_mb: float
    size: int
    ok: bool
    notes: list[str] = field(default_factory=list)


def run_case(server: Serve, sid: str, case: Case) -> Result:
    m = measure(server.pid, lambda: case.send(server, sid))
    status = int(m.value)
    ok = status in case.statuses if case.statuses else 400 <= status < 500
    if case.check is not None:
        case.check(server, sid)
    return Result(case.name, case.what, status, m.seconds, m.growth_mb, case.size, ok)


def delete_uploads(server: Serve, sid: str) -> None:
    for m in server.client.get("/api/motions", params={"session": sid}).json()["motions"]:
        if m["source"] == "uploaded":
            server.client.delete(f"/api/motions/{m['id']}", params={"session": sid})


# -- sessions under faults ---------------------------------------------------------------------------


def steps(server: Serve, sids) -> dict[str, tuple[float, int, float]]:
    """(time, step, rtf) of each session now."""
    out = {}
    for sid in sids:
        st = server.client.get(f"/api/sessions/{sid}").json()
        out[sid] = (time.perf_counter(), int(st.get("step") or 0), float(st.get("rtf") or 0.0))
    return out


def rtf_over(server: Serve, sids, seconds: float, during: Callable[[], None] | None = None) -> dict[str, dict]:
    """Each session's real-time factor over `seconds` of wall time: simulated seconds (steps x
    control_dt) per wall second, and the mean of the `rtf` its state reported meanwhile. `during`
    runs at the start of the window (the fault), in a thread."""
    dt = {sid: float(server.client.get(f"/api/sessions/{sid}/summary").json()["control_dt"]) for sid in sids}
    first = steps(server, sids)
    reported = {sid: [] for sid in sids}
    worker = None
    if during is not None:
        worker = threading.Thread(target=during, daemon=True)
        worker.start()
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        time.sleep(0.5)
        for sid, (_, _, rtf) in steps(server, sids).items():
            reported[sid].append(rtf)
    last = steps(server, sids)
    if worker is not None:
        worker.join(120)
    return {
        sid: {"rtf": (last[sid][1] - first[sid][1]) * dt[sid] / (last[sid][0] - first[sid][0]),
              "reported": float(np.mean(reported[sid])) if reported[sid] else 0.0}
        for sid in sids
    }  # fmt: skip


def _mean(rtfs: dict[str, dict]) -> float:
    return float(np.mean([r["rtf"] for r in rtfs.values()]))


def _fault_raise(server: Serve, observers: list[str], moe_id: str, boom_id: str, window: float) -> dict:
    """The policy raises: the run fails with the reason, the session stays. The fault window starts
    once the switch is done (loading a policy is a start-up, not the fault)."""
    sid, _ = _new_pid_session(server, moe_id)
    _keep_running(server, sid)
    time.sleep(3.0)  # its start-up is over
    base = rtf_over(server, observers, window)
    switch = server.client.post(f"/api/sessions/{sid}/control", json={"action": "policy", "policy_id": boom_id})
    assert switch.status_code == 200, switch.text
    failed = wait_ready(lambda: (st := server.client.get(f"/api/sessions/{sid}").json()).get("status") == "failed" and st,
                        lambda: True, "the raising policy's fault", 30.0)  # fmt: skip
    during = rtf_over(server, observers, window)
    play = server.client.post(f"/api/sessions/{sid}/control", json={"action": "play"})
    server.client.delete(f"/api/sessions/{sid}")
    return {"baseline": _mean(base), "during": _mean(during), "per_session": [base, during],
            "switch_status": switch.status_code, "status": failed["status"], "reason": failed["reason"],
            "play_status": play.status_code}  # fmt: skip


def _fault_kill(server: Serve, observers: list[str], moe_id: str, window: float) -> dict:
    """SIGKILL: the session ends, its slot is freed."""
    sid, pid = _new_pid_session(server, moe_id)
    _keep_running(server, sid)
    time.sleep(3.0)
    base = rtf_over(server, observers, window)
    during = rtf_over(server, observers, window, lambda: os.kill(pid, signal.SIGKILL))
    r = server.client.get(f"/api/sessions/{sid}")
    return {"baseline": _mean(base), "during": _mean(during), "per_session": [base, during],
            "status": r.status_code, "detail": r.json().get("detail"), "sessions": server.health()["sessions"]}  # fmt: skip


def _fault_stop(server: Serve, observers: list[str], moe_id: str, window: float) -> dict:
    """A frozen process (a hung worker): answers nothing; 503 after the grace period, then killed, the slot freed.
    Both windows are `window` long and hold the grace period."""
    sid, pid = _new_pid_session(server, moe_id)
    _keep_running(server, sid)
    time.sleep(3.0)
    base = rtf_over(server, observers, window)
    answer: dict = {}

    def stop_it() -> None:
        os.kill(pid, signal.SIGSTOP)
        t0 = time.perf_counter()
        r = server.client.get(f"/api/sessions/{sid}")
        answer.update(status=r.status_code, detail=r.json().get("detail"), seconds=time.perf_counter() - t0)

    try:
        during = rtf_over(server, observers, window, stop_it)
    finally:
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    freed = wait_ready(lambda: server.health()["sessions"] == len(observers), lambda: True, "slot freed", 30.0)
    return {"baseline": _mean(base), "during": _mean(during), "per_session": [base, during], **answer,
            "slot_freed": bool(freed)}  # fmt: skip


def fault_case(server: Serve, moe_id: str, boom_id: str, window: float = 10.0, grace: float = 10.0,
               attempts: int = 1, limit: float | None = None) -> dict:  # fmt: skip
    """Four simulated sessions; the fourth faulted three ways in turn (its policy raises, its
    process is killed, its process is stopped; a new fourth each time) while the real-time factor
    of the other three is measured, each fault window beside a baseline window just before it.

    On a shared machine a window can catch a burst of someone else's load: with `limit`, a fault
    whose drop is over it is measured again, up to `attempts` times; the best try is reported, with
    every try's drop in `tries`."""
    observers = [server.session(moe_id) for _ in range(3)]
    for sid in observers:
        _keep_running(server, sid)
    out: dict = {"window_s": window, "observers": len(observers)}
    runs = {
        "raising_policy": lambda: _fault_raise(server, observers, moe_id, boom_id, window),
        "killed_worker": lambda: _fault_kill(server, observers, moe_id, window),
        "stopped_worker": lambda: _fault_stop(server, observers, moe_id, window + grace),
    }
    for name, run in runs.items():
        tries = []
        while len(tries) < max(attempts, 1):
            tries.append(run())
            if limit is None or drop(tries[-1]) <= limit:
                break
        out[name] = {**min(tries, key=drop), "tries": [round(drop(t), 4) for t in tries]}
    out["observers_after"] = [server.client.get(f"/api/sessions/{s}").json()["status"] for s in observers]
    for s in observers:
        server.client.delete(f"/api/sessions/{s}")
    return out


def _keep_running(server: Serve, sid: str) -> None:
    """The zero-action policy falls after 1.5 s of simulated time: start over after each fall, and
    from the start now (a session may have fallen while the others started)."""
    for body in ({"action": "auto_reset", "value": True}, {"action": "reset"}):
        r = server.client.post(f"/api/sessions/{sid}/control", json=body)
        assert r.status_code == 200, r.text


def _new_pid_session(server: Serve, policy_id: str) -> tuple[str, int]:
    """A new session and its process id (the one child process that is new)."""
    before = server.session_pids()
    sid = server.session(policy_id)
    new = server.session_pids() - before
    assert len(new) == 1, (before, new)
    return sid, new.pop()


def drop(fault: dict) -> float:
    """How much slower the observers ran during the fault than just before it (0.1 = 10 %)."""
    return 1.0 - fault["during"] / fault["baseline"] if fault["baseline"] > 0 else 0.0


def table(rows: list[Result]) -> str:
    lines = [f"{'case':<24} {'status':>6} {'seconds':>8} {'RSS +MB':>8} {'file':>10}  what"]
    for r in rows:
        size = (
            f"{r.size / 1e6:.2f} MB"
            if r.size >= 1e6
            else f"{r.size / 1e3:.1f} KB"
            if r.size >= 1e3
            else f"{r.size} B"
            if r.size
            else "-"
        )
        lines.append(f"{r.name:<24} {r.status:>6} {r.seconds:>8.3f} {r.growth_mb:>8.1f} {size:>10}  {r.what}")
    return "\n".join(lines)


def json_rows(rows: list[Result]) -> list[dict]:
    return [{"case": r.name, "what": r.what, "status": r.status, "seconds": round(r.seconds, 4),
             "rss_growth_mb": round(r.growth_mb, 1), "bytes": r.size, "ok": r.ok} for r in rows]  # fmt: skip
