"""The playground in a real browser, for the browser tests: `gmt-play serve` in a subprocess, Debian's
chromium driven by Playwright (never a downloaded browser), a page on the server, and the readouts
and views the tests read.

WebGL renders in software (swiftshader) and the machine may be loaded, so every wait is on a
condition, with generous ceilings. Screenshots go to test-artifacts/ (git-ignored).
"""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from live_serve import free_port
from readiness import READY_CEILING_S, wait_ready

sync_api = pytest.importorskip("playwright.sync_api", reason="playwright (python) is not installed")

REPO = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO / "test-artifacts"
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--use-gl=swiftshader", "--enable-unsafe-swiftshader",
]  # fmt: skip
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
# What every browser test module is marked with.
BROWSER_MARKS = [
    pytest.mark.slow,
    pytest.mark.skipif(CHROMIUM is None, reason="no chromium on PATH (apt-get install chromium)"),
]
TIMEOUT_MS = 60_000
START_MS = int(READY_CEILING_S * 1000)  # what starts a process or a software-WebGL view: see readiness
# Poll on a timer, not on animation frames (Playwright's default): while the software-rendered view
# animates, frames come seconds apart, and at 0.1x a 4 s late poll is 0.4 s of simulated time.
POLL_MS = 50
# A paused view has settled once two shots in a row differ in fewer pixels than this share (by more
# than PIXEL_STEP in a channel): software rendering of one scene repeats itself.
SETTLED_SHARE = 2e-4
PIXEL_STEP = 24


# -- the server --------------------------------------------------------------------------------------


def wait_healthy(url: str, proc: subprocess.Popen, log: Path, ceiling: float = READY_CEILING_S) -> dict:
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


def stop_process(proc: subprocess.Popen, grace_s: float = 5.0) -> None:
    """Terminate `proc`; kill it after `grace_s`: an idle stream handler can hold up uvicorn's
    graceful shutdown, and nothing here needs to wait for it."""
    proc.terminate()
    try:
        proc.wait(grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(grace_s)


@contextmanager
def serve(tmp: Path, *args: str) -> Iterator[tuple[str, dict]]:
    """`gmt-play serve` on a free port with its data in `tmp`/data and its log in `tmp`/serve.log
    (`args`: further flags); yields its URL and its first health answer, and stops it after."""
    port = free_port()
    log = tmp / "serve.log"
    cmd = [sys.executable, "-m", "gmt_play.cli", "serve", "--port", str(port), "--data-dir", str(tmp / "data"), *args]
    with log.open("w") as out:
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}/"
    try:
        yield url, wait_healthy(url, proc, log)
    finally:
        stop_process(proc)


# -- the browser and its page ------------------------------------------------------------------------


@contextmanager
def chromium() -> Iterator:
    """Debian's chromium, headless, through Playwright."""
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()


@contextmanager
def playground_page(browser, url: str, width: int = 1100, height: int = 720) -> Iterator:
    """A tab on the playground at `url`, once its session simulates; at the end, no uncaught error
    may have happened in it."""
    ARTIFACTS.mkdir(exist_ok=True)
    context = browser.new_context(viewport={"width": width, "height": height})
    page = context.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    errors: list[str] = []
    page.on("pageerror", lambda err: errors.append(str(err)))
    page.goto(url, wait_until="domcontentloaded")
    # The page's session starts a process: a start-up, given the start-up ceiling.
    page.wait_for_function("document.getElementById('mode').textContent === 'sim'", timeout=START_MS)
    try:
        yield page
    finally:
        context.close()
    assert not errors, f"uncaught errors in the page: {errors}"


# -- readouts ----------------------------------------------------------------------------------------


def text(page, selector: str) -> str:
    return (page.text_content(selector) or "").strip()


def options(page) -> list[tuple[str, str]]:
    return page.eval_on_selector_all("#motion-select option", "els => els.map(e => [e.value, e.textContent])")


def motion_id(page, name: str) -> str:
    ids = [v for v, label in options(page) if label.split(" · ")[0] == name]
    assert ids, f"motion {name!r} not in the picker: {options(page)}"
    return ids[0]


def set_range(page, selector: str, value: float) -> None:
    page.eval_on_selector(
        selector, "(el, v) => { el.value = v; el.dispatchEvent(new Event('input', {bubbles: true})); }", value
    )


def hide_viser_notifications(page) -> None:
    """viser's "software WebGL" notice is expected here; hidden so that it cannot close between shots."""
    frame = next(f for f in page.frames if "/viser/" in f.url)
    frame.add_style_tag(content=".mantine-Notifications-root { display: none !important; }")


# -- the 3D view -------------------------------------------------------------------------------------


def changed_share(a: np.ndarray, b: np.ndarray) -> float:
    """Share of pixels that differ by more than PIXEL_STEP in some channel."""
    return float((np.abs(a - b).max(axis=2) > PIXEL_STEP).mean())


def settled_view(
    page, path: Path, shows: Callable[[np.ndarray], bool] | None = None, ceiling_s: float = TIMEOUT_MS / 1000
) -> np.ndarray:
    """A screenshot of the 3D view without the page's overlay (its numbers change), once the renderer
    has caught up with the scene: two shots in a row alike (a still scene), and, with `shows`, once
    the view shows it (a change the server sends the view after the page's own readout). After
    `ceiling_s` the last shot is returned as it is, for the caller's assertion to judge."""
    from PIL import Image

    def shot() -> np.ndarray:
        png = page.locator("#view").screenshot(path=str(path))
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)

    deadline = time.monotonic() + ceiling_s
    page.eval_on_selector("#view-overlay", "el => { el.style.visibility = 'hidden'; }")
    try:
        last = shot()
        while True:
            pixels = shot()
            if changed_share(pixels, last) < SETTLED_SHARE and (shows is None or shows(pixels)):
                return pixels
            if time.monotonic() > deadline:
                return pixels
            last = pixels
    finally:
        page.eval_on_selector("#view-overlay", "el => { el.style.visibility = ''; }")
