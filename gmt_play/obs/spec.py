"""Observation specs as data: an ordered list of terms, reference groups and history groups.

  TermSpec        one term, optional `components` (indices to keep), `scale` (number or list),
                  `params` passed to the term (e.g. joint_vel zero=[4, 5, 10, 11]).
  ReferenceGroup  reference terms at a list of future `offsets` (policy steps), written frame by
                  frame: [all terms at offset 0, all terms at offset 1, ...].
  HistoryGroup    the previous `length` values of a group of robot terms, oldest first, zeros
                  before the episode had that many steps. The current value is appended after the
                  policy call (GMT's convention), so the group never contains the present step.
The same term may appear any number of times.
"""

from __future__ import annotations

import copy
import json
from dataclasses import asdict, dataclass, field

import numpy as np

from gmt_play.obs.context import ObsContext
from gmt_play.obs.terms import TERMS


@dataclass
class TermSpec:
    term: str
    scale: float | list[float] = 1.0
    components: list[int] | None = None
    params: dict = field(default_factory=dict)


@dataclass
class ReferenceGroup:
    offsets: list[int]
    terms: list[TermSpec]
    name: str = "reference"


@dataclass
class HistoryGroup:
    length: int
    terms: list[TermSpec]
    name: str = "history"


Item = TermSpec | ReferenceGroup | HistoryGroup


@dataclass
class ObsSpec:
    name: str
    items: list[Item]
    description: str = ""

    def to_dict(self) -> dict:
        out = []
        for it in self.items:
            d = asdict(it)
            kind = "term" if isinstance(it, TermSpec) else "reference" if isinstance(it, ReferenceGroup) else "history"
            out.append({"kind": kind, **d})
        return {"name": self.name, "description": self.description, "items": out}

    def to_json(self) -> str:
        return json.dumps(self.to_dict())


class SpecError(ValueError):
    pass


def _term_size(ts: TermSpec, nj: int, na: int) -> int:
    if ts.term not in TERMS:
        raise SpecError(f"unknown observation term {ts.term!r}; known: {sorted(TERMS)}")
    full = TERMS[ts.term].dim(nj, na)
    if ts.components is not None:
        bad = [c for c in ts.components if not 0 <= c < full]
        if bad:
            raise SpecError(f"term {ts.term!r} has {full} components; components {bad} are out of range")
        return len(ts.components)
    return full


@dataclass(frozen=True)
class Segment:
    """One contiguous block of the observation vector, for layouts and mismatch messages."""

    name: str
    start: int
    size: int


class ObsBuilder:
    """Compiles a spec for a robot (joint / action counts) and builds vectors step after step."""

    def __init__(self, spec: ObsSpec, num_joints: int, num_actions: int):
        self.spec = spec
        self.nj, self.na = num_joints, num_actions
        self.segments: list[Segment] = []
        self._history: list[tuple[HistoryGroup, int, np.ndarray]] = []  # group, record size, buffer
        pos = 0
        for item in spec.items:
            if isinstance(item, TermSpec):
                n = _term_size(item, num_joints, num_actions)
                self.segments.append(Segment(item.term, pos, n))
            elif isinstance(item, ReferenceGroup):
                per = sum(_term_size(t, num_joints, num_actions) for t in item.terms)
                for t in item.terms:
                    if TERMS[t.term].kind != "reference":
                        raise SpecError(f"reference group {item.name!r}: {t.term!r} is not a reference term")
                n = per * len(item.offsets)
                self.segments.append(Segment(f"{item.name}[{len(item.offsets)} x {per}]", pos, n))
            else:
                per = sum(_term_size(t, num_joints, num_actions) for t in item.terms)
                for t in item.terms:
                    if TERMS[t.term].kind != "robot":
                        raise SpecError(f"history group {item.name!r}: {t.term!r} is not a robot term")
                if item.length < 1:
                    raise SpecError(f"history group {item.name!r}: length must be >= 1, got {item.length}")
                n = per * item.length
                self._history.append((item, per, np.zeros((item.length, per), dtype=np.float32)))
                self.segments.append(Segment(f"{item.name}[{item.length} x {per}]", pos, n))
            pos += n
        self.size = pos
        self._pending: list[np.ndarray] = []
        self._out = np.zeros(self.size, dtype=np.float32)

    def layout(self) -> str:
        return ", ".join(f"{s.name}({s.size})" for s in self.segments) + f" = {self.size}"

    def reset(self) -> None:
        for _, _, buf in self._history:
            buf[:] = 0.0
        self._pending = []

    @staticmethod
    def _eval(ts: TermSpec, ctx: ObsContext, offsets=None) -> np.ndarray:
        t = TERMS[ts.term]
        v = t.fn(ctx, **ts.params) if offsets is None else t.fn(ctx, offsets=offsets, **ts.params)
        v = np.asarray(v, dtype=np.float64)
        if ts.components is not None:
            v = v[..., ts.components]
        return v * np.asarray(ts.scale, dtype=np.float64)

    def build(self, ctx: ObsContext) -> np.ndarray:
        """The observation for this step. Call `commit()` after the policy has run."""
        out = self._out
        pos = 0
        hist_i = 0
        self._pending = []
        for item, seg in zip(self.spec.items, self.segments):
            if isinstance(item, TermSpec):
                kind = TERMS[item.term].kind
                v = self._eval(item, ctx, (0,) if kind == "reference" else None).ravel()
            elif isinstance(item, ReferenceGroup):
                offs = tuple(int(o) for o in item.offsets)
                v = np.concatenate(
                    [self._eval(t, ctx, offs).reshape(len(offs), -1) for t in item.terms], axis=1
                ).ravel()
            else:
                group, per, buf = self._history[hist_i]
                hist_i += 1
                self._pending.append(np.concatenate([self._eval(t, ctx).ravel() for t in group.terms]))
                v = buf.ravel()
            out[pos : pos + seg.size] = v
            pos += seg.size
        return out.copy()

    def commit(self) -> None:
        """Append this step's history records (after the policy call)."""
        for (_, _, buf), rec in zip(self._history, self._pending):
            buf[:-1] = buf[1:]
            buf[-1] = rec
        self._pending = []


def spec_from_dict(d: dict, source: str = "spec") -> ObsSpec:
    """Parse the file language (TOML or JSON, see docs/observation_specs.md)."""
    if "obs" not in d or not isinstance(d["obs"], list):
        raise SpecError(f"{source}: expected a list 'obs' of items ([[obs]] tables in TOML)")

    def term_of(x: dict, where: str) -> TermSpec:
        if not isinstance(x, dict) or "term" not in x:
            raise SpecError(f"{source}: {where}: expected a table with 'term', got {x!r}")
        unknown = set(x) - {"term", "scale", "components", "params"}
        if unknown:
            raise SpecError(f"{source}: {where}: unknown keys {sorted(unknown)}")
        if x["term"] not in TERMS:
            raise SpecError(f"{source}: {where}: unknown term {x['term']!r}; known: {sorted(TERMS)}")
        return TermSpec(x["term"], x.get("scale", 1.0), x.get("components"), dict(x.get("params", {})))

    items: list[Item] = []
    for i, x in enumerate(d["obs"]):
        where = f"obs[{i}]"
        if "reference" in x:
            g = x["reference"]
            if "offsets" not in g:
                raise SpecError(f"{source}: {where}.reference: needs 'offsets' (policy steps ahead)")
            terms = [term_of(t, f"{where}.reference.terms[{j}]") for j, t in enumerate(g.get("terms", []))]
            items.append(ReferenceGroup([int(o) for o in g["offsets"]], terms, g.get("name", "reference")))
        elif "history" in x:
            g = x["history"]
            if "length" not in g:
                raise SpecError(f"{source}: {where}.history: needs 'length'")
            terms = [term_of(t, f"{where}.history.terms[{j}]") for j, t in enumerate(g.get("terms", []))]
            items.append(HistoryGroup(int(g["length"]), terms, g.get("name", "history")))
        else:
            items.append(term_of(x, where))
    return ObsSpec(d.get("name", source), items, d.get("description", ""))


def spec_from_json_dict(d: dict) -> ObsSpec:
    """Inverse of ObsSpec.to_dict (as stored in ONNX metadata)."""
    items: list[Item] = []
    for it in copy.deepcopy(d["items"]):
        kind = it.pop("kind")
        if kind == "term":
            items.append(TermSpec(**it))
        elif kind == "reference":
            items.append(
                ReferenceGroup(it["offsets"], [TermSpec(**t) for t in it["terms"]], it.get("name", "reference"))
            )
        else:
            items.append(HistoryGroup(it["length"], [TermSpec(**t) for t in it["terms"]], it.get("name", "history")))
    return ObsSpec(d["name"], items, d.get("description", ""))
