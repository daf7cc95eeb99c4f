"""Screenshot of `gmt-play view` for the docs: start the viewer in-process, open it in headless chromium.

    .venv/bin/python tools/screenshot_viewer.py [MOTION...] [--meshes DIR] [--time 1.2] [--out docs/img/viewer.png]

docs/img/viewer.png is: B_DadDance.csv and kick_walk.pkl from ../shared, --fps 60 --time 9 --meshes g1_meshes.
Needs Playwright's python package and a system chromium (`apt-get install chromium`); WebGL runs
in software (swiftshader), so the page gets several seconds to draw.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from playwright.sync_api import sync_playwright
from screenshot_common import CHROMIUM_ARGS, chromium_path

from gmt_play.robot import ModelOptions, load_robot
from gmt_play.viewer.app import MotionViewer, demo_motion


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("paths", nargs="*", help="motion files (default: the built-in demo wave)")
    p.add_argument("--variant", default="g1_23dof")
    p.add_argument("--meshes", default=None, help="Unitree mesh folder for the robot's visuals")
    p.add_argument("--fps", type=float, default=None, help="frame rate of CSV input")
    p.add_argument("--time", type=float, default=0.15, help="clip time (s) to freeze on")
    p.add_argument("--wait", type=float, default=12.0, help="seconds for the page to render")
    p.add_argument("--out", default="docs/img/viewer.png")
    args = p.parse_args()

    robot = load_robot(args.variant, options=ModelOptions(variant=args.variant, meshes=args.meshes))
    if args.paths:
        from gmt_play.motion.io import load_motion

        motions = [load_motion(path, fps=args.fps) for path in args.paths]
    else:
        motions = [demo_motion(robot)]
    viewer = MotionViewer(motions, robot, port=0, verbose=False)
    viewer.set_playing(False)  # a still pose: the screenshot should not depend on timing
    viewer.seek(args.time)
    chromium = chromium_path()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 720})
            page.goto(viewer.url)
            # viser's "software WebGL" notice would cover the view; it is expected here.
            page.add_style_tag(content=".mantine-Notifications-root { display: none !important; }")
            time.sleep(args.wait)
            page.screenshot(path=str(out))
            browser.close()
    finally:
        viewer.stop()
    print(f"wrote {out} ({out.stat().st_size // 1024} KiB)")


if __name__ == "__main__":
    main()
