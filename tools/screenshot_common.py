"""What the screenshot tools share: headless chromium's flags, the system chromium, a server process
stopped at the end, and PNGs kept small enough for the docs.

The tools run as `python tools/<name>.py`, which puts this folder on the import path.
"""

from __future__ import annotations

import io
import shutil
import subprocess

# Debian's chromium, headless, WebGL in software (swiftshader): the same view on any machine.
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--use-gl=swiftshader", "--enable-unsafe-swiftshader",
]  # fmt: skip


def chromium_path() -> str:
    """The system chromium (Playwright never downloads a browser here)."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise SystemExit("no chromium on PATH (apt-get install chromium)")
    return chromium


def stop_process(proc: subprocess.Popen, grace_s: float) -> None:
    """Terminate `proc`, killing it when it has not exited after `grace_s` (an idle stream handler can
    hold up uvicorn's graceful shutdown)."""
    proc.terminate()
    try:
        proc.wait(grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()


def small_png(png: bytes, max_bytes: int) -> bytes:
    """The screenshot, palette-quantised if it is over `max_bytes`."""
    if len(png) <= max_bytes:
        return png
    from PIL import Image

    img = Image.open(io.BytesIO(png)).convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=True)
    return buf.getvalue()
