"""GMT's Adaptive Sampling: random clipping into sub-clips and tracking-performance-based probabilities.

Random clipping: clips longer than `max_len` (10 s) are cut into sub-clips of at most `max_len`,
starting from a random offset of up to `max_offset` (2 s), and re-cut every `recut_every` resets.
Each sub-clip i keeps a completion level c_i (starts at 10, times 0.99 each time it is completed,
floor 1), an early-termination threshold E_i = 0.25·exp((c_i − 1)/(10 − 1)·ln(0.6/0.25)) and a
sampling level s_i = min(E_max_key_body_i / 0.15, 1)^5 when c_i = 1, else c_i; probabilities are the
normalised s_i. E_max_key_body_i is the largest key-body error of sub-clip i's latest episode.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

C_START, C_MIN, C_DECAY = 10.0, 1.0, 0.99
E_LOW, E_HIGH = 0.25, 0.6


@dataclass
class SamplingConfig:
    adaptive: bool = True  # False: uniform over sub-clips, fixed threshold E_HIGH
    max_len: float = 10.0
    max_offset: float = 2.0
    recut_every: int = 20000  # episode resets between re-cuts
    # Termination threshold of a mastered sub-clip (the paper's 0.25 m). Raising it toward E_HIGH
    # keeps training on states with larger errors, from which the policy must learn to recover.
    e_low: float = E_LOW

    def to_dict(self) -> dict:
        return asdict(self)


def error_threshold(c: np.ndarray, e_low: float = E_LOW) -> np.ndarray:
    """E_i from the completion level (0.6 m at c = 10, e_low, by default 0.25 m, at c = 1)."""
    return e_low * np.exp((np.asarray(c) - 1.0) / (C_START - 1.0) * np.log(E_HIGH / e_low))


def sampling_level(c: np.ndarray, e_max: np.ndarray) -> np.ndarray:
    c = np.asarray(c, dtype=np.float64)
    mastered = np.minimum(np.asarray(e_max, dtype=np.float64) / 0.15, 1.0) ** 5
    return np.where(c <= C_MIN, mastered, c)


def cut_clip(duration: float, max_len: float, offset: float) -> list[tuple[float, float]]:
    """Sub-clips (start, end) of a clip: whole if short, else windows of max_len from `offset`."""
    if duration <= max_len:
        return [(0.0, duration)]
    out, start = [], 0.0
    first_end = min(offset, duration) if offset > 0 else max_len
    if first_end > 0.5:  # a leading piece shorter than the offset, unless it is tiny
        out.append((0.0, first_end))
        start = first_end
    while start < duration - 1e-9:
        end = min(start + max_len, duration)
        if end - start < 0.5 and out:  # fold a tiny tail into the previous piece (may exceed max_len slightly)
            out[-1] = (out[-1][0], end)
            break
        out.append((start, end))
        start = end
    return out


class AdaptiveSampler:
    """Which (clip, start, end) each reset gets, and the per-sub-clip termination threshold."""

    def __init__(self, durations: np.ndarray, config: SamplingConfig, rng: np.random.Generator):
        self.durations = np.asarray(durations, dtype=np.float64)
        self.config = config
        self.rng = rng
        self.resets = 0
        self.recut()

    def recut(self) -> None:
        clips, starts, ends = [], [], []
        for i, d in enumerate(self.durations):
            offset = self.rng.uniform(0.0, self.config.max_offset) if d > self.config.max_len else 0.0
            for s, e in cut_clip(float(d), self.config.max_len, offset):
                clips.append(i)
                starts.append(s)
                ends.append(e)
        new_clip = np.array(clips, dtype=np.int64)
        n = len(new_clip)
        c, e_max = np.full(n, C_START), np.full(n, 1.0)
        if hasattr(self, "c"):
            # A clip's new pieces inherit the mean level of its old ones: re-cutting must not undo
            # what the curriculum learned.
            for i in np.unique(new_clip):
                old = self.clip == i
                c[new_clip == i] = self.c[old].mean()
                e_max[new_clip == i] = self.e_max[old].mean()
        self.clip, self.start, self.end = new_clip, np.array(starts), np.array(ends)
        self.c, self.e_max = c, e_max
        self.cuts = getattr(self, "cuts", 0) + 1

    def state_dict(self) -> dict:
        """The whole curriculum (cut, levels, latest errors, RNG), so a resumed run continues it."""
        return {"clip": self.clip.copy(), "start": self.start.copy(), "end": self.end.copy(), "c": self.c.copy(),
                "e_max": self.e_max.copy(), "resets": self.resets, "cuts": self.cuts,
                "rng": self.rng.bit_generator.state}  # fmt: skip

    def load_state_dict(self, state: dict) -> bool:
        """Continue a saved curriculum; False (nothing changed) when it was made for other clips.

        A state that holds only the levels `c` (no cut, errors or RNG) is restored when the fresh cut
        happens to have as many sub-clips (the cut is random, so usually it does not)."""
        if "clip" not in state:
            c = np.asarray(state["c"], dtype=np.float64)
            if len(c) != self.num_subclips:
                return False
            self.c = c.copy()
            return True
        clip, end = np.asarray(state["clip"], dtype=np.int64), np.asarray(state["end"], dtype=np.float64)
        # Another data set: sub-clips would point at clips that are not there or are shorter.
        if len(clip) == 0 or clip.max() >= len(self.durations) or np.any(end > self.durations[clip] + 1e-6):
            return False
        self.clip, self.start, self.end = clip.copy(), np.asarray(state["start"], dtype=np.float64).copy(), end.copy()
        self.c = np.asarray(state["c"], dtype=np.float64).copy()
        self.e_max = np.asarray(state["e_max"], dtype=np.float64).copy()
        self.resets, self.cuts = int(state["resets"]), int(state["cuts"])
        self.rng.bit_generator.state = state["rng"]
        return True

    @property
    def num_subclips(self) -> int:
        return len(self.clip)

    def probabilities(self) -> np.ndarray:
        if not self.config.adaptive:
            return np.full(self.num_subclips, 1.0 / self.num_subclips)
        s = sampling_level(self.c, self.e_max)
        total = s.sum()
        return s / total if total > 0 else np.full(len(s), 1.0 / len(s))

    def thresholds(self, sub: np.ndarray) -> np.ndarray:
        if not self.config.adaptive:
            return np.full(np.shape(sub), E_HIGH)
        return error_threshold(self.c[sub], self.config.e_low)

    def sample(self, n: int) -> np.ndarray:
        self.resets += n
        if self.resets >= self.config.recut_every:
            self.resets = 0
            self.recut()
        return self.rng.choice(self.num_subclips, size=n, p=self.probabilities())

    def update(self, sub: np.ndarray, completed: np.ndarray, max_key_error: np.ndarray) -> None:
        """After episodes end: completed sub-clips decay their level; every one records its max error."""
        sub = np.asarray(sub)
        done = sub[np.asarray(completed, dtype=bool)]
        np.multiply.at(self.c, done, C_DECAY)
        np.maximum(self.c, C_MIN, out=self.c)
        self.e_max[sub] = max_key_error

    def locate(self, clip: np.ndarray, t: np.ndarray) -> np.ndarray:
        """The sub-clip of `clip` that contains motion time `t` (for episodes running across a re-cut)."""
        clip, t = np.asarray(clip), np.asarray(t)
        inside = (self.clip[None, :] == clip[:, None]) & (self.start[None, :] <= t[:, None] + 1e-9)
        # the last piece of the clip that starts before t
        score = np.where(inside, self.start[None, :], -np.inf)
        return np.argmax(score, axis=1)

    def stats(self) -> dict:
        p = self.probabilities()
        top = np.argsort(p)[::-1][:5]
        return {
            "entropy": float(-(p * np.log(np.maximum(p, 1e-12))).sum()),
            "max_entropy": float(np.log(len(p))),
            "mean_level": float(self.c.mean()),
            "mastered": int((self.c <= C_MIN).sum()),
            "top": [(int(self.clip[i]), float(self.start[i]), float(p[i])) for i in top],
        }
