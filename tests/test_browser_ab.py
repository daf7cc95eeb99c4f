"""A/B mode, deep links and the expert-atlas link in a real browser: `gmt-play serve` in a
subprocess, Debian's chromium driven by Playwright (never a downloaded browser), two generated MoE
test policies (constant actions, zero for A: they tip over after ~1.5 s of simulated time, then lie
still).

The page is opened through a deep link (`?motion=...&t=...`); A/B mode is turned on, the 3D view
must show B's tint (orange: no other part of the scene has it) and the labels' legend, the error and
gating plots must draw both series, and turning A/B off must bring back the one-policy view. WebGL
renders in software (swiftshader), so waits are generous. Screenshots go to test-artifacts/.
"""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
from browser_helpers import (
    ARTIFACTS,
    BROWSER_MARKS,
    POLL_MS,
    START_MS,
    TIMEOUT_MS,
    chromium,
    hide_viser_notifications,
    playground_page,
    serve,
    set_range,
    settled_view,
    text,
)
from server_helpers import gating_policy

pytestmark = BROWSER_MARKS

ATLAS_TEXT = "expert atlas of moe_test (test page)"
B_RGB = (234, 88, 12)  # the page's B colour (web/app.js AB_COLORS.b)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("playground-ab")
    policies = tmp / "policies"
    gating_policy(policies, experts=3, name="moe_test")
    # another gate and another pose, so that B's gating and error lines differ from A's (with the
    # same actions both robots fall alike and B's error line covers A's)
    gating_policy(policies, experts=4, name="other_moe", action=0.1)
    (policies / "moe_test.atlas").mkdir()
    (policies / "moe_test.atlas" / "index.html").write_text(f"<html><body><h1>{ATLAS_TEXT}</h1></body></html>")
    with serve(tmp, "--policies", str(policies), "--max-sessions", "1") as (url, health):
        assert health["policies"] == 2, health
        yield {"url": url}


@pytest.fixture(scope="module")
def page(server):
    with chromium() as browser, playground_page(browser, server["url"] + "?motion=walk_forward&t=1.5") as pg:
        yield pg


def _wait(page, js: str, arg=None, timeout: int = TIMEOUT_MS) -> None:
    page.wait_for_function(js, arg=arg, timeout=timeout, polling=POLL_MS)


def _view(page, name: str, shows=None) -> np.ndarray:
    """The 3D view without the page's overlay, once the renderer has caught up (and shows `shows`)."""
    return settled_view(page, ARTIFACTS / name, shows)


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
    assert text(page, "#motion-time") == "1.50"  # it stays there: paused

    # an unknown clip: a clear message, nothing changed, the page keeps working
    page.goto(server["url"] + "?motion=no_such_clip&t=2", wait_until="domcontentloaded")
    page.wait_for_selector("#link-message:not([hidden])")
    message = text(page, "#link-message")
    assert "no_such_clip" in message and "does not have" in message, message
    assert text(page, "#mode") == "sim" and text(page, "#motion-name") == "walk_forward"
    _wait(page, "document.getElementById('ws-state').textContent === 'live'")
    page.screenshot(path=str(ARTIFACTS / "playground-deep-link-unknown.png"))

    # a time that is no number: opened at 0, and said
    page.goto(server["url"] + "?motion=wave&t=soon", wait_until="domcontentloaded")
    _wait(page, "document.getElementById('motion-name').textContent === 'wave'")
    page.wait_for_selector("#link-message:not([hidden])")
    assert "t=soon" in text(page, "#link-message")
    assert text(page, "#motion-time") == "0.00"


def test_the_expert_atlas_link_opens_the_policys_atlas(page):
    link = page.locator("#atlas-link")
    link.wait_for(state="visible")
    assert text(page, "#atlas-link") == "Expert atlas"
    href = link.get_attribute("href")
    assert href == "/atlas/moe_test/"
    body = page.evaluate("href => fetch(href).then(r => r.text())", href)
    assert ATLAS_TEXT in body
    assert page.locator("#atlas-link-b").is_hidden()


def test_ab_mode_shows_two_robots_and_both_plot_series_then_turns_off(page):
    page.frame_locator("#view").locator("canvas[data-engine]").wait_for(timeout=START_MS)
    hide_viser_notifications(page)
    set_range(page, "#speed", 0.25)
    alone = _view(page, "playground-ab-off-before.png")
    assert _orange_share(alone) < 1e-4, "B's tint is in the one-policy view"

    b_id = page.eval_on_selector_all(
        "#ab-policy-select option", "els => els.filter(e => e.textContent.startsWith('other_moe')).map(e => e.value)"
    )[0]
    page.select_option("#ab-policy-select", b_id)
    page.check("#ab-toggle")
    _wait(page, "!document.getElementById('ab-legend').hidden")
    assert text(page, "#ab-legend-a") == "A moe_test" and text(page, "#ab-legend-b") == "B other_moe"
    _wait(page, "document.getElementById('ab-status').className.includes('ok')")
    page.click("#play")
    # both series in the error and gating plots (B's gate has 4 experts, A's 3)
    for canvas in ("plot-E_mpkpe", "plot-global_mpkpe", "gating-plot"):
        _wait(page, "id => document.getElementById(id).dataset.series === 'A,B'", arg=canvas)
    b_px, a_px = (_canvas_colour_count(page, "plot-E_mpkpe", rgb) for rgb in (B_RGB, (37, 99, 235)))
    print(f"error plot pixels in B's tint {b_px}, in A's {a_px}")
    assert b_px > 20 and a_px > 20  # each line in its side's tint
    assert not page.locator("#errors-ab-legend").is_hidden() and "B other_moe" in text(page, "#errors-ab-legend")
    assert not page.locator("#gating-ab-legend").is_hidden()
    assert re.fullmatch(r"B \d+(\.\d+)?", text(page, "#err-b-E_mpkpe")), text(page, "#err-b-E_mpkpe")
    _wait(page, "document.getElementById('summary').textContent.includes('B other_moe')")
    assert not page.locator("#download-run-csv-b").is_hidden()
    page.click("#pause")
    _wait(page, "/paused|failed|finished/.test(document.getElementById('status').textContent)")

    # Each change below reaches the view after the page's readouts: wait until the view shows it.
    both = _view(page, "playground-ab-both.png", shows=lambda px: _orange_share(px) > 2e-4)
    page.screenshot(path=str(ARTIFACTS / "playground-ab.png"))
    assert _orange_share(both) > 2e-4, f"no robot in B's tint in the view ({_orange_share(both):.5f})"
    page.select_option("#ab-show", "a")
    only_a = _view(page, "playground-ab-only-a.png", shows=lambda px: _orange_share(px) < 1e-4)
    page.select_option("#ab-show", "b")
    only_b = _view(page, "playground-ab-only-b.png", shows=lambda px: _orange_share(px) > 1e-4)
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
    _wait(page, "/paused|failed|finished/.test(document.getElementById('status').textContent)")
    after = _view(page, "playground-ab-off-after.png", shows=lambda px: _orange_share(px) < 1e-4)
    assert _orange_share(after) < 1e-4, "B is still drawn after A/B was turned off"
    assert "B other_moe" not in text(page, "#summary")
