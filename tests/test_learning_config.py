"""Run configs: TOML/JSON filled into the dataclasses by field type, errors that name the file, the
field and the expected type; the model config built from the run's NetConfig; the command line."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest
from gmt_train.networks import ModelConfig
from gmt_train.run_config import NetConfig, RunConfig, load_run_config, run_config_from_dict

CONFIGS = sorted(p for p in Path("training/configs").glob("*.toml") if not p.name.startswith("data_"))


@pytest.mark.parametrize("path", [p for p in CONFIGS if p.name != "speed_study.toml"], ids=lambda p: p.name)
def test_every_shipped_run_config_loads_with_its_types(path):
    cfg = load_run_config(str(path))
    assert isinstance(cfg.env.randomization.friction_range, tuple) and isinstance(cfg.net.hidden, tuple)
    assert isinstance(cfg.ppo.lr, float) and isinstance(cfg.env.num_envs, int)
    again = run_config_from_dict(json.loads(json.dumps(cfg.to_dict())), "round trip")  # as config.json holds it
    assert again == cfg


def _load(tmp_path, text: str, suffix: str = ".toml"):
    p = tmp_path / f"c{suffix}"
    p.write_text(text)
    return load_run_config(str(p))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[env]\nnum_envs = "many"', r"c.toml: field 'env.num_envs': expected int, got str 'many'"),
        ("seed = true", r"c.toml: field 'seed': expected int, got bool True"),
        ("[env.randomization]\nfriction_range = [0.1]", r"field 'env.randomization.friction_range': expected \[float, float\]"),
        ('[net]\nhidden = [64, "x"]', r"field 'net.hidden\[1\]': expected int, got str 'x'"),
        ("[ppo]\nmax_std = 'high'", r"field 'ppo.max_std': expected float or null, got str 'high'"),
        ("data = 'motions/manifest.toml'", r"field 'data': expected a list of str"),
        ("env = 3", r"field 'env': expected a table, got int 3"),
        ("[ppo]\nepoch = 2", r"c.toml: unknown field 'ppo.epoch'; known in 'ppo': \[.*'epochs'"),
        ("name = ", r"c.toml: not valid TOML"),
    ],
)  # fmt: skip
def test_a_bad_field_is_refused_with_file_field_and_type(tmp_path, text, message):
    with pytest.raises(ValueError, match=message):
        _load(tmp_path, text)


def test_values_are_converted_by_field_type(tmp_path):
    cfg = _load(tmp_path, "fps = 60\n[ppo]\nlr = 1\n[env.randomization]\npush_velocity = [0, 1]\n")
    assert cfg.fps == 60.0 and isinstance(cfg.fps, float) and isinstance(cfg.ppo.lr, float)
    assert cfg.env.randomization.push_velocity == (0.0, 1.0)
    js = _load(tmp_path, json.dumps({"fps": None, "ppo": {"max_std": None, "critic_lr": 5e-4}}), ".json")
    assert js.fps is None and js.ppo.max_std is None and js.ppo.critic_lr == 5e-4


def test_runs_go_under_the_current_directory_unless_a_config_names_a_folder():
    assert RunConfig().run_dir == Path("runs") / "teacher"
    assert load_run_config("training/configs/generalist.toml").run_dir == Path("training/runs/generalist")


def test_the_model_config_is_the_runs_net_config_plus_its_input_layout():
    from gmt_train.teacher import model_config

    net = NetConfig(experts=3, hidden=(48, 24), gate_hidden=(12,), critic_hidden=(40,), latent=16, conv_channels=8,
                    critic_window=False, ref_skip=True, plain_hidden=(96,))  # fmt: skip
    cfg = dataclasses.replace(RunConfig(), net=net)
    mc = model_config(cfg, "teacher", 159 + 59 * 21)
    for f in dataclasses.fields(NetConfig):
        assert getattr(mc, f.name) == getattr(net, f.name), f.name
    assert (mc.base_dim, mc.next_frame, mc.window) == (159, True, 20)


def test_checkpoints_model_configs_load_with_the_keys_they_have():
    """A checkpoint stores ModelConfig flat; one made before a key existed gets that key's default."""
    old = {"base_dim": 159, "next_frame": True, "window": 20, "latent": 128, "experts": 4, "moe": True,
           "hidden": [128, 64], "gate_hidden": [32], "critic_hidden": [256, 128], "conv_channels": 32,
           "num_actions": 23, "init_std": 0.8}  # fmt: skip
    mc = ModelConfig.from_dict(old)
    assert mc.hidden == (128, 64) and mc.critic_window is True and mc.ref_skip is False and mc.default_pos == ()
    assert ModelConfig.from_dict(mc.to_dict()) == mc
    with pytest.raises(ValueError, match=r"ckpt: field 'base_dim': expected int"):
        ModelConfig.from_dict({**old, "base_dim": "159"}, "ckpt")


def test_the_command_line_registers_every_command_without_loading_torch():
    code = ("import sys; from gmt_train.cli import build_parser; p = build_parser(); "
            "sub = next(a for a in p._actions if a.__class__.__name__ == '_SubParsersAction'); "
            "print(list(sub.choices), 'torch' in sys.modules, 'mujoco' in sys.modules)")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    commands = ["bench", "curate", "teacher", "student", "evaluate", "ablate", "ablate-summary", "speed-study", "plot",
                "card", "export"]  # fmt: skip
    assert out == f"{commands} False False"
