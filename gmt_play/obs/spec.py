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
from collections.abc import Callable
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


# A compiled spec is a list of writers: each evaluates one term and writes it into its place.
Writer = Callable[[ObsContext], None]
_FLOATS = (np.dtype(np.float32), np.dtype(np.float64))


def _term_writer(ts: TermSpec, offsets: tuple[int, ...] | None, dst: np.ndarray) -> Writer:
    """Evaluate `ts` (at `offsets` for a reference term) and write it into `dst`, a view of the output.

    The spec defines a value as float64: the term's output, its `components`, times `scale`, then
    stored as float32. This does exactly that arithmetic, skipping only what cannot change a bit:
    upcasting float32 before a multiplication (numpy upcasts float32 * float64 itself) and a scale of 1.
    """
    fn = TERMS[ts.term].fn
    params = dict(ts.params)
    comps = None if ts.components is None else np.array(ts.components, dtype=np.intp)
    scale = None if np.ndim(ts.scale) == 0 and float(ts.scale) == 1.0 else np.asarray(ts.scale, dtype=np.float64)
    shape = dst.shape

    def write(ctx: ObsContext) -> None:
        v = fn(ctx, **params) if offsets is None else fn(ctx, offsets=offsets, **params)
        if not (isinstance(v, np.ndarray) and v.dtype in _FLOATS):
            v = np.asarray(v, dtype=np.float64)
        if comps is not None:
            v = v.take(comps, axis=-1)
        if scale is not None:
            v = v * scale
        dst[...] = v.reshape(shape)

    return write


def _copy_writer(src: np.ndarray, dst: np.ndarray) -> Writer:
    def write(ctx: ObsContext) -> None:
        dst[...] = src

    return write


def _term_key(ts: TermSpec) -> str | None:
    """Robot terms with equal keys (term, params, components, scale) share one evaluation per step."""
    try:
        return json.dumps(asdict(ts), sort_keys=True)
    except TypeError:  # e.g. a numpy array among the params: never shared
        return None


class ObsBuilder:
    """Compiles a spec for a robot (joint / action counts) and builds vectors step after step.

    Compiling turns the spec into writers that put each term straight into its slice of one output
    buffer (reference groups through a strided (frames x record) view), so a step allocates only
    the terms' own results and the returned copy. Terms are pure functions of the context: a robot
    term that appears twice with the same settings (GMT's proprioception and its history record) is
    evaluated once and copied. History buffers live inside the output buffer and shift in place on
    `commit()`.
    """

    def __init__(self, spec: ObsSpec, num_joints: int, num_actions: int):
        self.spec = spec
        self.nj, self.na = num_joints, num_actions
        self.segments: list[Segment] = []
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
                self.segments.append(Segment(f"{item.name}[{item.length} x {per}]", pos, n))
            pos += n
        self.size = pos
        self._out = np.zeros(self.size, dtype=np.float32)
        # (history buffer: a (length, record) view of the output, this step's record)
        self._history: list[tuple[np.ndarray, np.ndarray]] = []
        self._writers: list[Writer] = []
        self._written: dict[str, np.ndarray] = {}  # robot-term key -> where this step's value is written
        # The offset tuples `build` asks the reference for (see ObsContext.prefetch).
        self.reference_offsets: list[tuple[int, ...]] = []
        for item, seg in zip(spec.items, self.segments):
            block = self._out[seg.start : seg.start + seg.size]
            if isinstance(item, TermSpec):
                ref = TERMS[item.term].kind == "reference"
                self._add(item, (0,) if ref else None, block.reshape(1, -1) if ref else block)
            elif isinstance(item, ReferenceGroup):
                offsets = tuple(int(o) for o in item.offsets)
                cols = self._columns(item.terms)
                frames = block.reshape(len(offsets), cols[-1][1] if cols else 0)  # frame by frame
                for ts, (a, b) in zip(item.terms, cols):
                    self._add(ts, offsets, frames[:, a:b])
            else:
                cols = self._columns(item.terms)
                record = np.zeros(cols[-1][1] if cols else 0, dtype=np.float32)
                for ts, (a, b) in zip(item.terms, cols):
                    self._add(ts, None, record[a:b])
                self._history.append((block.reshape(item.length, record.size), record))
        self._pending = False

    def _columns(self, terms: list[TermSpec]) -> list[tuple[int, int]]:
        """Where each term of a group sits within one record."""
        cols, a = [], 0
        for ts in terms:
            b = a + _term_size(ts, self.nj, self.na)
            cols.append((a, b))
            a = b
        return cols

    def _add(self, ts: TermSpec, offsets: tuple[int, ...] | None, dst: np.ndarray) -> None:
        if offsets is not None and offsets not in self.reference_offsets:
            self.reference_offsets.append(offsets)
        key = _term_key(ts) if offsets is None else None
        if key is not None and key in self._written:
            self._writers.append(_copy_writer(self._written[key], dst))
            return
        if key is not None:
            self._written[key] = dst
        self._writers.append(_term_writer(ts, offsets, dst))

    def layout(self) -> str:
        return ", ".join(f"{s.name}({s.size})" for s in self.segments) + f" = {self.size}"

    def reset(self) -> None:
        for buf, _ in self._history:
            buf[:] = 0.0
        self._pending = False

    def build(self, ctx: ObsContext) -> np.ndarray:
        """The observation for this step. Call `commit()` after the policy has run."""
        for write in self._writers:
            write(ctx)
        self._pending = True
        return self._out.copy()

    def commit(self) -> None:
        """Append this step's history records (after the policy call)."""
        if self._pending:
            for buf, record in self._history:
                buf[:-1] = buf[1:]  # numpy copies overlapping ranges safely
                buf[-1] = record
        self._pending = False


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
