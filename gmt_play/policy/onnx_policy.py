"""ONNX policies through onnxruntime (CPU, or CUDA when the provider is available)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gmt_play.policy.base import PolicyOutput


class OnnxPolicy:
    def __init__(self, path: str | Path, gating_output: str | None = None, providers: list[str] | None = None):
        import onnxruntime as ort

        self.path = str(path)
        if providers is None:
            available = ort.get_available_providers()
            providers = [p for p in ("CUDAExecutionProvider", "CPUExecutionProvider") if p in available]
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1  # one small MLP per step: threads cost more than they give
        opts.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(self.path, sess_options=opts, providers=providers)
        except Exception as err:  # onnxruntime raises its own exception types
            raise ValueError(f"{self.path}: not a loadable ONNX model: {err}") from err
        self.metadata: dict[str, str] = dict(self.session.get_modelmeta().custom_metadata_map)
        inputs = {i.name: i for i in self.session.get_inputs()}
        self.obs_name = "obs" if "obs" in inputs else next(iter(inputs))
        shape = inputs[self.obs_name].shape
        if not isinstance(shape[-1], int):
            raise ValueError(f"{self.path}: input '{self.obs_name}' has no fixed size ({shape})")
        self.input_size = int(shape[-1])
        self.time_input = "time_step" if "time_step" in inputs else None
        self.output_names = [o.name for o in self.session.get_outputs()]
        self.action_name = "actions" if "actions" in self.output_names else self.output_names[0]
        self.gating_name = gating_output or self.metadata.get("gating_output") or None
        if self.gating_name and self.gating_name not in self.output_names:
            raise ValueError(f"{self.path}: gating output {self.gating_name!r} not among outputs {self.output_names}")
        self._obs = np.zeros((1, self.input_size), dtype=np.float32)
        self._time = np.zeros((1, 1), dtype=np.float32)

    @property
    def providers(self) -> list[str]:
        return self.session.get_providers()

    def run_outputs(self, names: list[str], obs: np.ndarray, time_step: int | None = None) -> list[np.ndarray]:
        self._obs[0] = obs
        feed = {self.obs_name: self._obs}
        if self.time_input:
            self._time[0, 0] = 0 if time_step is None else time_step
            feed[self.time_input] = self._time
        return self.session.run(names, feed)

    def __call__(self, obs: np.ndarray, time_step: int | None = None) -> PolicyOutput:
        names = [self.action_name] + ([self.gating_name] if self.gating_name else [])
        out = self.run_outputs(names, obs, time_step)
        return PolicyOutput(actions=out[0][0].copy(), gating=out[1][0].copy() if self.gating_name else None)
