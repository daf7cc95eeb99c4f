"""Sim-to-sim runtime: real policies, failure detection, metrics with known answers, CLI outputs."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import shared_path
from runtime_helpers import FnPolicy, walking_motion

from gmt_play import quat
from gmt_play.cli import main
from gmt_play.metrics import step_errors
from gmt_play.motion.formats.native import write_native
from gmt_play.motion.library import MotionLib
from gmt_play.obs import GMT_OFFICIAL
from gmt_play.policy.config import from_preset
from gmt_play.policy.load import LoadedPolicy, PolicyMismatchError, load_policy
from gmt_play.sim.loop import Simulator, build_robot
from gmt_play.sim.options import SimOptions
from gmt_play.sim.reference import LibReference

MJLAB_POLICY = ("data", "policies", "mjlab_B_Fence1", "B_Fence1.onnx")


def gmt_loaded(fn) -> LoadedPolicy:
    return LoadedPolicy(FnPolicy(fn, 2154), from_preset("gmt", "gmt-official"), GMT_OFFICIAL, "config")


def gmt_sim(fn, motion=None, **opts) -> Simulator:
    loaded = gmt_loaded(fn)
    robot = build_robot(loaded)
    ref = LibReference(MotionLib([motion or walking_motion()], robot))
    return Simulator(loaded, ref, robot, SimOptions(**opts))


def test_mjlab_policy_tracks_its_whole_clip_on_the_builtin_29dof_model():
    """The proof that physics, gains and observations are right: no fall over the whole clip."""
    loaded = load_policy(shared_path(*MJLAB_POLICY))
    assert loaded.kind == "mjlab" and loaded.config.robot_variant == "g1_29dof"
    from gmt_play.sim.setup import reference_for

    robot = build_robot(loaded)
    assert robot.source == "built-in"
    ref, _ = reference_for(loaded, robot, None)
    assert ref.num_frames == 1619
    sim = Simulator(loaded, ref, robot)
    ep = sim.run()
    assert not ep.failed, ep.reason
    assert ep.completion == 1.0
    q = ep.stack("qpos")[:, sim.qadr]
    err = np.abs(q - ep.stack("ref_dof_pos")).mean()
    assert err < 0.06, f"mean absolute joint error {err:.4f} rad"


def test_mjlab_policy_refuses_a_foreign_motion(tmp_path):
    loaded = load_policy(shared_path(*MJLAB_POLICY))
    from gmt_play.sim.setup import reference_for

    with pytest.raises(ValueError, match="carry their own motion"):
        reference_for(loaded, build_robot(loaded), "some.npz")


def standing_motion(seconds: float = 3.0, jump_at: float | None = None):
    """The default pose standing still; optionally the reference teleports 1 m forward at `jump_at`."""
    from gmt_play.motion import Motion
    from gmt_play.robot import get_preset

    n = int(seconds * 50) + 1
    root = np.tile([0.0, 0.0, 0.79], (n, 1))
    if jump_at is not None:
        root[int(jump_at * 50) :, 0] += 1.0
    default = get_preset("gmt").array("default_pos")
    return Motion(50.0, root, np.tile([1.0, 0, 0, 0], (n, 1)), np.tile(default, (n, 1)), name="stand")


def test_zero_action_policy_falls():
    # PD on the default pose has no balance: the G1 tips over within ~2 s (GMT's own g1.xml too).
    # Key bodies drift past 0.5 m before the torso passes 60 deg, so tracking is checked separately.
    ep = gmt_sim(lambda obs, t: np.zeros(23), motion=standing_motion(), check_tracking=False).run()
    assert ep.failed and ep.reason.startswith("fall"), ep.reason
    assert 0.2 < ep.completion < 1.0


def test_tracking_failure_is_detected_before_a_fall():
    from gmt_play.metrics import FailureRule

    world = FailureRule(key_body_frame="global")
    ep = gmt_sim(lambda obs, t: np.zeros(23), motion=standing_motion(jump_at=0.4), failure=world).run()
    assert ep.failed and ep.reason.startswith("tracking"), ep.reason
    assert len(ep.records) == pytest.approx(0.4 / 0.02 + 1, abs=2)
    # The default rule measures key bodies as E_mpkpe does (root-relative): a global jump of the
    # reference is drift, not a tracking failure.
    ep = gmt_sim(lambda obs, t: np.zeros(23), motion=standing_motion(jump_at=0.4)).run()
    assert len(ep.records) > 0.4 / 0.02 + 10, ep.reason
    with pytest.raises(ValueError, match="key_body_frame must be 'local' or 'global'"):
        FailureRule(key_body_frame="world")


def test_random_policy_falls():
    rng = np.random.default_rng(0)
    sim = gmt_sim(lambda obs, t: rng.normal(scale=4.0, size=23), motion=standing_motion(), check_tracking=False)
    ep = sim.run()
    assert ep.failed and ep.reason.startswith("fall"), ep.reason


def test_injected_nan_ends_the_episode_cleanly():
    sim = gmt_sim(lambda obs, t: np.full(23, np.nan) if t >= 10 else np.zeros(23))
    ep = sim.run()
    assert ep.failed and ep.reason.startswith("diverged"), ep.reason
    assert len(ep.records) == 11


def test_start_pose_on_reference_without_penetration():
    motion = walking_motion()
    motion = motion.copy(root_pos=motion.root_pos - [0, 0, 0.2])  # asks for the feet 20 cm underground
    sim = gmt_sim(lambda obs, t: np.zeros(23), motion=motion)
    from gmt_play.motion.kinematics import lowest_geom_z

    assert lowest_geom_z(sim.model, sim.data, sim._collision_geoms) > -1e-6
    np.testing.assert_allclose(sim.data.qpos[sim.qadr], motion.joint_pos[0], atol=1e-9)


def test_metrics_on_known_offsets():
    s = 50
    rng = np.random.default_rng(0)
    ref_key = rng.normal(size=(s, 9, 3))
    root = np.zeros((s, 3))
    yaw = rng.uniform(-np.pi, np.pi, size=s)
    q = quat.from_euler_xyz(0 * yaw, 0 * yaw, yaw)
    offset = np.array([0.03, 0.04, 0.0])  # 50 mm, applied in each step's heading frame
    robot_key = ref_key + quat.rotate(np.broadcast_to(q[:, None], (s, 9, 4)), np.broadcast_to(offset, (s, 9, 3)))
    e = step_errors(
        robot_key, ref_key, root, root, q, q,
        robot_joints=np.full((s, 23), 0.1), ref_joints=np.zeros((s, 23)),
        robot_lin_vel=np.tile([0.3, 0.4, 0.0], (s, 1)), ref_lin_vel=np.zeros((s, 3)),
        robot_yaw_rate=np.full(s, 0.5), ref_yaw_rate=np.full(s, 0.2),
    )  # fmt: skip
    np.testing.assert_allclose(e.E_mpkpe, 50.0, atol=1e-9)
    np.testing.assert_allclose(e.global_mpkpe, 50.0, atol=1e-9)
    np.testing.assert_allclose(e.E_mpjpe, 0.1)
    np.testing.assert_allclose(e.E_vel, 0.5, atol=1e-12)
    np.testing.assert_allclose(e.E_yaw_vel, 0.3)
    # a whole-body shift of the robot (root and key bodies) changes only the global error
    shifted = step_errors(
        robot_key + 1.0, ref_key, root + 1.0, root, q, q, np.zeros((s, 23)), np.zeros((s, 23)),
        np.zeros((s, 3)), np.zeros((s, 3)), np.zeros(s), np.zeros(s),
    )  # fmt: skip
    np.testing.assert_allclose(shifted.E_mpkpe, 50.0, atol=1e-9)
    world_offset = quat.rotate(q, np.broadcast_to(offset, (s, 3))) + 1.0
    np.testing.assert_allclose(shifted.global_mpkpe, np.linalg.norm(world_offset, axis=-1) * 1000, rtol=1e-9)


def _torchscript_mlp(path, n_in, n_out):
    import torch

    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(n_in, 64), torch.nn.ELU(), torch.nn.Linear(64, n_out))
    with torch.no_grad():
        net[2].weight.mul_(0.01)
        net[2].bias.zero_()
    torch.jit.script(net).save(str(path))
    return net


def test_torchscript_2154_to_23_runs_end_to_end(tmp_path):
    pol = tmp_path / "student.pt"
    _torchscript_mlp(pol, 2154, 23)
    motion = tmp_path / "glide.npz"
    write_native(walking_motion(seconds=1.0, speed=0.1), motion)
    dump = tmp_path / "dump.npz"
    rc = main(
        [
            "play",
            "--policy",
            str(pol),
            "--config",
            "gmt",
            "--motion",
            str(motion),
            "--duration",
            "0.5",
            "--dump",
            str(dump),
        ]
    )
    assert rc == 0
    d = np.load(dump)
    assert set(d.files) == {
        "time",
        "motion_time",
        "qpos",
        "qvel",
        "imu_quat",
        "imu_gyro",
        "obs",
        "action",
        "ref_dof_pos",
        "joint_names",
    }
    assert d["obs"].shape == (25, 2154) and d["action"].shape == (25, 23) and d["qpos"].shape == (25, 30)
    assert d["imu_quat"].shape == (25, 4) and list(d["joint_names"])[0] == "left_hip_pitch_joint"


def test_torchscript_wrong_size_is_explained(tmp_path):
    pol = tmp_path / "wrong.pt"
    _torchscript_mlp(pol, 100, 23)
    with pytest.raises(PolicyMismatchError, match=r"gmt-official: mimic\[20 x 30\]\(600\)"):
        load_policy(pol, config="gmt")


def _onnx_mlp(path, n_in, n_out, experts=0):
    import torch

    class Net(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.body = torch.nn.Linear(n_in, n_out)
            self.gate = torch.nn.Linear(n_in, max(experts, 1))

        def forward(self, obs):
            return self.body(obs) * 0.0, torch.softmax(self.gate(obs), dim=-1)

    torch.onnx.export(
        Net(), torch.zeros(1, n_in), str(path), input_names=["obs"], output_names=["actions", "gating"], dynamo=False
    )


def test_own_onnx_metadata_runs_without_flags(tmp_path):
    from gmt_play.policy.metadata import write_metadata

    pol = tmp_path / "moe.onnx"
    _onnx_mlp(pol, 2154, 23, experts=3)
    cfg = from_preset("gmt", "gmt-official")
    cfg.gating_output = "gating"
    write_metadata(pol, cfg, GMT_OFFICIAL)
    loaded = load_policy(pol)
    assert loaded.kind == "gmt-play" and loaded.spec == GMT_OFFICIAL
    out = loaded.policy(np.zeros(2154, dtype=np.float32))
    assert out.actions.shape == (23,) and out.gating.shape == (3,)
    assert out.gating.sum() == pytest.approx(1.0, abs=1e-6)


def test_onnx_without_metadata_needs_a_config(tmp_path):
    pol = tmp_path / "bare.onnx"
    _onnx_mlp(pol, 160, 29)
    with pytest.raises(PolicyMismatchError, match="no gmt-play or mjlab metadata"):
        load_policy(pol)
    with pytest.raises(PolicyMismatchError, match="the file takes 160 values, spec 'gmt-official' builds 2154"):
        load_policy(pol, config="gmt")


def test_policy_config_file(tmp_path):
    pol = tmp_path / "bare.onnx"
    _onnx_mlp(pol, 2154, 23)
    cfg = tmp_path / "policy.toml"
    cfg.write_text('base = "gmt"\nname = "mine"\naction_scale = 0.25\n')
    loaded = load_policy(pol, config=str(cfg))
    assert loaded.config.action_scale == [0.25] * 23 and loaded.config.name == "mine"
    cfg.write_text('base = "gmt"\nkp = [1, 2]\n')
    with pytest.raises(ValueError, match="field 'kp': expected 23 values"):
        load_policy(pol, config=str(cfg))


@pytest.mark.slow
def test_play_record_and_eval_reports(tmp_path):
    pol = tmp_path / "student.pt"
    _torchscript_mlp(pol, 2154, 23)
    clips = []
    for i, speed in enumerate((0.05, 0.1)):
        clips.append(tmp_path / f"clip{i}.npz")
        write_native(walking_motion(seconds=1.0, speed=speed).copy(name=f"clip{i}"), clips[-1])
    rrd = tmp_path / "run.rrd"
    assert main(["play", "--policy", str(pol), "--config", "gmt", "--motion", str(clips[0]), "--record", str(rrd)]) == 0
    assert rrd.stat().st_size > 1000
    out = tmp_path / "eval"
    rc = main(["eval", "--policy", str(pol), "--config", "gmt", "--motions", *map(str, clips), "--out", str(out),
               "--workers", "2", "--sweep", "friction=0.5:1.0:2"])  # fmt: skip
    assert rc == 0
    report = json.loads((out / "report.json").read_text())
    assert len(report["clips"]) == 2 + 2 * 2
    assert {"E_mpkpe", "E_mpjpe", "E_vel", "E_yaw_vel", "success", "completion"} <= set(report["aggregate"])
    assert set(report["settings"]) == {"default", "friction=0.5", "friction=1"}
    assert (out / "report.csv").read_text().count("\n") == 7
    html = (out / "report.html").read_text()
    plots = sorted(p.name for p in out.glob("report_plot_*.png"))  # beside report.html, not inlined
    assert "Top-percentile" in html and "data:image" not in html and "report_plot_top_percentile.png" in plots
    assert all(f"src='{p}'" in html for p in plots)


def test_motor_path_computes_the_same_pd_law_as_position_actuators():
    """GMT-style PD computed in Python before each mj_step == MuJoCo position actuators (kp, kv, force range)."""
    from gmt_play.robot import ModelOptions, load_robot

    loaded = gmt_loaded(lambda obs, t: 0.3 * np.sin(0.1 * t + np.arange(23)))
    motion = standing_motion(seconds=1.0)
    runs = []
    for actuators in ("position", "motor"):
        robot = load_robot("g1_23dof", options=ModelOptions(variant="g1_23dof", preset="gmt", actuators=actuators))
        sim = Simulator(loaded, LibReference(MotionLib([motion], robot)), robot, SimOptions(check_tracking=False))
        assert sim.position_mode == (actuators == "position")
        ep = sim.run(steps=25)
        runs.append(ep.stack("qpos"))
    np.testing.assert_allclose(runs[0], runs[1], atol=1e-8)


def test_gmt_reference_model_runs_through_the_motor_path():
    loaded = gmt_loaded(lambda obs, t: np.zeros(23))
    from gmt_play.robot import load_robot

    robot = load_robot("g1_23dof", shared_path("robots", "g1_gmt", "g1.xml"))
    sim = Simulator(loaded, LibReference(MotionLib([standing_motion(seconds=1.0)], robot)), robot)
    assert not sim.position_mode
    ep = sim.run()
    assert len(ep.records) > 10 and np.all(np.isfinite(ep.stack("qpos")))


def test_eval_takes_one_split_of_a_manifest_and_retargets_its_human_clips(tmp_path):
    from bvh_variants import format_bvh, mixamo_walk

    from gmt_play.evaluation.cli import expand_motions, expand_named
    from gmt_play.motion.io import load_motion

    for name in ("a", "b"):
        write_native(walking_motion(seconds=1.0).copy(name=name), tmp_path / f"{name}.npz")
    (tmp_path / "walk.bvh").write_text(format_bvh(mixamo_walk(seconds=1.0)))
    (tmp_path / "clips.toml").write_text(
        '[[clips]]\npath = "a.npz"\n\n[[clips]]\npath = "b.npz"\nsplit = "holdout"\n\n'
        '[[clips]]\npath = "walk.bvh"\nname = "human_walk"\nsplit = "train"\n'
    )
    manifest, out = str(tmp_path / "clips.toml"), tmp_path / "eval"
    assert expand_motions([manifest], "holdout") == [str(tmp_path / "b.npz")]
    with pytest.raises(ValueError, match=r"clips.toml: clip 'human_walk' \(walk.bvh\) is human motion"):
        expand_motions([manifest], "train")
    train = expand_motions([manifest], "train", str(out))
    assert train == [str(tmp_path / "a.npz"), str(out / "retargeted" / "human_walk.npz")]
    g1 = load_motion(train[1])
    assert g1.name == "human_walk" and g1.fps == 50.0 and g1.meta["retargeted_from"] == "walk.bvh"
    assert len(expand_motions([manifest], None, str(out))) == 3
    assert [n for _, n in expand_named([manifest], "train", str(out))] == ["a", "human_walk"]


def test_tilt_with_a_bending_reference_is_tracking_not_a_fall():
    from gmt_play.metrics import FailureRule, failure_reason

    def pitched(deg):
        return quat.from_euler_xyz(0.0, np.deg2rad(deg), 0.0)

    rule = FailureRule()
    assert failure_reason(0.7, pitched(70), 0.0, rule) == "fall: torso tilt beyond 60 deg"  # no reference known
    assert failure_reason(0.7, pitched(70), 0.0, rule, lambda: pitched(5)) == "fall: torso tilt beyond 60 deg"
    assert failure_reason(0.7, pitched(70), 0.0, rule, lambda: pitched(80)) is None  # bending with it
    assert failure_reason(0.7, pitched(105), 0.0, rule, lambda: pitched(80)) == (
        "fall: torso tilt beyond 100 deg (the reference's own 80 + 20)"
    )
    asked = []
    assert failure_reason(0.7, pitched(30), 0.0, rule, lambda: asked.append(1)) is None and not asked  # lazy

    import mujoco

    from gmt_play.motion import Motion
    from gmt_play.robot import get_preset

    # In the loop: a reference bent 75 deg forward from its first frame is not a fall at step 1.
    n = 151
    default = get_preset("gmt").array("default_pos")
    bent = Motion(50.0, np.tile([0.0, 0.0, 0.6], (n, 1)), np.tile(pitched(75), (n, 1)), np.tile(default, (n, 1)))
    sim = gmt_sim(lambda obs, t: np.zeros(23), motion=bent, check_tracking=False)
    sim.reset()
    rec = sim.step()
    assert sim.check(rec) is None
    upright = gmt_sim(lambda obs, t: np.zeros(23), motion=standing_motion(), check_tracking=False)
    upright.reset()
    upright.data.qpos[3:7] = pitched(75)  # the robot tilted, its reference upright: a fall
    mujoco.mj_forward(upright.model, upright.data)
    rec = upright.step()
    assert upright.check(rec) == "fall: torso tilt beyond 60 deg"
