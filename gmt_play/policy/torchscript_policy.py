"""TorchScript policies (e.g. GMT's released student). Output: actions, or (actions, gating)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from gmt_play.policy.base import PolicyOutput


class TorchUnavailableError(ValueError):
    """A TorchScript policy was given but torch cannot be imported (it is an optional extra)."""


def import_torch(path: str | Path) -> Any:
    """torch, imported on first use: the playground and the ONNX runtime run without it."""
    try:
        import torch
    except ImportError as err:
        raise TorchUnavailableError(
            f"{path}: a TorchScript policy needs torch, which is not installed ({err}); "
            "install it with: pip install 'gmt-play[torch]' (or give an ONNX policy)"
        ) from err
    return torch


class TorchScriptPolicy:
    def __init__(self, path: str | Path, input_size: int | None = None):
        torch = import_torch(path)
        self.path = str(path)
        torch.set_num_threads(1)
        try:
            # torch.jit.load reads TorchScript archives only (no pickled Python objects run).
            self.module = torch.jit.load(self.path, map_location="cpu").eval()
        except Exception as err:
            raise ValueError(f"{self.path}: not a loadable TorchScript module: {err}") from err
        self.metadata: dict[str, str] = {}
        self.input_size = int(input_size) if input_size else self._probe_input_size()
        self._torch = torch

    def _probe_input_size(self) -> int:
        """TorchScript stores no input shape: read it from the first Linear/Conv weight's fan-in."""
        for _, param in self.module.named_parameters():
            if param.dim() == 2:
                return int(param.shape[1])
        raise ValueError(f"{self.path}: cannot tell the input size; give it in the policy config")

    def __call__(self, obs: np.ndarray, time_step: int | None = None) -> PolicyOutput:
        torch = self._torch
        with torch.inference_mode():
            out = self.module(torch.from_numpy(np.asarray(obs, dtype=np.float32)[None]))
        if isinstance(out, (tuple, list)):
            actions = out[0][0].numpy().copy()
            gating = out[1][0].numpy().copy() if len(out) > 1 else None
            return PolicyOutput(actions=actions, gating=gating)
        return PolicyOutput(actions=out[0].numpy().copy())
