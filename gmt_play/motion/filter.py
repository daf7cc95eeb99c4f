"""GMT's rule-based data filter: flag clips a G1 cannot or should not track.

The paper's first curation step drops clips whose root roll or pitch exceeds a threshold or
whose root height is abnormal. The thresholds below are ours (the paper gives no numbers), set
for a G1 whose standing pelvis height is ~0.79 m and checked against real data: all 55 clips in
the reference set (GMT's 4 pickles, 50 g1-moves dances/karate) pass, their worst being
|roll| 1.00 rad, |pitch| 0.90 rad, pelvis 0.52-1.04 m, root speed 4.8 m/s.

  max_abs_roll 1.2 rad, max_abs_pitch 1.2 rad  (~69 deg: lying, crawling, cartwheels, flips)
  min_root_height 0.35 m    (just above the 0.3 m "fallen" line: seated or lying on the floor)
  max_root_height 1.1 m     (0.3 m above standing: jumping, or data standing on furniture/stairs)
  max_rise 0.3 m            (jump: root more than this above the clip's median height)
  max_root_speed 10 m/s     (frame-to-frame root motion faster than a sprint: a glitch or a cut)

Roll and pitch are the root quaternion's z-y-x Euler angles (yaw removed first), as GMT uses.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from gmt_play import quat
from gmt_play.motion.motion import Motion


@dataclass(frozen=True)
class FilterConfig:
    max_abs_roll: float = 1.2  # rad
    max_abs_pitch: float = 1.2  # rad
    min_root_height: float = 0.35  # m
    max_root_height: float = 1.1  # m
    max_rise: float = 0.3  # m above the clip's median root height
    max_root_speed: float = 10.0  # m/s between consecutive frames


@dataclass
class FilterVerdict:
    name: str
    source: str
    passed: bool
    reasons: list[str] = field(default_factory=list)
    stats: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


def _series(motion: Motion) -> dict[str, np.ndarray]:
    """Per-frame root roll, pitch, height and frame-to-frame speed."""
    roll, pitch, _ = quat.to_euler_xyz(quat.normalize(np.asarray(motion.root_quat_wxyz, dtype=np.float64)))
    pos = np.asarray(motion.root_pos, dtype=np.float64)
    speed = np.linalg.norm(np.diff(pos, axis=0), axis=1) * motion.fps if motion.num_frames > 1 else np.zeros(1)
    return {"roll": roll, "pitch": pitch, "z": pos[:, 2], "speed": speed}


def _stats(ser: dict[str, np.ndarray]) -> dict[str, float]:
    z = ser["z"]
    return {
        "max_abs_roll": float(np.abs(ser["roll"]).max()),
        "max_abs_pitch": float(np.abs(ser["pitch"]).max()),
        "min_root_height": float(z.min()),
        "median_root_height": float(np.median(z)),
        "max_root_height": float(z.max()),
        "max_rise": float(z.max() - np.median(z)),
        "max_root_speed": float(ser["speed"].max()),
    }


def clip_stats(motion: Motion) -> dict[str, float]:
    """The root quantities the rules look at."""
    return _stats(_series(motion))


def _when(mask: np.ndarray, fps: float) -> str:
    """'N frames (x%), first at t=..s' so a reviewer can find the spot."""
    idx = np.nonzero(mask)[0]
    return f"{idx.size} frames ({100.0 * idx.size / mask.size:.1f}%), first at t={idx[0] / fps:.2f} s"


def filter_motion(motion: Motion, config: FilterConfig = FilterConfig()) -> FilterVerdict:
    """Apply every rule; the verdict lists each one that fails (empty reasons: the clip passes)."""
    c = config
    ser = _series(motion)
    s = _stats(ser)
    roll, pitch, z = ser["roll"], ser["pitch"], ser["z"]
    reasons = []
    if s["max_abs_roll"] > c.max_abs_roll:
        reasons.append(
            f"root roll up to {s['max_abs_roll']:.2f} rad > {c.max_abs_roll:g}: {_when(np.abs(roll) > c.max_abs_roll, motion.fps)}"
        )
    if s["max_abs_pitch"] > c.max_abs_pitch:
        reasons.append(
            f"root pitch up to {s['max_abs_pitch']:.2f} rad > {c.max_abs_pitch:g}: {_when(np.abs(pitch) > c.max_abs_pitch, motion.fps)}"
        )
    if s["min_root_height"] < c.min_root_height:
        reasons.append(
            f"root too low: {s['min_root_height']:.3f} m < {c.min_root_height:g}: {_when(z < c.min_root_height, motion.fps)}"
        )
    if s["max_root_height"] > c.max_root_height:
        reasons.append(
            f"root too high: {s['max_root_height']:.3f} m > {c.max_root_height:g}: {_when(z > c.max_root_height, motion.fps)}"
        )
    if s["max_rise"] > c.max_rise:
        above = z - s["median_root_height"] > c.max_rise
        reasons.append(
            f"jumping: root rises {s['max_rise']:.3f} m above its median height (> {c.max_rise:g}): {_when(above, motion.fps)}"
        )
    if s["max_root_speed"] > c.max_root_speed:
        fast = ser["speed"] > c.max_root_speed
        reasons.append(
            f"root jumps between frames at {s['max_root_speed']:.1f} m/s > {c.max_root_speed:g}: {_when(fast, motion.fps)}"
        )
    return FilterVerdict(name=motion.name, source=motion.source, passed=not reasons, reasons=reasons, stats=s)


def filter_motions(motions: list[Motion], config: FilterConfig = FilterConfig()) -> list[FilterVerdict]:
    return [filter_motion(m, config) for m in motions]
