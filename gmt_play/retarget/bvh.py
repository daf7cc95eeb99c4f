"""BVH motion capture files: a parser and vectorised forward kinematics.

Format (Biovision Hierarchy)::

    HIERARCHY
    ROOT Hips
    {
        OFFSET 0 0 0
        CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
        JOINT Spine
        {
            OFFSET 0 10 0
            CHANNELS 3 Zrotation Xrotation Yrotation
            End Site
            {
                OFFSET 0 5 0
            }
        }
    }
    MOTION
    Frames: 2
    Frame Time: 0.0333333
    <one line per frame: every joint's channel values, in hierarchy order>

Conventions implemented by `forward_kinematics` (those of the common BVH exporters: CMU,
LAFAN1, MotionBuilder, Blender):
  - rotation channels are Euler angles in degrees, applied in the order they are listed, as
    intrinsic rotations: `Zrotation Yrotation Xrotation` gives R = Rz · Ry · Rx;
  - a joint's translation from its parent is its OFFSET; position channels, where a joint has
    them (normally only the root), replace the matching OFFSET component;
  - global: R_j = R_parent · R_local, p_j = p_parent + R_parent · t_j.
Positions stay in file units and the file's axes (y up for almost every BVH); `formats.bvh.read_bvh`
converts to metres and the robot frame.

Every problem raises `MotionFormatError` naming the file, the line (and keyword) and what was
expected. `Frames:` is checked against `Limits` (frames, and the bytes the values and the joint
poses would take) before any frame is read. "End Site" blocks are kept as offsets
(`BvhData.end_sites`) but are not joints.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gmt_play import quat
from gmt_play.motion.errors import MotionFormatError
from gmt_play.motion.validate import DEFAULT_LIMITS, Limits, check_array_bytes, check_file_size, check_frames

# channel name (lower case) -> (spelling we store, kind, axis)
_CHANNELS: dict[str, tuple[str, str, int]] = {
    f"{a}{kind}": (f"{a.upper()}{kind}", kind, i) for kind in ("position", "rotation") for i, a in enumerate("xyz")
}
CHANNEL_NAMES: tuple[str, ...] = tuple(v[0] for v in _CHANNELS.values())
MAX_JOINTS = 10_000  # real skeletons have tens to a few hundred; more means a broken or hostile file


@dataclass
class BvhData:
    """A parsed BVH file, in file units and file axes."""

    path: str
    joint_names: list[str]
    parents: list[int]  # -1 for a root; a parent always comes before its children
    offsets: np.ndarray  # (J, 3) OFFSET of each joint
    channels: list[tuple[str, ...]]  # per joint, e.g. ("Zrotation", "Yrotation", "Xrotation")
    frame_time: float  # seconds, as written
    values: np.ndarray  # (T, C) float64: every frame's channel values
    end_sites: dict[int, list[np.ndarray]] = field(default_factory=dict)  # joint index -> End Site OFFSETs

    @property
    def num_frames(self) -> int:
        return int(self.values.shape[0])

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def fps(self) -> float:
        """1 / frame_time, snapped to a whole number when the written time is just that one rounded
        (CMU writes .0083333 for 120 fps)."""
        fps = 1.0 / self.frame_time
        return float(round(fps)) if abs(fps - round(fps)) < 1e-4 * fps else fps

    def columns(self) -> list[int]:
        """Index of each joint's first channel in `values`."""
        return np.concatenate([[0], np.cumsum([len(c) for c in self.channels])[:-1]]).astype(int).tolist()


class _Tokens:
    """The HIERARCHY part as a stream of (token, line number); lines are counted from 1."""

    def __init__(self, path: str, lines: list[str], first_line: int = 1):
        self.path = path
        self._items = [(tok, n) for n, line in enumerate(lines, first_line) for tok in line.split()]
        self._i = 0
        self.last_line = first_line + len(lines) - 1

    def peek(self) -> tuple[str, int] | None:
        return self._items[self._i] if self._i < len(self._items) else None

    def next(self, expected: str) -> tuple[str, int]:
        item = self.peek()
        if item is None:
            raise MotionFormatError(
                self.path, f"line {self.last_line}", f"file ends inside HIERARCHY; expected {expected} (truncated?)"
            )
        self._i += 1
        return item

    def expect(self, keyword: str) -> int:
        tok, line = self.next(f"'{keyword}'")
        if tok != keyword:
            raise MotionFormatError(self.path, f"line {line}", f"expected '{keyword}', found '{tok}'")
        return line

    def rest_of_line(self, line: int, what: str) -> str:
        """The tokens left on `line`, joined (joint names may contain spaces), stopping at '{'."""
        words = []
        while (item := self.peek()) is not None and item[1] == line and item[0] != "{":
            words.append(self.next(what)[0])
        if not words:
            raise MotionFormatError(self.path, f"line {line}", f"expected {what}")
        return " ".join(words)

    def numbers(self, count: int, keyword: str) -> np.ndarray:
        out = np.empty(count)
        for k in range(count):
            tok, line = self.next(f"{count} numbers after {keyword}")
            try:
                out[k] = float(tok)
            except ValueError:
                raise MotionFormatError(
                    self.path, f"{keyword} (line {line})", f"expected {count} numbers, found '{tok}'"
                ) from None
            if not np.isfinite(out[k]):
                raise MotionFormatError(self.path, f"{keyword} (line {line})", f"expected a finite number, got '{tok}'")
        return out


def _parse_channels(tokens: _Tokens) -> tuple[str, ...]:
    _, line = tokens.next("CHANNELS")
    count_tok, _ = tokens.next("the number of channels")
    if not count_tok.isdigit() or int(count_tok) > 6:
        raise MotionFormatError(
            tokens.path, f"CHANNELS (line {line})", f"expected a channel count 0..6, found '{count_tok}'"
        )
    names = []
    for _ in range(int(count_tok)):
        tok, n = tokens.next(f"{count_tok} channel names")
        spec = _CHANNELS.get(tok.lower())
        if spec is None:
            raise MotionFormatError(
                tokens.path,
                f"CHANNELS (line {n})",
                f"unknown channel '{tok}' (expected {count_tok} of {', '.join(CHANNEL_NAMES)})",
            )
        names.append(spec[0])
    if len(set(names)) != len(names):
        raise MotionFormatError(tokens.path, f"CHANNELS (line {line})", f"a channel is repeated in {names}")
    return tuple(names)


def _parse_hierarchy(tokens: _Tokens):
    """Joints in file order. Iterative, not recursive: a hostile file nesting 10^5 joints must get
    a MotionFormatError, not a RecursionError."""
    path = tokens.path
    names: list[str] = []
    parents: list[int] = []
    offsets: list[np.ndarray] = []
    channels: list[tuple[str, ...]] = []
    end_sites: dict[int, list[np.ndarray]] = {}
    stack: list[int] = []  # open joints

    tokens.expect("HIERARCHY")
    while True:
        item = tokens.peek()
        if item is None:
            if stack:
                tokens.next(f"'}}' closing joint '{names[stack[-1]]}'")
            if not names:
                tokens.next("ROOT")
            return names, parents, offsets, channels, end_sites
        tok, line = tokens.next("a joint")
        if tok in ("ROOT", "JOINT"):
            if (tok == "ROOT") != (not stack):
                where = "inside a joint" if stack else "outside any ROOT"
                raise MotionFormatError(
                    path, f"{tok} (line {line})", f"'{tok}' {where}; expected ROOT at top level, JOINT inside"
                )
            name = tokens.rest_of_line(line, f"a joint name after {tok}")
            if name in names:
                raise MotionFormatError(path, f"{tok} (line {line})", f"joint name '{name}' is used twice")
            if len(names) >= MAX_JOINTS:
                raise MotionFormatError(path, f"{tok} (line {line})", f"more than {MAX_JOINTS} joints")
            tokens.expect("{")
            tokens.expect("OFFSET")
            offsets.append(tokens.numbers(3, "OFFSET"))
            nxt = tokens.peek()
            channels.append(_parse_channels(tokens) if nxt is not None and nxt[0] == "CHANNELS" else ())
            names.append(name)
            parents.append(stack[-1] if stack else -1)
            stack.append(len(names) - 1)
        elif tok == "End":
            if not stack:
                raise MotionFormatError(path, f"End Site (line {line})", "End Site outside any joint")
            tokens.expect("Site")
            tokens.expect("{")
            tokens.expect("OFFSET")
            end_sites.setdefault(stack[-1], []).append(tokens.numbers(3, "OFFSET"))
            tokens.expect("}")
        elif tok == "}":
            if not stack:
                raise MotionFormatError(path, f"line {line}", "'}' without an open joint")
            stack.pop()
        else:
            raise MotionFormatError(
                path, f"line {line}", f"unexpected '{tok}' in HIERARCHY (expected JOINT, End Site, '}}' or ROOT)"
            )


def _header_value(path: str, lines: list[str], i: int, key: str) -> tuple[str, int]:
    """The text after 'key:' on the next non-blank line at or after index i."""
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i >= len(lines):
        raise MotionFormatError(path, key, f"missing after MOTION (file ends at line {len(lines)}; truncated?)")
    line = lines[i].strip()
    if not line.lower().startswith(key.lower()):
        raise MotionFormatError(path, f"{key} (line {i + 1})", f"expected '{key}: ...', found '{line[:60]}'")
    return line[len(key) :].lstrip(":").strip(), i + 1


def _locate_bad_frame(path: str, rows: list[tuple[int, str]], num_channels: int) -> MotionFormatError:
    """The frame values did not parse as a (frames, channels) table: say which line is wrong."""
    split = [(n, line.split()) for n, line in rows]
    for k, (n, words) in enumerate(split):
        if len(words) != num_channels:
            return MotionFormatError(
                path,
                f"frame {k} (line {n})",
                f"expected {num_channels} values (one per channel in HIERARCHY), found {len(words)}",
            )
    for k, (n, words) in enumerate(split):
        for w in words:
            try:
                float(w)
            except ValueError:
                return MotionFormatError(path, f"frame {k} (line {n})", f"expected numbers, found '{w}'")
    return MotionFormatError(path, "MOTION", "frame values are not a table of numbers")


def _parse_motion(
    path: str, lines: list[str], start: int, num_channels: int, num_joints: int, limits: Limits = DEFAULT_LIMITS
) -> tuple[float, np.ndarray]:
    """Frames, Frame Time and the (T, C) values; `start` is the index of the line after MOTION."""
    text, i = _header_value(path, lines, start, "Frames")
    if not text.isdigit():
        raise MotionFormatError(path, f"Frames (line {i})", f"expected a whole number of frames, found '{text}'")
    frames, frames_line = int(text), i
    # `Frames:` is a claim: check what it would allocate (the values, then every joint's position
    # and orientation from forward kinematics) before reading a frame.
    check_frames(path, f"Frames (line {frames_line})", frames, limits)
    check_array_bytes(
        path,
        f"Frames (line {frames_line})",
        frames * (num_channels + 7 * num_joints) * 8,
        f"{frames} frames x {num_channels} channels (and {num_joints} joint poses)",
        limits,
    )
    text, i = _header_value(path, lines, i, "Frame Time")
    try:
        frame_time = float(text)
    except ValueError:
        frame_time = float("nan")
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise MotionFormatError(path, f"Frame Time (line {i})", f"expected seconds per frame > 0, found '{text}'")
    if frames < 1:
        raise MotionFormatError(path, f"Frames (line {frames_line})", "the file has no frames (expected Frames >= 1)")

    rows = [(n, line) for n, line in enumerate(lines[i:], i + 1) if line.strip()]
    if len(rows) != frames:
        hint = "truncated file?" if len(rows) < frames else "extra lines after the last frame?"
        raise MotionFormatError(
            path, "Frames", f"header says {frames} frames but {len(rows)} frame lines follow ({hint})"
        )
    try:  # numpy's parser: no Python float per value
        values = np.loadtxt([line for _, line in rows], dtype=np.float64, comments=None, ndmin=2)
    except ValueError:
        values = None
    if values is None or values.shape != (frames, num_channels):
        raise _locate_bad_frame(path, rows, num_channels)
    bad = ~np.isfinite(values)
    if bad.any():
        k = int(np.nonzero(bad.any(axis=1))[0][0])
        raise MotionFormatError(path, f"frame {k} (line {rows[k][0]})", "expected finite numbers, found nan/inf")
    return frame_time, values


def parse_bvh_text(text: str, path: str | Path = "<bvh>", limits: Limits = DEFAULT_LIMITS) -> BvhData:
    path = str(path)
    lines = text.splitlines()
    motion_at = next((i for i, line in enumerate(lines) if line.strip() == "MOTION"), None)
    tokens = _Tokens(path, lines[:motion_at] if motion_at is not None else lines)
    names, parents, offsets, channels, end_sites = _parse_hierarchy(tokens)
    if motion_at is None:
        raise MotionFormatError(path, "MOTION", "missing: expected a MOTION section after HIERARCHY (truncated file?)")
    num_channels = sum(len(c) for c in channels)
    if num_channels == 0:
        raise MotionFormatError(path, "CHANNELS", "no joint has channels, so there is no motion")
    frame_time, values = _parse_motion(path, lines, motion_at + 1, num_channels, len(names), limits)
    return BvhData(path, names, parents, np.array(offsets), channels, frame_time, values, end_sites)


def parse_bvh(path: str | Path, limits: Limits = DEFAULT_LIMITS) -> BvhData:
    check_file_size(path, limits)
    raw = Path(path).read_bytes()
    if b"\0" in raw[:4096]:
        raise MotionFormatError(path, None, "binary data; expected a BVH text file starting with HIERARCHY")
    return parse_bvh_text(raw.decode("utf-8", errors="replace"), path, limits)


def _axis_quats(axis: int, degrees: np.ndarray) -> np.ndarray:
    """(T, 4) rotations by `degrees` about one coordinate axis."""
    half = np.radians(degrees) / 2
    q = np.zeros(degrees.shape + (4,))
    q[..., 0] = np.cos(half)
    q[..., 1 + axis] = np.sin(half)
    return q


def _local_transforms(bvh: BvhData, j: int, column: int) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3) translation from the parent and (T, 4) local rotation of joint j, every frame at once."""
    t = np.repeat(bvh.offsets[j][None], bvh.num_frames, axis=0)
    q = np.zeros((bvh.num_frames, 4))
    q[:, 0] = 1.0
    for k, name in enumerate(bvh.channels[j]):
        _, kind, axis = _CHANNELS[name.lower()]
        v = bvh.values[:, column + k]
        if kind == "position":
            t[:, axis] = v
        else:
            q = quat.mul(q, _axis_quats(axis, v))  # right-multiply: intrinsic, in listed order
    return t, q


def forward_kinematics(bvh: BvhData) -> tuple[np.ndarray, np.ndarray]:
    """Global positions (T, J, 3) in file units and orientations (T, J, 4) w,x,y,z of every joint.

    Loops over joints (parents come first), each step vectorised over all frames.
    """
    T, J = bvh.num_frames, bvh.num_joints
    pos = np.empty((T, J, 3))
    rot = np.empty((T, J, 4))
    for j, column in enumerate(bvh.columns()):
        t, q = _local_transforms(bvh, j, column)
        p = bvh.parents[j]
        if p < 0:
            pos[:, j], rot[:, j] = t, q
        else:
            pos[:, j] = pos[:, p] + quat.rotate(rot[:, p], t)
            rot[:, j] = quat.mul(rot[:, p], q)
    return pos, quat.normalize(rot)


def rest_positions(bvh: BvhData) -> np.ndarray:
    """(J, 3) joint positions of the rest pose (all rotations zero, root at its OFFSET), file units:
    the skeleton's proportions without any motion, which is what unit detection measures."""
    pos = np.zeros((bvh.num_joints, 3))
    for j, p in enumerate(bvh.parents):
        pos[j] = bvh.offsets[j] + (pos[p] if p >= 0 else 0.0)
    return pos
