"""The playground end to end in a real browser: `gmt-play serve` in a subprocess, Debian's chromium
driven by Playwright (never a downloaded browser), a generated MoE test policy so that the session
simulates and streams gating weights and tracking errors.

The test policy outputs zero actions, so the robot tips over after ~1.5 s of simulated time; the
session is slowed to 0.25x while the 3D view is compared. WebGL renders in software (swiftshader),
so waits are generous. Screenshots go to test-artifacts/ (git-ignored).
"""

from __future__ import annotations

import io
import json
import re
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from readiness import READY_CEILING_S, wait_ready
from runtime_helpers import walking_motion

REPO = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO / "test-artifacts"
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--use-gl=swiftshader", "--enable-unsafe-swiftshader",
]  # fmt: skip
EXPERTS = 3
TIMEOUT_MS = 60_000
START_MS = int(READY_CEILING_S * 1000)  # what starts a process or a software-WebGL view: see readiness

sync_api = pytest.importorskip("playwright.sync_api", reason="playwright (python) is not installed")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(CHROMIUM is None, reason="no chromium on PATH (apt-get install chromium)"),
]


def _gating_policy(path: Path) -> None:
    """A gmt-play ONNX policy with a softmax gating output (zero actions), as in test_runtime."""
    torch = pytest.importorskip("torch")
    from gmt_play.obs import GMT_OFFICIAL
    from gmt_play.policy.config import from_preset
    from gmt_play.policy.metadata import write_metadata

    class Net(torch.nn.Module):
        def __init__(self):
            super().__init__()
            torch.manual_seed(0)
            self.body = torch.nn.Linear(2154, 23)
            self.gate = torch.nn.Linear(2154, EXPERTS)

        def forward(self, obs):
            return self.body(obs) * 0.0, torch.softmax(self.gate(obs), dim=-1)

    torch.onnx.export(
        Net(), torch.zeros(1, 2154), str(path), input_names=["obs"], output_names=["actions", "gating"], dynamo=False
    )
    cfg = from_preset("gmt", "gmt-official")
    cfg.gating_output = "gating"
    write_metadata(path, cfg, GMT_OFFICIAL)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_healthy(url: str, proc: subprocess.Popen, log: Path, ceiling: float = READY_CEILING_S) -> dict:
    """The server's health, once it answers: waited for while its process runs (a loaded machine
    takes minutes to start it), failing at once when it exits."""

    def health() -> dict | None:
        try:
            with urllib.request.urlopen(url + "api/health", timeout=5) as r:
                return json.load(r)
        except OSError:
            return None

    return wait_ready(health, lambda: proc.poll() is None, "gmt-play serve", ceiling, every=0.3,
                      output=lambda: log.read_text(errors="replace"))  # fmt: skip


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("playground")
    policies = tmp / "policies"
    policies.mkdir()
    _gating_policy(policies / "moe_test.onnx")
    port = _free_port()
    log = tmp / "serve.log"
    cmd = [sys.executable, "-m", "gmt_play.cli", "serve", "--port", str(port), "--data-dir", str(tmp / "data"),
           "--policies", str(policies), "--max-sessions", "1"]  # fmt: skip
    with log.open("w") as out:
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}/"
    try:
        health = _wait_healthy(url, proc, log)
        assert health["policies"] == 1 and health["motions"] >= 7, health
        yield {"url": url, "tmp": tmp}
    finally:
        proc.terminate()
        try:  # an idle stream handler can hold up uvicorn's graceful shutdown: do not wait for it
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def page(browser, server):
    """The one playground tab of this module (the server allows one session)."""
    ARTIFACTS.mkdir(exist_ok=True)
    context = browser.new_context(viewport={"width": 1100, "height": 720})
    pg = context.new_page()
    pg.set_default_timeout(TIMEOUT_MS)
    errors: list[str] = []
    pg.on("pageerror", lambda err: errors.append(str(err)))
    pg.goto(server["url"], wait_until="domcontentloaded")
    # The page's session starts a process: a start-up, given the start-up ceiling.
    pg.wait_for_function("document.getElementById('mode').textContent === 'sim'", timeout=START_MS)
    pg.wait_for_function("document.querySelectorAll('#motion-select option').length >= 7")
    yield pg
    context.close()
    assert not errors, f"uncaught errors in the page: {errors}"


# -- helpers -----------------------------------------------------------------------------------------


def _options(page) -> list[tuple[str, str]]:
    return page.eval_on_selector_all("#motion-select option", "els => els.map(e => [e.value, e.textContent])")


def _motion_id(page, name: str) -> str:
    ids = [v for v, text in _options(page) if text.split(" · ")[0] == name]
    assert ids, f"motion {name!r} not in the picker: {_options(page)}"
    return ids[0]


def _set_range(page, selector: str, value: float) -> None:
    page.eval_on_selector(
        selector, "(el, v) => { el.value = v; el.dispatchEvent(new Event('input', {bubbles: true})); }", value
    )


def _text(page, selector: str) -> str:
    return (page.text_content(selector) or "").strip()


def _view_pixels(page, path: Path) -> np.ndarray:
    """A screenshot of the 3D view, without the page's overlay (its numbers change)."""
    from PIL import Image

    page.eval_on_selector("#view-overlay", "el => { el.style.visibility = 'hidden'; }")
    try:
        png = page.locator("#view").screenshot(path=str(path))
    finally:
        page.eval_on_selector("#view-overlay", "el => { el.style.visibility = ''; }")
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)


def _hide_viser_notifications(page) -> None:
    """viser's "software WebGL" notice is expected here; hidden so that it cannot close between shots."""
    frame = next(f for f in page.frames if "/viser/" in f.url)
    frame.add_style_tag(content=".mantine-Notifications-root { display: none !important; }")


# Poll on a timer, not on animation frames (Playwright's default): while the software-rendered view
# animates, frames come seconds apart, and at 0.1x a 4 s late poll is 0.4 s of simulated time.
POLL_MS = 50


def _wait_paused(page) -> None:
    page.wait_for_function(
        "/paused|failed|finished/.test(document.getElementById('status').textContent)", polling=POLL_MS
    )


def _wait_running(page) -> None:
    page.wait_for_function(
        "document.getElementById('status').textContent.startsWith('running')"
        " && Number(document.getElementById('msg-rate').textContent) > 0",
        polling=POLL_MS,
    )


# -- tests -------------------------------------------------------------------------------------------


def test_simulated_session_moves_and_streams_gating_and_errors(page):
    assert "sim" == _text(page, "#mode")
    assert _text(page, "#policy-select option:checked").startswith("moe_test")
    assert page.locator("#banner").is_hidden()  # a policy is installed: no "no policy" banner

    # The 3D view: the viser client inside the iframe has made its WebGL canvas.
    page.frame_locator("#view").locator("canvas[data-engine]").wait_for(timeout=START_MS)

    _hide_viser_notifications(page)

    # The zero-action policy falls after ~1.5 s of simulated time, and while the software-rendered
    # view animates the page is slow to drive: run at 0.1x (~15 s to the fall), and compare the
    # view paused at two times (a moving WebGL frame is also slow to capture).
    _set_range(page, "#speed", 0.1)
    page.wait_for_function("document.getElementById('speed-value').textContent.startsWith('0.10')")
    page.select_option("#motion-select", _motion_id(page, "arm_circles"))
    page.wait_for_function("document.getElementById('motion-name').textContent === 'arm_circles'")
    # Paused well before the fall without racing a slow page: the `open` control (what a deep link
    # sends) resets the robot onto the clip at 0.5 s, paused.
    page.evaluate("id => control('open', {motion_id: id, time: 0.5})", _motion_id(page, "arm_circles"))
    page.wait_for_function("document.getElementById('motion-time').textContent === '0.50'", polling=POLL_MS)
    _wait_paused(page)
    t_a = float(_text(page, "#motion-time"))
    time.sleep(1.0)  # the renderer catches up with the paused scene
    a = _view_pixels(page, ARTIFACTS / "playground-view-a.png")
    page.click("#play")
    _wait_running(page)
    # Wait on simulated time, not wall time: on a busy machine the loop runs behind the clock.
    page.wait_for_function(
        "t => Number(document.getElementById('motion-time').textContent) > t + 0.25"
        " || !document.getElementById('status').textContent.startsWith('running')",
        arg=t_a,
        timeout=60_000,
        polling=POLL_MS,
    )
    page.click("#pause")
    _wait_paused(page)
    t_b = float(_text(page, "#motion-time"))
    time.sleep(1.0)
    b = _view_pixels(page, ARTIFACTS / "playground-view-b.png")
    print(f"3D view compared at t = {t_a} s and {t_b} s")
    assert t_b > t_a + 0.2, (t_a, t_b)
    changed = float((np.abs(a - b).max(axis=2) > 24).mean())
    assert changed > 0.002, f"the 3D view did not change from t={t_a} s to t={t_b} s ({changed:.5f} of pixels)"
    page.screenshot(path=str(ARTIFACTS / "playground-running.png"))  # paused: a still frame is quick to take

    # Readouts from the stream: gating weights (a softmax: they sum to ~1), tracking errors, rates.
    page.wait_for_function(
        "n => document.getElementById('gating-values').textContent.split(' ').filter(g => /^[0-9.]+$/.test(g)).length === n",
        arg=EXPERTS,
    )
    gates = [float(g) for g in _text(page, "#gating-values").split()]
    assert len(gates) == EXPERTS and sum(gates) == pytest.approx(1.0, abs=0.03), gates
    assert page.locator("#gating-message").is_hidden()
    assert page.locator("#gating-legend span").count() == EXPERTS
    for key in ("E_mpkpe", "E_mpjpe", "E_vel", "E_yaw_vel"):
        value = _text(page, f"#err-{key}")
        assert re.fullmatch(r"\d+(\.\d+)?", value), f"#err-{key} = {value!r}"
    assert float(_text(page, "#err-E_mpkpe")) > 0
    assert re.fullmatch(r"\d+\.\d\d", _text(page, "#rtf"))
    assert re.fullmatch(r"\d+\.\d\d", _text(page, "#motion-time"))
    assert page.locator("#torque-max").text_content().startswith("max ")

    # The plots have data drawn in them (not just the grid).
    for canvas in ("gating-plot", "plot-E_mpkpe", "torque-plot"):
        colours = page.evaluate(
            """id => { const c = document.getElementById(id); const d = c.getContext('2d')
                 .getImageData(0, 0, c.width, c.height).data; const seen = new Set();
                 for (let i = 0; i < d.length; i += 16) seen.add(d[i] << 16 | d[i + 1] << 8 | d[i + 2]);
                 return seen.size; }""",
            canvas,
        )
        assert colours > 5, f"#{canvas} looks empty ({colours} colours)"


def test_motion_upload_is_listed_and_a_malicious_pickle_is_refused(page, server):
    tmp = server["tmp"]
    good = tmp / "browser_glide.npz"
    from gmt_play.motion.formats.native import write_native

    write_native(walking_motion(seconds=2.0, speed=0.2).copy(name="browser_glide"), good)
    page.set_input_files("#motion-upload", str(good))
    page.wait_for_function("document.getElementById('upload-status').textContent.startsWith('added')")
    assert "ok" in page.get_attribute("#upload-status", "class")
    glide = _motion_id(page, "browser_glide")
    assert "uploaded" in dict(_options(page))[glide]

    marker = tmp / "pwned"
    evil = f'cos\nsystem\n(S"touch {marker}"\ntR.'.encode()
    page.set_input_files("#motion-upload", files=[{"name": "evil.pkl", "mimeType": "application/octet-stream",
                                                   "buffer": b"\x80\x04" + evil}])  # fmt: skip
    page.wait_for_function("document.getElementById('upload-status').textContent.startsWith('Upload failed')")
    message = _text(page, "#upload-status")
    assert "error" in page.get_attribute("#upload-status", "class")
    assert "evil.pkl" in message and len(message.split()) >= 5, message  # words, not a status code
    assert not marker.exists(), "the pickle was executed"
    assert not any(text.startswith("evil") for _, text in _options(page))
    page.screenshot(path=str(ARTIFACTS / "playground-bad-upload.png"))

    # The page keeps working: switch to the uploaded motion and run it.
    page.select_option("#motion-select", glide)
    page.wait_for_function("document.getElementById('motion-name').textContent === 'browser_glide'")
    page.click("#play")
    _wait_running(page)
    assert _text(page, "#ws-state") == "live"


def test_reload_keeps_the_session_and_a_second_tab_is_told_all_sessions_are_in_use(page, browser, server):
    sid = page.get_attribute("#session-id", "title")
    assert sid and re.fullmatch(r"[0-9a-f]{32}", sid)
    page.reload(wait_until="domcontentloaded")
    page.wait_for_function("document.getElementById('session-id').title.length === 32")
    assert page.get_attribute("#session-id", "title") == sid
    page.wait_for_function("document.getElementById('ws-state').textContent === 'live'")

    other = browser.new_context(viewport={"width": 1000, "height": 600})
    try:
        tab = other.new_page()
        tab.goto(server["url"], wait_until="domcontentloaded")
        tab.wait_for_selector("#fatal:not([hidden])", timeout=TIMEOUT_MS)
        assert "all sessions are in use" in _text(tab, "#fatal").lower()
        tab.screenshot(path=str(ARTIFACTS / "playground-no-session.png"))
    finally:
        other.close()
