"""`gmt-play view`: playback state, pose updates, serving HTTP on 127.0.0.1 and stopping cleanly."""

from __future__ import annotations

import argparse
import importlib.util
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from conftest import shared_path
from readiness import READY_CEILING_S, wait_ready

from gmt_play.motion.formats.native import write_native
from gmt_play.motion.motion import to_dof
from gmt_play.robot import ModelOptions, load_robot
from gmt_play.viewer import cli as view_cli
from gmt_play.viewer.app import MotionViewer, Playback, demo_motion


def _wait_http_ok(url: str, alive=lambda: True, ceiling: float = READY_CEILING_S) -> None:
    """Until `url` answers 200, while what serves it is `alive` (a loaded machine is slow to start it)."""

    def ok() -> bool:
        try:
            return httpx.get(url, timeout=5.0).status_code == 200
        except httpx.HTTPError:
            return False

    wait_ready(ok, alive, url, ceiling, every=0.1)


def _port_free(port: int) -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # ignore TIME_WAIT, not a listener
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def viewer(robot23):
    v = MotionViewer([demo_motion(robot23)], robot23, port=0, verbose=False)
    yield v
    v.stop()


def test_playback_loops_pauses_and_stops_at_the_end():
    p = Playback(duration=2.0)
    assert p.advance(0.5) == pytest.approx(0.5)
    p.speed = 2.0
    assert p.advance(1.0) == pytest.approx(0.5)  # 0.5 + 2.0 wraps past 2.0
    p.playing = False
    assert p.advance(1.0) == pytest.approx(0.5)
    p.playing, p.loop = True, False
    assert p.advance(5.0) == pytest.approx(2.0) and not p.playing
    p.seek(-1.0)
    assert p.time == 0.0


def test_advancing_playback_changes_the_pose(viewer, robot23):
    before = robot23.key_body_positions(viewer.data).copy()
    assert viewer.tick(0.3) == pytest.approx(0.3)
    moved = robot23.key_body_positions(viewer.data)
    assert np.abs(moved - before).max() > 0.02  # the hands swing
    viewer.set_playing(False)
    frozen = moved.copy()
    viewer.tick(0.3)
    np.testing.assert_array_equal(robot23.key_body_positions(viewer.data), frozen)
    viewer.seek(0.0)
    np.testing.assert_allclose(robot23.key_body_positions(viewer.data), before, atol=1e-9)
    assert viewer._timeline.value == 0.0
    # Following, the world shifts so the pelvis sits at the origin; not following, world coordinates.
    np.testing.assert_allclose(viewer._pelvis_in_view(), 0.0, atol=1e-6)
    viewer.set_follow(False)
    np.testing.assert_allclose(viewer._keys.batched_positions, robot23.key_body_positions(viewer.data), atol=1e-5)


def test_picker_switches_motions_and_converts_joint_sets(robot23):
    wave = demo_motion(robot23)
    long29 = to_dof(wave, 29).copy(name="long", fps=25.0)  # same frames at half speed: 8 s
    v = MotionViewer([wave, long29], robot23, port=0, verbose=False)
    try:
        assert v.motions[1].dof == 23
        v.tick(1.0)
        v.select(1)
        assert v.motion.name == "long" and v.playback.time == 0.0
        assert v._timeline.max == pytest.approx(8.0)
        assert "long" in v._info.content
    finally:
        v.stop()


def test_serves_http_on_localhost_and_stops(viewer):
    assert viewer.server.get_host() == "127.0.0.1"
    viewer.start()
    port = viewer.server.get_port()
    _wait_http_ok(viewer.url, viewer._thread.is_alive)
    time.sleep(0.2)
    assert viewer.playback.time > 0.0  # the thread plays
    viewer.stop()
    assert not viewer._thread.is_alive()
    assert _port_free(port)
    viewer.stop()  # idempotent


def test_cli_defaults():
    parser = argparse.ArgumentParser()
    view_cli.register(parser.add_subparsers())
    args = parser.parse_args(["view", "a.npz", "b.csv", "--fps", "30"])
    assert (args.paths, args.host, args.port, args.fps, args.variant) == (
        ["a.npz", "b.csv"], "127.0.0.1", 8080, 30.0, "g1_23dof"
    )  # fmt: skip
    assert args.func is view_cli._view


@pytest.mark.slow
@pytest.mark.skipif(
    importlib.util.find_spec("gmt_play.motion.io") is None or importlib.util.find_spec("gmt_play.motion.cli") is None,
    reason="gmt_play.motion.io / gmt_play.motion.cli (load_motion, the CLI) are not there yet",
)
def test_cli_view_serves_a_native_file_and_stops_on_ctrl_c(tmp_path, robot23):
    path = write_native(demo_motion(robot23), tmp_path / "wave.npz")
    port = _free_port()
    exe = Path(sys.executable).with_name("gmt-play")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "gmt_play.cli"]
    proc = subprocess.Popen(
        [*cmd, "view", str(path), "--port", str(port)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**os.environ, "NO_COLOR": "1", "PYTHONFAULTHANDLER": "1"},  # SIGABRT prints every thread
    )  # fmt: skip
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout], daemon=True).start()
    out = ""

    def up() -> bool:  # printed once the viewer is fully up
        nonlocal out
        while not lines.empty():
            out += lines.get()
        return "gmt-play view: http" in out

    alive = lambda: proc.poll() is None  # noqa: E731
    try:
        wait_ready(up, alive, "gmt-play view", every=0.1, output=lambda: out)
        _wait_http_ok(f"http://127.0.0.1:{port}", alive)
        proc.send_signal(signal.SIGINT)
        t0 = time.monotonic()
        try:
            proc.wait(timeout=120)  # seconds when idle, much longer on a loaded machine; never is the failure
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGABRT)  # the stacks of a viewer that did not stop, for the report
            proc.wait(timeout=30)
            time.sleep(0.5)
            while not lines.empty():
                out += lines.get()
            raise AssertionError(f"gmt-play view did not stop within 120 s of Ctrl-C:\n{out}") from None
        print(f"stopped {time.monotonic() - t0:.1f} s after Ctrl-C")
        time.sleep(0.1)  # let the reader drain
        while not lines.empty():
            out += lines.get()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, out
    assert f"http://127.0.0.1:{port}" in out
    assert _port_free(port)


def test_viewer_with_meshes():
    meshes = shared_path("robots", "g1_meshes")
    robot = load_robot("g1_23dof", options=ModelOptions(meshes=str(meshes)))
    with MotionViewer([demo_motion(robot)], robot, port=0, verbose=False) as v:
        _wait_http_ok(v.url)
        assert v.tick(0.1) > 0.0
    assert not v._thread.is_alive()
