"""Retargeting quality: self-collision bounds, planted feet, the source's own collisions and
skating, and the BVH variants users have (Mixamo names, z up, centimetres, 30/60/120 fps).

The synthetic tests (G1 clips relabelled as a human, a synthetic Mixamo walk) need nothing
outside the repository; the real-clip tests run every BVH and MDM file in ../shared and are
skipped when it is absent.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest
from bvh_variants import CMU_TO_MIXAMO, format_bvh, mixamo_walk, renamed, resampled, rescaled, z_up
from conftest import SHARED, shared_path
from test_retarget import load_shipped, robot_as_human

from gmt_play.motion.errors import MotionFormatError
from gmt_play.motion.ik import BodyJacobians
from gmt_play.retarget import bvh as bvh_mod
from gmt_play.retarget.collision import (
    all_contact_pairs,
    default_collision_pairs,
    pair_distances,
    robot_pairs,
    source_self_collision,
)
from gmt_play.retarget.formats import detect_human_format, load_human, read_bvh, read_mdm
from gmt_play.retarget.ik import ContactBounds, IKConfig, default_qpos, ik_model
from gmt_play.retarget.retarget import RetargetConfig, retarget, retarget_robot

# --- collision geometry and bounds ---------------------------------------------------------------


def _random_poses(robot, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = np.tile(default_qpos(robot), (n, 1))
    lo, hi = robot.joint_ranges.T
    q[:, robot.qpos_adr] = rng.uniform(lo, hi, size=(n, lo.size))
    return q


@pytest.mark.parametrize("variant", ["g1_23dof", "g1_29dof"])
def test_capsule_distances_match_mujoco(variant):
    robot = retarget_robot(variant)
    model, data = robot.model, mujoco.MjData(robot.model)
    pairs = robot_pairs(model, default_collision_pairs())
    fromto = np.zeros(6)
    for q in _random_poses(robot, 40):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        dist = pair_distances(model, data, pairs)[0]
        ref = [mujoco.mj_geomDistance(model, data, int(a), int(b), 10.0, fromto) for a, b in zip(pairs.g1, pairs.g2)]
        np.testing.assert_allclose(dist, ref, atol=1e-9)


def test_body_jacobians_match_mj_jac():
    robot = retarget_robot("g1_29dof")
    model, data = robot.model, mujoco.MjData(robot.model)
    data.qpos[:] = _random_poses(robot, 1, seed=3)[0]
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    bodies = np.arange(1, model.nbody)
    points = data.xpos[bodies] + np.random.default_rng(1).normal(0, 0.05, (bodies.size, 3))
    jac = BodyJacobians(model)
    got, rot = jac.points(data, bodies, points), jac.rotations(data, bodies)
    jp, jr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    for i, b in enumerate(bodies):
        mujoco.mj_jac(model, data, jp, jr, points[i], int(b))
        np.testing.assert_allclose(got[i], jp, atol=1e-12)
        np.testing.assert_allclose(rot[i], data.xmat[b].reshape(3, 3).T @ jr, atol=1e-12)
    jcom = np.zeros((3, model.nv))
    mujoco.mj_jacSubtreeCom(model, data, jcom, jac.root)
    assert np.abs(jcom).max() > 0.1  # a real Jacobian, not zeros on both sides
    np.testing.assert_allclose(jac.com(data), jcom, atol=1e-12)


def test_collision_rows_predict_the_distance_change():
    """G dq is minus the first-order change of each bounded distance (floor and pairs)."""
    robot = retarget_robot("g1_23dof")
    cfg = IKConfig(collision_detection=0.3)  # wide, so this pose has many bounded pairs
    model = ik_model(robot, cfg.collision_detection)
    data = mujoco.MjData(model)
    bounds = ContactBounds(model, cfg)
    data.qpos[:] = default_qpos(robot)
    data.qpos[2] = 0.76
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    g, gap = bounds.rows(data, BodyJacobians(model))
    geoms = data.contact.geom[: data.ncon].copy()
    kept = geoms[np.isfinite(bounds.margin[geoms[:, 0], geoms[:, 1]])]
    assert len(kept) == len(gap) > 10
    dist = gap + bounds.margin[kept[:, 0], kept[:, 1]]
    dq = np.random.default_rng(0).normal(0, 1e-4, model.nv)
    moved = mujoco.MjData(model)
    moved.qpos[:] = data.qpos
    mujoco.mj_integratePos(model, moved.qpos, dq, 1.0)
    mujoco.mj_kinematics(model, moved)
    fromto = np.zeros(6)
    pairs = [tuple(p) for p in kept.tolist()]
    checked = 0
    for row, pair, d0 in zip(g, pairs, dist):
        if pairs.count(pair) > 1:  # a capsule on the floor can touch it at both ends: two contacts
            continue
        assert abs(d0 - mujoco.mj_geomDistance(model, data, *pair, 1.0, fromto)) < 1e-9
        d1 = mujoco.mj_geomDistance(model, moved, *pair, 1.0, fromto)
        assert abs((d1 - d0) - (-row @ dq)) < 2e-6, pair
        checked += 1
    assert checked > 10


def test_default_pairs_cover_arms_trunk_and_legs():
    """Every checked pair between an arm and the trunk or a leg, between the arms, and between the
    legs is bounded: the IK keeps apart what the quality report counts."""
    model = retarget_robot("g1_23dof").model
    pairs = robot_pairs(model, default_collision_pairs())
    bounded = set(zip(pairs.g1.tolist(), pairs.g2.tolist()))
    assert bounded <= set(all_contact_pairs(model))

    def part(g: int) -> str:
        name = model.body(model.geom_bodyid[g]).name
        if any(k in name for k in ("shoulder", "elbow", "wrist")):
            return "arm:" + name.split("_")[0]
        if any(k in name for k in ("hip", "knee", "ankle")):
            return "leg:" + name.split("_")[0]
        return "trunk"

    for a, b in all_contact_pairs(model):
        kinds = {part(a).split(":")[0], part(b).split(":")[0]}
        sides_differ = part(a) != part(b)
        if ("arm" in kinds and kinds != {"arm"}) or (kinds in ({"arm"}, {"leg"}) and sides_differ):
            assert (a, b) in bounded, (model.body(model.geom_bodyid[a]).name, model.body(model.geom_bodyid[b]).name)


# --- the IK on synthetic sources -------------------------------------------------------------------


def _hands_into_the_body(human):
    """The source's wrists pushed halfway to the pelvis (inside the trunk) for a stretch of frames."""
    pos = human.positions.copy()
    idx = human.canonical
    frames = slice(20, 60)
    for side in ("left", "right"):
        w = idx[f"{side}_wrist"]
        pos[frames, w] = 0.5 * (pos[frames, w] + pos[frames, idx["pelvis"]])
    return dataclasses.replace(human, positions=pos)


def test_source_penetration_is_reported_and_the_robot_stays_clear():
    human = _hands_into_the_body(robot_as_human(load_shipped("stand")))
    motion, report = retarget(human, fps=50.0)
    assert report.extra["source_self_collision_frames"] >= 30  # the source asks for it ...
    assert report.self_collision_frames == 0  # ... the robot keeps its hands out
    assert report.penetration_mm < 1e-6 and report.max_limit_violation <= 1e-6
    assert motion.meta["source_self_collision_pairs"]
    # Off, the robot follows the source into itself: the bound is what keeps it out.
    off = dataclasses.replace(RetargetConfig().ik, avoid_self_collision=False)
    _, loose = retarget(human, fps=50.0, config=RetargetConfig(ik=off))
    assert loose.self_collision_frames > 10


def test_source_self_collision_of_a_clean_pose():
    human = robot_as_human(load_shipped("walk_forward"))
    roles = list(human.canonical)
    hit, pairs = source_self_collision(roles, human.positions[:, [human.canonical[r] for r in roles]])
    assert not hit.any(), pairs


def test_walk_feet_stay_planted_with_the_bounds_on(walk_retargeted):
    _, report = walk_retargeted
    assert report.foot_skating_mean_cm_s < 1.0
    assert report.self_collision_frames == 0 and report.penetration_mm < 1e-6


def test_sliding_source_foot_is_locked():
    """A source whose planted feet creep 2 cm/s (mocap drift): the robot's soles do not."""
    human = robot_as_human(load_shipped("step_in_place"))
    pos = human.positions.copy()
    drift = 0.02 * np.arange(human.num_frames) / human.fps  # m, along x, for the whole body
    pos[:, :, 0] += drift[:, None]
    slid = dataclasses.replace(human, positions=pos)
    _, report = retarget(slid, fps=50.0)
    assert report.foot_skating_mean_cm_s < 1.0, report.to_dict()
    assert report.self_collision_frames == 0


@pytest.fixture(scope="module")
def walk_retargeted():
    return retarget(robot_as_human(load_shipped("walk_forward")), dof=23, fps=50.0)


# --- BVH variants: a synthetic Mixamo walk ---------------------------------------------------------


def _write(tmp_path, name: str, data) -> str:
    path = tmp_path / name
    path.write_text(format_bvh(data))
    return path


@pytest.mark.parametrize("prefix", ["mixamorig:", "mixamorig1:", "mixamorig_", "Character1:", ""])
def test_mixamo_names_are_recognised(tmp_path, prefix):
    human = read_bvh(_write(tmp_path, "walk.bvh", mixamo_walk(prefix=prefix)))
    assert human.meta["skeleton"] == "mixamo" and human.meta["unit_source"].endswith("'cm' (0.860 m)")
    assert human.joint_names[human.canonical["left_knee"]] == prefix + "LeftLeg"
    assert human.joint_names[human.canonical["spine"]] == prefix + "Spine2"


def test_mixamo_variants_read_the_same_motion(tmp_path):
    """y up or z up, cm or m, 30 / 60 / 120 fps: the same joint positions at the same instants."""
    base = read_bvh(_write(tmp_path, "base.bvh", mixamo_walk(fps=30.0)))
    assert base.meta["up"] == "y" and base.fps == 30.0
    variants = {
        "z up": (mixamo_walk(fps=30.0), z_up, 1),
        "metres": (mixamo_walk(fps=30.0), lambda b: rescaled(b, 0.01), 1),
        "60 fps": (mixamo_walk(fps=60.0), lambda b: b, 2),
        "120 fps": (mixamo_walk(fps=120.0), lambda b: b, 4),
        "120 fps, z up, metres": (mixamo_walk(fps=120.0), lambda b: rescaled(z_up(b), 0.01), 4),
    }
    for name, (data, change, step) in variants.items():
        human = read_bvh(_write(tmp_path, "v.bvh", change(data)))
        assert human.fps == 30.0 * step, name
        np.testing.assert_allclose(human.positions[::step], base.positions, atol=1e-5, err_msg=name)
    assert read_bvh(_write(tmp_path, "z.bvh", z_up(mixamo_walk()))).meta["up"] == "z"


def test_mixamo_walk_retargets_cleanly(tmp_path):
    human = load_human(_write(tmp_path, "walk.bvh", mixamo_walk(fps=30.0, seconds=2.0)))
    motion, report = retarget(human, fps=50.0)
    assert motion.num_frames == 101 and np.isfinite(motion.joint_pos).all()
    assert report.self_collision_frames == 0 and report.penetration_mm < 1e-6
    assert report.max_limit_violation <= 1e-6
    assert report.extra["source_self_collision_frames"] == 0


def test_unsupported_bvh_variants_are_named(tmp_path):
    walk = mixamo_walk()
    # x up: the rest pose stands along +x.
    turned = dataclasses.replace(walk, offsets=walk.offsets[:, [1, 0, 2]] * [1.0, -1.0, 1.0])
    with pytest.raises(MotionFormatError) as err:
        read_bvh(_write(tmp_path, "xup.bvh", turned))
    assert err.value.field == "up" and "+x" in err.value.problem and "xup.bvh" in str(err.value)
    # A Mixamo export without toes: not recognised, and the message says what it lacks.
    keep = [i for i, n in enumerate(walk.joint_names) if "Toe" not in n]
    cols = np.concatenate([np.arange(c, c + len(walk.channels[i])) for i, c in enumerate(walk.columns()) if i in keep])
    no_toes = dataclasses.replace(
        walk, joint_names=[walk.joint_names[i] for i in keep], parents=[keep.index(walk.parents[i]) if walk.parents[i] >= 0 else -1 for i in keep],
        offsets=walk.offsets[keep], channels=[walk.channels[i] for i in keep], values=walk.values[:, cols],
    )  # fmt: skip
    with pytest.raises(MotionFormatError) as err:
        read_bvh(_write(tmp_path, "notoes.bvh", no_toes))
    assert err.value.field == "HIERARCHY" and "'mixamo'" in err.value.problem and "LeftToeBase" in err.value.problem
    # Two characters' namespaces in one file: a second Hips.
    names = list(walk.joint_names)
    names[-1] = "other:Hips"
    with pytest.raises(MotionFormatError, match="different namespaces") as err:
        read_bvh(_write(tmp_path, "two.bvh", dataclasses.replace(walk, joint_names=names)))
    assert err.value.field == "HIERARCHY"
    # A frame time no capture system has, and a scale channel.
    with pytest.raises(MotionFormatError) as err:
        read_bvh(_write(tmp_path, "fast.bvh", dataclasses.replace(walk, frame_time=1e-5)))
    assert err.value.field == "Frame Time" and "100000 fps" in err.value.problem
    text = format_bvh(walk).replace(
        "CHANNELS 3 Xrotation Zrotation Yrotation", "CHANNELS 3 Xrotation Zrotation Xscale", 1
    )
    (tmp_path / "scale.bvh").write_text(text)
    with pytest.raises(MotionFormatError, match="unknown channel 'Xscale'") as err:
        read_bvh(tmp_path / "scale.bvh")
    assert err.value.field.startswith("CHANNELS (line")


# --- real clips: every BVH and MDM file in ../shared ---------------------------------------------------

# The retargeter before self-collision bounds and foot locks (2026-12-19), 23 DoF, 50 fps: mean
# position error to the scaled targets, mm. The goal is to stay within 10 % of it.
BEFORE_POSITION_ERROR_MM = {
    "131_01.bvh": 22.26, "scaled_131_01.bvh": 22.26,
    "toolbox_results.npy:0": 19.27, "toolbox_results.npy:1": 23.20, "toolbox_results.npy:2": 28.96,
}  # fmt: skip


def _shared_clips() -> list[tuple[str, int | None]]:
    """(path relative to ../shared, MDM repetition) of every human clip there."""
    if not SHARED.exists():
        return [("data/human/bvh_cmu/131_01.bvh", None)]  # collected, then skipped by shared_path
    out: list[tuple[str, int | None]] = []
    for path in sorted(SHARED.glob("data/human/**/*.bvh")):
        out.append((str(path.relative_to(SHARED)), None))
    for path in sorted(SHARED.glob("data/human/**/*.npy")):
        if detect_human_format(path) == "mdm":
            reps = read_mdm(path).meta["num_repetitions"]
            out += [(str(path.relative_to(SHARED)), r) for r in range(reps)]
        else:  # HumanML3D joints
            out.append((str(path.relative_to(SHARED)), None))
    return out


@pytest.mark.parametrize(("rel", "repetition"), _shared_clips(), ids=lambda v: str(v))
def test_every_shared_clip_meets_the_goals(rel, repetition):
    path = shared_path(*rel.split("/"))
    options = {} if repetition is None else {"repetition": repetition}
    human = load_human(path, **options)
    motion, report = retarget(human, dof=23, fps=50.0)
    q = report.to_dict()
    assert q["self_collision_frames"] <= 0.01 * q["frames"], q
    assert q["foot_skating_mean_cm_s"] <= max(3.0, q["extra"]["source_foot_skating_cm_s"]), q
    assert q["max_limit_violation"] <= 1e-6 and q["penetration_mm"] < 1e-6, q
    key = path.name if repetition is None else f"{path.name}:{repetition}"
    if key in BEFORE_POSITION_ERROR_MM:
        assert q["position_error_mean_mm"] <= 1.1 * BEFORE_POSITION_ERROR_MM[key], q
    assert q["extra"]["source_self_collision_frames"] >= 0 and "source_self_collision_pairs" in motion.meta


@pytest.fixture(scope="module")
def cmu_raw():
    return bvh_mod.parse_bvh(shared_path("data", "human", "bvh_cmu", "131_01.bvh"))


def test_cmu_as_mixamo_z_up_centimetres_read_the_same(tmp_path, cmu_raw):
    original = read_bvh(cmu_raw.path)
    cm = rescaled(cmu_raw, original.meta["unit_m"] / 0.01)  # CMU units -> centimetres
    variant = z_up(renamed(cm, CMU_TO_MIXAMO, prefix="mixamorig:"))
    human = read_bvh(_write(tmp_path, "mixamo.bvh", variant))
    assert human.meta["skeleton"] == "mixamo" and human.meta["up"] == "z" and human.meta["unit_m"] == 0.01
    np.testing.assert_allclose(human.positions, original.positions, atol=1e-5)


def test_cmu_at_30_60_120_fps_retargets_alike(tmp_path, cmu_raw):
    """The 120 fps capture resampled to 60 and 30 fps gives the same clip (within what the lower
    rate loses) and keeps every goal."""
    motions = {}
    for step in (1, 2, 4):
        path = _write(tmp_path, f"cmu_{120 // step}.bvh", resampled(cmu_raw, step))
        human = read_bvh(path)
        assert human.fps == 120.0 / step
        motions[step], report = retarget(human, fps=50.0)
        assert report.self_collision_frames <= 0.01 * report.frames and report.penetration_mm < 1e-6
        assert report.foot_skating_mean_cm_s <= max(3.0, report.extra["source_foot_skating_cm_s"])
    n = min(m.num_frames for m in motions.values())
    for step in (2, 4):
        err = np.abs(motions[step].joint_pos[:n] - motions[1].joint_pos[:n]).mean()
        assert err < 0.05, (step, err)
