"""Learning: a seeded smoke training whose return rises, DAgger loss falls, export parity, gating."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from gmt_train.networks import ModelConfig, MoEActor, matched_hidden
from gmt_train.run_config import load_run_config

pytest.importorskip("tensordict", reason="training extras not installed: pip install -e '.[train]'")


def tiny(tmp_path, **kw):
    over = {"name": "tiny", "out_dir": str(tmp_path), "data": ["motions/manifest.toml"], "seed": 0,
            "total_samples": 32 * 16 * 60, "checkpoint_every": 10, "eval_every": 0,
            "env": {"num_envs": 32, "episode_s": 1.0, "randomization": {"terrain": False, "push": False, "model_pool": 4}},
            "ppo": {"steps_per_env": 16, "epochs": 4, "minibatches": 2},
            "net": {"hidden": [64, 64], "critic_hidden": [64, 64], "gate_hidden": [32], "experts": 3, "latent": 32},
            "student_samples": 32 * 16 * 24}  # fmt: skip
    over.update(kw)
    return load_run_config(None, over)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from gmt_train.teacher import train_teacher

    tmp = tmp_path_factory.mktemp("run")
    cfg = tiny(tmp)
    result = train_teacher(cfg, resume=False, quiet=True)
    return cfg, result


@pytest.mark.slow
def test_smoke_training_return_rises(trained):
    import csv

    cfg, result = trained
    rows = list(csv.DictReader(open(cfg.run_dir / "progress.csv")))
    assert len(rows) == 60
    returns = [float(r["episode/return"]) for r in rows if r.get("episode/return")]
    early, late = np.mean(returns[:5]), np.mean(returns[-5:])
    # Seeded run (1 s episodes on the shipped clips): measured 66.5 -> 74.2 on the development machine.
    assert late > early + 3.0, f"episode return {early:.1f} -> {late:.1f}"
    assert (cfg.run_dir / "teacher_last.pt").exists()


@pytest.mark.slow
def test_resume_continues_from_the_checkpoint(trained, capsys):
    from gmt_train.teacher import train_teacher

    cfg, result = trained
    from gmt_train.run_config import run_config_from_dict

    longer = run_config_from_dict({**cfg.to_dict(), "total_samples": cfg.total_samples + 32 * 16 * 2}, "test")
    more = train_teacher(longer, resume=True, quiet=False)
    assert more["iterations"] == result["iterations"] + 2
    out = capsys.readouterr().out
    assert "resumed" in out and "curriculum starts over" not in out
    assert "sampler" in torch.load(cfg.run_dir / "teacher_last.pt", weights_only=False)  # the whole curriculum


@pytest.mark.slow
def test_a_run_continues_from_another_runs_checkpoint(trained, tmp_path, capsys):
    from gmt_train.run_config import run_config_from_dict
    from gmt_train.teacher import train_teacher

    cfg, _ = trained
    source = cfg.run_dir / "teacher_last.pt"
    start = torch.load(source, weights_only=False)
    d = {**cfg.to_dict(), "name": "continued", "out_dir": str(tmp_path), "init_checkpoint": str(source)}
    more = train_teacher(run_config_from_dict({**d, "total_samples": start["samples"] + 32 * 16}, "test"), quiet=False)
    assert more["iterations"] == start["iteration"] + 1 and more["samples"] == start["samples"] + 32 * 16
    assert f"resumed {source}" in capsys.readouterr().out
    assert torch.load(source, weights_only=False)["samples"] == start["samples"]  # the source is left as it was
    assert (tmp_path / "continued" / "teacher_last.pt").exists()
    missing = run_config_from_dict({**d, "name": "other", "init_checkpoint": str(tmp_path / "nope.pt")}, "test")
    with pytest.raises(FileNotFoundError, match="init_checkpoint"):
        train_teacher(missing, quiet=True)


@pytest.mark.slow
def test_evaluate_command_scores_a_checkpoint_on_the_configs_clips(trained, tmp_path, capsys):
    from gmt_train.cli import main

    cfg, _ = trained
    config = tmp_path / "run.json"
    config.write_text(json.dumps({**cfg.to_dict(), "holdout": ["wave"]}))
    ckpt = str(cfg.run_dir / "teacher_last.pt")
    assert main(["evaluate", ckpt, "--config", str(config), "--seconds", "1", "--rollouts", "2", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [(r["split"], r["group"], r["rollouts"]) for r in rows] == [
        ("train", "teacher", 2),
        ("holdout", "teacher", 2),
    ]
    assert [c["clip"] for c in rows[1]["per_clip"]] == ["wave"] and rows[0]["clips"] >= 2
    for r in rows:
        assert 0 <= r["aggregate"]["completion"] <= 1 and r["aggregate"]["E_mpkpe"] >= 0
    assert main(["evaluate", str(tmp_path / "nope.pt"), "--config", str(config)]) == 2
    assert "nope.pt: no such checkpoint" in capsys.readouterr().err


@pytest.mark.slow
def test_student_loss_falls_and_export_parity(trained, tmp_path):
    import onnxruntime as ort
    from gmt_train.onnx_export import export_onnx, load_exportable
    from gmt_train.student import train_student

    from gmt_play.policy.load import load_policy

    cfg, _ = trained
    out = train_student(cfg, cfg.run_dir / "teacher_last.pt", resume=False, quiet=True)
    losses = out["losses"]
    print("imitation losses", [round(v, 4) for v in losses])
    assert np.mean(losses[-4:]) < 0.8 * np.mean(losses[:4]), losses
    onnx_path = export_onnx(cfg.run_dir / "student_last.pt", tmp_path / "student.onnx")
    policy, mcfg, _, kind = load_exportable(cfg.run_dir / "student_last.pt")
    assert kind == "student"
    x = torch.randn(16, mcfg.obs_dim) * 2
    with torch.no_grad():
        a_t, g_t = policy(x)
    sess = ort.InferenceSession(str(onnx_path))
    outs = [sess.run(None, {"obs": x[i : i + 1].numpy()}) for i in range(16)]
    a_o = np.concatenate([o[0] for o in outs])
    g_o = np.concatenate([o[1] for o in outs])
    np.testing.assert_allclose(a_o, a_t.numpy(), atol=1e-5)
    np.testing.assert_allclose(g_o, g_t.numpy(), atol=1e-5)
    np.testing.assert_allclose(g_o.sum(axis=1), 1.0, atol=1e-6)
    loaded = load_policy(onnx_path)  # runs in gmt-play with no flags
    assert loaded.kind == "gmt-play" and loaded.spec.name == "gmt-play" and loaded.policy.gating_name == "gating"
    teacher = load_policy(export_onnx(cfg.run_dir / "teacher_last.pt", tmp_path / "teacher.onnx"))
    assert teacher.spec.name == "gmt-play-teacher"


def test_critic_reads_the_window_latent_unless_switched_off():
    """The critic reads the actor's input: by default the critic's value moves with the future
    window; `critic_window = false` (the default run's setting) makes it blind to the window."""
    from gmt_train.networks import FRAME, Critic
    from gmt_train.run_config import load_run_config
    from gmt_train.teacher import model_config

    torch.manual_seed(0)
    for on in (True, False):
        cfg = load_run_config(None, {"net": {"critic_window": on}})
        mc = model_config(cfg, "teacher", 159 + FRAME * (1 + len(cfg.env.obs.window_offsets())))
        assert mc.critic_window is on
        critic = Critic(mc)
        obs = torch.randn(4, mc.obs_dim)
        moved = obs.clone()
        moved[:, mc.base_dim + FRAME :] += 1.0  # only the window changes
        changed = not torch.allclose(critic(obs), critic(moved))
        assert changed is on
    assert load_run_config("training/configs/teacher_default.toml").net.critic_window is False


def test_gating_sums_to_one_and_no_moe_matches_parameter_count():
    cfg = ModelConfig(base_dim=74 + 85, experts=4)
    actor = MoEActor(cfg)
    mean, gate = actor(torch.randn(8, cfg.obs_dim))
    assert mean.shape == (8, 23) and gate.shape == (8, 4)
    torch.testing.assert_close(gate.sum(1), torch.ones(8))
    mlp = MoEActor(ModelConfig(base_dim=74 + 85, moe=False))
    n_moe = sum(p.numel() for p in actor.parameters())
    n_mlp = sum(p.numel() for p in mlp.parameters())
    assert abs(n_mlp - n_moe) / n_moe < 0.1
    assert len(matched_hidden(cfg, actor.trunk.out_dim)) == len(cfg.hidden)


@pytest.mark.slow
def test_ablation_script_runs_every_variant(tmp_path):
    from gmt_train.ablation import run, table, variants

    base = tiny(tmp_path, total_samples=32 * 16 * 2)
    assert set(variants(base)) == {
        "full",
        "no_moe",
        "no_adaptive",
        "no_moe_no_adaptive",
        "next_frame_only",
        "window_no_next",
        "plain_ppo",
    }
    rows = run(base, 32 * 16 * 2)
    assert len(rows) == 7 and all(np.isfinite(r["E_mpjpe"]) for r in rows)
    assert "| no_moe |" in table(rows, 1024, 7)
    saved = json.loads((base.run_dir.parent / f"{base.name}_ablate_full" / "ablate_eval.json").read_text())
    assert {c["clip"] for c in saved["clips"]} == set(rows[0]["per_clip"])


def test_ablation_table_shows_clips_completed_and_where_each_variant_fell():
    from gmt_train.ablation import table

    def row(name, squat):
        per_clip = {"walk": (1.0, 0.05), "squat": (squat, 0.12)}
        return {"variant": name, "E_mpkpe": 50.0, "E_mpjpe": 0.08, "E_vel": 0.1, "E_yaw_vel": 0.2, "completion": 0.8,
                "completed": sum(c == 1.0 for c, _ in per_clip.values()), "clips": 2, "params": 1000, "wall_s": 600,
                "paper_E_mpkpe": None, "per_clip": per_clip}  # fmt: skip

    perturbed = {"perturbed_completion": 0.9, "perturbed_success": 0.75, "rollouts": 8}
    text = table([row("full", 1.0) | perturbed, row("plain_ppo", 0.67)], 12_600_000, 2)
    assert "12.60M samples" in text and "| full | 50.0 | 0.0800 |" in text
    assert "| 2/2 | 90%, 75% (8 per clip) |" in text and "| 1/2 | — |" in text
    assert "| squat | 100% (0.120 rad) | 67% (0.120 rad) |" in text


def test_plain_ppo_variant_is_the_mlp_baseline():
    """baseline8.toml: plain_ppo drops all three parts and takes an MLP 256-128; full keeps them."""
    from gmt_train.ablation import variants
    from gmt_train.run_config import load_run_config

    v = variants(load_run_config("training/configs/baseline8.toml"))
    plain, full = v["plain_ppo"], v["full"]
    assert (plain.net.moe, plain.env.sampling.adaptive, plain.env.obs.window_steps) == (False, False, 0)
    assert plain.net.hidden == (256, 128) and full.net.hidden == (128, 64)
    assert full.net.moe and full.env.sampling.adaptive and full.env.obs.window_steps > 0
    # Everything else the same: the comparison changes only what the paper's method adds.
    assert (plain.ppo, plain.env.rewards, plain.env.randomization, plain.seed, plain.data) == (
        full.ppo,
        full.env.rewards,
        full.env.randomization,
        full.seed,
        full.data,
    )
    assert v["no_moe"].net.hidden == (128, 64)  # plain_hidden applies to the baseline only


@pytest.mark.slow
def test_model_card_is_written_from_the_measurements(trained, tmp_path):
    """`gmt-train card`: every number in the card comes from the logs and the eval report."""
    import csv
    import json

    from gmt_train.model_card import write_card
    from gmt_train.onnx_export import export_onnx
    from gmt_train.student import train_student

    from gmt_play.cli import main as play

    cfg, _ = trained
    if not (cfg.run_dir / "student" / "progress.csv").exists():
        train_student(cfg, cfg.run_dir / "teacher_last.pt", resume=False, quiet=True)
    onnx_path = export_onnx(cfg.run_dir / "student_last.pt", tmp_path / "tiny_student.onnx")
    ev = tmp_path / "eval"
    clips = ["motions/stand.npz", "motions/wave.npz"]
    assert play(["eval", "--policy", str(onnx_path), "--motions", *clips, "--out", str(ev), "--duration", "1"]) == 0
    report = json.loads((ev / "report.json").read_text())
    notes = tmp_path / "notes.md"
    notes.write_text("- seen in the viewer: arms lag on fast waves")
    card = write_card(cfg.run_dir, ev / "report.json", onnx_path, tmp_path / "card.md", notes).read_text()
    stand = next(c for c in report["clips"] if c["motion"] == "stand")
    assert f"{stand['E_mpkpe']:.1f}" in card and f"{stand['E_mpjpe']:.3f}" in card
    assert len(stand["gating_mean"]) == 3 and sum(stand["gating_mean"]) == pytest.approx(1.0, abs=1e-5)
    assert sum(stand["gating_top_share"]) == pytest.approx(1.0)
    assert "expert 2" in card and "G1 Moves" in card and "CC-BY-4.0" in card
    teacher_rows = list(csv.DictReader(open(cfg.run_dir / "progress.csv")))
    assert f"{int(teacher_rows[-1]['samples']) / 1e6:.2f} M" in card
    assert "every shipped motion completed" in card and "arms lag on fast waves" in card
    assert "Labels: the teacher at" in card
    assert "## Learning curves" in card and (tmp_path / "card.curves.png").stat().st_size > 1000

    # The teacher trains on after the distillation: its later iterations must not reach the card.
    import shutil

    run2 = tmp_path / "run2"
    shutil.copytree(cfg.run_dir, run2)
    distilled_at = int(teacher_rows[-1]["samples"])
    assert json.loads((run2 / "student" / "teachers.json").read_text())[-1]["teacher_samples"] == distilled_at
    with open(run2 / "progress.csv", "a") as f:
        f.write(f"{3 * distilled_at}" + "," * (len(teacher_rows[0]) - 1) + "\n")
    card2 = write_card(run2, ev / "report.json", onnx_path, tmp_path / "card2.md").read_text()
    row = next(line for line in card2.splitlines() if line.startswith("| teacher"))
    assert f"{distilled_at / 1e6:.2f} M" in row and f"{3 * distilled_at / 1e6:.2f} M" not in row


@pytest.mark.slow
def test_no_moe_flag_trains_an_mlp_in_its_own_run_folder(tmp_path):
    import json

    from gmt_train.cli import main as train_cli

    cfg = tiny(tmp_path)
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(cfg.to_dict(), default=list))
    assert train_cli(["teacher", "--config", str(path), "--no-moe", "--iterations", "1"]) == 0
    state = torch.load(tmp_path / "tiny_no_moe" / "teacher_last.pt", map_location="cpu", weights_only=False)
    assert state["model_config"]["moe"] is False
    assert not any(k.startswith("actor.experts") for k in state["model"])
    assert not (tmp_path / "tiny" / "teacher_last.pt").exists()


def test_max_std_projects_the_action_std_and_lets_it_shrink():
    from gmt_train.ppo import PPO, ActorCritic, PPOConfig

    mc = ModelConfig(base_dim=10, window=0, hidden=(16,), critic_hidden=(16,), init_std=0.8)
    algo = PPO(ActorCritic(mc, mc), PPOConfig(max_std=0.5, minibatches=1, epochs=1))
    algo.project_std()
    assert torch.allclose(algo.model.actor.log_std.exp(), torch.full((23,), 0.5))
    n = 64
    obs = torch.randn(n, mc.obs_dim)
    with torch.no_grad():
        d, _ = algo.model.dist(obs)
    actions = d.mean.clone()  # the rollout took the mean: a narrower Gaussian is more likely
    batch = {"obs": obs, "critic_obs": obs, "actions": actions, "logp": d.log_prob(actions).sum(-1), "mu": d.mean,
             "std": d.stddev, "adv": torch.ones(n), "values": torch.zeros(n), "returns": torch.zeros(n)}  # fmt: skip
    algo.update(batch)
    assert (algo.model.actor.log_std.exp() < 0.5).all()


def test_a_large_critic_gradient_does_not_shrink_the_actors():
    from gmt_train.ppo import ActorCritic, clip_gradients

    torch.manual_seed(0)
    mc = ModelConfig(base_dim=10, window=0, hidden=(16,), critic_hidden=(16,))
    model = ActorCritic(mc, mc)
    obs = torch.randn(32, mc.obs_dim)

    def backward(return_scale: float) -> None:
        model.zero_grad()
        mean, _ = model.actor(obs)
        value_loss = ((model.value(obs) - return_scale) ** 2).mean()  # unscaled returns: a huge gradient
        ((mean - 1.0).pow(2).mean() + value_loss).backward()

    backward(1e3)
    g_actor, g_critic = clip_gradients(model, 1.0, separate=False)
    assert g_critic > 100 * g_actor
    joint = torch.cat([p.grad.flatten() for p in model.actor.parameters() if p.grad is not None]).norm()
    assert joint < g_actor / 50  # the old joint clip: the actor's step shrinks with the critic's gradient
    backward(1e3)
    clip_gradients(model, 1.0, separate=True)
    apart = torch.cat([p.grad.flatten() for p in model.actor.parameters() if p.grad is not None]).norm()
    assert apart == pytest.approx(min(1.0, g_actor), rel=1e-4)
    critic = torch.cat([p.grad.flatten() for p in model.critic.parameters() if p.grad is not None]).norm()
    assert critic == pytest.approx(1.0, rel=1e-4)


@pytest.mark.slow
def test_ref_skip_starts_on_the_reference_and_exports(tmp_path):
    """`ref_skip`: the untrained actor's mean is the next reference pose as an action; the plumbing
    (training, checkpoint, ONNX) carries it and torch and onnxruntime still agree."""
    import onnxruntime as ort
    from gmt_train.onnx_export import export_onnx, load_exportable
    from gmt_train.student import train_student
    from gmt_train.teacher import train_teacher

    default = tuple(np.linspace(-0.3, 0.3, 23))
    cfg = ModelConfig(base_dim=159, window=4, ref_skip=True, default_pos=default, action_scale=0.5)
    actor = MoEActor(cfg)
    raw = torch.randn(8, cfg.obs_dim)
    mean, _ = actor(torch.zeros_like(raw), raw)
    expected = (raw[:, 159 : 159 + 23] - torch.tensor(default, dtype=torch.float32)) / 0.5
    assert torch.allclose(mean, expected, atol=0.05)
    with pytest.raises(ValueError, match="raw observation"):
        actor(raw)

    run = tiny(tmp_path, net={"hidden": [32], "critic_hidden": [32], "experts": 2, "latent": 16, "ref_skip": True})
    train_teacher(run, resume=False, max_iterations=2, quiet=True)
    train_student(run, run.run_dir / "teacher_last.pt", resume=False, max_iterations=1, quiet=True)
    for ckpt in ("teacher_last.pt", "student_last.pt"):
        policy, mcfg, _, _ = load_exportable(run.run_dir / ckpt)
        assert mcfg.ref_skip and len(mcfg.default_pos) == 23
        onnx_path = export_onnx(run.run_dir / ckpt, tmp_path / f"{ckpt}.onnx")
        x = torch.randn(4, mcfg.obs_dim)
        with torch.no_grad():
            a_t, _ = policy(x)
        sess = ort.InferenceSession(str(onnx_path))
        a_o = np.concatenate([sess.run(None, {"obs": x[i : i + 1].numpy()})[0] for i in range(4)])
        np.testing.assert_allclose(a_o, a_t.numpy(), atol=1e-5)


@pytest.mark.slow
def test_plot_draws_one_run_and_overlays_several(trained, tmp_path):
    from gmt_train.cli import main

    cfg, _ = trained
    assert main(["plot", str(cfg.run_dir), "--out", str(tmp_path / "one.png")]) == 0
    assert main(["plot", str(cfg.run_dir), str(cfg.run_dir), "--out", str(tmp_path / "two.png")]) == 0
    assert (tmp_path / "one.png").stat().st_size > 10_000 and (tmp_path / "two.png").stat().st_size > 10_000
    assert main(["plot", str(cfg.run_dir), str(cfg.run_dir)]) == 2  # overlaying needs --out


def _ppo_batch(model, n: int = 64, returns: float = 0.0, seed: int = 0):
    torch.manual_seed(seed)
    obs = torch.randn(n, model.actor_norm.mean.shape[0])
    with torch.no_grad():
        d, _ = model.dist(obs)
        actions = d.sample()
        values = model.value(obs)
    return {"obs": obs, "critic_obs": obs, "actions": actions, "logp": d.log_prob(actions).sum(-1), "mu": d.mean,
            "std": d.stddev, "adv": torch.randn(n), "values": values, "returns": values + returns}  # fmt: skip


def test_critic_lr_stays_fixed_while_the_kl_rule_moves_the_actors():
    from gmt_train.ppo import PPO, ActorCritic, PPOConfig

    mc = ModelConfig(base_dim=10, window=0, hidden=(16,), critic_hidden=(16,))
    for critic_lr, expect in ((None, "shared"), (3e-4, 3e-4)):
        # desired_kl tiny: every minibatch's KL is "too large", so the actor's step size shrinks
        algo = PPO(ActorCritic(mc, mc), PPOConfig(lr=1e-3, desired_kl=1e-9, critic_lr=critic_lr))
        for _ in range(3):
            out = algo.update(_ppo_batch(algo.model))
        assert out["lr"] < 1e-4
        assert out["lr_critic"] == (out["lr"] if expect == "shared" else expect)


def test_value_clip_off_lets_the_critic_move_further_in_one_update():
    from gmt_train.ppo import PPO, ActorCritic, PPOConfig

    moved = {}
    for clip in (0.2, 0.0):
        torch.manual_seed(0)
        mc = ModelConfig(base_dim=10, window=0, hidden=(16,), critic_hidden=(16,))
        algo = PPO(ActorCritic(mc, mc), PPOConfig(lr=1e-2, desired_kl=1e9, value_clip=clip, epochs=20))
        batch = _ppo_batch(algo.model, returns=50.0)  # returns far above the values, as with unscaled rewards
        algo.update(batch)
        with torch.no_grad():
            moved[clip] = (algo.model.value(batch["critic_obs"]) - batch["values"]).mean().item()
    # clipped, a sample stops pulling once its value moved 0.2: the mean moves ~1 (measured 1.08)
    assert moved[0.2] < 2.0
    assert moved[0.0] > 10 * moved[0.2]  # measured 32


def test_resume_splits_a_one_group_optimizer_into_actor_and_critic():
    from gmt_train.ppo import PPO, ActorCritic, PPOConfig

    mc = ModelConfig(base_dim=10, window=0, hidden=(16,), critic_hidden=(16,))
    model = ActorCritic(mc, mc)
    old = torch.optim.Adam(model.parameters(), lr=1e-3)  # one group over actor and critic (rsl-rl's)
    model.value(torch.randn(4, mc.obs_dim)).sum().backward()
    model.actor(torch.randn(4, mc.obs_dim))[0].sum().backward()
    old.step()
    algo = PPO(model, PPOConfig(critic_lr=5e-4))
    algo.load_optimizer(old.state_dict(), lr=2e-5)
    assert [g["lr"] for g in algo.opt.param_groups] == [2e-5, 5e-4]
    for p_old, p_new in zip(model.parameters(), [p for g in algo.opt.param_groups for p in g["params"]]):
        assert p_old is p_new
        if p_old in old.state:  # parameters without a gradient have no Adam state
            assert torch.equal(old.state[p_old]["exp_avg"], algo.opt.state[p_new]["exp_avg"])
    assert len(algo.opt.state) == len(old.state) > 0
    algo.update(_ppo_batch(model))  # and it steps


@pytest.mark.slow
def test_a_resumed_student_takes_the_configs_step_size(trained, tmp_path):
    import dataclasses

    from gmt_train.student import train_student

    cfg, _ = trained
    teacher = cfg.run_dir / "teacher_last.pt"
    first = dataclasses.replace(cfg, out_dir=tmp_path, student_lr=5e-4)
    train_student(first, teacher, resume=False, max_iterations=1, quiet=True)
    train_student(dataclasses.replace(first, student_lr=1e-4), teacher, max_iterations=2, quiet=True)
    state = torch.load(first.run_dir / "student_last.pt", map_location="cpu", weights_only=False)
    assert state["iteration"] == 2
    assert [g["lr"] for g in state["optimizer"]["param_groups"]] == [1e-4]


def test_resumed_log_drops_rows_logged_after_the_checkpoint(tmp_path):
    """A run stopped between checkpoints leaves CSV rows for lost iterations; the resumed run
    must not repeat those sample counts (run summaries sum the iteration times)."""
    import csv

    from gmt_train.run_log import RunLog

    (tmp_path / "progress.csv").write_text("samples,time/update_s\n100,1.0\n200,1.0\n300,1.0\n400,1.0\n")
    log = RunLog(tmp_path, total=1000, start_done=200)  # the checkpoint was at 200 samples
    log.write(300, {"time/update_s": 2.0})
    log.close()
    rows = list(csv.DictReader(open(tmp_path / "progress.csv")))
    assert [(r["samples"], r["time/update_s"]) for r in rows] == [("100", "1.0"), ("200", "1.0"), ("300", "2.0")]
    RunLog(tmp_path, total=1000, start_done=0).close()  # a fresh (not resumed) run starts a fresh log
    assert list(csv.DictReader(open(tmp_path / "progress.csv"))) == []


def test_ablation_summary_over_seeds_reports_mean_and_spread(tmp_path):
    from gmt_train.ablation import named_runs, seed_runs, seeds_table

    def save(prefix, variant, squat, mpjpe):
        clips = [{"clip": "walk", "success": 1.0, "completion": 1.0},
                 {"clip": "squat", "success": float(squat == 1.0), "completion": squat}]  # fmt: skip
        agg = {"E_mpkpe": 1000 * mpjpe, "E_mpjpe": mpjpe, "E_vel": 0.2, "E_yaw_vel": 0.5, "completion": (1 + squat) / 2}
        perturbed = {"aggregate": {"completion": squat, "success": squat / 2}}
        d = tmp_path / f"{prefix}_ablate_{variant}"
        d.mkdir()
        ev = {"samples": 12_600_000, "aggregate": agg, "clips": clips}
        if prefix == "s1":  # seed 2 evaluated before perturbed starts existed: those cells average seed 1
            ev["perturbed"] = perturbed
        (d / "ablate_eval.json").write_text(json.dumps(ev))

    save("s1", "full", 1.0, 0.08), save("s2", "full", 0.5, 0.10)
    save("s1", "plain_ppo", 1.0, 0.12), save("s2", "plain_ppo", 1.0, 0.14)
    text = seeds_table(seed_runs(tmp_path, ["s1", "s2"], ["full", "plain_ppo"]))
    assert "| full | 12.60M/12.60M | 90.0 (80.0-100.0) | 0.0900 (0.0800-0.1000) |" in text
    assert "| 88% (75%-100%) | 2/2, 1/2 | 100% (100%-100%) | 50% (50%-50%) |" in text
    assert "| 100% (100%-100%) | 2/2, 2/2 |" in text
    assert "| squat | 100% / 50% | 100% / 100% |" in text
    with pytest.raises(FileNotFoundError, match="s3_ablate_full.*variant 'full'"):
        seed_runs(tmp_path, ["s3"], ["full"])

    # Extra rows from named runs (another config's run), one seed beside two: counted per row.
    save("e60", "full", 0.25, 0.06)
    runs = seed_runs(tmp_path, ["s1", "s2"], ["plain_ppo"]) | named_runs(tmp_path, ["full e60=e60_ablate_full"])
    text = seeds_table(runs)
    assert text.startswith("Ablation over 1-2 seeds per row")
    assert "| full e60 | 12.60M | 60.0 (60.0-60.0) |" in text
    assert "| squat | 100% / 100% | 25% |" in text
    with pytest.raises(ValueError, match="expected LABEL=RUN"):
        named_runs(tmp_path, ["e60_ablate_full"])
    with pytest.raises(FileNotFoundError, match="nope.*row 'x'"):
        named_runs(tmp_path, ["x=nope"])


@pytest.mark.slow
def test_evaluation_over_perturbed_starts(trained):
    """rollouts=1 is the clean, repeatable rollout; rollouts=K averages K noisy starts per clip."""
    from gmt_train.env_eval import evaluate
    from gmt_train.student import load_teacher
    from gmt_train.teacher import split_data

    cfg, _ = trained
    model = load_teacher(cfg.run_dir / "teacher_last.pt")[0].cpu()
    clips = split_data(cfg)[0][:2]
    clean = [evaluate(model.mean, clips, cfg.env, "teacher", 1.0) for _ in range(2)]
    assert clean[0] == clean[1]
    noisy = evaluate(model.mean, clips, cfg.env, "teacher", 1.0, rollouts=3)
    assert [c["clip"] for c in noisy["clips"]] == [c["clip"] for c in clean[0]["clips"]]
    assert all(c["rollouts"] == 3 and 0.0 <= c["completion"] <= 1.0 for c in noisy["clips"])
    # The starts differ from the clean one, so the errors do (and stay finite).
    assert noisy["aggregate"]["E_mpjpe"] != clean[0]["aggregate"]["E_mpjpe"]
    assert np.isfinite(noisy["aggregate"]["E_mpkpe"])
    assert evaluate(model.mean, clips, cfg.env, "teacher", 1.0, rollouts=3) == noisy  # seeded


def test_card_goals_are_judged_per_split_from_the_rows():
    from gmt_train.model_card import CardGoals, goals_lines

    def clip(name, split, success, completion=1.0, mpkpe=40.0, mpjpe=0.08, world=1.0):
        return {"motion": name, "split": split, "success": success, "completion": completion,
                "E_mpkpe": mpkpe, "E_mpjpe": mpjpe, "world_completion": world}  # fmt: skip

    rows = [clip("stand", "training", True), clip("walk", "training", False, 0.5, 60.0, 0.1, 0.4),
            clip("h1", "held out", True), clip("h2", "held out", False, 0.8)]  # fmt: skip
    settings = {
        "push=0.5": [clip("stand", "training", True), clip("walk", "training", True), clip("h1", "held out", False)]
    }
    goals = CardGoals(robustness={"push=0.5": 0.8, "delay=0.02": 0.9})
    lines = "\n".join(goals_lines(rows, {"stand"}, settings, goals, human={"walk"}))
    assert "retargeted human clips completed: 0/1 — NOT met" in lines
    assert "training clips completed ≥ 95%: 1/2 (50%) — NOT met" in lines
    assert "mean E_mpkpe over the training clips ≤ 50 mm: 50.0 — met" in lines
    assert "held-out clips completed ≥ 70%: 1/2 (50%) — NOT met" in lines
    assert "mean completion over the held-out clips ≥ 85%: 90% — met" in lines
    assert "under push=0.5 ≥ 80%: 100% of 2 — met" in lines  # the held-out clip is not a training clip
    assert "under delay=0.02 ≥ 90%: not measured in this report" in lines
    assert "every shipped motion completed under the world-frame rule: 1/1 — met" in lines
