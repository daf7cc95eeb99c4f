"""A/B mode, deep links and the expert-atlas link in a real browser: `gmt-play serve` in a
subprocess, Debian's chromium driven by Playwright (never a downloaded browser), two generated MoE
test policies (zero actions: they tip over after ~1.5 s of simulated time, then lie still).

The page is opened through a deep link (`?motion=...&t=...`); A/B mode is turned on, the 3D view
must show B's tint (orange: no other part of the scene has it) and the labels' legend, the error and
gating plots must draw both series, and turning A/B off must bring back the one-policy view. WebGL
renders in software (swiftshader), so waits are generous. Screenshots go to test-artifacts/.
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
from server_helpers import gating_policy

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO / "test-artifacts"
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--use-gl=swiftshader", "--enable-unsafe-swiftshader",
]  # fmt: skip
TIMEOUT_MS = 60_000
START_MS = int(READY_CEILING_S * 1000)
POLL_MS = 50  # poll on a timer: while the software-rendered view animates, frames come seconds apart
ATLAS_TEXT = "expert atlas of moe_test (test page)"
B_RGB = (234, 88, 12)  # the page's B colour (web/app.js AB_COLORS.b)

sync_api = pytest.importorskip("playwright.sync_api", reason="playwright (python) is not installed")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
if CHROMIUM is None:
    pytestmark = [pytestmark, pytest.mark.skip(reason="no chromium on PATH (apt-get install chromium)")]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("playground-ab")
    policies = tmp / "policies"
    gating_policy(policies, experts=3, name="moe_test")
    gating_policy(policies, experts=4, name="other_moe")  # another gate: B's lines differ from A's
    (policies / "moe_test.atlas").mkdir()
    (policies / "moe_test.atlas" / "index.html").write_text(f"<html><body><h1>{ATLAS_TEXT}</h1></body></html>")
    port = _free_port()
    log = tmp / "serve.log"
    cmd = [sys.executable, "-m", "gmt_play.cli", "serve", "--port", str(port), "--data-dir", str(tmp / "data"),
           "--policies", str(policies), "--max-sessions", "1"]  # fmt: skip
    with log.open("w") as out:
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}/"

    def health():
        try:
            with urllib.request.urlopen(url + "api/health", timeout=5) as r:
                return json.load(r)
        except OSError:
            return None

    try:
        h = wait_ready(health, lambda: proc.poll() is None, "gmt-play serve", every=0.3,
                       output=lambda: log.read_text(errors="replace"))  # fmt: skip
        assert h["policies"] == 2, h
        yield {"url": url}
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


@pytest.fixture(scope="module")
def page(server):
    ARTIFACTS.mkdir(exist_ok=True)
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        context = browser.new_context(viewport={"width": 1100, "height": 720})
        pg = context.new_page()
        pg.set_default_timeout(TIMEOUT_MS)
        errors: list[str] = []
        pg.on("pageerror", lambda err: errors.append(str(err)))
        pg.goto(server["url"] + "?motion=walk_forward&t=1.5", wait_until="domcontentloaded")
        pg.wait_for_function("document.getElementById('mode').textContent === 'sim'", timeout=START_MS)
        yield pg
        context.close()
        browser.close()
        assert not errors, f"uncaught errors in the page: {errors}"


def _text(page, selector: str) -> str:
    return (page.text_content(selector) or "").strip()


def _wait(page, js: str, arg=None, timeout: int = TIMEOUT_MS) -> None:
    page.wait_for_function(js, arg=arg, timeout=timeout, polling=POLL_MS)


def _view_pixels(page, name: str) -> np.ndarray:
    """A screenshot of the 3D view without the page's overlay, once the renderer has caught up."""
    from PIL import Image

    time.sleep(2.0)
    page.eval_on_selector("#view-overlay", "el => { el.style.visibility = 'hidden'; }")
    try:
        png = page.locator("#view").screenshot(path=str(ARTIFACTS / name))
    finally:
        page.eval_on_selector("#view-overlay", "el => { el.style.visibility = ''; }")
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)


def _orange_share(px: np.ndarray) -> float:
    """Share of pixels in B's tint (mixed with the robot's own light and dark greys, shaded)."""
    r, g, b = px[..., 0], px[..., 1], px[..., 2]
    return float(((r > 110) & (r - g > 45) & (r - b > 80)).mean())


def _canvas_colour_count(page, canvas: str, rgb: tuple[int, int, int]) -> int:
    """Pixels of a plot canvas within a small distance of `rgb`."""
    return page.evaluate(
        """([id, c]) => { const el = document.getElementById(id); const d = el.getContext('2d')
             .getImageData(0, 0, el.width, el.height).data; let n = 0;
             for (let i = 0; i < d.length; i += 4)
               if (Math.abs(d[i] - c[0]) + Math.abs(d[i + 1] - c[1]) + Math.abs(d[i + 2] - c[2]) < 60 && d[i + 3] > 200) n++;
             return n; }""",
        [canvas, list(rgb)],
    )


def test_a_deep_link_opens_the_clip_paused_at_its_time(page, server):
    _wait(page, "document.getElementById('motion-name').textContent === 'walk_forward'")
    _wait(page, "document.getElementById('motion-time').textContent === '1.50'")
    _wait(page, "/paused/.test(document.getElementById('status').textContent)")
    assert page.locator("#link-message").is_hidden()
    time.sleep(1.0)
    assert _text(page, "#motion-time") == "1.50"  # it stays there: paused

    # an unknown clip: a clear message, nothing changed, the page keeps working
    page.goto(server["url"] + "?motion=no_such_clip&t=2", wait_until="domcontentloaded")
    page.wait_for_selector("#link-message:not([hidden])")
    message = _text(page, "#link-message")
    assert "no_such_clip" in message and "does not have" in message, message
    assert _text(page, "#mode") == "sim" and _text(page, "#motion-name") == "walk_forward"
    _wait(page, "document.getElementById('ws-state').textContent === 'live'")
    page.screenshot(path=str(ARTIFACTS / "playground-deep-link-unknown.png"))

    # a time that is no number: opened at 0, and said
    page.goto(server["url"] + "?motion=wave&t=soon", wait_until="domcontentloaded")
    _wait(page, "document.getElementById('motion-name').textContent === 'wave'")
    page.wait_for_selector("#link-message:not([hidden])")
    assert "t=soon" in _text(page, "#link-message")
    assert _text(page, "#motion-time") == "0.00"


def test_the_expert_atlas_link_opens_the_policys_atlas(page):
    link = page.locator("#atlas-link")
    link.wait_for(state="visible")
    assert _text(page, "#atlas-link") == "Expert atlas"
    href = link.get_attribute("href")
    assert href == "/atlas/moe_test/"
    body = page.evaluate("href => fetch(href).then(r => r.text())", href)
    assert ATLAS_TEXT in body
    assert page.locator("#atlas-link-b").is_hidden()


def test_ab_mode_shows_two_robots_and_both_plot_series_then_turns_off(page):
    page.frame_locator("#view").locator("canvas[data-engine]").wait_for(timeout=START_MS)
    frame = next(f for f in page.frames if "/viser/" in f.url)
    frame.add_style_tag(content=".mantine-Notifications-root { display: none !important; }")
    page.eval_on_selector("#speed", "el => { el.value = 0.25; el.dispatchEvent(new Event('input')); }")
    alone = _view_pixels(page, "playground-ab-off-before.png")
    assert _orange_share(alone) < 1e-4, "B's tint is in the one-policy view"

    b_id = page.eval_on_selector_all(
        "#ab-policy-select option", "els => els.filter(e => e.textContent.startsWith('other_moe')).map(e => e.value)"
    )[0]
    page.select_option("#ab-policy-select", b_id)
    page.check("#ab-toggle")
    _wait(page, "!document.getElementById('ab-legend').hidden")
    assert _text(page, "#ab-legend-a") == "A moe_test" and _text(page, "#ab-legend-b") == "B other_moe"
    _wait(page, "document.getElementById('ab-status').className.includes('ok')")
    page.click("#play")
    # both series in the error and gating plots (B's gate has 4 experts, A's 3)
    for canvas in ("plot-E_mpkpe", "plot-global_mpkpe", "gating-plot"):
        _wait(page, "id => document.getElementById(id).dataset.series === 'A,B'", arg=canvas)
    assert _canvas_colour_count(page, "plot-E_mpkpe", B_RGB) > 20
    assert _canvas_colour_count(page, "plot-E_mpkpe", (37, 99, 235)) > 20  # A's line in A's tint
    assert not page.locator("#errors-ab-legend").is_hidden() and "B other_moe" in _text(page, "#errors-ab-legend")
    assert not page.locator("#gating-ab-legend").is_hidden()
    assert re.fullmatch(r"B \d+(\.\d+)?", _text(page, "#err-b-E_mpkpe")), _text(page, "#err-b-E_mpkpe")
    _wait(page, "document.getElementById('summary').textContent.includes('B other_moe')")
    assert not page.locator("#download-run-csv-b").is_hidden()
    page.click("#pause")
    _wait(page, "/paused|failed|finished/.test(document.getElementById('status').textContent)")

    both = _view_pixels(page, "playground-ab-both.png")
    page.screenshot(path=str(ARTIFACTS / "playground-ab.png"))
    assert _orange_share(both) > 2e-4, f"no robot in B's tint in the view ({_orange_share(both):.5f})"
    page.select_option("#ab-show", "a")
    only_a = _view_pixels(page, "playground-ab-only-a.png")
    page.select_option("#ab-show", "b")
    only_b = _view_pixels(page, "playground-ab-only-b.png")
    page.select_option("#ab-show", "both")
    print(f"B's tint: {_orange_share(both):.5f} (both), {_orange_share(only_a):.5f} (A only), "
          f"{_orange_share(only_b):.5f} (B only) of the view")  # fmt: skip
    assert _orange_share(only_a) < 1e-4 < _orange_share(only_b)

    page.uncheck("#ab-toggle")
    _wait(page, "document.getElementById('ab-legend').hidden")
    assert page.locator("#ab-box").is_hidden() and page.locator("#download-run-csv-b").is_hidden()
    assert page.locator("#err-b-E_mpkpe").is_hidden() and page.locator("#errors-ab-legend").is_hidden()
    page.click("#reset")
    _wait(page, "document.getElementById('plot-E_mpkpe').dataset.series === 'A'")
    page.click("#pause")
    after = _view_pixels(page, "playground-ab-off-after.png")
    assert _orange_share(after) < 1e-4, "B is still drawn after A/B was turned off"
    assert "B other_moe" not in _text(page, "#summary")
