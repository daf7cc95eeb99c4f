"""ONNX policies through onnxruntime (CPU, or CUDA when the provider is available)."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import cast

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
        self._binding: tuple | None = None  # (names, binding, outputs), for the current gating_name

    def _bound(self, names: list[str]):
        """An IOBinding over preallocated numpy buffers: the per-step call skips `run`'s feed checks and
        conversions and the output allocation (same kernels, same results). CPU sessions only, with
        fixed output shapes; None otherwise."""
        if self._binding is not None and self._binding[0] == names:
            return self._binding
        self._binding = (names, None, None)
        if self.session.get_providers() != ["CPUExecutionProvider"]:
            return self._binding
        types = {"tensor(float)": np.float32, "tensor(double)": np.float64}
        outputs = {o.name: o for o in self.session.get_outputs()}
        inputs = {i.name: i for i in self.session.get_inputs()}
        if inputs[self.obs_name].type != "tensor(float)" or (
            self.time_input and inputs[self.time_input].type != "tensor(float)"
        ):
            return self._binding
        bufs = []
        for n in names:
            o = outputs[n]
            shape = [1 if not isinstance(k, int) else k for k in o.shape[:1]] + list(o.shape[1:])
            if o.type not in types or not all(isinstance(k, int) for k in shape) or shape[0] != 1:
                return self._binding
            bufs.append(np.zeros(shape, dtype=types[o.type]))
        binding = self.session.io_binding()
        binding.bind_cpu_input(self.obs_name, self._obs)
        if self.time_input:
            binding.bind_cpu_input(self.time_input, self._time)
        for n, b in zip(names, bufs):
            binding.bind_output(n, "cpu", 0, b.dtype, list(b.shape), b.ctypes.data)
        # The session's own call under run_with_iobinding, minus its WebGPU graph-capture bookkeeping.
        sess = getattr(self.session, "_sess", None)
        if sess is not None and hasattr(sess, "run_with_iobinding") and hasattr(binding, "_iobinding"):
            call = functools.partial(sess.run_with_iobinding, binding._iobinding, None)
        else:  # pragma: no cover - other onnxruntime layouts
            call = functools.partial(self.session.run_with_iobinding, binding)
        self._binding = (names, call, bufs)
        return self._binding

    @property
    def providers(self) -> list[str]:
        return list(self.session.get_providers())

    def run_outputs(self, names: list[str], obs: np.ndarray, time_step: int | None = None) -> list[np.ndarray]:
        self._obs[0] = obs
        feed = {self.obs_name: self._obs}
        if self.time_input:
            self._time[0, 0] = 0 if time_step is None else time_step
            feed[self.time_input] = self._time
        # Dense float tensors: the outputs bound above are the network's own (no sparse or map outputs).
        return cast(list[np.ndarray], self.session.run(names, feed))

    def __call__(self, obs: np.ndarray, time_step: int | None = None) -> PolicyOutput:
        names = [self.action_name] + ([self.gating_name] if self.gating_name else [])
        kept = self._binding
        _, run, bufs = kept if kept is not None and kept[0] == names else self._bound(names)
        if run is None:
            out = self.run_outputs(names, obs, time_step)
        else:  # the bound inputs are these buffers: fill them, run
            self._obs[0] = obs
            if self.time_input:
                self._time[0, 0] = 0 if time_step is None else time_step
            run()
            out = bufs
        return PolicyOutput(actions=out[0][0].copy(), gating=out[1][0].copy() if self.gating_name else None)
