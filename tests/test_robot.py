"""The built-in G1 against the reference models, presets, export and validation of external MJCF."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest
from conftest import shared_path

from gmt_play.cli import main
from gmt_play.robot import JOINTS_23, JOINTS_29, ModelOptions, RobotModelError, build_mjcf, get_preset, load_robot

REFERENCES = {"g1_23dof": ("robots", "g1_gmt", "g1.xml"), "g1_29dof": ("robots", "g1_mjlab", "g1.xml")}


@pytest.mark.parametrize("variant", sorted(REFERENCES))
def test_fidelity_against_reference_model(variant):
    """1000 random in-limit configurations: every shared body within 1 mm; mass within 0.5 %; ranges equal."""
    ours = load_robot(variant)
    ref = load_robot(variant, shared_path(*REFERENCES[variant]))
    np.testing.assert_array_equal(ours.joint_ranges, ref.joint_ranges)
    assert abs(ours.model.body_mass.sum() - ref.model.body_mass.sum()) / ref.model.body_mass.sum() < 0.005
    names = [ours.model.body(i).name for i in range(1, ours.model.nbody)]
    shared = [n for n in names if mujoco.mj_name2id(ref.model, mujoco.mjtObj.mjOBJ_BODY, n) >= 0]
    assert len(shared) >= 28, shared  # every link of the kinematic tree
    ia = np.array([ours.body_id(n) for n in shared])
    ib = np.array([ref.body_id(n) for n in shared])
    da, db = mujoco.MjData(ours.model), mujoco.MjData(ref.model)
    rng = np.random.default_rng(0)
    lo, hi = ours.joint_ranges.T
    worst = 0.0
    for _ in range(1000):
        q = rng.uniform(lo, hi)
        root_quat = rng.normal(size=4)
        root_quat /= np.linalg.norm(root_quat)
        root_pos = rng.normal(size=3)
        ours.set_qpos(da, root_pos, root_quat, q)
        ref.set_qpos(db, root_pos, root_quat, q)
        mujoco.mj_kinematics(ours.model, da)
        mujoco.mj_kinematics(ref.model, db)
        worst = max(worst, float(np.linalg.norm(da.xpos[ia] - db.xpos[ib], axis=1).max()))
        # Key bodies too (the reference models carry no head/hand sites; same offsets apply).
        np.testing.assert_allclose(ours.key_body_positions(da), ref.key_body_positions(db), atol=1e-3)
    assert worst < 1e-3, f"max body position difference {worst * 1000:.3f} mm"


def test_variants_share_one_tree(robot23, robot29):
    assert robot23.joint_names == JOINTS_23 and robot29.joint_names == JOINTS_29
    assert robot23.model.nu == 23 and robot29.model.nu == 29
    # Wrists are rigid in the 23-DoF variant but the bodies are still there.
    assert robot23.body_id("left_wrist_yaw_link") > 0
    assert abs(robot23.model.body_mass.sum() - robot29.model.body_mass.sum()) < 1e-9


def test_collision_is_primitive_only_and_feet_have_several_geoms(robot23):
    m = robot23.model
    collide = np.nonzero((m.geom_contype != 0) | (m.geom_conaffinity != 0))[0]
    assert all(m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH for g in collide)
    for foot in ("left_ankle_roll_link", "right_ankle_roll_link"):
        n = sum(1 for g in collide if m.geom_bodyid[g] == robot23.body_id(foot))
        assert n >= 4


def test_standing_on_home_pose_touches_ground_without_penetration(robot23):
    m = robot23.model
    data = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, data, m.key("home").id)
    mujoco.mj_kinematics(m, data)
    from gmt_play.motion.kinematics import lowest_geom_z

    geoms = np.nonzero((m.geom_group == 3) & (m.geom_bodyid > 0))[0]
    # The default (knees bent) pose at pelvis 0.793 m puts the soles at most a few cm off the ground.
    assert -0.06 < lowest_geom_z(m, data, geoms) < 0.06


def test_self_collision_switch():
    off = mujoco.MjModel.from_xml_string(build_mjcf(ModelOptions(self_collision=False)))
    on = mujoco.MjModel.from_xml_string(build_mjcf(ModelOptions(self_collision=True)))
    robot_geoms = lambda m: np.nonzero((m.geom_bodyid > 0) & (m.geom_contype > 0))[0]  # noqa: E731
    g_off, g_on = robot_geoms(off)[0], robot_geoms(on)[0]
    # Two robot geoms collide only if contype of one matches conaffinity of the other.
    assert off.geom_contype[g_off] & off.geom_conaffinity[g_off] == 0
    assert on.geom_contype[g_on] & on.geom_conaffinity[g_on] != 0
    assert on.nexclude > 0


def test_sensors_and_key_sites(robot23):
    m = robot23.model
    for s in ("imu_quat", "imu_ang_vel", "imu_lin_vel"):
        assert m.sensor(s).id >= 0
    assert m.site("imu_in_pelvis").id >= 0
    assert sum(1 for i in range(m.nsite) if m.site(i).name.startswith("key_")) == 9


def test_presets_match_reference_constants():
    gmt = get_preset("gmt")
    np.testing.assert_allclose(gmt.array("kp")[:6], [100, 100, 100, 150, 40, 40])
    np.testing.assert_allclose(gmt.array("torque_limit")[12:15], [88, 50, 50])
    assert gmt.physics_dt == 0.001 and gmt.decimation == 20
    mj = get_preset("mjlab")
    # mjlab's exported policy metadata: hip pitch kp 40.179, knee 99.098, wrist pitch 16.778.
    kp = dict(zip(mj.joint_names, mj.kp))
    assert kp["left_hip_pitch_joint"] == pytest.approx(40.179, abs=1e-3)
    assert kp["left_knee_joint"] == pytest.approx(99.098, abs=1e-3)
    assert kp["left_wrist_pitch_joint"] == pytest.approx(16.778, abs=1e-3)
    assert dict(zip(mj.joint_names, mj.action_scale))["left_wrist_yaw_joint"] == pytest.approx(0.0745, abs=1e-3)


def test_preset_array_reorders_by_name():
    gmt = get_preset("gmt")
    sub = gmt.array("kd", ("right_elbow_joint", "left_knee_joint"))
    np.testing.assert_allclose(sub, [5, 4])
    with pytest.raises(KeyError, match="wrist"):
        gmt.array("kp", ("left_wrist_roll_joint",))


@pytest.mark.parametrize("variant", ["g1_23dof", "g1_29dof"])
def test_export_loads_with_plain_mujoco(tmp_path, variant):
    out = tmp_path / "g1.xml"
    assert main(["robot", "export", "--variant", variant, str(out)]) == 0
    m = mujoco.MjModel.from_xml_path(str(out))
    assert m.nu == (23 if variant == "g1_23dof" else 29)


def test_export_with_meshes_is_self_contained(tmp_path):
    meshes = shared_path("robots", "g1_meshes")
    out = tmp_path / "elsewhere" / "g1.xml"
    assert main(["robot", "export", "--meshes", str(meshes), str(out)]) == 0
    m = mujoco.MjModel.from_xml_path(str(out))  # mesh paths are absolute, so loading from anywhere works
    assert m.nmesh > 20


def test_meshes_from_environment(monkeypatch):
    meshes = shared_path("robots", "g1_meshes")
    monkeypatch.setenv("GMT_PLAY_G1_MESHES", str(meshes))
    assert load_robot("g1_23dof").model.nmesh > 20
    monkeypatch.setenv("GMT_PLAY_G1_MESHES", "/nonexistent/meshes")
    with pytest.raises(FileNotFoundError, match="GMT_PLAY_G1_MESHES"):
        load_robot("g1_23dof")


def test_info_json(capsys):
    assert main(["robot", "info", "--variant", "g1_29dof", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert [j["name"] for j in info["joints"]] == list(JOINTS_29)
    assert len(info["key_bodies"]) == 9 and info["key_bodies"][-1]["name"] == "head"
    assert set(info["presets"]) == {"gmt", "mjlab"}
    assert 33.0 < info["total_mass"] < 33.7


def test_external_mjcf_is_validated(tmp_path):
    xml = build_mjcf(ModelOptions(variant="g1_23dof")).replace('name="left_knee_joint"', 'name="left_knee"')
    bad = tmp_path / "bad.xml"
    bad.write_text(xml)
    with pytest.raises(RobotModelError) as err:
        load_robot("g1_23dof", bad)
    assert "left_knee_joint" in str(err.value) and str(bad) in str(err.value)
    # A 29-DoF model offered as 23-DoF is fine (extra wrist joints stay at rest); the reverse is not.
    with pytest.raises(RobotModelError, match="missing joints"):
        from gmt_play.robot import wrap_model

        wrap_model(load_robot("g1_23dof").model, "g1_29dof", "built-in 23")
    with pytest.raises(FileNotFoundError):
        load_robot("g1_23dof", tmp_path / "nope.xml")


def test_external_gmt_model_loads():
    robot = load_robot("g1_23dof", shared_path(*REFERENCES["g1_23dof"]))
    assert robot.nj == 23 and robot.source.endswith("g1.xml")
