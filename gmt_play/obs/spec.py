"""Observation specs as data: an ordered list of terms, reference groups and history groups.

  TermSpec        one term, optional `components` (indices to keep), `clip` ([lo, hi]), `scale`
                  (number or list), `params` passed to the term (e.g. joint_vel zero=[4, 5, 10, 11]).
                  A value is: the term's output -> components -> clip -> scale (Isaac Lab's order:
                  clip before scale).
  ReferenceGroup  reference terms at a list of future `offsets` (policy steps), written frame by
                  frame: [all terms at offset 0, all terms at offset 1, ...].
  HistoryGroup    the last `length` records of a group of items, one record per policy step, each
                  computed at its own step and kept (never recomputed from the present). Items may be
                  robot terms, reference terms (the reference at that step's motion time, as the
                  policy saw it then) and whole reference groups.
                    layout           "step": record after record, a step's values together (GMT);
                                     "term": each item's `length` values, then the next item's
                                     (Isaac Lab's per-term history, flattened)
                    include_current  false (default, GMT): the present step is appended after the
                                     policy call, so the group holds only past steps; true (Isaac
                                     Lab): the present step is the newest entry
                    fill             "zeros" (default, GMT's deque of zeros) or "first" (Isaac Lab's
                                     CircularBuffer: the episode's first record fills older slots)
                    order            "oldest_first" (default) or "newest_first" (HumanoidVerse)
The same term may appear any number of times.
"""

from __future__ import annotations

import copy
import functools
import inspect
import json
import operator
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import NamedTuple, cast

import numpy as np

from gmt_play.obs.context import ObsContext
from gmt_play.obs.terms import TERMS, Term


@dataclass
class TermSpec:
    term: str
    scale: float | list[float] = 1.0
    components: list[int] | None = None
    params: dict = field(default_factory=dict)
    clip: list[float] | None = None  # [lo, hi], applied before the scale


@dataclass
class ReferenceGroup:
    offsets: list[int]
    terms: list[TermSpec]
    name: str = "reference"


HISTORY_LAYOUTS = ("step", "term")
HISTORY_FILLS = ("zeros", "first")
HISTORY_ORDERS = ("oldest_first", "newest_first")


@dataclass
class HistoryGroup:
    length: int
    terms: Sequence[TermSpec | ReferenceGroup]  # the items of one record
    name: str = "history"
    layout: str = "step"
    include_current: bool = False
    fill: str = "zeros"
    order: str = "oldest_first"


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


def _check_term(ts: TermSpec) -> Term:
    """The term, after checking its params and clip against what it declares."""
    if ts.term not in TERMS:
        raise SpecError(f"unknown observation term {ts.term!r}; known: {sorted(TERMS)}")
    t = TERMS[ts.term]
    unknown = sorted(set(ts.params) - set(t.params))
    if unknown:
        raise SpecError(f"term {ts.term!r}: unknown params {unknown}; it takes {list(t.params) or 'none'}")
    missing = [p for p in t.required if p not in ts.params]
    if missing:
        raise SpecError(f"term {ts.term!r} needs params {missing}")
    for key, allowed in t.choices.items():
        if key in ts.params and ts.params[key] not in allowed:
            raise SpecError(f"term {ts.term!r}: {key} = {ts.params[key]!r}; expected one of {list(allowed)}")
    if ts.clip is not None:
        ok = isinstance(ts.clip, (list, tuple)) and len(ts.clip) == 2
        if not ok or not all(isinstance(v, (int, float)) for v in ts.clip) or ts.clip[0] > ts.clip[1]:
            raise SpecError(f"term {ts.term!r}: clip must be [lo, hi] with lo <= hi, got {ts.clip!r}")
    return t


def _term_size(ts: TermSpec, nj: int, na: int) -> int:
    full = _check_term(ts).dim(nj, na, ts.params)
    if ts.components is not None:
        bad = [c for c in ts.components if not 0 <= c < full]
        if bad:
            raise SpecError(f"term {ts.term!r} has {full} components; components {bad} are out of range")
        return len(ts.components)
    return full


def _group_size(g: ReferenceGroup, nj: int, na: int) -> int:
    for t in g.terms:
        _check_term(t)
        if TERMS[t.term].kind != "reference":
            raise SpecError(f"reference group {g.name!r}: {t.term!r} is not a reference term")
    return sum(_term_size(t, nj, na) for t in g.terms) * len(g.offsets)


def _item_size(it: TermSpec | ReferenceGroup, nj: int, na: int) -> int:
    return _term_size(it, nj, na) if isinstance(it, TermSpec) else _group_size(it, nj, na)


def _check_history(h: HistoryGroup) -> None:
    if h.length < 1:
        raise SpecError(f"history group {h.name!r}: length must be >= 1, got {h.length}")
    for key, allowed in (("layout", HISTORY_LAYOUTS), ("fill", HISTORY_FILLS), ("order", HISTORY_ORDERS)):
        if getattr(h, key) not in allowed:
            raise SpecError(f"history group {h.name!r}: {key} = {getattr(h, key)!r}; expected one of {list(allowed)}")
    if not isinstance(h.include_current, bool):
        raise SpecError(f"history group {h.name!r}: include_current must be true or false")
    for it in h.terms:
        if isinstance(it, HistoryGroup):
            raise SpecError(f"history group {h.name!r}: history groups do not nest")


@dataclass(frozen=True)
class Segment:
    """One contiguous block of the observation vector, for layouts and mismatch messages."""

    name: str
    start: int
    size: int


# A compiled spec is a list of writers: each evaluates one term and writes it into its place.
Writer = Callable[[ObsContext], None]
_FLOATS = (np.dtype(np.float32), np.dtype(np.float64))
# np.concatenate without its __array_function__ dispatch (a Python call that lists the arguments)
_concatenate = getattr(np.concatenate, "_implementation", np.concatenate)


class _TermParts(NamedTuple):
    """What a term's value is made of: its function and params, then components, clip and scale."""

    fn: Callable
    params: dict
    comps: np.ndarray | None
    scale: np.ndarray | None  # None: 1
    lo: np.float64 | None  # clip bounds, float64: a float32 term (last_action) is clipped as the
    hi: np.float64  # float64 value the spec defines; hi is read only where lo is set

    @property
    def plain(self) -> bool:
        return self.comps is None and self.lo is None and self.scale is None


def _term_parts(ts: TermSpec, offsets: tuple[int, ...] | None) -> _TermParts:
    params = dict(ts.params)
    if offsets is not None:
        params["offsets"] = offsets
    scale = None if np.ndim(ts.scale) == 0 and float(cast(float, ts.scale)) == 1.0 else np.asarray(ts.scale, np.float64)
    lo, hi = (None, None) if ts.clip is None else (np.float64(ts.clip[0]), np.float64(ts.clip[1]))
    comps = None if ts.components is None else np.array(ts.components, dtype=np.intp)
    return _TermParts(TERMS[ts.term].fn, params, comps, scale, lo, cast(np.float64, hi))


def _full_value(parts: _TermParts) -> Callable[[ObsContext], np.ndarray]:
    """The term's value as the spec defines it: output (as float64 unless a float array), its
    components, clipped, times scale."""
    fn, params, comps, scale, lo, hi = parts

    def value(ctx: ObsContext) -> np.ndarray:
        v = fn(ctx, **params)
        if not (isinstance(v, np.ndarray) and v.dtype in _FLOATS):
            v = np.asarray(v, dtype=np.float64)
        if comps is not None:
            v = v.take(comps, axis=-1)
        if lo is not None:
            v = np.minimum(np.maximum(v, lo), hi)  # np.clip, minus its wrapper
        if scale is not None:
            v = v * scale
        return v

    return value


def _term_writer(ts: TermSpec, offsets: tuple[int, ...] | None, dst: np.ndarray) -> Writer:
    """Evaluate `ts` (at `offsets` for a reference term) and write it into `dst`, a view of the output.

    The spec defines a value as float64: the term's output, its `components`, clipped to `clip`,
    times `scale`, then stored as float32. This does exactly that arithmetic, skipping only what
    cannot change a bit: upcasting float32 before a multiplication (numpy upcasts float32 * float64
    itself) and a scale of 1.
    """
    parts = _term_parts(ts, offsets)
    shape = dst.shape
    if parts.plain:
        fn, params = parts.fn, parts.params

        # The common plain term: its value as it is (one call per step, so no per-call branching).
        def write(ctx: ObsContext) -> None:
            v = fn(ctx, **params)
            if not (isinstance(v, np.ndarray) and v.dtype in _FLOATS):
                v = np.asarray(v, dtype=np.float64)
            dst[...] = v if v.shape == shape else v.reshape(shape)

        return write
    value = _full_value(parts)

    def write_full(ctx: ObsContext) -> None:
        v = value(ctx)
        dst[...] = v if v.shape == shape else v.reshape(shape)

    return write_full


def _term_value(ts: TermSpec, offsets: tuple[int, ...] | None) -> Callable[[ObsContext], np.ndarray]:
    """`_term_writer`'s value for a spec built by one concatenation (which flattens each value and
    stores it as float32, rounding as the writer's store does): the same arithmetic."""
    parts = _term_parts(ts, offsets)
    if not parts.plain:
        return _full_value(parts)
    # The term's output as it is. The concatenation converts what is not a float array as the
    # writer does (any value float64 holds exactly rounds to the same float32 either way).
    if not parts.params and TERMS[ts.term].context_field:  # read the field from C: no Python call
        return operator.attrgetter(TERMS[ts.term].context_field)
    fn, params = parts.fn, parts.params
    return fn if _all_defaults(fn, params) else functools.partial(fn, **params)


def _all_defaults(fn: Callable, params: dict) -> bool:
    """Whether every param is a plain value (str, number, bool, None, tuple of ints) equal to fn's own
    default for it: then fn(ctx) is fn(ctx, **params), without a partial's keyword call."""
    sig = inspect.signature(fn).parameters
    for key, value in params.items():
        default = sig[key].default if key in sig else inspect.Parameter.empty
        plain = (
            value is None
            or type(value) in (str, int, float, bool)
            or (type(value) is tuple and all(type(v) is int for v in value))
        )
        if not plain or type(value) is not type(default) or value != default:
            return False
    return True


def _copy_writer(src: np.ndarray, dst: np.ndarray) -> Writer:
    def write(ctx: ObsContext) -> None:
        dst[...] = src

    return write


def _term_key(ts: TermSpec, offsets: tuple[int, ...] | None) -> str | None:
    """Terms with equal keys (term, params, components, clip, scale, offsets) share one evaluation per step."""
    try:
        return json.dumps([asdict(ts), offsets], sort_keys=True)
    except TypeError:  # e.g. a numpy array among the params: never shared
        return None


class _History:
    """One history group: this step's record, the kept past records, and their place in the output.

    Past records sit in a fixed-length buffer, oldest first, shifted by one on `commit` (one small
    memmove: the output needs them contiguous and in order anyway, which a ring index would only
    turn into a gather). For the plain layout (step by step, oldest first) that buffer is the
    output block itself and building costs nothing; other layouts copy it out through views.
    """

    def __init__(self, group: HistoryGroup, block: np.ndarray, cols: list[tuple[int, int]], per: int):
        n = group.length
        kept = n - 1 if group.include_current else n
        frames = block.reshape(n, per)
        self.fill_first = group.fill == "first"
        self.count = 0  # records committed since reset
        if group.layout == "step" and group.order == "oldest_first":
            window = frames
        else:
            window = np.zeros((n, per), dtype=np.float32)
        self.past = window[:kept]
        # The present record: the newest row when the group includes it, else a scratch row.
        self.record = window[n - 1] if group.include_current else np.zeros(per, dtype=np.float32)
        self.views: list[tuple[np.ndarray, np.ndarray]] = []  # (output view, window view)
        if window is not frames:
            ordered = window if group.order == "oldest_first" else window[::-1]
            if group.layout == "step":
                self.views.append((frames, ordered))
            else:
                pos = 0
                for a, b in cols:
                    size = (b - a) * n
                    self.views.append((block[pos : pos + size].reshape(n, b - a), ordered[:, a:b]))
                    pos += size
        self.idle = not self.views and not self.fill_first  # nothing to do at build time

    def emit(self) -> None:
        """After this step's record is written: fill an empty history, lay the records out."""
        if self.fill_first and self.count == 0:
            self.past[...] = self.record
        for dst, src in self.views:
            dst[...] = src

    def commit(self) -> None:
        if len(self.past):
            self.past[:-1] = self.past[1:]  # numpy copies overlapping ranges safely
            self.past[-1] = self.record
        self.count += 1

    def reset(self) -> None:
        self.past[...] = 0.0
        self.record[...] = 0.0
        for dst, _ in self.views:
            dst[...] = 0.0
        self.count = 0


class ObsBuilder:
    """Compiles a spec for a robot (joint / action counts) and builds vectors step after step.

    Compiling turns the spec into writers that put each term straight into its slice of one output
    buffer (reference groups through a strided (frames x record) view), so a step allocates only
    the terms' own results and the returned copy. Terms are pure functions of the context: a term
    that appears twice with the same settings (GMT's proprioception and its history record) is
    evaluated once and copied. History records are written by the same writers into their record
    row, and kept by `commit()`.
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
                n = _group_size(item, num_joints, num_actions)
                per = n // len(item.offsets) if item.offsets else 0
                self.segments.append(Segment(f"{item.name}[{len(item.offsets)} x {per}]", pos, n))
            else:
                _check_history(item)
                per = sum(_item_size(t, num_joints, num_actions) for t in item.terms)
                n = per * item.length
                by = "" if item.layout == "step" else ", by term"
                self.segments.append(Segment(f"{item.name}[{item.length} x {per}{by}]", pos, n))
            pos += n
        self.size = pos
        self._out = np.zeros(self.size, dtype=np.float32)
        self._history: list[_History] = []
        self._writers: list[Writer] = []
        self._written: dict[str, np.ndarray] = {}  # term key -> where this step's value is written
        # The offset tuples `build` asks the reference for (see ObsContext.prefetch).
        self.reference_offsets: list[tuple[int, ...]] = []
        bodies: dict[str, None] = {}
        for item, seg in zip(spec.items, self.segments):
            block = self._out[seg.start : seg.start + seg.size]
            if isinstance(item, HistoryGroup):
                cols = self._columns(item.terms)
                per = cols[-1][1] if cols else 0
                hist = _History(item, block, cols, per)
                for it, (a, b) in zip(item.terms, cols):
                    self._add_item(it, hist.record[a:b])
                self._history.append(hist)
            else:
                self._add_item(item, block)
        for ts in _all_terms(spec):
            bodies.update(dict.fromkeys(TERMS[ts.term].robot_bodies(ts.params)))
        # Robot bodies whose world pose the terms read (ObsContext.body_pose must hold them).
        self.robot_bodies: list[str] = list(bodies)
        self._emit = [h for h in self._history if not h.idle]
        self._pending = False
        # A spec of plain terms only (no groups, histories or shared terms, so nothing reads the
        # output buffer back) is built by one concatenation of the values into a new float32 array:
        # one store instead of one per term, and no copy.
        self._values = None
        if all(isinstance(it, TermSpec) for it in spec.items) and len(self._writers) == len(spec.items):
            plain = cast("list[TermSpec]", spec.items)  # every item a TermSpec, as just checked
            keys = [_term_key(it, None) for it in plain]
            if None not in keys and len(set(keys)) == len(keys):
                self._values = [_term_value(it, (0,) if TERMS[it.term].kind == "reference" else None) for it in plain]

    def _columns(self, items: Sequence[TermSpec | ReferenceGroup]) -> list[tuple[int, int]]:
        """Where each item of a group sits within one record."""
        cols, a = [], 0
        for it in items:
            b = a + _item_size(it, self.nj, self.na)
            cols.append((a, b))
            a = b
        return cols

    def _add_item(self, item: TermSpec | ReferenceGroup, dst: np.ndarray) -> None:
        if isinstance(item, TermSpec):
            ref = TERMS[item.term].kind == "reference"
            self._add(item, (0,) if ref else None, dst.reshape(1, -1) if ref else dst)
            return
        offsets = tuple(int(o) for o in item.offsets)
        cols = self._columns(item.terms)
        frames = dst.reshape(len(offsets), cols[-1][1] if cols else 0)  # frame by frame
        for ts, (a, b) in zip(item.terms, cols):
            self._add(ts, offsets, frames[:, a:b])

    def _add(self, ts: TermSpec, offsets: tuple[int, ...] | None, dst: np.ndarray) -> None:
        if offsets is not None and offsets not in self.reference_offsets:
            self.reference_offsets.append(offsets)
        key = _term_key(ts, offsets)
        if key is not None and key in self._written:
            self._writers.append(_copy_writer(self._written[key], dst))
            return
        if key is not None:
            self._written[key] = dst
        self._writers.append(_term_writer(ts, offsets, dst))

    def layout(self) -> str:
        return ", ".join(f"{s.name}({s.size})" for s in self.segments) + f" = {self.size}"

    def reset(self) -> None:
        for h in self._history:
            h.reset()
        self._pending = False

    def build(self, ctx: ObsContext) -> np.ndarray:
        """The observation for this step. Call `commit()` after the policy has run."""
        if self._values is not None:
            self._pending = True
            return _concatenate([value(ctx) for value in self._values], axis=None, dtype=np.float32)  # a new array
        for write in self._writers:
            write(ctx)
        for h in self._emit:
            h.emit()
        self._pending = True
        return self._out.copy()

    def commit(self) -> None:
        """Keep this step's history records (after the policy call)."""
        if self._pending:
            for h in self._history:
                h.commit()
        self._pending = False


def _all_terms(spec: ObsSpec):
    """Every TermSpec of a spec, inside groups too."""
    stack = list(spec.items)
    while stack:
        it = stack.pop(0)
        if isinstance(it, TermSpec):
            yield it
        else:
            stack[:0] = it.terms


_TERM_KEYS = {"term", "scale", "components", "params", "clip"}
_REFERENCE_KEYS = {"offsets", "terms", "name"}
_HISTORY_KEYS = {"length", "terms", "name", "layout", "include_current", "fill", "order"}


def spec_from_dict(d: dict, source: str = "spec") -> ObsSpec:
    """Parse the file language (TOML or JSON, see docs/observation_specs.md)."""
    if "obs" not in d or not isinstance(d["obs"], list):
        raise SpecError(f"{source}: expected a list 'obs' of items ([[obs]] tables in TOML)")

    def term_of(x: dict, where: str) -> TermSpec:
        if not isinstance(x, dict) or "term" not in x:
            raise SpecError(f"{source}: {where}: expected a table with 'term', got {x!r}")
        unknown = set(x) - _TERM_KEYS
        if unknown:
            raise SpecError(f"{source}: {where}: unknown keys {sorted(unknown)}")
        if x["term"] not in TERMS:
            raise SpecError(f"{source}: {where}: unknown term {x['term']!r}; known: {sorted(TERMS)}")
        ts = TermSpec(x["term"], x.get("scale", 1.0), x.get("components"), dict(x.get("params", {})), x.get("clip"))
        try:
            _check_term(ts)
        except SpecError as err:
            raise SpecError(f"{source}: {where}: {err}") from None
        return ts

    def table(x, key: str, known: set, where: str) -> dict:
        g = x[key]
        if not isinstance(g, dict):
            raise SpecError(f"{source}: {where}.{key}: expected a table, got {g!r}")
        unknown = set(g) - known
        if unknown:
            raise SpecError(f"{source}: {where}.{key}: unknown keys {sorted(unknown)}; known: {sorted(known)}")
        return g

    def reference_of(x: dict, where: str) -> ReferenceGroup:
        g = table(x, "reference", _REFERENCE_KEYS, where)
        if "offsets" not in g:
            raise SpecError(f"{source}: {where}.reference: needs 'offsets' (policy steps ahead)")
        terms = [term_of(t, f"{where}.reference.terms[{j}]") for j, t in enumerate(g.get("terms", []))]
        return ReferenceGroup([int(o) for o in g["offsets"]], terms, g.get("name", "reference"))

    def history_of(x: dict, where: str) -> HistoryGroup:
        g = table(x, "history", _HISTORY_KEYS, where)
        if "length" not in g:
            raise SpecError(f"{source}: {where}.history: needs 'length'")
        items: list[TermSpec | ReferenceGroup] = []
        for j, t in enumerate(g.get("terms", [])):
            w = f"{where}.history.terms[{j}]"
            if isinstance(t, dict) and "history" in t:
                raise SpecError(f"{source}: {w}: history groups do not nest")
            items.append(reference_of(t, w) if isinstance(t, dict) and "reference" in t else term_of(t, w))
        h = HistoryGroup(
            int(g["length"]), items, g.get("name", "history"), g.get("layout", "step"),
            g.get("include_current", False), g.get("fill", "zeros"), g.get("order", "oldest_first"),
        )  # fmt: skip
        try:
            _check_history(h)
        except SpecError as err:
            raise SpecError(f"{source}: {where}: {err}") from None
        return h

    items: list[Item] = []
    for i, x in enumerate(d["obs"]):
        where = f"obs[{i}]"
        if isinstance(x, dict) and "reference" in x:
            items.append(reference_of(x, where))
        elif isinstance(x, dict) and "history" in x:
            items.append(history_of(x, where))
        else:
            items.append(term_of(x, where))
    return ObsSpec(d.get("name", source), items, d.get("description", ""))


def _reference_from_json(it: dict) -> ReferenceGroup:
    return ReferenceGroup(it["offsets"], [TermSpec(**t) for t in it["terms"]], it.get("name", "reference"))


def spec_from_json_dict(d: dict) -> ObsSpec:
    """Inverse of ObsSpec.to_dict (as stored in ONNX metadata; older files lack the newer keys)."""
    items: list[Item] = []
    for it in copy.deepcopy(d["items"]):
        kind = it.pop("kind")
        if kind == "term":
            items.append(TermSpec(**it))
        elif kind == "reference":
            items.append(_reference_from_json(it))
        else:
            inner = [_reference_from_json(t) if "offsets" in t else TermSpec(**t) for t in it.pop("terms")]
            items.append(HistoryGroup(terms=inner, **it))
    return ObsSpec(d["name"], items, d.get("description", ""))
