"""The expert atlas of a Mixture-of-Experts policy: which expert carries which kind of motion.

Each clip of a library is run once (the eval's jobs and workers); every policy step keeps its gating
vector (one weight per expert) and six motion features, three of the simulated robot and the same
three of the reference it tracks. From those this module computes, with numpy only:

- the mean gating of each clip (the eval report's per-clip `gating_mean`, to rounding),
- a 2-D PCA embedding of all per-step gating vectors (SVD of the centred steps),
- per expert: the share of steps where it is the argmax, the features' means on those steps, how far
  those means sit from the library's (in standard deviations), the correlation of its weight with
  each feature, and the clips it dominates most,
- per clip and expert, the moment the expert dominates most (a playground deep link).

`atlas_page.py` renders the result; `atlas_cli.py` is `gmt-play atlas`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, cast
from urllib.parse import quote

import numpy as np

if TYPE_CHECKING:
    from gmt_play.policy.onnx_policy import OnnxPolicy

# key -> (label, unit). Robot features come from the simulated state, ref_ ones from the reference motion.
FEATURES: dict[str, tuple[str, str]] = {
    "root_speed": ("root speed", "m/s"),
    "root_height": ("root height", "m"),
    "arm_activity": ("arm activity", "rad/s"),
    "ref_root_speed": ("reference root speed", "m/s"),
    "ref_root_height": ("reference root height", "m"),
    "ref_arm_activity": ("reference arm activity", "rad/s"),
}
ARM_JOINT_WORDS = ("shoulder", "elbow", "wrist")
TOP_CLIPS = 3  # clips listed per expert in the dominance table
POINT_BUDGET = 6000  # per-step points kept for the page over all clips (plots, not statistics)
POINTS_PER_CLIP = (40, 300)  # bounds on one clip's share of the budget


class NoGatingError(ValueError):
    """The policy has no gating output, so there are no experts to map."""


def arm_columns(joint_names) -> np.ndarray:
    """Indices of the arm joints (shoulders, elbows, wrists) in `joint_names`."""
    return np.array([i for i, n in enumerate(joint_names) if any(w in n for w in ARM_JOINT_WORDS)], dtype=np.intp)


def step_features(ep, sim) -> dict[str, np.ndarray]:
    """Per-step arrays of one episode: motion time, gating (T, K) and the FEATURES; {} without gating.

    Speeds are horizontal (the root's xy velocity in the world); arm activity is the mean absolute
    velocity of the arm joints: the robot's measured one, the reference's by finite differences."""
    if not ep.records or ep.records[0].gating is None:
        return {}
    qpos, qvel = ep.stack("qpos"), ep.stack("qvel")
    root_vel, ref_vel = ep.stack("root_lin_vel"), ep.stack("ref_lin_vel")
    ref_root = ep.stack("ref_root_pos")
    arm = arm_columns(sim.cfg.joint_names)
    n = len(ep.records)
    if len(arm):
        arm_activity = np.abs(qvel[:, sim.vadr[arm]]).mean(axis=1)
        ref_arm = ep.stack("ref_dof_pos")[:, arm]
        ref_arm_vel = np.gradient(ref_arm, sim.control_dt, axis=0) if n > 1 else np.zeros_like(ref_arm)
        ref_arm_activity = np.abs(ref_arm_vel).mean(axis=1)
    else:  # a robot without arm joints: the feature does not exist
        arm_activity = ref_arm_activity = np.full(n, np.nan)
    return {
        "time": ep.stack("motion_time").astype(np.float64),
        "gating": ep.stack("gating").astype(np.float32),
        "root_speed": np.hypot(root_vel[:, 0], root_vel[:, 1]),
        "root_height": qpos[:, 2].copy(),
        "arm_activity": arm_activity,
        "ref_root_speed": np.hypot(ref_vel[:, 0], ref_vel[:, 1]),
        "ref_root_height": ref_root[:, 2].copy(),
        "ref_arm_activity": ref_arm_activity,
    }


@dataclass
class ClipSteps:
    """One clip's per-step record: times (T,), gating (T, K) and each feature (T,)."""

    name: str
    time: np.ndarray
    gating: np.ndarray
    features: dict[str, np.ndarray]
    motion: str = ""  # the file it came from
    success: bool = True
    reason: str = ""
    completion: float = 1.0

    @property
    def steps(self) -> int:
        return len(self.time)


@dataclass
class Pca:
    coords: np.ndarray  # (N, 2)
    components: np.ndarray  # (2, K): unit directions in gating space
    explained: np.ndarray  # (2,): share of the total variance along each
    mean: np.ndarray  # (K,)


@dataclass
class ExpertRow:
    expert: int
    steps: int  # steps where it is the argmax
    share: float  # of all steps
    mean_weight: float  # over all steps
    weight_when_dominant: float  # its mean weight on the steps it is the argmax (NaN when never)
    feature_means: dict[str, float]  # on the steps it is the argmax (NaN when never)
    feature_z: dict[str, float]  # (mean when dominant - library mean) / library std
    correlation: dict[str, float]  # Pearson correlation of its weight with each feature, over all steps
    top_clips: list[tuple[str, float]] = field(default_factory=list)  # (clip, share of the clip's steps)
    # (clip, its mean weight there): where it weighs most, argmax or not (a collapsed gating has one argmax)
    top_weight_clips: list[tuple[str, float]] = field(default_factory=list)


@dataclass
class Peak:
    time: float  # seconds into the clip
    weight: float
    dominant: bool  # False: the expert is never the argmax in the clip; this is its highest weight


def pca_2d(x: np.ndarray) -> Pca:
    """The first two principal components of the rows of `x` (N, K), by SVD of the centred data.

    Each component's sign is fixed so that its largest-magnitude loading is positive (the same data
    gives the same picture). With fewer than two directions of variance the missing ones are zero."""
    x = np.asarray(x, dtype=np.float64)
    n, k = x.shape
    mean = x.mean(axis=0) if n else np.zeros(k)
    xc = x - mean
    comps, sv = np.zeros((2, k)), np.zeros(2)
    if n > 1 and k:
        _, s, vt = np.linalg.svd(xc, full_matrices=False)
        m = min(2, len(s))
        comps[:m], sv[:m] = vt[:m], s[:m]
        for i in range(m):
            if comps[i, np.argmax(np.abs(comps[i]))] < 0:
                comps[i] = -comps[i]
        total = float((xc * xc).sum())
        explained = sv**2 / total if total > 0 else np.zeros(2)
    else:
        explained = np.zeros(2)
    return Pca(coords=xc @ comps.T, components=comps, explained=explained, mean=mean)


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 2:
        return math.nan
    a, b = a[ok] - a[ok].mean(), b[ok] - b[ok].mean()
    den = math.sqrt(float(a @ a) * float(b @ b))
    return float(a @ b / den) if den > 0 else math.nan


def _nanmean(v: np.ndarray) -> float:
    v = v[np.isfinite(v)]
    return float(v.mean()) if len(v) else math.nan


def dominance(clips: list[ClipSteps], feature_keys=tuple(FEATURES)) -> list[ExpertRow]:
    """One row per expert over all steps of all clips (pooled: a long clip weighs by its steps)."""
    ran = [c for c in clips if c.steps]
    if not ran:
        return []
    g = np.concatenate([c.gating for c in ran]).astype(np.float64)
    k = g.shape[1]
    top = g.argmax(axis=1)
    feats = {f: np.concatenate([np.asarray(c.features[f], dtype=np.float64) for c in ran]) for f in feature_keys}
    lib_mean = {f: _nanmean(v) for f, v in feats.items()}
    lib_std = {f: float(np.nanstd(v)) if np.isfinite(v).any() else math.nan for f, v in feats.items()}
    clip_top = [np.bincount(c.gating.argmax(axis=1), minlength=k) / c.steps for c in ran]
    clip_mean = [np.asarray(c.gating, dtype=np.float64).mean(axis=0) for c in ran]
    rows = []
    for e in range(k):
        on = top == e
        means = {f: _nanmean(v[on]) for f, v in feats.items()}
        z = {
            f: (means[f] - lib_mean[f]) / lib_std[f] if lib_std[f] and np.isfinite(means[f]) else math.nan
            for f in feature_keys
        }
        ranked = sorted(((c.name, float(s[e])) for c, s in zip(ran, clip_top) if s[e] > 0), key=lambda t: -t[1])
        heavy = sorted(((c.name, float(m[e])) for c, m in zip(ran, clip_mean)), key=lambda t: -t[1])
        rows.append(
            ExpertRow(
                expert=e,
                steps=int(on.sum()),
                share=float(on.mean()),
                mean_weight=float(g[:, e].mean()),
                weight_when_dominant=float(g[on, e].mean()) if on.any() else math.nan,
                feature_means=means,
                feature_z=z,
                correlation={f: _corr(g[:, e], v) for f, v in feats.items()},
                top_clips=ranked[:TOP_CLIPS],
                top_weight_clips=heavy[:TOP_CLIPS],
            )
        )
    return rows


def peak_moments(clip: ClipSteps) -> list[Peak]:
    """Per expert, the step it dominates most: its highest weight among the steps where it is the
    argmax, or (never the argmax) its highest weight in the clip."""
    g = np.asarray(clip.gating, dtype=np.float64)
    top = g.argmax(axis=1)
    out = []
    for e in range(g.shape[1]):
        on = top == e
        w = np.where(on, g[:, e], -np.inf) if on.any() else g[:, e]
        i = int(np.argmax(w))
        out.append(Peak(time=float(clip.time[i]), weight=float(g[i, e]), dominant=bool(on.any())))
    return out


def deep_link(playground_url: str, clip: str, seconds: float) -> str:
    """`{playground_url}?motion={clip}&t={seconds}` (with `&` when the URL has a query already)."""
    sep = "&" if "?" in playground_url else "?"
    return f"{playground_url}{sep}motion={quote(clip, safe='')}&t={seconds:.2f}"


def sample_indices(steps: int, clips: int) -> np.ndarray:
    """Evenly spaced steps of one clip for the page's plots: the point budget shared among clips."""
    lo, hi = POINTS_PER_CLIP
    keep = max(lo, min(hi, POINT_BUDGET // max(clips, 1)))
    stride = max(1, math.ceil(steps / keep))
    return np.arange(0, steps, stride)


def _r(v, nd: int):
    """Rounded for JSON; NaN/inf as None (JSON has neither)."""
    if isinstance(v, np.ndarray):
        return [_r(float(x), nd) for x in v.ravel()] if v.ndim == 1 else [_r(row, nd) for row in v]
    v = float(v)
    return round(v, nd) if math.isfinite(v) else None


def build_atlas(
    clips: list[ClipSteps], policy: str, playground_url: str = "/", broken: list[dict] | None = None,
    config: dict | None = None,
) -> dict:  # fmt: skip
    """Everything the page shows, as one JSON-ready dict (statistics at full resolution, plotted
    per-step data at `sample_indices`)."""
    ran = [c for c in clips if c.steps]
    if not ran:
        raise ValueError("no clip produced a single policy step with gating; nothing to map")
    k = ran[0].gating.shape[1]
    for c in ran:
        if c.gating.ndim != 2 or c.gating.shape[1] != k:
            raise ValueError(f"clip {c.name!r}: gating has shape {c.gating.shape}, expected (steps, {k})")
    pca = pca_2d(np.concatenate([c.gating for c in ran]))
    offsets = np.cumsum([0] + [c.steps for c in ran])
    out_clips = []
    for ci, c in enumerate(ran):
        g = np.asarray(c.gating, dtype=np.float64)
        idx = sample_indices(c.steps, len(ran))
        xy = pca.coords[offsets[ci] : offsets[ci + 1]][idx]
        peaks = peak_moments(c)
        out_clips.append({
            "name": c.name,
            "motion": c.motion,
            "steps": c.steps,
            "duration": _r(c.time[-1] - c.time[0], 3),
            "success": bool(c.success),
            "reason": c.reason,
            "completion": _r(c.completion, 4),
            "gating_mean": [float(v) for v in g.mean(axis=0)],
            "gating_top_share": _r(np.bincount(g.argmax(axis=1), minlength=k) / c.steps, 4),
            "dominant": int(np.argmax(np.bincount(g.argmax(axis=1), minlength=k))),
            "feature_mean": {f: _r(_nanmean(np.asarray(c.features[f], dtype=np.float64)), 4) for f in FEATURES},
            "peaks": [
                {"t": _r(p.time, 2), "weight": _r(p.weight, 4), "dominant": p.dominant,
                 "link": deep_link(playground_url, c.name, p.time)}
                for p in peaks
            ],  # fmt: skip
            "series": {
                "t": _r(c.time[idx], 2),
                "gating": _r(g[idx].T, 3),  # (K, points): one row per expert
                "pca": _r(xy.T, 4),  # (2, points)
                **{f: _r(np.asarray(c.features[f])[idx], 3) for f in FEATURES},
            },
        })  # fmt: skip
    experts = []
    for row in dominance(ran):
        experts.append({
            "expert": row.expert,
            "steps": row.steps,
            "share": _r(row.share, 4),
            "mean_weight": _r(row.mean_weight, 4),
            "weight_when_dominant": _r(row.weight_when_dominant, 4),
            "feature_means": {f: _r(v, 4) for f, v in row.feature_means.items()},
            "feature_z": {f: _r(v, 3) for f, v in row.feature_z.items()},
            "correlation": {f: _r(v, 3) for f, v in row.correlation.items()},
            "top_clips": [
                {"clip": name, "share": _r(s, 4), "link": deep_link(playground_url, name, _peak_time(ran, name, row.expert))}
                for name, s in row.top_clips
            ],  # fmt: skip
            "top_weight_clips": [
                {"clip": name, "mean_weight": _r(w, 4), "link": deep_link(playground_url, name, _peak_time(ran, name, row.expert))}
                for name, w in row.top_weight_clips
            ],  # fmt: skip
        })  # fmt: skip
    total = int(offsets[-1])
    return {
        "policy": policy,
        "policy_name": Path(policy).stem,
        "experts": k,
        "steps": total,
        "playground_url": playground_url,
        "features": {f: {"label": lab, "unit": unit} for f, (lab, unit) in FEATURES.items()},
        "library_feature_mean": {
            f: _r(_nanmean(np.concatenate([np.asarray(c.features[f], dtype=np.float64) for c in ran])), 4)
            for f in FEATURES
        },
        "pca": {"explained": _r(pca.explained, 4), "components": _r(pca.components, 4), "mean": _r(pca.mean, 4)},
        "dominance": experts,
        "clips": out_clips,
        "not_run": broken or [],
        "config": config or {},
    }


def _peak_time(clips: list[ClipSteps], name: str, expert: int) -> float:
    clip = next(c for c in clips if c.name == name)
    return peak_moments(clip)[expert].time


def clips_from_results(results, names: list[str]) -> tuple[list[ClipSteps], list[dict]]:
    """ClipSteps from the runner's results (jobs with `steps=True`), named by `names` (job index);
    the clips that could not be run or gave no step, with why."""
    clips, broken = [], []
    for r in results:
        name = names[r.index] if r.index < len(names) else r.motion
        s = r.series.get("steps") if r.series else None
        if r.error or not s:
            why = r.error or ("no policy step" if not r.summary.get("steps") else "no gating output")
            broken.append({"clip": name, "motion": str(r.motion), "reason": why})
            continue
        clips.append(
            ClipSteps(
                name=name, time=s["time"], gating=s["gating"], features={f: s[f] for f in FEATURES},
                motion=str(r.motion), success=bool(r.summary.get("success")), reason=str(r.summary.get("reason", "")),
                completion=float(r.summary.get("completion", 0.0)),
            )
        )  # fmt: skip
    return clips, broken


def check_gating(policy: str, config: str | None = None, spec: str | None = None):
    """Load the policy and make sure it returns gating weights; NoGatingError names the file otherwise."""
    from gmt_play.policy.load import load_policy

    loaded = load_policy(policy, config, spec)
    pol = loaded.policy
    if hasattr(pol, "gating_name"):  # ONNX: the output is known without running the graph
        if cast("OnnxPolicy", pol).gating_name:
            return loaded
        outputs = getattr(pol, "output_names", [])
        raise NoGatingError(
            f"{policy}: the policy has no gating output (outputs: {outputs}); gmt-play atlas needs a "
            "Mixture-of-Experts policy with one: an ONNX output of expert weights named by the file's metadata "
            "key 'gating_output' or by the policy config's gating_output field"
        )
    size = getattr(pol, "input_size", None)
    out = pol(np.zeros(size, dtype=np.float32)) if size else None
    if out is None or out.gating is None:
        raise NoGatingError(
            f"{policy}: the policy returns no gating weights; gmt-play atlas needs a Mixture-of-Experts policy "
            "(a TorchScript module returning (actions, gating))"
        )
    return loaded
