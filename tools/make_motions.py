"""Build the shipped motions (motions/*.npz + motions/manifest.toml) with gmt_play's own tools.

Every clip is a set of keyframed targets (feet, pelvis, CoM, hands, posture) turned into joint
angles by per-frame IK on the built-in 23-DoF G1 (see gmt_play/motion/synth.py). Run from the
repository root:

    .venv/bin/python tools/make_motions.py            # all clips
    .venv/bin/python tools/make_motions.py wave squat # some of them

It prints a quality table and exits non-zero when a clip fails its checks (nothing is written
for a failing clip).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from gmt_play.motion.formats.native import write_native
from gmt_play.motion.synth import (
    ClipSpec,
    FootPose,
    HandTarget,
    Oscillation,
    Quality,
    Step,
    Track,
    assess,
    constant,
    default_feet,
    default_site,
    problems,
    synth_robot,
    synthesize,
)
from gmt_play.robot.g1_data import JOINTS_23
from gmt_play.robot.robot import Robot

ROOT = Path(__file__).resolve().parents[1]
STAND_HEIGHT = 0.77  # pelvis height of the standing clips: the default pose, knees a touch more bent


def joints(**offsets: float) -> tuple[float, ...]:
    """A 23-vector of joint offsets from keyword names (`left_elbow=0.3` -> left_elbow_joint)."""
    out = [0.0] * len(JOINTS_23)
    for name, value in offsets.items():
        out[JOINTS_23.index(f"{name}_joint")] = value
    return tuple(out)


def stand(robot: Robot) -> ClipSpec:
    # Breathing: the pelvis rises and falls a few mm at 0.25 Hz with the shoulders; the body sways
    # a centimetre over the feet at an unrelated slow rate, as quiet standing does.
    breath = 0.25
    return ClipSpec(
        name="stand",
        description="Quiet standing for 4.5 s with slight breathing and postural sway.",
        duration=4.5,
        feet=default_feet(robot),
        pelvis_height=Track(((0.0, (STAND_HEIGHT,)),), (Oscillation((0.004,), breath, ramp=0.8),)),
        com_offset=Track(
            ((0.0, (0.0, 0.0)),),
            (Oscillation((0.0, 0.008), 0.2, ramp=0.8), Oscillation((0.005, 0.0), 0.13, phase=1.0, ramp=0.8)),
        ),
        posture=Track(
            ((0.0, joints()),),
            (Oscillation(joints(left_shoulder_pitch=0.03, right_shoulder_pitch=0.03, waist_pitch=-0.01), breath),),
        ),
    )


def _profile_track(keys: list[tuple[float, float]], low: tuple[float, ...], high: tuple[float, ...]) -> Track:
    """A track that moves between two values as a 0..1 keyframed profile."""
    lo, hi = np.array(low), np.array(high)
    return Track(tuple((t, tuple(lo + a * (hi - lo))) for t, a in keys))


def squat(robot: Robot) -> ClipSpec:
    # Two reps: 1.5 s down, a 0.5 s hold, 1.5 s up. The pelvis tilts forward and the arms reach
    # forward as it goes down; the CoM task keeps the body over the feet (the hips go back).
    depth = [(0.0, 0.0), (0.7, 0.0), (2.2, 1.0), (2.7, 1.0), (4.2, 0.0), (4.6, 0.0), (6.1, 1.0), (6.6, 1.0), (8.1, 0.0)]
    return ClipSpec(
        name="squat",
        description="Two slow squats down to a deep-ish squat (pelvis 0.52 m) and back, arms reaching forward.",
        duration=8.6,
        feet=default_feet(robot),
        pelvis_height=_profile_track(depth, (STAND_HEIGHT,), (0.52,)),
        pelvis_rpy=_profile_track(depth, (0.0, 0.0, 0.0), (0.0, 0.45, 0.0)),
        posture=_profile_track(
            depth,
            joints(),
            joints(
                waist_pitch=-0.1,
                left_shoulder_pitch=-1.3,
                right_shoulder_pitch=-1.3,
                left_shoulder_roll=-0.25,
                right_shoulder_roll=0.25,
                left_elbow=-0.9,
                right_elbow=-0.9,
            ),
        ),
    )


def wave(robot: Robot) -> ClipSpec:
    # The right hand rises beside the head (upper arm out, forearm up), waves side to side at
    # 1.4 Hz for ~3 s, and comes back down.
    rest = default_site(robot, "key_right_hand", STAND_HEIGHT + 0.014)
    up = (0.10, -0.30, 1.25)
    hand = Track(
        ((0.0, tuple(rest)), (0.6, tuple(rest)), (1.6, up), (4.9, up), (6.0, tuple(rest))),
        (Oscillation((0.0, 0.07, 0.0), 1.4, start=1.6, end=4.9, ramp=0.4),),
    )
    arm_up = joints(right_shoulder_roll=-0.6, right_shoulder_yaw=0.3, right_elbow=-0.6, waist_roll=0.04)
    return ClipSpec(
        name="wave",
        description="Standing, the right hand waves above the shoulder for about 3 s.",
        duration=6.6,
        feet=default_feet(robot),
        pelvis_height=constant(STAND_HEIGHT),
        hands=(HandTarget("key_right_hand", hand),),
        posture=Track(((0.6, joints()), (1.6, arm_up), (4.9, arm_up), (6.0, joints()))),
    )


def arm_circles(robot: Robot) -> ClipSpec:
    # The arms rise sideways to shoulder height in joint space (posture keys), then the hand tasks
    # fade in and the hands draw 8 cm circles in the sagittal plane, forwards for ~2.5 s, then
    # backwards; the hand tasks fade out again before the arms come down.
    arms_out = joints(left_shoulder_roll=1.1, right_shoulder_roll=-1.1, left_elbow=0.2, right_elbow=0.2)
    r, f = 0.08, 0.8
    # x = r·cos, z = r·sin with a quarter-turn phase: the circle starts at its front point.
    fwd = (Oscillation((r, 0.0, 0.0), f, math.pi / 2, 1.8, 4.6), Oscillation((0.0, 0.0, r), f, 0.0, 1.8, 4.6))
    back = (Oscillation((r, 0.0, 0.0), f, math.pi / 2, 4.6, 7.4), Oscillation((0.0, 0.0, -r), f, 0.0, 4.6, 7.4))
    weight = Track(((1.2, (0.0,)), (1.6, (1.0,)), (7.5, (1.0,)), (7.9, (0.0,))))

    def hand(site: str) -> HandTarget:
        centre = tuple(default_site(robot, site, STAND_HEIGHT + 0.014, arms_out))
        return HandTarget(site, Track(((0.0, centre),), fwd + back), weight=weight)

    return ClipSpec(
        name="arm_circles",
        description="Standing, both arms out to the sides drawing circles, forwards then backwards.",
        duration=9.2,
        feet=default_feet(robot),
        pelvis_height=constant(STAND_HEIGHT),
        hands=(hand("key_left_hand"), hand("key_right_hand")),
        posture=Track(((0.2, joints()), (1.4, arms_out), (7.8, arms_out), (9.0, joints()))),
    )


def step_in_place(robot: Robot) -> ClipSpec:
    # Six alternating lifts (0.6 s swing, 8 cm clearance, 0.4 s with both feet down between
    # them); each foot lands where it took off. The CoM shifts over the stance foot first.
    left, right = default_feet(robot)
    steps = tuple(
        Step("left" if k % 2 == 0 else "right", 1.0 + k, 1.6 + k, left if k % 2 == 0 else right, 0.08) for k in range(6)
    )
    return ClipSpec(
        name="step_in_place",
        description="Stepping in place: six alternating 8 cm foot lifts, each foot returning to its spot.",
        duration=7.6,
        feet=(left, right),
        steps=steps,
        pelvis_height=constant(0.75),
        com_inset=0.07,
    )


def walk_forward(robot: Robot) -> ClipSpec:
    # Nine 0.6 s steps (0.42 s swing, 0.18 s double support) of 0.18 m: 0.3 m/s once under way.
    # The first step (left) starts from standing, the last one brings the feet together.
    left, right = default_feet(robot)
    length, period, swing = 0.18, 0.6, 0.42
    t0, n = 0.8, 9
    steps = []
    for k in range(n):
        foot = "left" if k % 2 == 0 else "right"
        base = left if foot == "left" else right
        x = base.x + length * min(k + 1, n - 1)
        steps.append(Step(foot, t0 + k * period, t0 + k * period + swing, FootPose(x, base.y), 0.06))
    end = t0 + (n - 1) * period + swing
    # Arms swing opposite to the legs at the gait frequency (one cycle per two steps): the right
    # arm is furthest forward (shoulder pitch < 0) when the left foot lands ahead, at t0 + swing.
    gait = 1.0 / (2 * period)
    phase = math.pi / 2 - 2 * math.pi * gait * swing
    arms = Oscillation(joints(left_shoulder_pitch=0.2, right_shoulder_pitch=-0.2), gait, phase, t0, end, ramp=period)
    return ClipSpec(
        name="walk_forward",
        description="A slow straight walk: nine 18 cm steps at 0.3 m/s, from standing to standing.",
        duration=end + 0.8,
        feet=(left, right),
        steps=tuple(steps),
        pelvis_height=constant(0.74),
        pelvis_rpy=constant(0.0, 0.04, 0.0),
        posture=Track(((0.0, joints()),), (arms,)),
        com_inset=0.07,
        com_smoothing=0.2,  # the body keeps moving over the stance foot instead of pausing on it
        balance="pelvis",  # a smoothly advancing pelvis (see synth's module doc)
    )


def turn_in_place(robot: Robot) -> ClipSpec:
    # Three 30° turns to the left, each a left step (the foot opens) then a right step (it
    # follows), pivoting about the point between the feet.
    left, right = default_feet(robot)
    pivot = np.array([(left.x + right.x) / 2, 0.0])
    steps = []
    for k in range(3):
        yaw = math.radians(30.0 * (k + 1))
        c, s = math.cos(yaw), math.sin(yaw)
        for j, (side, base) in enumerate((("left", left), ("right", right))):
            off = np.array([base.x - pivot[0], base.y])
            x, y = pivot + np.array([c * off[0] - s * off[1], s * off[0] + c * off[1]])
            start = 1.0 + 1.6 * k + 0.8 * j
            steps.append(Step(side, start, start + 0.5, FootPose(float(x), float(y), yaw), 0.06))
    return ClipSpec(
        name="turn_in_place",
        description="Turning 90 degrees to the left in place with six small steps.",
        duration=steps[-1].end + 0.8,
        feet=(left, right),
        steps=tuple(steps),
        pelvis_height=constant(0.75),
        com_inset=0.07,
    )


CLIPS: dict[str, Callable[[Robot], ClipSpec]] = {
    f.__name__: f for f in (stand, squat, wave, arm_circles, step_in_place, walk_forward, turn_in_place)
}


def manifest(specs: list[ClipSpec]) -> str:
    """A dataset manifest (the format `gmt_play.motion.dataset` reads), one description per clip.

    That format allows no per-clip description key, so each clip's one-line description is the
    comment above its entry; the same text is in the clip file's `description` field.
    """
    lines = [
        "# The shipped motions: made by tools/make_motions.py (keyframes + IK on the built-in",
        "# 23-DoF G1), described in README.md next to this file. Apache-2.0, made by gmt-play.",
        'name = "shipped"',
        'description = "gmt-play\'s own demo clips for the 23-DoF G1, made with its keyframe + IK tools"',
        'category = "shipped"',
    ]
    for spec in specs:
        lines += [
            "",
            f"# {spec.description}",
            "[[clips]]",
            f'path = "{spec.name}.npz"',
            f'name = "{spec.name}"',
            'category = "shipped"',
        ]
    return "\n".join(lines) + "\n"


def table(rows: list[Quality]) -> str:
    columns = [  # header, width, decimals, field
        ("lowest mm", 11, 3, "min_lowest_mm"),
        ("max low mm", 11, 3, "max_lowest_mm"),
        ("sole mm", 9, 3, "max_stance_sole_mm"),
        ("tilt mm", 9, 3, "max_stance_tilt_mm"),
        ("slip cm/s", 11, 4, "max_slip_cm_s"),
        ("margin deg", 12, 2, "joint_margin_deg"),
        ("qd rad/s", 10, 2, "max_joint_speed"),
        ("CoM err cm", 12, 2, "max_com_error_cm"),
        ("snap mm", 9, 3, "max_snap_mm"),
    ]
    head = f"{'clip':<15}{'dur s':>6}" + "".join(f"{h:>{w}}" for h, w, _, _ in columns)
    out = [head, "-" * len(head)]
    for q in rows:
        # round() then + 0.0 prints -0.000 (a -1e-17 residual) as 0.000
        cells = "".join(f"{round(getattr(q, f), d) + 0.0:>{w}.{d}f}" for _, w, d, f in columns)
        out.append(f"{q.name:<15}{q.duration:>6.2f}{cells}")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("clips", nargs="*", metavar="CLIP", help=f"clips to build (default: all of {', '.join(CLIPS)})")
    parser.add_argument("--out", type=Path, default=ROOT / "motions", help="output folder")
    args = parser.parse_args(argv)
    names = args.clips or list(CLIPS)
    unknown = sorted(set(names) - set(CLIPS))
    if unknown:
        parser.error(f"unknown clips {unknown}; known: {list(CLIPS)}")

    robot = synth_robot()
    rows, failures, written = [], [], []
    for name in names:
        start = time.perf_counter()
        spec = CLIPS[name](robot)
        motion, targets = synthesize(spec, robot)
        quality = assess(robot, motion, targets)
        rows.append(quality)
        bad = problems(quality)
        failures += bad
        if not bad:
            write_native(motion, args.out / f"{name}.npz")
            written.append(spec)
        print(f"{name}: {motion.num_frames} frames in {time.perf_counter() - start:.1f} s", file=sys.stderr)
    print(table(rows))
    if set(names) == set(CLIPS) and not failures:
        (args.out / "manifest.toml").write_text(manifest(written))
    for msg in failures:
        print("FAIL", msg, file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
