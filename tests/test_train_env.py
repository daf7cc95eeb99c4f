"""Training environment: determinism, reference-state init, rewards, terminations, randomisation,
Adaptive Sampling formulas, observation parity with the runtime, and the Ray runner."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from gmt_train.env import adaptive_sampling as adaptive
from gmt_train.env.config import EnvConfig, RandomizationConfig, RewardConfig
from gmt_train.env.rewards import compute_rewards
from gmt_train.env.tracking_env import TrackingEnv
from gmt_train.training_data import SHIPPED, load_training_motions

from gmt_play import quat
from gmt_play.motion.io import load_motion
from gmt_play.motion.library import MotionState
from gmt_play.obs import ObsBuilder, ObsContext
from gmt_play.obs.spec import HistoryGroup, ObsSpec, TermSpec
from gmt_play.obs.terms import TERMS
from gmt_play.robot.presets import get_preset

pytest.importorskip("tensordict", reason="training extras not installed: pip install -e '.[train]'")


@pytest.fixture(scope="module")
def motions():
    return [load_motion(SHIPPED.parent / f"{n}.npz") for n in ("stand", "walk_forward", "squat")]


def quiet(n=16, **kw) -> EnvConfig:
    return EnvConfig(num_envs=n, randomization=RandomizationConfig.off(), init_noise_joint=0.0,
                     init_noise_root_xy=0.0, **kw)  # fmt: skip


def test_shipped_dataset_loads_as_23_dof():
    ms = load_training_motions()
    assert len(ms) == 7 and all(m.joint_set == "g1_23dof" for m in ms)


def test_determinism_with_a_fixed_seed(motions):
    outs = []
    for _ in range(2):
        env = TrackingEnv(motions, EnvConfig(num_envs=8, seed=3))
        rng = np.random.default_rng(0)
        for _ in range(15):
            o, r, d, _ = env.step(torch.from_numpy(rng.normal(scale=0.5, size=(8, 23)).astype(np.float32)))
        outs.append((o["teacher"].numpy().copy(), o["student"].numpy().copy(), r.numpy().copy()))
    for a, b in zip(*outs):
        np.testing.assert_array_equal(a, b)
    other = TrackingEnv(motions, EnvConfig(num_envs=8, seed=4))
    assert not np.array_equal(other.get_observations()["teacher"].numpy(), outs[0][0])


def test_reset_puts_the_robot_on_the_reference(motions):
    env = TrackingEnv(motions, quiet(12))
    ref = env.lib.query(env.clip, env.motion_time, loop=False)
    err = np.linalg.norm(env.key_bodies() - ref.key_body_pos, axis=-1)
    assert err.max() < 0.01, f"key bodies {err.max() * 1000:.1f} mm off the reference"


def test_tracking_rewards_are_one_for_perfect_tracking():
    cfg = RewardConfig(w_joint_pos=1, w_joint_vel=1, w_root_pose=1, w_root_vel=1, w_key_body=1)
    n = 5
    rng = np.random.default_rng(0)
    q, qd = rng.normal(size=(n, 23)), rng.normal(size=(n, 23))
    rq = rng.normal(size=(n, 4))
    rq /= np.linalg.norm(rq, axis=1, keepdims=True)
    h, v = rng.uniform(0.5, 0.9, n), rng.normal(size=(n, 3))
    total, terms = compute_rewards(
        cfg, q=q, qd=qd, ref_q=q, ref_qd=qd, root_quat=rq, ref_root_quat=rq, height=h, ref_height=h, lin_vel=v,
        ref_lin_vel=v, key_sq_err=np.zeros(n), foot_speed=np.zeros((n, 2)), contact=np.ones((n, 2), bool),
        qdd=np.zeros((n, 23)), action=np.zeros((n, 23)), prev_action=np.zeros((n, 23)),
    )  # fmt: skip
    for k in ("joint_pos", "joint_vel", "root_pose", "root_vel", "key_body"):
        np.testing.assert_allclose(terms[k], 1.0)
    _, worse = compute_rewards(
        cfg, q=q + 0.3, qd=qd, ref_q=q, ref_qd=qd, root_quat=rq, ref_root_quat=rq, height=h, ref_height=h,
        lin_vel=v, ref_lin_vel=v, key_sq_err=np.full(n, 0.01), foot_speed=np.ones((n, 2)),
        contact=np.ones((n, 2), bool), qdd=np.zeros((n, 23)), action=np.ones((n, 23)), prev_action=np.zeros((n, 23)),
    )  # fmt: skip
    assert np.all(worse["joint_pos"] < 1) and np.all(worse["key_body"] < 1)
    assert np.all(worse["foot_slip"] < 0) and np.all(worse["action_rate"] < 0)


def test_joint_limit_penalty_counts_only_what_lies_beyond_the_soft_limits():
    cfg = RewardConfig(w_joint_limit=-10.0)
    n = 3
    limits = np.tile([[-0.2, 0.2]], (23, 1))
    q = np.zeros((n, 23))
    q[1, 5] = 0.25  # 0.05 rad past the upper soft limit
    q[2, 0], q[2, 7] = -0.3, 0.1  # 0.1 rad below the lower one; one joint inside
    rq = np.tile([1.0, 0, 0, 0], (n, 1))
    args = dict(qd=np.zeros((n, 23)), ref_q=q, ref_qd=np.zeros((n, 23)), root_quat=rq, ref_root_quat=rq,
                height=np.ones(n), ref_height=np.ones(n), lin_vel=np.zeros((n, 3)), ref_lin_vel=np.zeros((n, 3)),
                key_sq_err=np.zeros(n), foot_speed=np.zeros((n, 2)), contact=np.zeros((n, 2), bool),
                qdd=np.zeros((n, 23)), action=np.zeros((n, 23)), prev_action=np.zeros((n, 23)))  # fmt: skip
    _, terms = compute_rewards(cfg, q=q, q_soft_limits=limits, **args)
    np.testing.assert_allclose(terms["joint_limit"], [0.0, -0.5, -1.0])
    _, off = compute_rewards(RewardConfig(w_joint_limit=0.0), q=q, q_soft_limits=limits, **args)
    assert "joint_limit" not in off  # the paper's table exactly


def test_env_soft_limits_shrink_the_model_range_about_its_middle(motions):
    env = TrackingEnv(motions, EnvConfig(num_envs=2, threads=1))
    width = env.jrange[:, 1] - env.jrange[:, 0]
    np.testing.assert_allclose(env.soft_jrange[:, 1] - env.soft_jrange[:, 0], 0.9 * width)
    np.testing.assert_allclose(env.soft_jrange.mean(axis=1), env.jrange.mean(axis=1))
    env.step(torch.zeros(2, 23))
    assert "joint_limit" in env.episode_sums


def test_terminations(motions):
    env = TrackingEnv(motions, quiet(6, episode_s=0.2))
    # fall: the pelvis dropped below 0.3 m
    env.state[0, 3] = 0.2
    # tracking: env 1 teleported 2 m away from its reference (key bodies follow the root)
    env.state[1, 1] += 2.0
    env._refresh_sensors(np.array([0, 1]))
    info = env._evaluate()
    assert info.fell[0] and info.dones[0] and not info.time_outs[0]
    assert not info.tracking_failed[1]  # local-frame errors ignore a whole-body shift...
    env.state[1, 1] -= 2.0
    env.sampler.c[:] = 1.0  # mastered clips: the threshold tightens to 0.25 m
    qa = env.qadr
    env.state[1, 1 + qa[15:19]] += 1.5  # ...but not arms 1.5 rad off the reference
    env._refresh_sensors(np.array([1]))
    info = env._evaluate()
    assert info.tracking_failed[1] and info.dones[1]
    # time-out at the end of the episode (0.2 s = 10 steps) counts as completion, not failure
    env = TrackingEnv(motions, quiet(4, episode_s=0.2))
    hold = torch.zeros(4, 23)
    for _ in range(10):
        _, _, dones, extras = env.step(hold)
    assert dones.all() and extras["time_outs"].all()


def test_randomization_stays_in_range(motions):
    r = RandomizationConfig(model_pool=24)
    env = TrackingEnv(motions, EnvConfig(num_envs=32, randomization=r))
    p = np.stack([v.params for v in env.pool.variants])
    assert np.all((p[:, 0] >= -3) & (p[:, 0] <= 3)) and p[:, 0].std() > 0.5
    assert np.all(np.abs(p[:, 1:4]) <= 0.05)
    assert np.all((p[:, 4] >= 0.1) & (p[:, 4] <= 2.0))
    ks = np.stack([v.kp_scale for v in env.pool.variants])
    assert np.all((ks >= 0.8) & (ks <= 1.2))
    for v in env.pool.variants:
        assert np.all(np.abs(v.model.opt.gravity - [0, 0, -9.81]) <= 0.1 + 1e-9)
        assert v.model.hfield_data.min() >= 0 and v.model.hfield_data.max() <= 1  # x hfield z size 0.02 m
    assert env.pool.base.hfield_size[0, 2] == pytest.approx(0.02)
    assert np.all(env.delay_steps <= round(0.02 / env.cfg.physics_dt))
    # pushes change the base velocity by at most 1 m/s
    env.next_push[:] = 0.0
    before = env.qvel[:, :2].copy()
    env._push()
    assert np.all(np.linalg.norm(env.qvel[:, :2] - before, axis=1) <= 1.0 + 1e-9)
    off = TrackingEnv(motions, EnvConfig(num_envs=4, randomization=RandomizationConfig.off()))
    assert len(off.pool.variants) == 1 and np.all(off.pool.variants[0].params[:4] == 0)


def test_adaptive_sampling_formulas():
    assert adaptive.error_threshold(10.0) == pytest.approx(0.6)
    assert adaptive.error_threshold(1.0) == pytest.approx(0.25)
    c = 5.5
    assert adaptive.error_threshold(c) == pytest.approx(0.25 * np.exp((c - 1) / 9 * np.log(0.6 / 0.25)))
    np.testing.assert_allclose(adaptive.sampling_level([1.0, 1.0, 3.0], [0.075, 0.3, 0.1]), [0.5**5, 1.0, 3.0])
    s = adaptive.AdaptiveSampler(np.array([5.0, 23.0]), adaptive.SamplingConfig(), np.random.default_rng(0))
    assert s.c.max() == 10.0 and np.all(s.end - s.start <= 10.0 + 1e-9)
    long_pieces = s.clip == 1
    assert long_pieces.sum() >= 3 and s.start[long_pieces].min() == 0.0  # 23 s: cut with a random offset
    assert s.end[long_pieces].max() == pytest.approx(23.0)
    sub = np.array([0, 0, 1])
    s.update(sub, completed=np.array([True, True, False]), max_key_error=np.array([0.1, 0.1, 0.4]))
    assert s.c[0] == pytest.approx(10 * 0.99**2) and s.c[1] == 10.0  # completed twice; failure keeps its level
    for _ in range(400):
        s.update(np.array([0]), np.array([True]), np.array([0.03]))
    assert s.c[0] == 1.0  # floor
    p = s.probabilities()
    assert p.sum() == pytest.approx(1.0) and p[0] < p[1]  # mastered clip is sampled less
    uniform = adaptive.AdaptiveSampler(
        np.array([5.0, 23.0]), adaptive.SamplingConfig(adaptive=False), np.random.default_rng(0)
    )
    assert np.allclose(uniform.probabilities(), 1 / uniform.num_subclips)
    assert set(s.stats()) >= {"entropy", "top", "mean_level"}
    # A raised floor for mastered clips: the threshold still starts at E_HIGH and ends at e_low.
    assert s.thresholds(np.array([0, 1])) == pytest.approx([0.25, 0.6])
    floor = adaptive.AdaptiveSampler(
        np.array([5.0, 23.0]), adaptive.SamplingConfig(e_low=0.45), np.random.default_rng(0)
    )
    floor.c[0] = 1.0
    assert floor.thresholds(np.array([0, 1])) == pytest.approx([0.45, 0.6])


def runtime_context(env: TrackingEnv, i: int) -> ObsContext:
    """What the runtime's simulation loop hands its observation builder for env i's current state."""
    from gmt_play.sim.reference import LibReference

    return ObsContext(
        step=int(env.episode_length_buf[i]), control_dt=env.cfg.control_dt, joint_pos=env.qpos[i, env.qadr].copy(),
        joint_vel=env.qvel[i, env.vadr].copy(), default_pos=get_preset("gmt").array("default_pos"),
        imu_quat=env.sensor("imu_quat")[i].copy(), imu_gyro=env.sensor("imu_ang_vel")[i].copy(),
        imu_lin_vel=env.sensor("imu_lin_vel")[i].copy(), last_action=env.last_action[i].copy(),
        root_pos=env.qpos[i, :3].copy(), root_quat=env.qpos[i, 3:7].copy(), root_lin_vel=env.qvel[i, :3].copy(),
        key_body_pos=env.key_bodies()[i].copy(), reference=LibReference(env.lib, int(env.clip[i]), loop=False),
        motion_time=float(env.motion_time[i]),
    )  # fmt: skip


def term_blocks(spec: ObsSpec, joints: int = 23, actions: int = 23) -> list[tuple[str, slice]]:
    """Every term of `spec` and where it sits in the vector: frame by frame in reference groups,
    record by record in histories (the "step" layout the built-in specs use)."""
    blocks: list[tuple[str, slice]] = []

    def add(name: str, ts: TermSpec) -> None:
        start = blocks[-1][1].stop if blocks else 0
        n = len(ts.components) if ts.components else TERMS[ts.term].dim(joints, actions, ts.params)
        blocks.append((name, slice(start, start + n)))

    def add_item(item, where: str) -> None:
        if isinstance(item, TermSpec):
            add(where + item.term, item)
            return
        for offset in item.offsets:
            for ts in item.terms:
                add(f"{where}{item.name}[offset {offset}].{ts.term}", ts)

    for item in spec.items:
        if isinstance(item, HistoryGroup):
            assert item.layout == "step"
            for record in range(item.length):
                for it in item.terms:
                    add_item(it, f"{item.name}[{record}].")
        else:
            add_item(item, "")
    return blocks


@pytest.mark.parametrize("group", ["student", "teacher"])
def test_each_observation_term_matches_the_runtime_term(motions, group):
    """An exported policy declares the runtime spec of its group (`runtime_spec`) and is fed by the
    runtime's terms: each block the env builds — every term, every future frame, every history
    record — must equal that term from the runtime's builder on the same state, step after step."""
    from gmt_train.env.observations import runtime_spec

    env = TrackingEnv(motions, quiet(3))
    o = env.cfg.obs
    spec = runtime_spec(group, o.next_frame, o.window_offsets(), o.history)
    builders = [ObsBuilder(spec, 23, 23) for _ in range(env.num_envs)]
    blocks = term_blocks(spec)
    assert blocks[-1][1].stop == builders[0].size == env.obs_sizes[group]
    assert len({name for name, _ in blocks}) == len(blocks)
    rng = np.random.default_rng(1)
    for step in range(6):
        got = env.get_observations()[group].numpy()
        for i, builder in enumerate(builders):
            if env.episode_length_buf[i] == 0:  # a fresh episode: the runtime starts its history over too
                builder.reset()
            expected = builder.build(runtime_context(env, i))
            builder.commit()
            err = {name: float(np.abs(got[i, sl] - expected[sl]).max()) for name, sl in blocks}
            bad = {name: e for name, e in err.items() if not e <= 1e-5}
            assert not bad, f"{group}, step {step}, env {i}: blocks differ from the runtime's terms: {bad}"
        env.step(torch.from_numpy(rng.normal(scale=0.3, size=(env.num_envs, 23)).astype(np.float32)))


def test_teacher_observation_layout(motions):
    env = TrackingEnv(motions, quiet(2))
    # proprio 74 + privileged (3 + 1 + 27 + 2 + 6 + 46) + next frame and window 21 x 59
    assert env.obs_sizes["teacher"] == 74 + 85 + 21 * 59
    ablation = TrackingEnv(motions, replace(quiet(2), obs=replace(EnvConfig().obs, window_steps=0)))
    assert ablation.obs_sizes["teacher"] == 74 + 85 + 59  # next frame only


@pytest.mark.slow  # a session process (spawned) or a live server
def test_ray_runner_matches_the_in_process_runner(motions):
    pytest.importorskip("ray")
    from gmt_train.env.sharded_env import ShardedEnv

    cfg = EnvConfig(num_envs=8, seed=11)
    rng = np.random.default_rng(0)
    actions = [torch.from_numpy(rng.normal(scale=0.4, size=(8, 23)).astype(np.float32)) for _ in range(6)]
    results = {}
    for backend in ("local", "ray"):
        env = ShardedEnv(motions, cfg, workers=2, backend=backend)
        for a in actions:
            o, r, d, _ = env.step(a)
        results[backend] = (
            o["teacher"].numpy().copy(),
            o["student"].numpy().copy(),
            r.numpy().copy(),
            d.numpy().copy(),
        )
        env.close()
    for a, b in zip(results["local"], results["ray"]):
        np.testing.assert_array_equal(a, b)
    assert MotionState is not None


def test_recut_keeps_levels_and_running_episodes_valid(motions):
    from gmt_play.motion import concatenate

    long = concatenate([motions[1]] * 3, name="long_walk")  # > 10 s: it is cut into pieces
    env = TrackingEnv(
        [long, motions[0]], replace(quiet(8, episode_s=0.2), sampling=adaptive.SamplingConfig(recut_every=8))
    )
    env.sampler.c[:] = 4.0
    before = env.sampler.cuts
    hold = torch.zeros(8, 23)
    for _ in range(40):  # resets happen, re-cuts follow every 8 of them
        env.step(hold)
    assert env.sampler.cuts > before
    assert np.all(env.sub < env.sampler.num_subclips)
    assert np.all(env.sampler.clip[env.sub] == env.clip)
    assert env.sampler.c.max() <= 4.0 + 1e-9  # inherited, not restarted at 10


def test_a_resumed_run_continues_the_sampling_curriculum(motions):
    """The cut is random, so a fresh sampler rarely has the saved number of sub-clips: restoring only
    the levels restarted the curriculum at 10 on resume (seen at 9.09 M samples in baseline8 `full`)."""
    from gmt_play.motion import concatenate

    long = concatenate([motions[1]] * 3, name="long_walk")
    clips = [long, motions[0]]
    saved = TrackingEnv(clips, replace(quiet(8, episode_s=0.2), seed=1))
    saved.sampler.c[:] = np.linspace(1.0, 4.0, saved.sampler.num_subclips)
    saved.sampler.e_max[:] = 0.1
    hold = torch.zeros(8, 23)
    for _ in range(10):
        saved.step(hold)
    state = saved.sampler.state_dict()

    for seed in range(2, 8):  # a fresh env whose own random cut differs from the saved one
        fresh = TrackingEnv(clips, replace(quiet(8, episode_s=0.2), seed=seed))
        if not np.array_equal(fresh.sampler.start, state["start"]):
            break
    else:
        pytest.fail("every seed cut the clip as the saved sampler did")
    assert fresh.restore_sampler(state)
    np.testing.assert_array_equal(fresh.sampler.c, state["c"])
    np.testing.assert_array_equal(fresh.sampler.e_max, state["e_max"])
    np.testing.assert_array_equal(fresh.sampler.start, state["start"])
    assert fresh.sampler.c.max() < adaptive.C_START
    assert np.all(fresh.sampler.clip[fresh.sub] == fresh.clip)  # every env restarted on the restored cut
    # The same RNG too: the restored sampler drew for the 8 envs what the saved one draws next.
    np.testing.assert_array_equal(fresh.sub, saved.sampler.sample(8))

    other = TrackingEnv([motions[0]], quiet(8, episode_s=0.2))  # another data set: refused, unchanged
    before = other.sampler.c.copy()
    assert not other.restore_sampler(state)
    np.testing.assert_array_equal(other.sampler.c, before)


def test_root_path_term_rewards_staying_on_the_references_world_path():
    n = 3
    rq = np.tile([1.0, 0, 0, 0], (n, 1))
    args = dict(q=np.zeros((n, 23)), qd=np.zeros((n, 23)), ref_q=np.zeros((n, 23)), ref_qd=np.zeros((n, 23)),
                root_quat=rq, ref_root_quat=rq, height=np.ones(n), ref_height=np.ones(n), lin_vel=np.zeros((n, 3)),
                ref_lin_vel=np.zeros((n, 3)), key_sq_err=np.zeros(n), foot_speed=np.zeros((n, 2)),
                contact=np.zeros((n, 2), bool), qdd=np.zeros((n, 23)), action=np.zeros((n, 23)),
                prev_action=np.zeros((n, 23)))  # fmt: skip
    ref_xy = np.array([[1.0, 2.0]] * n)
    xy = ref_xy + np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 1.0]])
    _, terms = compute_rewards(RewardConfig(w_root_path=2.0, k_root_path=4.0), root_xy=xy, ref_root_xy=ref_xy, **args)
    np.testing.assert_allclose(terms["root_path"], 2.0 * np.exp(-4.0 * np.array([0.0, 0.25, 2.0])))
    _, off = compute_rewards(RewardConfig(), root_xy=xy, ref_root_xy=ref_xy, **args)
    assert "root_path" not in off


def test_root_drift_beyond_the_limit_ends_the_episode_as_a_tracking_failure(motions):
    env = TrackingEnv(motions, replace(quiet(4), max_root_drift=0.3))
    env.state[:2, 1] += 0.5  # two envs 0.5 m off the reference's root in x
    env._refresh_sensors(np.arange(4))
    info = env._evaluate()
    assert info.tracking_failed[:2].all() and not info.tracking_failed[2:].any()


def _pitch(degrees: float) -> np.ndarray:
    half = np.deg2rad(degrees) / 2
    return np.array([np.cos(half), 0.0, np.sin(half), 0.0])


def _bent_over(motion, degrees: float):
    """The motion with its root pitched forward by `degrees` at every frame (a reference that bends over)."""
    rot = quat.mul(np.broadcast_to(_pitch(degrees), motion.root_quat_wxyz.shape), motion.root_quat_wxyz)
    return replace(motion, root_quat_wxyz=rot, name=f"{motion.name}_bent")


def test_a_tilt_that_follows_the_reference_is_a_fall_only_with_the_absolute_rule(motions):
    bent = [_bent_over(motions[0], 75.0)]
    absolute = TrackingEnv(bent, quiet(2))
    assert absolute._evaluate().fell.all()  # on the reference, 75 deg > 60 deg
    relative = TrackingEnv(bent, replace(quiet(2), fall_tilt_over_reference_deg=20.0))
    assert not relative._evaluate().fell.any()  # within the reference's own tilt + 20 deg
    # env 0 pitched 30 deg further over than its reference: a fall under either rule
    relative.qpos[0, 3:7] = quat.mul(_pitch(30.0), relative.qpos[0, 3:7].copy())
    relative._refresh_sensors(np.arange(2))
    fell = relative._evaluate().fell
    assert fell[0] and not fell[1]
