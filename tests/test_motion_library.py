"""MotionLib: batched queries, GMT-style velocities, key bodies by FK (against GMT's own pickles)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import shared_path
from runtime_helpers import walking_motion

from gmt_play import quat
from gmt_play.motion import Motion, concatenate, cut, resample, to_dof
from gmt_play.motion.library import MotionLib, finite_difference, reference_velocities, smooth
from gmt_play.robot import get_preset


def synthetic(fps=30.0, frames=90, name="synth", dof=23) -> Motion:
    t = np.arange(frames) / fps
    default = get_preset("gmt").array("default_pos")
    joints = np.tile(default, (frames, 1)) + 0.3 * np.sin(2 * np.pi * 0.5 * t)[:, None]
    if dof == 29:
        joints = to_dof(Motion(fps, np.zeros((frames, 3)), np.zeros((frames, 4)), joints), 29).joint_pos
    yaw = 0.4 * t  # constant turn rate
    return Motion(
        fps=fps,
        root_pos=np.stack([0.5 * t, 0.1 * t, 0.79 + 0 * t], axis=1),
        root_quat_wxyz=quat.from_euler_xyz(0 * t, 0 * t, yaw),
        joint_pos=joints,
        joint_set="g1_23dof" if dof == 23 else "g1_29dof",
        name=name,
    )


def test_smooth_is_zero_padded_same_length_moving_average():
    x = np.ones((30, 2))
    y = smooth(x, 19)
    assert y.shape == x.shape
    assert y[15, 0] == pytest.approx(1.0)  # interior: full window
    assert y[0, 0] == pytest.approx(10 / 19)  # edge: 9 zeros padded of 19


def test_finite_difference_repeats_last():
    x = np.arange(5.0)[:, None] ** 2
    d = finite_difference(x, 10.0)
    np.testing.assert_allclose(d[:, 0], [10, 30, 50, 70, 70])


def test_reference_velocities_recover_constant_rates():
    m = synthetic(frames=120)
    v = reference_velocities(m)
    mid = slice(20, 100)  # away from the zero-padded edges
    np.testing.assert_allclose(v["root_lin_vel"][mid], np.tile([0.5, 0.1, 0.0], (80, 1)), atol=1e-9)
    np.testing.assert_allclose(v["root_ang_vel"][mid], np.tile([0.0, 0.0, 0.4], (80, 1)), atol=1e-6)


def test_query_interpolates_between_frames(robot23):
    m = synthetic()
    lib = MotionLib([m], robot23, dtype=np.float64)
    t = np.array([0.5 / 30.0, 1.25 / 30.0])  # halfway between frames 0-1, quarter between 1-2
    s = lib.query(np.zeros(2, dtype=int), t)
    np.testing.assert_allclose(s.joint_pos[0], 0.5 * (m.joint_pos[0] + m.joint_pos[1]), atol=1e-12)
    np.testing.assert_allclose(s.root_pos[1], 0.75 * m.root_pos[1] + 0.25 * m.root_pos[2], atol=1e-12)
    expected_yaw = 0.4 * t
    np.testing.assert_allclose(quat.yaw(s.root_quat_wxyz), expected_yaw, atol=1e-9)
    # velocities come from the earlier frame, without blending
    np.testing.assert_allclose(s.joint_vel[1], lib.joint_vel[1])


def test_query_batched_shapes_loop_and_clamp(robot23):
    lib = MotionLib([synthetic(name="a"), synthetic(frames=61, name="b")], robot23)
    ids = np.array([0, 1, 1])
    times = np.array([0.0, 0.5, 10.0])[:, None] + 0.02 * np.arange(20)
    s = lib.query(ids, times)
    assert s.root_pos.shape == (3, 20, 3) and s.key_body_pos.shape == (3, 20, 9, 3)
    assert s.joint_pos.shape == (3, 20, 23)
    # clip b lasts 2.0 s: t = 10.0 loops to 0.0; clamped it stays at the last frame
    looped = lib.query(np.array([1]), np.array([10.0]))
    np.testing.assert_allclose(looped.root_pos[0], lib.motions[1].root_pos[0], atol=1e-5)
    clamped = lib.query(np.array([1]), np.array([10.0]), loop=False)
    np.testing.assert_allclose(clamped.root_pos[0], lib.motions[1].root_pos[-1], atol=1e-5)


def test_key_bodies_local_frame_is_heading_aligned(robot23):
    m = synthetic()
    lib = MotionLib([m], robot23, dtype=np.float64)
    s = lib.query(np.zeros(5, dtype=int), np.linspace(0, 2.5, 5))
    local = s.key_body_pos_local()
    # the head point sits above the root and in front of nothing: small x/y, positive z
    head = local[:, -1]
    assert np.all(head[:, 2] > 0.3) and np.all(np.abs(head[:, :2]) < 0.15)
    # rotating the whole clip about z changes world positions but not the local ones
    turned = m.copy(
        root_quat_wxyz=quat.mul(
            np.broadcast_to(quat.from_euler_xyz(0, 0, 1.0), m.root_quat_wxyz.shape), m.root_quat_wxyz
        ),
        root_pos=quat.rotate(np.broadcast_to(quat.from_euler_xyz(0, 0, 1.0), (m.num_frames, 4)), m.root_pos),
    )
    s2 = MotionLib([turned], robot23, dtype=np.float64).query(np.zeros(5, dtype=int), np.linspace(0, 2.5, 5))
    np.testing.assert_allclose(s2.key_body_pos_local(), local, atol=1e-9)


def test_29_dof_clips_are_converted_for_a_23_dof_robot(robot23):
    lib = MotionLib([synthetic(dof=29)], robot23)
    assert lib.joint_pos.shape[1] == 23


def test_resample_cut_concatenate():
    m = synthetic(fps=30.0, frames=91)  # 3.0 s
    r = resample(m, 50.0)
    assert r.fps == 50.0 and r.num_frames == 151
    np.testing.assert_allclose(r.root_pos[50], m.root_pos[30], atol=1e-12)  # t = 1.0 s
    c = cut(m, 1.0, 2.0)
    assert c.num_frames == 31 and c.duration == pytest.approx(1.0)
    cat = concatenate([m, c])
    assert cat.num_frames == m.num_frames + c.num_frames
    # aligned: the second clip starts where the first ended (no root jump in x/y, same heading)
    np.testing.assert_allclose(cat.root_pos[m.num_frames, :2], m.root_pos[-1, :2], atol=1e-9)
    assert quat.yaw(cat.root_quat_wxyz[m.num_frames]) == pytest.approx(quat.yaw(m.root_quat_wxyz[-1]))


@pytest.mark.parametrize("clip", ["basic_walk", "squat", "walk_stand", "kick_walk"])
def test_fk_matches_local_body_pos_in_gmt_pickles(robot23, clip):
    """Forward kinematics of the built-in model agrees with GMT's stored body positions (< 3 cm)."""
    from gmt_play.motion.io import load_motion

    m = load_motion(shared_path("data", "motions", "gmt", f"{clip}.pkl"))
    assert m.body_pos is not None and m.body_names is not None
    from gmt_play.motion.kinematics import body_positions

    shared = [n for n in m.body_names if n in {robot23.model.body(i).name for i in range(1, robot23.model.nbody)}]
    assert len(shared) >= 25
    ours = body_positions(robot23, m, shared)
    theirs = m.body_pos[:, [m.body_names.index(n) for n in shared]]
    err = np.linalg.norm(ours - theirs, axis=-1)
    assert err.max() < 0.03, f"max FK difference {err.max() * 1000:.1f} mm"


def test_reuse_buffers_give_the_same_values(robot23):
    lib = MotionLib([synthetic(name="a"), synthetic(frames=61, name="b")], robot23)
    ids = np.array([0, 1, 0, 1])
    times = np.array([0.1, 0.7, 1.3, 1.9])[:, None] + 0.02 * np.arange(5)
    fresh = lib.query(ids, times)
    reused = lib.query(ids, times, reuse=True)
    for field in ("root_pos", "root_quat_wxyz", "joint_pos", "joint_vel", "key_body_pos"):
        np.testing.assert_array_equal(getattr(fresh, field), getattr(reused, field))


def test_manifest_clip_names_are_unique(tmp_path):
    from gmt_play.motion.dataset import load_dataset
    from gmt_play.motion.errors import MotionFormatError
    from gmt_play.motion.formats.native import write_native

    write_native(walking_motion(seconds=1.0), tmp_path / "a.npz")
    write_native(walking_motion(seconds=1.0), tmp_path / "b.npz")
    (tmp_path / "m.toml").write_text(
        '[[clips]]\npath = "a.npz"\nname = "walk"\n\n[[clips]]\npath = "b.npz"\nname = "walk"\n'
    )
    with pytest.raises(MotionFormatError, match=r"m.toml.*two clips are named 'walk'"):
        load_dataset(tmp_path / "m.toml")
