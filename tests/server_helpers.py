"""Test policies and apps for the playground tests."""

from __future__ import annotations

from pathlib import Path


def gating_policy(folder: Path, experts: int = 3, name: str = "moe_test", action: float = 0.0) -> Path:
    """A GMT-official-sized ONNX policy with a gating output and gmt-play metadata; every action is
    `action` (zero: the robot holds its default pose until it tips over)."""
    import torch

    from gmt_play.obs import GMT_OFFICIAL
    from gmt_play.policy.config import from_preset
    from gmt_play.policy.metadata import write_metadata

    class Net(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.body = torch.nn.Linear(2154, 23)
            self.gate = torch.nn.Linear(2154, experts)

        def forward(self, obs):
            return self.body(obs) * 0.0 + action, torch.softmax(self.gate(obs), dim=-1)

    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.onnx"
    torch.manual_seed(0)
    torch.onnx.export(Net(), torch.zeros(1, 2154), str(path), input_names=["obs"],
                      output_names=["actions", "gating"], dynamo=False)  # fmt: skip
    cfg = from_preset("gmt", "gmt-official")
    cfg.gating_output = "gating"
    write_metadata(path, cfg, GMT_OFFICIAL)
    return path


def raising_policy(folder: Path, name: str = "boom") -> Path:
    """A GMT-sized TorchScript policy that loads (its all-zero probe passes) but raises on every real
    observation, with a sidecar config on the GMT preset."""
    import torch

    class Boom(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.body = torch.nn.Linear(2154, 23)

        def forward(self, obs):
            if bool(obs.abs().sum() > 0):
                raise RuntimeError("boom: the forward pass failed")
            return self.body(obs) * 0.0

    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.pt"
    torch.jit.script(Boom()).save(str(path))
    (folder / f"{name}.toml").write_text('base = "gmt"\n')
    return path
