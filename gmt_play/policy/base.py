"""One interface over ONNX and TorchScript policies: observation in, actions (and gating) out."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass
class PolicyOutput:
    actions: np.ndarray  # (A,) raw network output
    gating: np.ndarray | None = None  # (n_experts,) MoE gating weights, when the policy has them
    extras: dict[str, np.ndarray] = field(default_factory=dict)  # other named outputs


class Policy(Protocol):
    path: str
    input_size: int
    metadata: dict[str, str]  # string metadata stored in the file (may be empty)

    def __call__(self, obs: np.ndarray, time_step: int | None = None) -> PolicyOutput: ...
