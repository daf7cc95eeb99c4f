"""The playground end to end in a real browser: `gmt-play serve` in a subprocess, Debian's chromium
driven by Playwright (never a downloaded browser), a generated MoE test policy so that the session
simulates and streams gating weights and tracking errors.

The test policy outputs zero actions, so the robot tips over after ~1.5 s of simulated time; the
session is slowed to 0.25x while the 3D view is compared. WebGL renders in software (swiftshader),
so waits are generous. Screenshots go to test-artifacts/ (git-ignored).
"""

from __future__ import annotations

import re

import pytest
from browser_helpers import (
    ARTIFACTS,
    BROWSER_MARKS,
    POLL_MS,
    START_MS,
    TIMEOUT_MS,
    changed_share,
    chromium,
    hide_viser_notifications,
    motion_id,
    options,
    playground_page,
    serve,
    set_range,
    settled_view,
    text,
)
from runtime_helpers import walking_motion
from server_helpers import gating_policy

EXPERTS = 3
pytestmark = BROWSER_MARKS


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    pytest.importorskip("torch")  # to export the test policy
    tmp = tmp_path_factory.mktemp("playground")
    gating_policy(tmp / "policies", experts=EXPERTS, name="moe_test")
    with serve(tmp, "--policies", str(tmp / "policies"), "--max-sessions", "1") as (url, health):
        assert health["policies"] == 1 and health["motions"] >= 7, health
        yield {"url": url, "tmp": tmp}


@pytest.fixture(scope="module")
def browser():
    with chromium() as b:
        yield b


@pytest.fixture(scope="module")
def page(browser, server):
    """The one playground tab of this module (the server allows one session)."""
    with playground_page(browser, server["url"]) as pg:
        pg.wait_for_function("document.querySelectorAll('#motion-select option').length >= 7")
        yield pg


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
    assert "sim" == text(page, "#mode")
    assert text(page, "#policy-select option:checked").startswith("moe_test")
    assert page.locator("#banner").is_hidden()  # a policy is installed: no "no policy" banner

    # The 3D view: the viser client inside the iframe has made its WebGL canvas.
    page.frame_locator("#view").locator("canvas[data-engine]").wait_for(timeout=START_MS)

    hide_viser_notifications(page)

    # The zero-action policy falls after ~1.5 s of simulated time, and while the software-rendered
    # view animates the page is slow to drive: run at 0.1x (~15 s to the fall), and compare the
    # view paused at two times (a moving WebGL frame is also slow to capture).
    set_range(page, "#speed", 0.1)
    page.wait_for_function("document.getElementById('speed-value').textContent.startsWith('0.10')")
    page.select_option("#motion-select", motion_id(page, "arm_circles"))
    page.wait_for_function("document.getElementById('motion-name').textContent === 'arm_circles'")
    # Paused well before the fall without racing a slow page: the `open` control (what a deep link
    # sends) resets the robot onto the clip at 0.5 s, paused.
    page.evaluate("id => control('open', {motion_id: id, time: 0.5})", motion_id(page, "arm_circles"))
    page.wait_for_function("document.getElementById('motion-time').textContent === '0.50'", polling=POLL_MS)
    _wait_paused(page)
    t_a = float(text(page, "#motion-time"))
    a = settled_view(page, ARTIFACTS / "playground-view-a.png")  # the renderer has caught up with the paused scene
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
    t_b = float(text(page, "#motion-time"))
    b = settled_view(page, ARTIFACTS / "playground-view-b.png")
    print(f"3D view compared at t = {t_a} s and {t_b} s")
    assert t_b > t_a + 0.2, (t_a, t_b)
    changed = changed_share(a, b)
    assert changed > 0.002, f"the 3D view did not change from t={t_a} s to t={t_b} s ({changed:.5f} of pixels)"
    page.screenshot(path=str(ARTIFACTS / "playground-running.png"))  # paused: a still frame is quick to take

    # Readouts from the stream: gating weights (a softmax: they sum to ~1), tracking errors, rates.
    page.wait_for_function(
        "n => document.getElementById('gating-values').textContent.split(' ').filter(g => /^[0-9.]+$/.test(g)).length === n",
        arg=EXPERTS,
    )
    gates = [float(g) for g in text(page, "#gating-values").split()]
    assert len(gates) == EXPERTS and sum(gates) == pytest.approx(1.0, abs=0.03), gates
    assert page.locator("#gating-message").is_hidden()
    assert page.locator("#gating-legend span").count() == EXPERTS
    for key in ("E_mpkpe", "E_mpjpe", "E_vel", "E_yaw_vel"):
        value = text(page, f"#err-{key}")
        assert re.fullmatch(r"\d+(\.\d+)?", value), f"#err-{key} = {value!r}"
    assert float(text(page, "#err-E_mpkpe")) > 0
    assert re.fullmatch(r"\d+\.\d\d", text(page, "#rtf"))
    assert re.fullmatch(r"\d+\.\d\d", text(page, "#motion-time"))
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
    glide = motion_id(page, "browser_glide")
    assert "uploaded" in dict(options(page))[glide]

    marker = tmp / "pwned"
    evil = f'cos\nsystem\n(S"touch {marker}"\ntR.'.encode()
    page.set_input_files("#motion-upload", files=[{"name": "evil.pkl", "mimeType": "application/octet-stream",
                                                   "buffer": b"\x80\x04" + evil}])  # fmt: skip
    page.wait_for_function("document.getElementById('upload-status').textContent.startsWith('Upload failed')")
    message = text(page, "#upload-status")
    assert "error" in page.get_attribute("#upload-status", "class")
    assert "evil.pkl" in message and len(message.split()) >= 5, message  # words, not a status code
    assert not marker.exists(), "the pickle was executed"
    assert not any(label.startswith("evil") for _, label in options(page))
    page.screenshot(path=str(ARTIFACTS / "playground-bad-upload.png"))

    # The page keeps working: switch to the uploaded motion and run it.
    page.select_option("#motion-select", glide)
    page.wait_for_function("document.getElementById('motion-name').textContent === 'browser_glide'")
    page.click("#play")
    _wait_running(page)
    assert text(page, "#ws-state") == "live"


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
        assert "all sessions are in use" in text(tab, "#fatal").lower()
        tab.screenshot(path=str(ARTIFACTS / "playground-no-session.png"))
    finally:
        other.close()
