"""Atlas page benchmark: how long a 60-clip `gmt-play atlas` page takes to load in headless chromium.

Builds a 60-clip atlas of the shipped policy (or measures the one given with --atlas): the shipped
motions, then G1 clips from ../shared/data/motions (GMT's pickles, G1 Moves CSVs at 60 fps) when
that folder is there, else crops of the shipped motions under their own names. Every clip is capped
at --duration seconds: the page keeps at most 6000 // 60 = 100 steps per clip, which a 4 s clip
(200 steps) already fills, so longer clips make the same page.

The page is served from 127.0.0.1 at /atlas/<policy>/ (as the playground serves it) and loaded
--loads times, each in a fresh browser context (cold cache). Per load, from navigation start: the
load event's end, first (contentful) paint, and the moment the plots have been painted (the page's
`window.atlasPainted`, set one frame after its canvases are drawn); "ready" is the later of the load
event and the plots. Baseline in the same run and browser: a blank page from the same server.
Goal: ready < 2 s for the 60-clip atlas.

Usage: python benchmarks/bench_atlas.py [--atlas DIR] [--out DIR] [--clips 60] [--duration 4] [--workers 2]
       [--loads 7] [--json]
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import shutil
import statistics
import sys
import tempfile
import threading
import time
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED_MOTIONS = REPO.parent / "shared" / "data" / "motions"
POLICY = REPO / "policies" / "gmt_g1_default.onnx"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--use-gl=swiftshader", "--enable-unsafe-swiftshader"]  # fmt: skip
GOAL_MS = 2000.0

METRICS_JS = """() => { const n = performance.getEntriesByType('navigation')[0];
  const p = Object.fromEntries(performance.getEntriesByType('paint').map(e => [e.name, e.startTime]));
  return {load: n.loadEventEnd, dom: n.domContentLoadedEventEnd, response: n.responseEnd,
          first_paint: p['first-paint'] ?? null, fcp: p['first-contentful-paint'] ?? null,
          plots: window.atlasPainted ?? null, bytes: n.encodedBodySize}; }"""


def library(clips: int, work: Path) -> tuple[Path, str]:
    """A manifest of `clips` uniquely named clips, and where they came from."""
    from gmt_play.motion.dataset import load_dataset
    from gmt_play.motion.io import load_motion, save_motion
    from gmt_play.motion.motion import cut

    rows = [(e.path, e.name) for e in load_dataset(REPO / "motions")]
    source = f"{len(rows)} shipped motions"
    if SHARED_MOTIONS.is_dir():
        extra = [(p, f"gmt_{p.stem}") for p in sorted((SHARED_MOTIONS / "gmt").glob("*.pkl"))]
        extra += [(p, p.stem) for p in sorted((SHARED_MOTIONS / "g1_moves" / "csv").glob("*.csv"))]
        extra = extra[: max(0, clips - len(rows))]
        rows += extra
        source += f" + {len(extra)} G1 clips from {SHARED_MOTIONS}"
    if len(rows) < clips:  # crops of the shipped motions, each under its own name
        shipped = [(load_motion(p, name=n), n) for p, n in rows[:7]]
        crops = work / "crops"
        crops.mkdir(parents=True, exist_ok=True)
        made, k = 0, 0
        while len(rows) < clips:
            motion, name = shipped[k % len(shipped)]
            start = 0.5 * (1 + k // len(shipped))
            if start > max(m.duration for m, _ in shipped):
                raise SystemExit(f"bench_atlas: the shipped motions give only {len(rows)} clips; ask for fewer")
            if motion.duration - start >= 2.0:
                piece = cut(motion, start, motion.duration)
                path = save_motion(piece.copy(name=f"{name}_from_{start:g}s"), crops / f"{name}_from_{start:g}s.npz")
                rows.append((path, path.stem))
                made += 1
            k += 1
        source += f" + {made} crops of them"
    rows = rows[:clips]
    manifest = work / "library.json"
    manifest.write_text(json.dumps({"clips": [{"path": str(p), "name": n} for p, n in rows]}, indent=1))
    return manifest, source


def build(args, out: Path, work: Path) -> dict:
    from gmt_play.evaluation.atlas_cli import run_atlas
    from gmt_play.sim.options import SimOptions

    manifest, source = library(args.clips, work)  # the library's manifest (and crops) stay in `work`
    print(f"building a {args.clips}-clip atlas: {source}; {args.duration:g} s per clip, {args.workers} workers",
          file=sys.stderr)  # fmt: skip
    t0 = time.perf_counter()
    atlas = run_atlas(str(POLICY), [str(manifest)], out, fps=60.0, options=SimOptions(duration=args.duration),
                      workers=args.workers)  # fmt: skip
    return {"source": source, "build_s": time.perf_counter() - t0, "clips": len(atlas["clips"])}


class _Quiet(SimpleHTTPRequestHandler):
    def log_message(self, *a):  # the benchmark prints its own lines
        pass


def serve(root: Path) -> tuple[ThreadingHTTPServer, str]:
    server = ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(_Quiet, directory=str(root)))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, f"http://127.0.0.1:{server.server_address[1]}"


def measure(base: str, atlas_path: str, loads: int) -> dict:
    from playwright.sync_api import sync_playwright

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise SystemExit("bench_atlas: no chromium on PATH (apt-get install chromium)")
    out = {"atlas": [], "blank": []}
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)

        def load(url: str, plots: bool) -> dict:
            ctx = browser.new_context(viewport={"width": 1300, "height": 900})
            page = ctx.new_page()
            errors = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(url, wait_until="load")
            ready = "performance.getEntriesByType('navigation')[0].loadEventEnd > 0"
            page.wait_for_function(ready + (" && window.atlasPainted > 0" if plots else ""), timeout=60000)
            m = page.evaluate(METRICS_JS)
            ctx.close()
            if errors:
                raise SystemExit(f"bench_atlas: {url}: script errors: {errors}")
            m["ready"] = max(m["load"], m["plots"] or 0.0)
            return m

        load(f"{base}/blank.html", False)  # browser warm-up, not counted
        for i in range(loads):
            out["blank"].append(load(f"{base}/blank.html", False))
            out["atlas"].append(load(f"{base}/{atlas_path}", True))
            a = out["atlas"][-1]
            print(f"load {i + 1}/{loads}: ready {a['ready']:.0f} ms (load event {a['load']:.0f}, plots {a['plots']:.0f}, "
                  f"first paint {a['first_paint'] or float('nan'):.0f})", file=sys.stderr)  # fmt: skip
        browser.close()
    return out


def summary(runs: list[dict]) -> dict:
    keys = ("ready", "load", "plots", "first_paint", "fcp", "dom")
    res = {}
    for k in keys:
        vals = [r[k] for r in runs if r.get(k) is not None]
        if vals:
            res[k] = {"median_ms": statistics.median(vals), "min_ms": min(vals), "max_ms": max(vals)}
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--atlas", default=None, help="measure this atlas folder instead of building one")
    ap.add_argument("--out", default=None, help="where to build the atlas (default: a temporary folder)")
    ap.add_argument("--clips", type=int, default=60)
    ap.add_argument("--duration", type=float, default=4.0, help="seconds per clip when building")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--loads", type=int, default=7)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory(prefix="bench_atlas_") as tmp:
        tmp = Path(tmp)
        info: dict = {}
        if args.atlas:
            folder = Path(args.atlas).resolve()
        else:
            folder = Path(args.out).resolve() if args.out else tmp / "build" / "atlas"
            folder.parent.mkdir(parents=True, exist_ok=True)
            info = build(args, folder, tmp)
        atlas = json.loads((folder / "atlas.json").read_text())
        name = atlas["policy_name"]
        root = tmp / "www"
        (root / "atlas").mkdir(parents=True)
        (root / "atlas" / name).symlink_to(folder, target_is_directory=True)
        (root / "blank.html").write_text("<!doctype html><html><head><meta charset='utf-8'><title>blank</title></head>"
                                         "<body><p>blank</p></body></html>")  # fmt: skip
        server, base = serve(root)
        try:
            runs = measure(base, f"atlas/{name}/", args.loads)
        finally:
            server.shutdown()
        page_bytes = (folder / "index.html").stat().st_size
        points = sum(len(c["series"]["t"]) for c in atlas["clips"])
    result = {
        "atlas": str(folder) if args.atlas or args.out else "(temporary)",
        "clips": len(atlas["clips"]),
        "experts": atlas["experts"],
        "steps": atlas["steps"],
        "points_on_page": points,
        "index_html_bytes": page_bytes,
        "folder_bytes": sum(p.stat().st_size for p in folder.iterdir() if p.is_file()) if folder.exists() else None,
        "loads": args.loads,
        "atlas_page": summary(runs["atlas"]),
        "blank_page": summary(runs["blank"]),
        "goal_ms": GOAL_MS,
        "load_average": os.getloadavg(),
        **info,
    }
    result["goal_met"] = result["atlas_page"]["ready"]["max_ms"] < GOAL_MS
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    a, b = result["atlas_page"], result["blank_page"]
    print(f"atlas: {result['clips']} clips, {result['experts']} experts, {result['steps']} steps, "
          f"{points} points on the page, index.html {page_bytes / 1024:.0f} KiB"
          + (f"; built in {info['build_s']:.0f} s ({info['source']})" if info else ""))  # fmt: skip
    print(f"{'':24}{'median':>10}{'min':>10}{'max':>10}   (ms from navigation start, {args.loads} cold loads)")
    for label, key, s in (("atlas ready", "ready", a), ("atlas load event", "load", a), ("atlas plots painted", "plots", a),
                          ("atlas first paint", "first_paint", a), ("blank page load event", "load", b)):  # fmt: skip
        if key in s:
            v = s[key]
            print(f"{label:24}{v['median_ms']:10.0f}{v['min_ms']:10.0f}{v['max_ms']:10.0f}")
    print(
        f"goal: ready < {GOAL_MS:.0f} ms on every load: {'met' if result['goal_met'] else 'NOT met'} "
        f"(load average {result['load_average'][0]:.1f})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
