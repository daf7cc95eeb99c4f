"""Criteria, thresholds and verdicts of `gmt-play check`.

A criterion maps one number (per clip, and over all clips) to pass / warn / fail against two bounds
from a TOML file (defaults: check_thresholds.toml beside this module; docs/validation.md).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

import numpy as np

DEFAULT_THRESHOLDS = Path(__file__).with_name("check_thresholds.toml")
SWEEPS = ("friction", "mass", "push", "delay", "motor", "kp", "kd", "noise")
VERDICTS = ("pass", "warn", "fail")


@dataclass(frozen=True)
class Criterion:
    key: str  # the thresholds table: "completion", "sweep.friction", ...
    title: str
    unit: str
    worse: str  # "higher": bigger values are worse; "lower": smaller values are worse
    over_clips: str  # how clips combine into the overall value: "mean" or "worst"
    group: str


CRITERIA: tuple[Criterion, ...] = (
    Criterion("completion", "completion", "share", "lower", "mean", "tracking"),
    Criterion("E_mpkpe", "E_mpkpe", "mm", "higher", "mean", "tracking"),
    Criterion("E_mpjpe", "E_mpjpe", "rad", "higher", "mean", "tracking"),
    Criterion("torque_peak", "torque peak / limit", "ratio", "higher", "worst", "motors"),
    Criterion("torque_limit_time", "time at torque limit", "share", "higher", "worst", "motors"),
    Criterion("joint_velocity", "joint velocity peak / limit", "ratio", "higher", "worst", "motors"),
    Criterion("joint_position_margin", "joint position margin", "rad", "lower", "worst", "motors"),
    Criterion("action_rate", "action rate", "rad/s", "higher", "worst", "smoothness"),
    Criterion("jerk", "joint jerk (RMS)", "rad/s³", "higher", "worst", "smoothness"),
    Criterion("foot_slip", "foot slip", "m/s", "higher", "worst", "contacts"),
    Criterion("contact_force_peak", "foot contact force peak", "body weights", "higher", "worst", "contacts"),
    Criterion("base_tilt_excess", "base tilt beyond reference", "deg", "higher", "worst", "contacts"),
    Criterion("sim2sim_completion_gap", "sim-to-sim completion gap", "share", "higher", "mean", "sim-to-sim"),
    Criterion("sim2sim_mpkpe_gap", "sim-to-sim E_mpkpe gap", "mm", "higher", "mean", "sim-to-sim"),
    *(Criterion(f"sweep.{s}", f"{s} sweep: lowest completion", "share", "lower", "mean", "robustness") for s in SWEEPS),
)
CRITERION = {c.key: c for c in CRITERIA}


@dataclass(frozen=True)
class Bounds:
    warn: float
    fail: float


def load_thresholds(path: str | Path | None = None) -> dict[str, Bounds]:
    """The defaults, with the tables or single bounds of `path` (a TOML file) over them."""
    table = _flatten(_read(DEFAULT_THRESHOLDS), DEFAULT_THRESHOLDS)
    if path is not None:
        table.update(_flatten(_read(Path(path)), Path(path), partial=True))
    out: dict[str, Bounds] = {}
    for key, fields_ in table.items():
        b = Bounds(float(fields_["warn"]), float(fields_["fail"]))
        worse = CRITERION[key].worse
        if (worse == "higher" and b.warn > b.fail) or (worse == "lower" and b.warn < b.fail):
            where = path or DEFAULT_THRESHOLDS
            side = "at most" if worse == "higher" else "at least"
            raise ValueError(
                f"{where}: [{key}]: warn ({b.warn:g}) must be {side} fail ({b.fail:g}): "
                f"{'bigger' if worse == 'higher' else 'smaller'} values are worse"
            )
        out[key] = b
    return out


def _read(path: Path) -> dict:
    if not path.is_file():
        raise FileNotFoundError(f"thresholds file {path} not found")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{path}: not valid TOML: {err}") from None


def _flatten(data: dict, path: Path, partial: bool = False) -> dict[str, dict]:
    """{criterion key: {warn, fail}}; every name checked against the known criteria and fields."""
    out: dict[str, dict] = {}
    for name, value in data.items():
        if name == "sweep" and isinstance(value, dict):
            for sweep, bounds in value.items():
                out[f"sweep.{sweep}"] = bounds
        else:
            out[name] = value
    defaults = _flatten(_read(DEFAULT_THRESHOLDS), DEFAULT_THRESHOLDS) if partial else {}
    for key, bounds in out.items():
        if key not in CRITERION:
            known = ", ".join(c.key for c in CRITERIA)
            raise ValueError(f"{path}: unknown criterion {key!r} (known: {known})")
        if not isinstance(bounds, dict):
            raise ValueError(f"{path}: [{key}] must be a table with warn and fail, got {bounds!r}")
        unknown = sorted(set(bounds) - {"warn", "fail"})
        if unknown:
            raise ValueError(f"{path}: [{key}]: unknown key {unknown[0]!r} (expected warn and fail)")
        for field_name, v in bounds.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"{path}: [{key}] {field_name}: expected a number, got {v!r}")
        merged = {**defaults.get(key, {}), **bounds}
        missing = sorted({"warn", "fail"} - set(merged))
        if missing:
            raise ValueError(f"{path}: [{key}]: missing {missing[0]!r}")
        out[key] = merged
    if not partial:
        absent = [c.key for c in CRITERIA if c.key not in out]
        if absent:
            raise ValueError(f"{path}: no thresholds for {absent}")
    return out


def judge(value: float, bounds: Bounds, worse: str) -> tuple[str, str]:
    """(verdict, the comparison that decided it). A missing value (NaN: the run gave no steps) fails."""
    if value is None or not math.isfinite(value):
        return "fail", "no value (the run produced no steps, or could not run)"
    v = f"{value:.4g}"
    if worse == "higher":
        if value > bounds.fail:
            return "fail", f"{v} > fail bound {bounds.fail:g}"
        if value > bounds.warn:
            return "warn", f"{v} > warn bound {bounds.warn:g} (≤ fail bound {bounds.fail:g})"
        return "pass", f"{v} ≤ warn bound {bounds.warn:g}"
    if value < bounds.fail:
        return "fail", f"{v} < fail bound {bounds.fail:g}"
    if value < bounds.warn:
        return "warn", f"{v} < warn bound {bounds.warn:g} (≥ fail bound {bounds.fail:g})"
    return "pass", f"{v} ≥ warn bound {bounds.warn:g}"


def verdicts(values: dict[str, float], thresholds: dict[str, Bounds]) -> list[dict]:
    """One row per criterion present in `values`: the value, both bounds, the verdict and why."""
    rows = []
    for c in CRITERIA:
        if c.key not in values:
            continue
        b = thresholds[c.key]
        verdict, reason = judge(values[c.key], b, c.worse)
        rows.append({"key": c.key, "title": c.title, "unit": c.unit, "group": c.group, "worse": c.worse,
                     "value": _num(values[c.key]), "warn": b.warn, "fail": b.fail, "verdict": verdict,
                     "reason": reason})  # fmt: skip
    return rows


def overall(rows: list[dict]) -> str:
    """fail if any criterion fails, else warn if any warns, else pass."""
    found = {r["verdict"] for r in rows}
    return "fail" if "fail" in found else "warn" if "warn" in found else "pass"


def over_clips(per_clip: list[dict[str, float]]) -> dict[str, float]:
    """The overall value of each criterion: the mean over clips, or the worst clip (criterion.over_clips).
    A clip without a value (NaN) makes a mean or worst value NaN: it cannot be judged as passing."""
    out: dict[str, float] = {}
    for c in CRITERIA:
        vals = [v.get(c.key) for v in per_clip if c.key in v]
        if not vals:
            continue
        arr = np.array([np.nan if x is None else float(x) for x in vals])
        if np.isnan(arr).any():
            out[c.key] = float("nan")
        elif c.over_clips == "mean":
            out[c.key] = float(arr.mean())
        else:
            out[c.key] = float(arr.max() if c.worse == "higher" else arr.min())
    return out


def _num(v) -> float | None:
    """JSON-safe: NaN becomes None."""
    return None if v is None or not math.isfinite(float(v)) else float(v)
