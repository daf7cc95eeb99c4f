"""Kinematic viewer: `gmt-play view` replays motions on the G1 in the browser (viser + mjviser).

Kept import-light (the CLI imports `gmt_play.viewer.cli` for every command); `MotionViewer` and
`Playback` load viser and mjviser on first access.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from gmt_play.viewer.app import MotionViewer, Playback, demo_motion

__all__ = ["MotionViewer", "Playback", "demo_motion"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from gmt_play.viewer import app

        return getattr(app, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
