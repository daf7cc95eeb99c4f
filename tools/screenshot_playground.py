"""Screenshot of the playground (`gmt-play serve`) for the docs: a simulated session in headless chromium.

    .venv/bin/python tools/screenshot_playground.py [--policy FILE] [--motion arm_circles] [--out docs/img/playground.png]

The policy is --policy, else the first policy in policies/, else a generated untrained MoE policy
(zero actions, gating from normalised observations, so the gating plot moves): that one cannot
balance, so the session runs slowed down (--speed 0.1) and the shot is taken before it tips over,
at --pause-at 0.8 s of motion time. docs/img/playground.png is the shipped default policy on
walk_forward at 2.5 s (`--motion walk_forward --pause-at 2.5`).
Needs Playwright's python package and a system chromium (`apt-get install chromium`); WebGL runs
in software (swiftshader), so the page gets several seconds to draw.
"""

from __future__ import annotations

import argparse
import json
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

from screenshot_common import CHROMIUM_ARGS, chromium_path, small_png, stop_process

REPO = Path(__file__).resolve().parents[1]
POLICY_EXTS = (".onnx", ".pt", ".ts", ".jit")
SIDE_FILES = (".toml", ".json", ".md")  # a policy's config and card travel with it
OBS_SIZE, EXPERTS = 2154, 4
MAX_BYTES = 500_000


def untrained_moe_policy(path: Path, motion_name: str, sharpness: float = 1.5) -> None:
    """An ONNX gmt-play policy with zero actions and a softmax gate over normalised observations.

    The observation mean and spread come from a short run of the same policy on the motion, so
    the gate reacts to how the robot and reference change rather than to constant features."""
    import numpy as np
    import torch

    from gmt_play.motion.io import load_motion
    from gmt_play.motion.library import MotionLib
    from gmt_play.obs import GMT_OFFICIAL
    from gmt_play.policy.config import from_preset
    from gmt_play.policy.load import load_policy
    from gmt_play.policy.metadata import write_metadata
    from gmt_play.sim.loop import Simulator, build_robot
    from gmt_play.sim.options import SimOptions
    from gmt_play.sim.reference import LibReference

    class Net(torch.nn.Module):
        def __init__(self, mean, std):
            super().__init__()
            torch.manual_seed(0)
            self.body = torch.nn.Linear(OBS_SIZE, 23)
            self.gate = torch.nn.Linear(OBS_SIZE, EXPERTS, bias=False)
            torch.nn.init.normal_(self.gate.weight, std=sharpness / np.sqrt(OBS_SIZE))
            self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32))
            self.register_buffer("std", torch.as_tensor(std, dtype=torch.float32))

        def forward(self, obs):
            return self.body(obs) * 0.0, torch.softmax(self.gate((obs - self.mean) / self.std), dim=-1)

    def export(mean, std):
        net = Net(mean, std)
        torch.onnx.export(net, torch.zeros(1, OBS_SIZE), str(path), input_names=["obs"],
                          output_names=["actions", "gating"], dynamo=False)  # fmt: skip
        cfg = from_preset("gmt", "gmt-official")
        cfg.gating_output = "gating"
        write_metadata(path, cfg, GMT_OFFICIAL)

    export(np.zeros(OBS_SIZE), np.ones(OBS_SIZE))
    loaded = load_policy(path)
    robot = build_robot(loaded)
    motion = load_motion(REPO / "motions" / f"{motion_name}.npz")
    sim = Simulator(loaded, LibReference(MotionLib([motion], robot)), robot, SimOptions())
    sim.reset(start_time=0.0)
    obs = np.array([sim.step().obs for _ in range(60)])
    export(obs.mean(0), np.maximum(obs.std(0), 0.05))


def policies_folder(args, tmp: Path) -> Path:
    if args.policy:
        folder = tmp / "policies"
        folder.mkdir()
        src = Path(args.policy)
        for f in [src, *(src.with_suffix(e) for e in SIDE_FILES)]:
            if f.exists():
                shutil.copy(f, folder / f.name)
        return folder
    shipped = REPO / "policies"
    if shipped.is_dir() and any(p.suffix in POLICY_EXTS for p in shipped.iterdir()):
        return shipped
    folder = tmp / "policies"
    folder.mkdir()
    print("no policy in policies/: generating an untrained MoE test policy")
    untrained_moe_policy(folder / "untrained_moe.onnx", args.motion)
    args.generated = True
    return folder


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def get_json(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=5) as r:
        return json.load(r)


def post_json(url: str, data: dict) -> dict:
    req = urllib.request.Request(url, json.dumps(data).encode(), {"content-type": "application/json"})
    with urllib.request.urlopen(req, timeout=10) as r:
        return json.load(r)


def zoom_view(page, clicks: int) -> None:
    """Dolly the 3D view's camera towards the robot (mouse wheel over the view)."""
    box = page.locator("#view").bounding_box()
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    for _ in range(clicks):
        page.mouse.wheel(0, -120)
        time.sleep(0.3)


def start_server(policies: Path, data: Path) -> tuple[subprocess.Popen, str]:
    port = free_port()
    cmd = [sys.executable, "-m", "gmt_play.cli", "serve", "--port", str(port), "--policies", str(policies),
           "--data-dir", str(data), "--max-sessions", "1"]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}/"
    for _ in range(300):
        if proc.poll() is not None:
            raise SystemExit(f"gmt-play serve exited with {proc.returncode}")
        try:
            get_json(url + "api/health")
            return proc, url
        except OSError:
            time.sleep(0.3)
    proc.kill()
    raise SystemExit("gmt-play serve did not start")


def shoot(url: str, args, out: Path) -> None:
    from playwright.sync_api import sync_playwright

    chromium = chromium_path()
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": args.width, "height": args.height})
        page.set_default_timeout(90_000)
        page.goto(url, wait_until="domcontentloaded")
        page.wait_for_function("document.getElementById('mode').textContent === 'sim'")
        page.wait_for_function("document.querySelectorAll('#motion-select option').length > 0")
        page.frame_locator("#view").locator("canvas[data-engine]").wait_for()
        time.sleep(2.0)  # the viser client settles (and folds its side panel away)
        frame = next(f for f in page.frames if "/viser/" in f.url)
        # viser's "software WebGL" notice would cover the view; it is expected here.
        frame.add_style_tag(content=".mantine-Notifications-root { display: none !important; }")
        sid = page.get_attribute("#session-id", "title")
        motion = next(v for v, t in page.eval_on_selector_all(
            "#motion-select option", "els => els.map(e => [e.value, e.textContent])") if t.split(" · ")[0] == args.motion)  # fmt: skip
        page.eval_on_selector(
            "#speed", "(el, v) => { el.value = v; el.dispatchEvent(new Event('input', {bubbles: true})); }", args.speed
        )
        time.sleep(0.5)
        zoom_view(page, args.zoom)
        page.select_option("#motion-select", motion)  # a fallen session starts over on the new motion
        page.wait_for_function(f"document.getElementById('motion-name').textContent === {json.dumps(args.motion)}")
        time.sleep(1.0)
        if get_json(f"{url}api/sessions/{sid}")["motion_time"] > 0.3:  # it was still running: switched live
            page.click("#reset")
        # Pause through the API: while the software-rendered view animates, the page is slow to click.
        deadline = time.time() + args.pause_at / args.speed + 60
        while time.time() < deadline:
            st = get_json(f"{url}api/sessions/{sid}")
            if st["motion_time"] >= args.pause_at or st["status"] != "running":
                break
            time.sleep(0.02)
        st = post_json(f"{url}api/sessions/{sid}/control", {"action": "pause"})
        print(f"paused at motion time {st['motion_time']:.2f} s ({st['status']})")
        page.wait_for_function("document.getElementById('status').textContent.includes('paused')")
        time.sleep(args.wait)  # the software renderer draws the paused scene
        png = page.screenshot()
        browser.close()
    out.write_bytes(small_png(png, MAX_BYTES))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default=None, help="policy file (default: policies/, else a generated test policy)")
    p.add_argument("--motion", default="arm_circles", help="shipped motion to play")
    p.add_argument("--speed", type=float, default=None, help="playback speed (default 1, 0.1 for the test policy)")
    p.add_argument("--pause-at", type=float, default=None,
                   help="motion time (s) of the shot (default 10, 1.0 for the test policy)")  # fmt: skip
    p.add_argument("--wait", type=float, default=4.0, help="seconds for the paused view to render")
    p.add_argument(
        "--zoom",
        type=int,
        default=0,
        help="mouse-wheel steps to zoom the 3D view in (the page's first view frames the robot)",
    )
    p.add_argument("--width", type=int, default=1280)
    p.add_argument("--height", type=int, default=800)
    p.add_argument("--out", default="docs/img/playground.png")
    args = p.parse_args()
    args.generated = False
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        policies = policies_folder(args, Path(tmp))
        args.speed = args.speed or (0.1 if args.generated else 1.0)
        args.pause_at = args.pause_at or (0.8 if args.generated else 10.0)
        proc, url = start_server(policies, Path(tmp) / "data")
        try:
            shoot(url, args, out)
        finally:
            stop_process(proc, 15.0)
    print(f"wrote {out} ({out.stat().st_size // 1024} KiB)")


if __name__ == "__main__":
    main()
