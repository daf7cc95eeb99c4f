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
