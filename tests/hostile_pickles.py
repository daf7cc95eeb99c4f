"""Objects that pickle as calls: what a hostile upload would carry (the payload leaves a marker file)."""

from __future__ import annotations

import os
from pathlib import Path


class Evil:
    """Pickles as a call to os.system."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


class EvilOpen:
    """Pickles as a call to open(..., 'w')."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


class RangeList:
    """Pickles as `list(range(n))`: both globals are admitted, and the call alone allocates n items."""

    def __init__(self, n: int = 50_000_000):
        self.n = n

    def __reduce__(self):
        return (list, (range(self.n),))


class ForgedArray:
    """Pickles as numpy's own array recipe (`_reconstruct` + `__setstate__`) with a state that
    declares `shape` but carries `data`: numpy trusts the shape (an object array listing fewer
    elements than its shape crashes it)."""

    def __init__(self, shape: tuple[int, ...], dtype, data):
        self.shape, self.dtype, self.data = shape, dtype, data

    def __reduce__(self):
        import numpy as np

        try:  # numpy >= 2
            from numpy._core.multiarray import _reconstruct
        except ImportError:  # pragma: no cover - numpy 1.x
            from numpy.core.multiarray import _reconstruct
        return (_reconstruct, (np.ndarray, (0,), b"b"), (1, self.shape, np.dtype(self.dtype), False, self.data))
