"""A policy's expert atlas, served as static files from `<policies>/<policy name>.atlas/`.

Only regular files inside that folder are served: a request path with `..`, `.` or empty segments,
a hidden name, a backslash or a NUL byte is refused, and so is anything whose real path (symlinks
resolved) lies outside the folder. A path ending in `/` is that folder's index.html.
"""

from __future__ import annotations

from pathlib import Path

INDEX = "index.html"


def atlas_file(root: Path, path: str) -> Path | None:
    """The file that `path` (relative, '/'-separated, as requested) names inside `root`, or None."""
    if "\\" in path or "\x00" in path:
        return None
    parts = path.split("/")
    if parts[-1] == "":
        parts[-1] = INDEX
    if any(p in ("", ".", "..") or p.startswith(".") for p in parts):
        return None
    try:
        top = root.resolve(strict=True)
        found = root.joinpath(*parts).resolve(strict=True)
    except (OSError, RuntimeError):  # missing, or a symlink loop
        return None
    if not found.is_relative_to(top) or not found.is_file():
        return None
    return found
