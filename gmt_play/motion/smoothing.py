"""Smooth curves over time: minimum-jerk blends and a zero-phase Gaussian filter."""

from __future__ import annotations

import math

import numpy as np


def minimum_jerk(s: np.ndarray) -> np.ndarray:
    """0 -> 1 with zero velocity and acceleration at both ends (s clipped to [0, 1])."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


def gaussian_smooth(x: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Gaussian filter along axis 0 with edge padding (so held start/end values stay put)."""
    if sigma_frames <= 0:
        return x.copy()
    half = int(math.ceil(3 * sigma_frames))
    k = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma_frames) ** 2)
    k /= k.sum()
    flat = x.reshape(x.shape[0], -1)
    padded = np.pad(flat, ((half, half), (0, 0)), mode="edge")
    out = np.stack([np.convolve(padded[:, i], k, mode="valid") for i in range(flat.shape[1])], axis=1)
    return out.reshape(x.shape)
