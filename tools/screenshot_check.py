"""Screenshot of a `gmt-play check` report (check.html) in headless chromium, for the docs.

    .venv/bin/python tools/screenshot_check.py CHECK_DIR [--out docs/img/check.png] [--height 1400] [--full-page]

Opens CHECK_DIR/check.html from disk (its plots are the PNG files beside it), waits until every image
has loaded, and saves the top of the page (--height px of it, or all of it with --full-page).
Needs Playwright's python package and a system chromium (`apt-get install chromium`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from screenshot_common import CHROMIUM_ARGS, chromium_path, small_png

MAX_BYTES = 600_000


def shoot(html: Path, out: Path, width: int, height: int, full_page: bool) -> tuple[int, int]:
    """Write the screenshot; returns the (loaded, total) count of the page's images."""
    from playwright.sync_api import sync_playwright

    chromium = chromium_path()
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": width, "height": height})
        page.goto(html.resolve().as_uri())
        page.wait_for_function("Array.from(document.images).every(i => i.complete)", timeout=30_000)
        loaded, total = page.evaluate(
            "[Array.from(document.images).filter(i => i.naturalWidth > 0).length, document.images.length]"
        )
        png = page.screenshot(full_page=full_page)
        browser.close()
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(small_png(png, MAX_BYTES))
    return int(loaded), int(total)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("check_dir", help="output folder of gmt-play check (holds check.html)")
    p.add_argument("--out", default="docs/img/check.png")
    p.add_argument("--width", type=int, default=1280)
    p.add_argument("--height", type=int, default=1400)
    p.add_argument("--full-page", action="store_true", help="the whole page, not only its top")
    args = p.parse_args()
    html = Path(args.check_dir) / "check.html"
    if not html.is_file():
        raise SystemExit(f"{html} not found: run gmt-play check --out {args.check_dir} first")
    loaded, total = shoot(html, Path(args.out), args.width, args.height, args.full_page)
    if loaded != total:
        raise SystemExit(f"{html}: only {loaded} of {total} images loaded")
    print(f"{args.out}: {html} with {loaded} plots loaded")


if __name__ == "__main__":
    main()
