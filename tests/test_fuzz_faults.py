"""A real `gmt-play serve` (a subprocess, its own data folder, the zero-action gating test policy)
under hostile files, a thousand mutated uploads, bad control values, faulted sessions beside healthy
ones, twenty sessions at once and three million-frame uploads; and afterwards nothing written
outside its data folders.

Memory is the API process's resident set (live_serve.measure: the peak during each request over
the level before it); sessions run in child processes and are counted where they matter. The
machine these run on is shared (2 cores, a training run beside them): limits are generous, and
real-time factors are compared only between windows measured side by side.
"""

from __future__ import annotations

import asyncio
import collections
import io
import json
import shutil
import subprocess
import time
import zipfile
from pathlib import Path

import httpx
import numpy as np
import pytest
from live_serve import (
    REPO,
    Serve,
    baseline_cases,
    delete_uploads,
    drop,
    fault_case,
    hostile_cases,
    run_case,
    table,
)
from readiness import wait_ready
from runtime_helpers import walking_motion
from server_helpers import gating_policy, raising_policy

SEED = 20261219
PER_FORMAT = 200
HEALTH_EVERY = 25
STARTED: list[Serve] = []  # every server of this module, stopped and checked by the last test


def _strict(text: str):
    """JSON as browsers read it: NaN and Infinity are not JSON."""

    def refuse(constant: str):
        raise ValueError(f"not JSON: {constant}")

    return json.loads(text, parse_constant=refuse)


# -- fixtures ----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    """What the tests make (policies, hostile files, server logs): outside every server's folder."""
    return tmp_path_factory.mktemp("fuzz-inputs")


@pytest.fixture(scope="module")
def served(tmp_path_factory) -> Path:
    """Where the servers run, each in <name>/{data,cwd,tmp}: nothing but data/ may hold files."""
    return tmp_path_factory.mktemp("served")


def _repo_status() -> set[str]:
    """The repository's changed, new and ignored paths (training/ is written by a training run
    beside these tests, caches by Python and the tools)."""
    lines = set()
    for args in (["--untracked-files=all"], ["--ignored=matching", "--untracked-files=normal"]):
        out = subprocess.run(["git", "status", "--porcelain", *args], cwd=REPO, capture_output=True, text=True)
        lines |= set(out.stdout.splitlines())
    skip = ("training/", "__pycache__", ".pytest_cache", ".ruff_cache")
    return {line[3:] for line in lines if not any(s in line for s in skip)}


def _files_outside_data(served: Path) -> list[str]:
    return sorted(str(p.relative_to(served)) for p in served.rglob("*")
                  if p.is_file() and p.relative_to(served).parts[1:2] != ("data",))  # fmt: skip


@pytest.fixture(scope="module")
def before(served) -> dict:
    """What the repository and the servers' folders held before any server started."""
    return {"repo": _repo_status(), "served": _files_outside_data(served), "git": shutil.which("git") is not None}


@pytest.fixture(scope="module")
def policies(inputs) -> dict[str, Path]:
    """`gating`: the zero-action MoE test policy; `faults`: it and a policy that raises."""
    gating = inputs / "policies"
    gating_policy(gating)
    faults = inputs / "policies-faults"
    faults.mkdir()
    shutil.copy(gating / "moe_test.onnx", faults)
    raising_policy(faults)
    return {"gating": gating, "faults": faults}


def _serve(served: Path, inputs: Path, name: str, *args: str, policies: Path | None = None) -> Serve:
    server = Serve(served / name, inputs / f"{name}.log", *args, policies=policies)
    STARTED.append(server)
    return server.start()


@pytest.fixture(scope="module")
def server(before, served, inputs, policies):
    """Hostile files, fuzzing and control values: one server, uploads deleted as they are accepted."""
    s = _serve(served, inputs, "hostile", "--max-sessions", "2", "--max-uploads", "50", policies=policies["gating"])
    yield s
    s.stop()


# -- hostile files -----------------------------------------------------------------------------------


@pytest.mark.slow
def test_hostile_files_are_refused_quickly_without_memory(server, inputs, policies):
    onnx = (policies["gating"] / "moe_test.onnx").read_bytes()
    cases = hostile_cases(inputs / "hostile", onnx)
    sid = server.session("none")
    rows = []
    for case in [*baseline_cases(), *cases]:
        rows.append(run_case(server, sid, case))
        delete_uploads(server, sid)
        assert server.health()["status"] == "ok", case.name
    print("\n" + table(rows))
    by_name = {r.name: r for r in rows}
    for case in cases:
        r = by_name[case.name]
        assert r.ok, f"{case.name}: status {r.status}"
        assert r.seconds <= case.max_s, f"{case.name}: {r.seconds:.2f} s (limit {case.max_s} s)"
        assert r.growth_mb <= case.max_mb, f"{case.name}: +{r.growth_mb:.0f} MB (limit {case.max_mb} MB)"
    assert by_name["zip_bomb"].size > 4_000_000 and by_name["memo_bomb"].size < 16
    server.client.delete(f"/api/sessions/{sid}")


# -- mutated uploads ---------------------------------------------------------------------------------


def _bvh_bytes(motion) -> bytes:
    """A BVH of the SMPL 22-joint skeleton (a known one: it is retargeted), rest pose from the clip's
    first frame, the root moving with the clip and every joint rotation zero."""
    from gmt_play.retarget.human import Y_UP_TO_Z_UP
    from gmt_play.retarget.skeletons import SMPL22
    from gmt_play.retarget.synthetic_human import smpl22_joints

    pts = smpl22_joints(motion) @ Y_UP_TO_Z_UP  # y up, as BVH files are
    rest, parents = pts[0], SMPL22.parents
    lines = ["HIERARCHY"]

    def joint(i: int, depth: int) -> None:
        pad, p = "  " * depth, parents[i]
        off = rest[i] - rest[p] if p >= 0 else np.zeros(3)
        lines.append(f"{pad}{'ROOT' if p < 0 else 'JOINT'} {SMPL22.joint_names[i]}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {off[0]:.5f} {off[1]:.5f} {off[2]:.5f}")
        channels = (
            "6 Xposition Yposition Zposition Zrotation Yrotation Xrotation"
            if p < 0
            else "3 Zrotation Xrotation Yrotation"
        )
        lines.append(f"{pad}  CHANNELS {channels}")
        kids = [k for k, q in enumerate(parents) if q == i]
        for k in kids:
            joint(k, depth + 1)
        if not kids:
            lines.extend([f"{pad}  End Site", pad + "  {", f"{pad}    OFFSET 0 0.05 0", pad + "  }"])
        lines.append(pad + "}")

    joint(0, 0)
    lines += ["MOTION", f"Frames: {len(pts)}", f"Frame Time: {1 / motion.fps:.6f}"]
    for f in range(len(pts)):
        lines.append(" ".join(f"{v:.4f}" for v in pts[f, 0]) + " 0 0 0" + " 0 0 0" * (len(parents) - 1))
    return ("\n".join(lines) + "\n").encode()


def _base_files(folder: Path) -> dict[str, list[tuple[bytes, float | None]]]:
    """One small valid file per format (11 frames: an accepted human file retargets in ~0.2 s)."""
    from gmt_play.motion.io import save_motion
    from gmt_play.retarget.synthetic_human import humanml3d_bytes, mdm_results_bytes

    m = walking_motion(seconds=0.5, fps=20.0)
    folder.mkdir(parents=True, exist_ok=True)
    read = lambda ext: save_motion(m, folder / f"base{ext}").read_bytes()  # noqa: E731
    return {
        "npz": [(read(".npz"), None)],
        "pkl": [(read(".pkl"), None)],
        "csv": [(read(".csv"), 20.0)],  # a G1 CSV stores no frame rate: the upload gives it
        "bvh": [(_bvh_bytes(m), None)],
        "npy": [(humanml3d_bytes(m), None), (mdm_results_bytes(m), None)],  # HumanML3D joints, MDM results
    }


def _span(rng, data: bytes, most: int = 4096) -> tuple[int, int]:
    start = int(rng.integers(0, len(data)))
    return start, start + int(rng.integers(1, min(most, len(data) - start) + 1))


def truncate(data: bytes, rng) -> bytes:
    return data[: int(rng.integers(1, len(data)))]


def flip_bits(data: bytes, rng) -> bytes:
    out = bytearray(data)
    for _ in range(int(rng.integers(1, 9))):
        out[int(rng.integers(len(out)))] ^= 1 << int(rng.integers(8))
    return bytes(out)


def duplicate_chunk(data: bytes, rng) -> bytes:
    a, b = _span(rng, data)
    return data[:b] + data[a:b] + data[b:]


def remove_chunk(data: bytes, rng) -> bytes:
    a, b = _span(rng, data)
    return data[:a] + data[b:] or data[:1]


LIES = [0, 1, 2, 10, 22, 23, 29, 10**6, 10**9, 2**31 - 1, 2**32, 2**63 - 1, 10**18]


def _lie(rng, n: int) -> int:
    return int(rng.choice([n - 1, n + 1, 2 * n, *LIES]))


def npy_shape_lie(data: bytes, rng) -> bytes:
    """A number in an .npy header's shape (a file's, or a member's in an npz) changed, with the
    header's padding adjusted so that its length still adds up."""
    spots = [i for i in range(len(data)) if data.startswith(b"'shape': (", i)]
    if not spots:
        return flip_bits(data, rng)
    at = int(rng.choice(spots)) + len(b"'shape': (")
    close = data.index(b")", at)
    dims = [d.strip() for d in data[at:close].split(b",") if d.strip()]
    if not dims:
        new = f"{_lie(rng, 1)},".encode()
    else:
        k = int(rng.integers(len(dims)))
        dims[k] = str(_lie(rng, int(dims[k]))).encode()
        new = b", ".join(dims) + (b"," if len(dims) == 1 else b"")
    out = data[:at] + new + data[close:]
    end = out.find(b"\n", at)
    delta = len(out) - len(data)
    if end > 0 and delta > 0 and out[end - delta : end].strip() == b"":
        out = out[: end - delta] + out[end:]  # fewer padding spaces
    elif end > 0 and delta < 0:
        out = out[:end] + b" " * -delta + out[end:]
    return out


def zip_size_lie(data: bytes, rng) -> bytes:
    """A local or central zip header's compressed or uncompressed size replaced."""
    spots = [(i, 18) for i in range(len(data)) if data.startswith(b"PK\x03\x04", i)]
    spots += [(i, 20) for i in range(len(data)) if data.startswith(b"PK\x01\x02", i)]
    if not spots:
        return flip_bits(data, rng)
    at, field = spots[int(rng.integers(len(spots)))]
    at += field + 4 * int(rng.integers(2))  # compressed, or uncompressed size
    value = int(rng.choice([0, 1, 2**16, 2**31, 2**32 - 1, int(rng.integers(2**32))]))
    return data[:at] + value.to_bytes(4, "little") + data[at + 4 :]


def pickle_shape_lie(data: bytes, rng) -> bytes:
    """A small int in a pickle (BININT1: a shape, a length, a frame count) made a big one (BININT)."""
    spots = [i for i in range(len(data) - 1) if data[i] == ord("K")]
    if not spots:
        return npy_shape_lie(data, rng)
    at = int(rng.choice(spots))
    value = _lie(rng, data[at + 1]) % 2**31
    return data[:at] + b"J" + value.to_bytes(4, "little", signed=True) + data[at + 2 :]


def digits(data: bytes, rng) -> bytes:
    """Up to 8 digits of the numbers changed (a text file that still parses: new values, not new
    syntax); in a BVH only in the frame values, where the retargeter gets them."""
    start = data.find(b"Frame Time:") if b"Frame Time:" in data else 0
    spots = [i for i in range(start, len(data)) if 48 <= data[i] <= 57]
    out = bytearray(data)
    for i in rng.choice(spots, size=min(len(spots), int(rng.integers(1, 9))), replace=False):
        out[int(i)] = ord("0") + int(rng.integers(10))
    return bytes(out)


def csv_lie(data: bytes, rng) -> bytes:
    """A cell made something else: huge, not finite, not a number, gone; or a row one cell longer."""
    rows = data.split(b"\n")
    r = int(rng.integers(len(rows) - 1))
    cells = rows[r].split(b",")
    c = int(rng.integers(len(cells)))
    what = rng.choice([b"1e308", b"1e999", b"nan", b"-inf", b"x", b"", b"0x10", b"1,2", b"DROP"])
    if what == b"DROP":
        del cells[c]
    else:
        cells[c] = what
    rows[r] = b",".join(cells)
    return b"\n".join(rows)


def bvh_lie(data: bytes, rng) -> bytes:
    """The Frames: count, the Frame Time or a CHANNELS count changed."""
    text = data.decode()
    kind = int(rng.integers(3))
    if kind == 0:
        n = int(text.split("Frames:")[1].split()[0])
        value = rng.choice([str(_lie(rng, n)), "-1", "x", str(2**64), ""])
        return text.replace(f"Frames: {n}", f"Frames: {value}", 1).encode()
    if kind == 1:
        value = rng.choice(["0", "-0.01", "nan", "inf", "1e-300", "1e300", "x"])
        return (text.split("Frame Time:")[0] + f"Frame Time: {value}\n" + text.split("Frame Time:")[1].split("\n", 1)[1]).encode()  # fmt: skip
    spots = [i for i in range(len(text)) if text.startswith("CHANNELS 3", i)]
    at = int(rng.choice(spots)) + len("CHANNELS ")
    return (text[:at] + rng.choice(["6", "0", "2", "99999"]) + text[at + 1 :]).encode()


MUTATIONS = {
    "npz": [truncate, flip_bits, npy_shape_lie, zip_size_lie, duplicate_chunk, remove_chunk],
    "pkl": [truncate, flip_bits, pickle_shape_lie, duplicate_chunk, remove_chunk],
    "csv": [truncate, flip_bits, digits, csv_lie, duplicate_chunk, remove_chunk],
    "bvh": [truncate, flip_bits, digits, bvh_lie, duplicate_chunk, remove_chunk],
    "npy": [truncate, flip_bits, npy_shape_lie, pickle_shape_lie, duplicate_chunk, remove_chunk],
}


def mutants(bases: dict, fmt: str, n: int):
    """`n` seeded mutants of the format's base files: (mutation name, bytes, fps), each mutation in turn."""
    ops = MUTATIONS[fmt]
    for i in range(n):
        rng = np.random.default_rng([SEED, list(MUTATIONS).index(fmt), i])
        data, fps = bases[fmt][i % len(bases[fmt])]
        op = ops[i % len(ops)]
        yield op.__name__, op(data, rng), fps


def test_mutations_are_seeded_and_change_the_file(tmp_path):
    bases = _base_files(tmp_path)
    for fmt in MUTATIONS:
        first = list(mutants(bases, fmt, 12))
        assert [d for _, d, _ in first] == [d for _, d, _ in mutants(bases, fmt, 12)]  # reproducible
        changed = sum(d != bases[fmt][i % len(bases[fmt])][0] for i, (_, d, _) in enumerate(first))
        assert changed >= 10, fmt
    assert npy_shape_lie(bases["npy"][0][0], np.random.default_rng(1))[:128].count(b"\n") == 1


@pytest.mark.slow
def test_a_thousand_mutated_uploads_get_200_or_4xx_and_the_server_lives(server, inputs):
    bases = _base_files(inputs / "fuzz-base")
    sid = server.session("none")
    outcomes: collections.Counter = collections.Counter()
    failures, slowest = [], (0.0, "")
    rss_before, t_start, n = server.rss_mb(), time.perf_counter(), 0
    for fmt in MUTATIONS:
        for op, data, fps in mutants(bases, fmt, PER_FORMAT):
            name = f"fuzz-{n}.{fmt}"
            t0 = time.perf_counter()
            try:
                r = server.upload(sid, name, data, fps)
                status = str(r.status_code)
            except httpx.HTTPError as err:  # never: a refused upload is an answer, not a dropped connection
                r, status = None, f"error {type(err).__name__}"
            seconds = time.perf_counter() - t0
            slowest = max(slowest, (seconds, f"{name} ({op})"))
            outcomes[fmt, status if status.startswith(("2", "4")) and len(status) == 3 else "5xx/error"] += 1
            if not (status.startswith("4") or status == "200"):
                failures.append((name, op, status, r.text[:300] if r is not None else ""))
            elif status == "200":
                d = server.client.delete(f"/api/motions/{r.json()['id']}", params={"session": sid})
                assert d.status_code == 200, d.text
            n += 1
            if n % HEALTH_EVERY == 0:
                assert server.alive() and server.health()["status"] == "ok", f"after {n} uploads"
    elapsed = time.perf_counter() - t_start
    statuses = sorted({s for _, s in outcomes})
    lines = [f"{'format':<8}" + "".join(f"{s:>11}" for s in statuses) + f"{'total':>8}"]
    for fmt in MUTATIONS:
        row = [outcomes[fmt, s] for s in statuses]
        lines.append(f"{fmt:<8}" + "".join(f"{v:>11}" for v in row) + f"{sum(row):>8}")
    print(f"\n{n} mutated uploads in {elapsed:.0f} s (slowest {slowest[0]:.2f} s: {slowest[1]}); "
          f"API RSS {rss_before:.0f} -> {server.rss_mb():.0f} MB\n" + "\n".join(lines))  # fmt: skip
    assert not failures, failures[:10]
    assert n == len(MUTATIONS) * PER_FORMAT >= 1000
    assert server.alive() and server.health()["status"] == "ok"
    for fmt in MUTATIONS:  # every format had mutants refused (the mutations do something)
        assert sum(v for (f, s), v in outcomes.items() if f == fmt and s.startswith("4")) > PER_FORMAT // 10, fmt
    assert server.rss_mb() - rss_before < 300
    assert not [m for m in server.client.get("/api/motions", params={"session": sid}).json()["motions"]
                if m["source"] == "uploaded"]  # fmt: skip
    server.client.delete(f"/api/sessions/{sid}")


# -- control values ----------------------------------------------------------------------------------

ACTIONS = ("play", "pause", "step", "reset", "seek", "start_here", "speed", "loop", "push", "random_push",
           "motion", "queue", "override", "heading", "camera", "ghost", "policy", "auto_reset", "upload_status")  # fmt: skip
NUMBER_FIELDS = ("time", "value", "direction", "strength", "interval", "blend", "weight", "degrees")
# As raw JSON text: non-finite numbers are not JSON, yet Python's parser (and so the server's) takes them.
BAD_NUMBERS = ("NaN", "Infinity", "-Infinity", "1e400", "-1e400", "1e308", "-1e308", '"abc"', "[1]", '{"a": 1}')
BAD_OTHER = {
    "joints": ('{"left_shoulder_pitch_joint": NaN}', '{"left_shoulder_pitch_joint": 1e308}',
               '{"left_shoulder_pitch_joint": "abc"}', "[1]", '"abc"'),
    "follow": ('"abc"', "5", "[1]", "NaN"),
    "visible": ('"abc"', "5", "[1]", "NaN"),
    "motion_id": ("5", "[1]", '{"a": 1}', json.dumps("m" * 1000)),
    "policy_id": ("5", "[1]", json.dumps("p" * 1000)),
    "text": ("5", "[1]", json.dumps("t" * 5000)),
    "motion_ids": ('"abc"', "[5]", json.dumps(["m"] * 101), "NaN"),
}  # fmt: skip


@pytest.mark.slow
def test_bad_control_values_on_every_action_are_422_and_the_state_stays_json(server):
    moe = server.policy_ids()["moe_test"]
    sid = server.session(moe)
    url = f"/api/sessions/{sid}/control"
    counts: collections.Counter = collections.Counter()
    wrong = []

    def send(text: str) -> None:
        r = server.client.post(url, content=text, headers={"content-type": "application/json"})
        counts[r.status_code] += 1
        if r.status_code != 422:
            wrong.append((text[:120], r.status_code, r.text[:200]))
        else:
            _strict(r.text)  # the refusal echoes the input: as JSON

    for action in ACTIONS:
        for f in NUMBER_FIELDS:
            for bad in BAD_NUMBERS:
                send(f'{{"action": "{action}", "{f}": {bad}}}')
        for f, values in BAD_OTHER.items():
            for bad in values:
                send(f'{{"action": "{action}", "{f}": {bad}}}')
    for text in ('{"action": "nope"}', '{"action": NaN}', '{"action": 5}', "{}", "[]", '"play"', "NaN", "{"):
        send(text)
    print(f"\n{sum(counts.values())} control requests: {dict(counts)}")
    assert not wrong, wrong[:10]
    st = server.client.get(f"/api/sessions/{sid}")
    assert st.status_code == 200 and _strict(st.text)["status"] in ("running", "failed")
    from websockets.sync.client import connect

    assert server.client.post(url, json={"action": "reset"}).status_code == 200  # playing again (it falls)
    with connect(f"ws://127.0.0.1:{server.port}/api/sessions/{sid}/stream", open_timeout=30) as ws:
        for _ in range(20):
            _strict(ws.recv(timeout=30))
    ok = server.client.post(url, json={"action": "speed", "value": 1.0})
    assert ok.status_code == 200 and _strict(ok.text)["speed"] == 1.0
    server.client.delete(f"/api/sessions/{sid}")


def test_mujoco_warnings_go_to_the_log_not_to_a_file_in_the_working_directory(tmp_path, monkeypatch, caplog):
    """A diverging simulation makes MuJoCo warn; its default handler appends to MUJOCO_LOG.TXT in
    the working directory, which for a server is outside its data folder."""
    import mujoco

    from gmt_play.server.session import route_mujoco_warnings

    monkeypatch.chdir(tmp_path)
    route_mujoco_warnings()
    model = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><joint name="j"/><geom size=".1"/></body></worldbody>'
        '<actuator><motor joint="j"/></actuator></mujoco>'
    )
    data = mujoco.MjData(model)
    data.ctrl[:] = np.inf
    with caplog.at_level("WARNING", logger="gmt_play.server"):
        mujoco.mj_step(model, data)
    assert not list(tmp_path.iterdir())
    assert any("mujoco: Nan, Inf or huge value in CTRL" in r.getMessage() for r in caplog.records)


# -- faults beside healthy sessions ------------------------------------------------------------------


@pytest.mark.slow
def test_a_faulted_session_leaves_the_other_three_at_full_speed(before, served, inputs, policies):
    server = _serve(served, inputs, "faults", "--max-sessions", "4", policies=policies["faults"])
    try:
        ids = server.policy_ids()
        # A window that catches a burst of another job's load is measured again (once): a real
        # slowdown from the fault shows in both tries.
        out = fault_case(server, ids["moe_test"], ids["boom"], window=10.0, grace=10.0, attempts=2, limit=0.10)
        assert server.alive() and server.health()["status"] == "ok"
    finally:
        server.stop()
    print()
    for name in ("raising_policy", "killed_worker", "stopped_worker"):
        f = out[name]
        print(f"{name:<15} observers' real-time factor {f['baseline']:.3f} before, {f['during']:.3f} during "
              f"({100 * drop(f):+.1f} % drop; tries {[f'{100 * t:+.1f} %' for t in f['tries']]})")  # fmt: skip
    raised, killed, stopped = out["raising_policy"], out["killed_worker"], out["stopped_worker"]
    assert raised["switch_status"] == 200 and raised["status"] == "failed", raised
    assert raised["reason"].startswith("policy error:"), raised
    assert "boom" in raised["reason"] and raised["play_status"] == 409, raised
    assert killed["status"] == 404 and "exit code -9" in killed["detail"] and killed["sessions"] == 3, killed
    assert stopped["status"] == 503 and "stopped answering" in stopped["detail"], stopped
    assert stopped["seconds"] <= 10.0 + 5.0 and stopped["slot_freed"], stopped
    assert out["observers_after"] == ["running"] * 3, out["observers_after"]
    for name in ("raising_policy", "killed_worker", "stopped_worker"):
        assert out[name]["baseline"] > 0.2, (name, out[name])  # the observers really ran
        assert drop(out[name]) <= 0.10, (name, out[name])


# -- twenty sessions ---------------------------------------------------------------------------------


async def _page(url: str, create: asyncio.Semaphore, stop: asyncio.Event, stats: dict) -> str:
    """One page's worth of traffic: make a session, then read its stream and poll its state every
    0.25 s until `stop` (at once: a session nobody asks about is closed as idle after 30 s)."""
    from websockets.asyncio.client import connect

    async with httpx.AsyncClient(base_url=url, timeout=120) as client:
        async with create:  # a few start at a time: each start is a process spawn
            r = await client.post("/api/sessions", json={"policy_id": "none"})
        assert r.status_code == 200, r.text
        sid = r.json()["id"]
        stats["created"].append(sid)

        async def poll() -> None:
            while not stop.is_set():
                try:
                    r = await client.get(f"/api/sessions/{sid}")
                    stats["status"][r.status_code] += 1
                    if r.status_code == 200:
                        stats["rtf"].append(_strict(r.text)["rtf"])
                except httpx.HTTPError as err:
                    stats["errors"].append(f"state: {type(err).__name__}: {err}")
                await asyncio.sleep(0.25)

        async def stream() -> None:
            try:
                async with connect(url.replace("http", "ws") + f"/api/sessions/{sid}/stream", open_timeout=60) as ws:
                    while not stop.is_set():
                        msg = _strict(await asyncio.wait_for(ws.recv(), 30))
                        if stats["window"]:
                            stats["messages"][sid] += 1
                        if msg.get("ended"):
                            stats["errors"].append(f"stream of {sid[:6]} ended: {msg.get('reason')}")
                            return
            except Exception as err:  # noqa: BLE001 - every way a stream can break is a failure here
                stats["errors"].append(f"stream: {type(err).__name__}: {err}")

        await asyncio.gather(poll(), stream())
        return sid


@pytest.mark.slow
def test_twenty_sessions_with_clients_for_a_minute(before, served, inputs):
    # Kinematic sessions (policy "none"): twenty simulated ones need ~6 cores (a third of a core
    # each); these run on 2 cores shared with a training run. Each is still its own process,
    # streaming at 50 Hz, which is what the server has to carry.
    n, seconds = 20, 60.0
    server = _serve(served, inputs, "twenty", "--max-sessions", str(n))
    stats = {"status": collections.Counter(), "errors": [], "messages": collections.Counter(), "rtf": [],
             "created": [], "window": False}  # fmt: skip
    memory = []
    try:
        api_before, tree_before = server.rss_mb(), server.tree_rss_mb()

        async def main() -> list[str]:
            stop, create = asyncio.Event(), asyncio.Semaphore(4)
            pages = asyncio.gather(*(_page(server.url, create, stop, stats) for _ in range(n)))
            ready = time.perf_counter()
            while len(stats["created"]) < n and time.perf_counter() - ready < 300:
                await asyncio.sleep(0.5)
            health = await asyncio.to_thread(server.health)
            assert health["sessions"] == n, (health, stats["errors"][:5])
            stats["window"], end = True, time.perf_counter() + seconds
            while time.perf_counter() < end:
                await asyncio.sleep(5.0)
                memory.append((server.rss_mb(), server.tree_rss_mb()))
                health = await asyncio.to_thread(server.health)
                assert health["sessions"] == n, health
            stats["window"] = False
            stop.set()
            return await pages

        sids = asyncio.run(main())
        assert server.alive() and server.health()["status"] == "ok"
        for sid in sids:
            assert server.client.delete(f"/api/sessions/{sid}").status_code == 200
        wait_ready(lambda: not server.session_pids(), server.alive, "session processes ending", 60.0)
        api_after = server.rss_mb()
    finally:
        server.stop()
    api_peak, tree_peak = max(m[0] for m in memory), max(m[1] for m in memory)
    print(f"\n{n} sessions x {seconds:.0f} s: states {dict(stats['status'])}, stream messages in the minute "
          f"{sum(stats['messages'].values())} (min {min(stats['messages'].values(), default=0)} per session), "
          f"mean rtf {np.mean(stats['rtf']):.3f}; API RSS {api_before:.0f} -> peak {api_peak:.0f} -> "
          f"{api_after:.0f} MB after closing; process tree {tree_before:.0f} -> peak {tree_peak:.0f} MB")  # fmt: skip
    assert not stats["errors"], stats["errors"][:10]
    assert set(stats["status"]) == {200}, stats["status"]
    assert len(stats["messages"]) == n and min(stats["messages"].values()) > seconds * 5  # at least 5 a second
    assert api_peak - api_before < 300, memory
    # bounded: the second half of the minute does not keep growing
    half = len(memory) // 2
    assert max(m[1] for m in memory[half:]) - max(m[1] for m in memory[:half]) < 150, memory


# -- million-frame uploads ---------------------------------------------------------------------------


def million_npz(frames: int = 1_000_000, seed: int = SEED) -> bytes:
    """A valid native .npz of 1 M frames (290 MB of arrays) in ~10 MB: 1/64-quantised joint angles
    on a 50-frame cycle with one joint per frame nudged at random, so that each member deflates
    10-40:1, well inside the readers' 100:1 bomb limit."""
    from gmt_play.motion.formats.native import FORMAT_TAG, VERSION

    rng = np.random.default_rng(seed)
    t = np.arange(frames)
    cycle = np.round(0.4 * np.sin(2 * np.pi * np.arange(50)[:, None] / 50 + np.arange(29)) * 64) / 64
    joint = cycle[t % 50]
    joint[t, rng.integers(0, 29, frames)] += rng.integers(-2, 3, frames) / 64
    root = np.stack([(t % 4096) / 64, rng.integers(-2, 3, frames) / 256, np.full(frames, 0.75)], axis=1)
    quat = np.zeros((frames, 4))
    quat[:, 0], quat[:, 3] = 1.0, rng.integers(-2, 3, frames) / 64
    buf = io.BytesIO()
    np.savez_compressed(buf, format=np.array(FORMAT_TAG), version=np.array(VERSION), fps=np.array(50.0),
                        root_pos=root, root_quat_wxyz=quat, joint_pos=joint, name=np.array("million"))  # fmt: skip
    return buf.getvalue()


@pytest.mark.slow
def test_three_million_frame_uploads_are_freed_with_their_session(before, served, inputs):
    from gmt_play.motion.formats.safe_npz import MAX_COMPRESSION_RATIO

    limit_mb, frames = 64, 1_000_000
    data = million_npz(frames)
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        ratios = {i.filename: i.file_size / i.compress_size for i in z.infolist()}
    assert len(data) < limit_mb * 2**20 and max(ratios.values()) < MAX_COMPRESSION_RATIO, (len(data), ratios)
    assert limit_mb * 2**20 // 60 >= frames  # the upload limit's frame limit (limits_for_upload) admits 1 M
    server = _serve(served, inputs, "million", "--max-sessions", "1", "--upload-limit-mb", str(limit_mb),
                    "--max-upload-frames", str(3 * frames + 1000))  # fmt: skip
    try:
        sid = server.session("none")
        warm = server.upload(sid, "warm.npz", (REPO / "motions" / "wave.npz").read_bytes())
        assert warm.status_code == 200  # first-use costs (imports, buffers) before the level is taken
        delete_uploads(server, sid)
        time.sleep(1.0)
        level = server.rss_mb()
        held = []
        for i in range(3):
            t0 = time.perf_counter()
            r = server.upload(sid, f"million-{i}.npz", data)
            assert r.status_code == 200 and r.json()["frames"] == frames, r.text
            held.append((time.perf_counter() - t0, server.rss_mb()))
        assert server.client.delete(f"/api/sessions/{sid}").status_code == 200
        wait_ready(lambda: server.health()["sessions"] == 0, server.alive, "the session closing", 60.0)
        time.sleep(2.0)
        after = server.rss_mb()
        assert not (server.data_dir / "uploads" / sid).exists()
    finally:
        server.stop()
    print(f"\n3 x {frames} frames ({len(data) / 1e6:.1f} MB each, {max(ratios.values()):.0f}:1 at most): API RSS "
          f"{level:.0f} MB before, " + ", ".join(f"{rss:.0f} MB after {s:.1f} s" for s, rss in held)
          + f"; {after:.0f} MB after the session closed ({after - level:+.0f} MB)")  # fmt: skip
    assert held[-1][1] - level > 600  # the three clips were really held (290 MB of arrays each)
    assert after - level <= 150


# -- afterwards --------------------------------------------------------------------------------------


@pytest.mark.slow
def test_nothing_was_written_outside_the_data_folders(before, served):
    for s in STARTED:
        s.stop()
    assert before["served"] == [], before["served"]
    outside = _files_outside_data(served)
    assert outside == [], outside  # the servers' working directories and TMPDIRs are empty
    for s in STARTED:
        assert not list(s.cwd.iterdir()) and not list(s.tmp.iterdir()), s.root
    if before["git"]:
        new = _repo_status() - before["repo"]
        assert not new, f"new or changed in the repository: {sorted(new)}"
