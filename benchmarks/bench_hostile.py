"""Hostile input and faults against a real `gmt-play serve`: what each refusal costs the server.

    .venv/bin/python benchmarks/bench_hostile.py [--no-faults] [--window 10] [--json]

Starts `gmt-play serve` (a subprocess with its own data folder, the zero-action MoE test policy)
and sends the hostile files and requests of tests/test_fuzz_faults.py (zip bomb, 10^12-frame
header, pickle bombs, forged arrays, lying BVH/CSV, path-like names, policy configs naming
/etc/passwd, oversized bodies): status, wall time, and the API process's memory growth (its peak
resident set during the request over the level before it). The baseline, measured in the same run,
is a valid upload of the same size as the zip bomb and a small one.

Then (unless --no-faults) four simulated sessions, one of them faulted in turn (its policy raises,
its process is killed, or frozen as a hung worker is): the other three's real-time factor in a window before and
during each fault. The tests (tests/test_fuzz_faults.py) assert the goals; this prints the numbers.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # the shared server harness and hostile-file builders


def _uploads(folder: Path, policies: Path) -> tuple[list, float]:
    from live_serve import Serve, baseline_cases, delete_uploads, hostile_cases, run_case

    onnx = (policies / "moe_test.onnx").read_bytes()
    cases = [*baseline_cases(), *hostile_cases(folder / "hostile", onnx)]
    with Serve(folder / "served-uploads", folder / "uploads.log", "--max-uploads", "50", policies=policies) as server:
        sid = server.session("none")
        rss = server.rss_mb()
        rows = []
        for case in cases:
            rows.append(run_case(server, sid, case))
            delete_uploads(server, sid)
        assert server.health()["status"] == "ok"
    return rows, rss


def _faults(folder: Path, policies: Path, window: float) -> dict:
    from live_serve import Serve, fault_case

    with Serve(folder / "served-faults", folder / "faults.log", "--max-sessions", "4", policies=policies) as server:
        ids = server.policy_ids()
        return fault_case(server, ids["moe_test"], ids["boom"], window=window)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-faults", action="store_true", help="only the hostile uploads")
    ap.add_argument("--window", type=float, default=10.0, help="seconds per real-time-factor window")
    ap.add_argument("--json", action="store_true", help="print JSON only")
    args = ap.parse_args()

    from live_serve import drop, json_rows, table
    from server_helpers import gating_policy, raising_policy

    log = (lambda *a: print(*a, file=sys.stderr, flush=True)) if args.json else print
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench-hostile-") as tmp:
        folder = Path(tmp)
        policies = folder / "policies"
        gating_policy(policies)
        raising_policy(policies)
        log("hostile uploads ...")
        rows, rss = _uploads(folder, policies)
        faults = None
        if not args.no_faults:
            log("four sessions, one faulted ...")
            faults = _faults(folder, policies, args.window)

    out = {"api_rss_mb": round(rss, 1), "uploads": json_rows(rows), "seconds": round(time.perf_counter() - t0, 1)}
    if faults is not None:
        out["faults"] = {
            name: {"observers_rtf_before": round(f["baseline"], 3), "observers_rtf_during": round(f["during"], 3),
                   "drop_percent": round(100 * drop(f), 1),
                   **{k: f[k] for k in ("status", "reason", "detail", "seconds", "play_status") if k in f}}
            for name, f in faults.items() if isinstance(f, dict) and "baseline" in f
        }  # fmt: skip
        out["faults"]["window_s"] = faults["window_s"]
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    print(f"\nAPI process resident set before the uploads: {rss:.0f} MB\n")
    print(table(rows))
    by_name = {r.name: r for r in rows}
    valid, bomb = by_name["valid_4_6_MB"], by_name["zip_bomb"]
    print(f"\nsame size: valid {valid.size / 1e6:.1f} MB upload {valid.seconds:.3f} s, +{valid.growth_mb:.0f} MB; "
          f"zip bomb {bomb.size / 1e6:.1f} MB refused in {bomb.seconds:.3f} s, +{bomb.growth_mb:.0f} MB")  # fmt: skip
    if faults is not None:
        print(
            f"\nobservers' real-time factor (3 simulated sessions, {faults['window_s']:g} s windows; the stopped "
            f"worker's {faults['window_s'] + 10:g} s, with its 10 s grace period):"
        )
        print(f"{'fault':<16} {'before':>7} {'during':>7} {'drop':>7}  faulted session")
        for name, f in out["faults"].items():
            if name == "window_s":
                continue
            what = f.get("reason") or f.get("detail") or f.get("status")
            print(f"{name:<16} {f['observers_rtf_before']:>7.3f} {f['observers_rtf_during']:>7.3f} "
                  f"{f['drop_percent']:>6.1f}%  {str(f.get('status'))}: {what}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
