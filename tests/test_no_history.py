"""The product speaks of the software, never of how it was made.

Every text file git knows about (tracked, or new and not ignored) is searched for the patterns in
HISTORY below: numbered work periods and references to tracker tickets. In the
playground "session" means a browser session and is allowed on its own, as is a flag such as
`--max-sessions 4`. Results and their history belong in model cards (policies/*.md) and in dated
reports under docs/experiments/, written as reports.

The same file checks that every relative markdown link points to a file that exists.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
THIS = Path(__file__).resolve()

HISTORY = re.compile(
    r"sitting"
    r"|(?<![\w-])sessions?[ -][0-9]"  # "session 3", "sessions 6-8", "session-5"; not "--max-sessions 4"
    r"|the issue|\bissues? [0-9]|\(issue|learning issue|this issue|\bissue's",
    re.IGNORECASE,
)
DATA_SUFFIXES = {".csv", ".json", ".jsonl"}  # measured data, not prose
LINK = re.compile(r"\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FENCE = re.compile(r"^(```|~~~).*?^\1[^\n]*$", re.MULTILINE | re.DOTALL)
INLINE_CODE = re.compile(r"`[^`\n]*`")


def _git_files() -> list[Path]:
    """Tracked files and new files git does not ignore, as paths that exist; skips without git."""
    if shutil.which("git") is None:
        pytest.skip("git is not installed: the tracked files cannot be listed")
    if not (REPO / ".git").exists():
        pytest.skip(f"no .git in {REPO}: the tracked files cannot be listed")
    cmd = ["git", "-C", str(REPO), "ls-files", "-z", "--cached", "--others", "--exclude-standard"]
    try:
        out = subprocess.run(cmd, capture_output=True, check=True, timeout=60).stdout
    except (subprocess.CalledProcessError, subprocess.TimeoutExpired, OSError) as err:
        pytest.skip(f"git ls-files failed ({err}): the tracked files cannot be listed")
    names = sorted({n for n in out.decode("utf-8", "surrogateescape").split("\0") if n})
    return [REPO / n for n in names if (REPO / n).is_file()]  # a deleted tracked file is not checked


def _text(path: Path) -> str | None:
    """The file as text, or None for a binary file (a NUL byte, or not UTF-8)."""
    data = path.read_bytes()
    if b"\0" in data[:8192]:
        return None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return None


def test_the_history_pattern_finds_work_history_and_allows_the_playgrounds_sessions():
    for hit in ["in this sitting", "Sittings", "(session 5)", "since session 3", "sessions 6-8",
                "the session-5 recipe", "Session 13 then trained", "the issue's baseline", "issue 6",
                "issues 2-5", "(issue baseline)", "the learning issue's check", "as this issue asks"]:  # fmt: skip
        assert HISTORY.search(hit), hit
    for ok in ["each browser session runs in its own process", "[--max-sessions 4]", "max_sessions 4",
               "sessions are closed after 30 s", "GET /api/sessions/{sid}", "seated or lying",
               "report an issue on the tracker"]:  # fmt: skip
        assert not HISTORY.search(ok), ok


def test_no_work_history_in_the_tracked_text():
    hits = []
    checked = 0
    for path in _git_files():
        if path.resolve() == THIS or path.suffix.lower() in DATA_SUFFIXES:
            continue
        text = _text(path)
        if text is None:
            continue
        checked += 1
        rel = path.relative_to(REPO).as_posix()
        for no, line in enumerate(text.splitlines(), 1):
            m = HISTORY.search(line)
            if m:
                hits.append(f"{rel}:{no}: {m.group(0)!r} in {line.strip()[:160]}")
    assert checked > 0, "no text file was checked"
    assert not hits, "work-history wording (state the fact instead):\n" + "\n".join(hits)


def test_relative_markdown_links_point_to_files_that_exist():
    broken = []
    docs = [p for p in _git_files() if p.suffix.lower() == ".md"]
    assert any(p.name == "README.md" and p.parent == REPO for p in docs), "README.md is not listed by git"
    for path in docs:
        text = _text(path) or ""
        # Links inside code are code, not links.
        text = FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), text)
        rel = path.relative_to(REPO).as_posix()
        for no, line in enumerate(text.splitlines(), 1):
            for target in LINK.findall(INLINE_CODE.sub("", line)):
                if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE) or target.startswith("#"):
                    continue  # http(s), mailto, ... and anchors in the same file
                file_part = target.split("#", 1)[0].split("?", 1)[0]
                if not file_part:
                    continue
                if not (path.parent / file_part).exists():
                    broken.append(f"{rel}:{no}: ({target})")
    assert not broken, "relative links to files that do not exist:\n" + "\n".join(broken)
