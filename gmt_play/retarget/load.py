"""`load_human_motion(path)`: a human motion file straight to a G1 `Motion` (read + retarget with defaults).

The playground's upload calls this for .npy / .bvh files. The readers are imported at module level
on purpose: without them this module does not import, and the caller's ImportError handling reports
that retargeting is unavailable instead of failing half-way through an upload.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from gmt_play.motion.motion import Motion
from gmt_play.retarget.formats import load_human
from gmt_play.retarget.retarget import RetargetConfig, retarget


def load_human_motion(
    path: str | Path, dof: int = 23, fps: float = 50.0, config: RetargetConfig | None = None, **options: Any
) -> Motion:
    """Read `path` with `load_human(path, **options)` and retarget it; the quality report is in
    `motion.meta["quality"]`."""
    motion, _ = retarget(load_human(path, **options), dof=dof, fps=fps, config=config)
    return motion
