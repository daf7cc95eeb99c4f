"""Training speed machinery: results unchanged by the exact speed-ups, the update's thread choice,
the speed study."""

from __future__ import annotations

import csv
import json
from argparse import Namespace

import pytest
import torch

pytest.importorskip("tensordict", reason="training extras not installed: pip install -e '.[train]'")

from test_learning import tiny  # noqa: E402


def test_update_on_a_normalised_batch_equals_normalising_each_minibatch():
    """The update normalises the batch once; the losses must equal normalising inside every call."""
    from gmt_train.networks import ModelConfig
    from gmt_train.ppo import ActorCritic

    cfg = ModelConfig(base_dim=20, window=4, latent=8, hidden=(16,), critic_hidden=(16,), conv_channels=4)
    model = ActorCritic(cfg, cfg)
    x = torch.randn(64, cfg.obs_dim) * 3 + 1
    model.actor_norm.update(x)
    model.critic_norm.update(x)
    idx = torch.randperm(64)[:16]
    d_ref, _ = model.dist(x[idx])
    d_new, _ = model.dist(x[idx], model.actor_norm(x)[idx])
    assert torch.equal(d_ref.mean, d_new.mean)
    assert torch.equal(model.value(x[idx]), model.value(model.critic_norm(x)[idx], normed=True))


def test_thread_chooser_tries_both_counts_then_keeps_the_faster_and_reprobes():
    from gmt_train.teacher import ThreadChooser

    c = ThreadChooser([1, 2], probe_every=5)
    seen = []
    for _ in range(12):
        n = c.next()
        seen.append(n)
        c.record(0.1 if n == 1 else 0.3)  # two threads stall (a busy core): one is faster
    assert seen[:2] == [2, 1]
    assert seen[2:4] == [1, 1]
    assert 2 in seen[2:] and seen.count(1) >= 9  # re-probed now and then, otherwise the faster one


def test_fixed_learner_threads_are_used(tmp_path):
    from gmt_train.teacher import update_threads

    assert update_threads(tiny(tmp_path, learner_threads=1)).choices == [1]
    assert update_threads(tiny(tmp_path, learner_threads=0)).choices == [1, 2]


@pytest.mark.slow
def test_on_iteration_hook_sees_each_iteration_and_can_stop_the_run(tmp_path):
    from gmt_train.teacher import train_teacher

    seen = []

    def hook(it, samples, row, model):
        seen.append((it, samples, row["time/update_s"] > 0))
        return it < 2

    out = train_teacher(tiny(tmp_path), resume=False, quiet=True, on_iteration=hook)
    assert out["iterations"] == 2 and [s[0] for s in seen] == [1, 2] and all(s[2] for s in seen)
    rows = list(csv.DictReader(open(tiny(tmp_path).run_dir / "progress.csv")))
    assert {r["time/update_threads"] for r in rows} <= {"1", "2"}


@pytest.mark.slow
def test_speed_study_trains_each_candidate_for_the_wall_time_and_writes_table_and_curve(tmp_path):
    from gmt_train import speed_study

    base = tmp_path / "base.toml"
    base.write_text(
        'name = "tiny"\ndata = ["' + str((speed_study.Path.cwd() / "motions/manifest.toml").as_posix()) + '"]\n'
        "eval_seconds = 1.0\n[env]\nnum_envs = 16\nepisode_s = 1.0\n"
        "[env.randomization]\nterrain = false\npush = false\nmodel_pool = 2\n"
        "[ppo]\nsteps_per_env = 8\nepochs = 2\nminibatches = 2\n"
        "[net]\nhidden = [32]\ncritic_hidden = [32]\nexperts = 2\nlatent = 16\n"
    )
    cands = tmp_path / "cands.toml"
    cands.write_text('base = "base.toml"\n[[candidates]]\nname = "a"\n'
                     '[[candidates]]\nname = "b"\noverrides = { ppo = { epochs = 1 } }\n')  # fmt: skip
    args = Namespace(candidates=str(cands), config=None, minutes=0.03, snapshots=2, only=None,
                     runs_root=str(tmp_path / "runs"), out=str(tmp_path / "out"), json=False)  # fmt: skip
    assert speed_study.main(args) == 0
    results = json.loads((tmp_path / "out" / "speed_study.json").read_text())
    assert [r["candidate"] for r in results] == ["a", "b"]
    for r in results:
        assert len(r["curve"]) == 2 and r["curve"][-1]["wall_s"] >= 0.03 * 60
        assert 0 <= r["curve"][-1]["completion"] <= 1
    assert json.loads((tmp_path / "runs" / "tiny_speed_b" / "config.json").read_text())["ppo"]["epochs"] == 1
    assert "| b | ppo.epochs=1 | " in (tmp_path / "out" / "speed_study.md").read_text()
    assert (tmp_path / "out" / "speed_study.png").stat().st_size > 1000


def test_speed_study_candidates_file_errors_name_the_field(tmp_path):
    from gmt_train.speed_study import load_candidates

    bad = tmp_path / "c.toml"
    bad.write_text("[[candidates]]\noverrides = {}\n")
    with pytest.raises(ValueError, match=r"c.toml: candidates\[0\]: field 'name'"):
        load_candidates(str(bad))
