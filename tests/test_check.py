"""`gmt-play check`: verdicts against thresholds, every readiness metric against hand-computed values,
the runner's kp / kd / sensor-noise settings and per-physics-step probe, and the command end to end."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path

from gmt_play.evaluation import check_metrics as cm
from gmt_play.evaluation.check_verdict import (
    CRITERIA,
    Bounds,
    judge,
    load_thresholds,
    over_clips,
    overall,
    verdicts,
)

REPO = Path(__file__).resolve().parents[1]
POLICY = REPO / "policies" / "gmt_g1_default.onnx"
STAND = REPO / "motions" / "stand.npz"


def _needs_policy():
    if not POLICY.exists():
        pytest.skip(f"{POLICY} is not there")


# --- verdicts -----------------------------------------------------------------------------------


def _passing_values() -> dict[str, float]:
    """Criterion values well inside every default bound."""
    good = {"higher": -1.0, "lower": 2.0}
    values = {c.key: good[c.worse] for c in CRITERIA}
    values["completion"] = 1.0
    values.update({c.key: 1.0 for c in CRITERIA if c.key.startswith("sweep.")})
    return values


def test_the_verdict_flips_from_pass_to_fail_when_a_threshold_is_crossed():
    th = load_thresholds()
    values = _passing_values()
    assert overall(verdicts(values, th)) == "pass"
    b = th["torque_limit_time"]  # bigger is worse
    for value, expected in (
        (b.warn, "pass"),
        ((b.warn + b.fail) / 2, "warn"),
        (b.fail, "warn"),
        (b.fail * 1.01, "fail"),
    ):
        rows = verdicts({**values, "torque_limit_time": value}, th)
        row = next(r for r in rows if r["key"] == "torque_limit_time")
        assert row["verdict"] == expected, (value, row)
        assert overall(rows) == expected
        assert row["value"] == value and row["warn"] == b.warn and row["fail"] == b.fail
    c = th["completion"]  # smaller is worse
    assert judge(c.warn, c, "lower")[0] == "pass"
    assert judge((c.warn + c.fail) / 2, c, "lower")[0] == "warn"
    verdict, reason = judge(c.fail - 0.01, c, "lower")
    assert verdict == "fail" and f"{c.fail:g}" in reason and f"{c.fail - 0.01:.4g}" in reason
    rows = verdicts({**values, "completion": c.fail - 0.01, "jerk": th["jerk"].warn + 1.0}, th)
    assert overall(rows) == "fail"  # a fail outranks a warn
    assert overall(verdicts({**values, "jerk": th["jerk"].warn + 1.0}, th)) == "warn"


def test_a_missing_value_fails_and_spoils_the_clips_mean_and_worst():
    b = Bounds(warn=1.0, fail=2.0)
    assert judge(float("nan"), b, "higher")[0] == "fail"
    agg = over_clips([{"completion": 1.0, "jerk": 10.0}, {"completion": 0.5, "jerk": 30.0}])
    assert agg["completion"] == pytest.approx(0.75)  # mean over clips
    assert agg["jerk"] == 30.0  # the worst clip
    margin = over_clips([{"joint_position_margin": 0.3}, {"joint_position_margin": 0.1}])
    assert margin["joint_position_margin"] == 0.1  # smaller is worse: the smallest
    assert math.isnan(over_clips([{"jerk": 1.0}, {"jerk": float("nan")}])["jerk"])


def test_thresholds_override_single_bounds_and_reject_unknown_keys(tmp_path):
    good = tmp_path / "t.toml"
    good.write_text("[E_mpkpe]\nwarn = 30.0\n\n[sweep.push]\nfail = 0.2\n")
    th = load_thresholds(good)
    default = load_thresholds()
    assert th["E_mpkpe"] == Bounds(30.0, default["E_mpkpe"].fail)
    assert th["sweep.push"] == Bounds(default["sweep.push"].warn, 0.2)
    assert th["jerk"] == default["jerk"]
    for text, named in (
        ("[completion]\nwran = 1.0\n", "'wran'"),
        ("[torque_peek]\nwarn = 1.0\n", "'torque_peek'"),
        ("[sweep.gravity]\nwarn = 1.0\n", "'sweep.gravity'"),
        ("jerk = 3\n", "[jerk] must be a table"),
        ("[jerk]\nwarn = 'high'\n", "[jerk] warn: expected a number"),
        ("[jerk]\nwarn = 9000.0\n", "warn (9000) must be at most fail"),
    ):
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(ValueError) as err:
            load_thresholds(bad)
        assert named in str(err.value) and str(bad) in str(err.value)


# --- metrics on tiny hand-made trajectories -------------------------------------------------------


def test_torque_peak_and_time_at_limit():
    torque = np.array([[10.0, -5.0], [25.0, 1.0], [-30.0, 2.0]])
    peak, at_limit = cm.torque_stats(torque, np.array([30.0, 10.0]))
    np.testing.assert_allclose(peak, [1.0, 0.5])
    np.testing.assert_allclose(at_limit, [1 / 3, 0.0])  # |-30| >= 0.99 * 30 once in three samples


def test_joint_velocity_ratio_and_the_g1_velocity_limits():
    np.testing.assert_allclose(cm.velocity_ratio(np.array([[1.0, -2.0], [3.0, 0.5]]), np.array([6.0, 4.0])), [0.5, 0.5])
    assert cm.velocity_limit("left_knee_joint") == 20.0
    assert cm.velocity_limit("right_hip_roll_joint") == 20.0
    assert cm.velocity_limit("left_hip_pitch_joint") == 32.0
    assert cm.velocity_limit("waist_yaw_joint") == 32.0
    assert cm.velocity_limit("waist_pitch_joint") == 37.0
    assert cm.velocity_limit("right_ankle_roll_joint") == 37.0
    assert cm.velocity_limit("left_elbow_joint") == 37.0
    assert cm.velocity_limit("left_wrist_yaw_joint") == 22.0
    assert math.isnan(cm.velocity_limit("tail_joint"))


def test_joint_position_margin():
    q = np.array([[0.0, 0.5], [0.95, -0.2]])
    margin, near = cm.position_margin(q, np.array([[-1.0, 1.0], [-0.2, 0.6]]))
    np.testing.assert_allclose(margin, [0.05, 0.0])  # joint 1 touches its lower end at step 2
    np.testing.assert_allclose(near, [0.0, 0.5])
    beyond, _ = cm.position_margin(np.array([[1.02]]), np.array([[-1.0, 1.0]]))
    np.testing.assert_allclose(beyond, [-0.02])


def test_action_rate_and_jerk():
    target = np.array([[0.0, 0.0], [0.1, -0.2], [0.3, -0.2]])
    np.testing.assert_allclose(cm.action_rate(target, 0.02), [0.15 / 0.02, 0.1 / 0.02])
    v = np.array([[0.0], [1.0], [4.0], [9.0]])  # v = t², second differences 2
    np.testing.assert_allclose(cm.joint_jerk(v, 1.0), [2.0])
    np.testing.assert_allclose(cm.joint_jerk(v, 0.5), [8.0])
    v2 = np.array([[0.0], [1.0], [0.0], [1.0]])  # differences -2, +2: RMS 2 / dt²
    np.testing.assert_allclose(cm.joint_jerk(v2, 0.1), [200.0])
    assert np.isnan(cm.joint_jerk(v[:2], 1.0)).all() and np.isnan(cm.action_rate(target[:1], 0.02)).all()


def test_foot_slip_counts_only_feet_in_contact():
    speed = np.array([[0.1, 0.3], [0.2, 0.0], [0.4, 0.5]])
    contact = np.array([[1, 0], [1, 1], [0, 1]], dtype=bool)
    pooled, per_foot = cm.foot_slip(speed, contact)
    assert pooled == pytest.approx((0.1 + 0.2 + 0.0 + 0.5) / 4)
    np.testing.assert_allclose(per_foot, [0.15, 0.25])
    assert cm.foot_slip(speed, np.zeros_like(contact))[0] == 0.0


def test_contact_force_peak_in_body_weights():
    force = np.array([[100.0, 300.0], [654.0, 20.0]])
    np.testing.assert_allclose(cm.contact_force_peak(force, 327.0), [2.0, 300.0 / 327.0])
    peaks, window = cm.downsample_max(np.array([0.0, 5.0, 0.0, 0.0, 1.0, 0.0]), points=2)
    assert window == 3 and peaks.tolist() == [5.0, 1.0]  # a one-sample peak survives the thinning


def test_base_tilt_and_its_excess_over_the_reference():
    def about_x(deg):
        h = np.deg2rad(deg) / 2
        return [np.cos(h), np.sin(h), 0.0, 0.0]

    robot = np.array([about_x(0), about_x(30)])
    ref = np.array([about_x(5), about_x(10)])
    largest, excess = cm.tilt_excess(robot, ref)
    assert largest == pytest.approx(30.0)
    assert excess == pytest.approx(20.0)  # step 1: 0 - 5 = -5; step 2: 30 - 10


# --- runner additions: kp / kd / noise settings, the physics probe ---------------------------------


def test_kp_kd_and_noise_settings_reach_the_simulator():
    _needs_policy()
    from gmt_play.evaluation.runner import EvalJob, RunOptions, _job_policy, apply_setting, parse_sweep
    from gmt_play.policy.load import load_policy
    from gmt_play.sim.options import SimOptions

    base = SimOptions(friction=0.8)
    o = apply_setting(apply_setting(base, "kp", 0.8), "kd", 1.2)
    assert isinstance(o, RunOptions) and (o.kp_scale, o.kd_scale, o.friction) == (0.8, 1.2, 0.8)
    assert apply_setting(base, "noise", 2.0).sensor_noise == 2.0
    assert type(apply_setting(base, "mass", 1.0)) is SimOptions  # other settings as they were
    assert set(parse_sweep(["kp=0.8:1.2:3", "noise=0:2:2"])) == {"kp", "noise"}
    loaded = load_policy(POLICY)
    job = _job_policy(loaded, EvalJob(0, None, o, physics_dt=0.0005))
    np.testing.assert_allclose(job.config.kp, np.array(loaded.config.kp) * 0.8)
    np.testing.assert_allclose(job.config.kd, np.array(loaded.config.kd) * 1.2)
    assert job.config.physics_dt == 0.0005 and job.config.decimation == 2 * loaded.config.decimation
    assert loaded.config.kp != job.config.kp  # the worker's own policy is left as it was
    with pytest.raises(ValueError, match="does not divide"):
        _job_policy(loaded, EvalJob(0, None, base, physics_dt=0.003))


def test_sensor_noise_changes_the_observation_not_the_state():
    _needs_policy()
    from gmt_play.evaluation.runner import _simulator_class, apply_setting
    from gmt_play.sim.options import SimOptions
    from gmt_play.sim.setup import prepare

    plain, noisy = SimOptions(), apply_setting(SimOptions(), "noise", 1.0)
    recs = []
    for options in (plain, noisy):
        setup = prepare(str(POLICY), str(STAND))
        sim = _simulator_class(options)(setup.loaded, setup.reference, setup.robot, options)
        recs.append(sim.step())
    a, b = recs
    np.testing.assert_array_equal(a.qpos, b.qpos)  # the same start state...
    diff = np.abs(a.obs - b.obs)
    assert diff.max() > 0.0  # ...seen through noisy sensors
    assert _simulator_class(plain).__name__ == "Simulator"


def test_the_physics_probe_sees_every_physics_step_without_changing_the_run():
    _needs_policy()
    from gmt_play.evaluation.runner import PhysicsProbe
    from gmt_play.sim.options import SimOptions
    from gmt_play.sim.setup import make_simulator, prepare

    runs = []
    for probe_on in (False, True):
        sim = make_simulator(prepare(str(POLICY), str(STAND)), SimOptions(duration=0.2))
        if probe_on:
            with PhysicsProbe(sim) as probe:
                ep = sim.run(callback=probe.after_step)
        else:
            ep = sim.run()
        runs.append((sim, ep))
    (_, plain), (sim, ep) = runs
    np.testing.assert_array_equal(plain.stack("qpos"), ep.stack("qpos"))  # reading changes nothing
    arrays = probe.arrays()
    dec = sim.cfg.decimation
    assert arrays["torque"].shape == (len(ep.records) * dec, len(sim.qadr)) == arrays["qvel"].shape
    assert probe.force_per_physics_step and arrays["foot_force"].shape == (len(ep.records) * dec, 2)
    # The last physics step of each control period is the torque the record keeps.
    np.testing.assert_allclose(arrays["torque"][dec - 1 :: dec], ep.stack("torque"), atol=1e-9)
    # The first physics step of each period starts from the state the record saw.
    np.testing.assert_allclose(arrays["qvel"][::dec], ep.stack("qvel")[:, sim.vadr], atol=1e-12)
    weight = sim.model.body_mass.sum() * 9.81
    assert 0.8 * weight < arrays["foot_force"][-1].sum() < 1.2 * weight  # standing: the feet carry the robot


def test_the_probe_reads_foot_forces_per_control_step_on_a_model_without_such_sensors():
    """GMT's own g1.xml (torque motors, no accelerometer): MuJoCo computes no contact wrenches on its
    own there, so the probe asks for them once per policy step."""
    _needs_policy()
    from gmt_play.evaluation.check_metrics import analyse_clip
    from gmt_play.evaluation.runner import PhysicsProbe
    from gmt_play.sim.options import SimOptions
    from gmt_play.sim.setup import make_simulator, prepare

    xml = shared_path("robots", "g1_gmt", "g1.xml")
    sim = make_simulator(prepare(str(POLICY), str(STAND), robot_xml=str(xml)), SimOptions(duration=0.2))
    with PhysicsProbe(sim) as probe:
        ep = sim.run(callback=probe.after_step)
    arrays = probe.arrays()
    assert not probe.force_per_physics_step
    assert arrays["foot_force"].shape == (len(ep.records), 2)
    assert arrays["torque"].shape[0] == len(ep.records) * sim.cfg.decimation
    weight = sim.model.body_mass.sum() * 9.81
    assert 0.5 * weight < arrays["foot_force"][-1].sum() < 1.5 * weight
    out = analyse_clip(ep, sim, probe)
    assert out["sampling"]["contact_force_dt"] == sim.control_dt
    assert out["per_joint"]["torque_limit"][3] == 139.0  # left knee: the model's actuatorfrcrange


# --- models and the command line --------------------------------------------------------------------


def test_the_validation_model_collides_through_meshes():
    import mujoco

    from gmt_play.evaluation.check_models import describe_model, mesh_collision_mjcf

    meshes = shared_path("robots", "g1_meshes")
    model = mujoco.MjModel.from_xml_string(mesh_collision_mjcf("g1_23dof", "gmt", meshes))
    note = describe_model(model, "built-in, mesh collision")
    assert note.collision == "mesh" and note.mesh_geoms == note.collision_geoms > 20
    from gmt_play.robot import load_robot

    assert describe_model(load_robot("g1_23dof").model, "built-in").collision == "primitive"


def test_config_and_spec_flags_belong_to_the_policy_before_them():
    from gmt_play.cli import build_parser

    args = build_parser().parse_args(
        ["check", "--config", "gmt", "--policy", "a.onnx", "--policy", "b.pt", "--spec", "s.toml", "--out", "o"]
    )
    assert args.policy_entries == [
        {"policy": "a.onnx", "config": "gmt", "spec": None},
        {"policy": "b.pt", "config": None, "spec": "s.toml"},
    ]
    with pytest.raises(SystemExit):
        build_parser().parse_args(["check", "--policy", "a", "--config", "x", "--config", "y", "--out", "o"])


def test_sweep_values_follow_the_flags():
    from gmt_play.evaluation.check_cli import SWEEP_RANGES, sweep_values, validation_step

    assert list(sweep_values("all", 2, [])) == list(SWEEP_RANGES)
    assert sweep_values("none", 2, []) == {}
    assert sweep_values("push,kp", 3, []) == {"push": [0.5, 0.75, 1.0], "kp": [0.8, 1.0, 1.2]}
    assert sweep_values("none", 2, ["mass=0:2:3"]) == {"mass": [0.0, 1.0, 2.0]}
    with pytest.raises(ValueError, match="'gravity'"):
        sweep_values("gravity", 2, [])
    assert validation_step(0.02, 0.001) == pytest.approx(0.001)
    assert validation_step(1 / 30, 0.001) == pytest.approx(1 / 30 / 34)  # the largest step <= 1 ms that divides


# --- end to end ----------------------------------------------------------------------------------


def _run_check(tmp_path: Path, *extra: str) -> tuple[subprocess.CompletedProcess, dict, str]:
    out = tmp_path / "check"
    cmd = [sys.executable, "-m", "gmt_play.cli", "check", *extra, "--motions", str(STAND), "--out", str(out),
           "--duration", "1.0", "--sweeps", "friction,kp,noise", "--sweep-points", "1"]  # fmt: skip
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=900)
    assert proc.returncode in (0, 1), proc.stderr[-3000:]

    def no_nan(token):
        raise AssertionError(f"check.json holds {token}: not valid JSON")

    report = json.loads((out / "check.json").read_text(), parse_constant=no_nan)
    page = (out / "check.html").read_text()
    return proc, report, page


@pytest.mark.slow
def test_check_runs_end_to_end_on_the_shipped_policy(tmp_path):
    _needs_policy()
    proc, report, page = _run_check(tmp_path, "--policy", str(POLICY), "--workers", "2")
    (p,) = report["policies"]
    assert p["overall"] in ("pass", "warn", "fail") and "ETA" in proc.stderr
    assert {r["key"] for r in p["criteria"]} == {c.key for c in CRITERIA if not c.key.startswith("sweep.")} | {
        "sweep.friction", "sweep.kp", "sweep.noise"
    }  # fmt: skip
    assert report["config"]["runs"] == 5  # nominal, validation, friction=0.3, kp=0.8, noise=1
    clip = p["clips"][0]
    assert clip["nominal"]["completion"] == 1.0 and clip["sampling"]["physics_steps"] == 1000
    assert 0.0 < clip["nominal"]["torque_peak"] <= 1.0 and clip["nominal"]["contact_force_peak"] > 0.3
    assert len(p["per_joint"]["joint_names"]) == 23 and len(p["per_joint"]["nominal"]["torque_peak"]) == 23
    out = tmp_path / "check"
    assert "base64" not in page and "<img" in page
    for name in ("check_sweeps.png", "check_joints.png", "check_sim2sim.png", "check_contacts.png"):
        assert f"src='{name}'" in page and (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert p["overall"].upper() in page and p["overall"].upper() in proc.stdout


@pytest.mark.slow
def test_two_identical_policies_give_identical_columns(tmp_path):
    _needs_policy()
    _, report, page = _run_check(tmp_path, "--policy", str(POLICY), "--policy", str(POLICY), "--workers", "1")
    a, b = report["policies"]
    comp = report["comparison"]["criteria"]
    assert len(comp) == len(a["criteria"]) > 10
    for row in comp:
        assert row["A"] == row["B"] and row["A_verdict"] == row["B_verdict"], row
    assert a["side_by_side"] == b["side_by_side"] and a["per_joint"] == b["per_joint"]
    assert "A verdict" in page and "B verdict" in page
