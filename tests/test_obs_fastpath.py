"""The optimised observation path against straightforward implementations of the same definitions.

ObsBuilder compiles a spec into writers (strided views into one buffer, shared evaluation of repeated
robot terms, history kept in place), ObsContext.prefetch answers several offset tuples with one
reference query, and the quaternion helpers gather components with index tables. Each must give
exactly, bit for bit, what the plain definition gives: random specs and states below.
"""

from __future__ import annotations

import json
from dataclasses import asdict

import numpy as np
import pytest
from runtime_helpers import walking_motion

from gmt_play import quat
from gmt_play.metrics import tilt_angle
from gmt_play.motion.library import MotionLib
from gmt_play.obs import BUILTIN_SPECS, TERMS, ObsBuilder, ObsContext
from gmt_play.obs.spec import HistoryGroup, ObsSpec, ReferenceGroup, TermSpec
from gmt_play.sim.loop import _feet_and_yaw
from gmt_play.sim.reference import LibReference

NJ = 23

# --- the plain definitions ----------------------------------------------------------------------


def _value(ts: TermSpec, ctx: ObsContext, offsets) -> np.ndarray:
    """A term as the spec defines it: float64 output, its components, clipped, times its scale."""
    fn = TERMS[ts.term].fn
    v = fn(ctx, **ts.params) if offsets is None else fn(ctx, offsets=offsets, **ts.params)
    v = np.asarray(v, dtype=np.float64)
    if ts.components is not None:
        v = v[..., ts.components]
    if ts.clip is not None:
        v = np.clip(v, ts.clip[0], ts.clip[1])
    return v * np.asarray(ts.scale, dtype=np.float64)


def _item_value(it, ctx) -> np.ndarray:
    """A term (reference terms at offset 0) or a reference group, flattened frame by frame."""
    if isinstance(it, TermSpec):
        return _value(it, ctx, (0,) if TERMS[it.term].kind == "reference" else None).ravel()
    offs = tuple(it.offsets)
    return np.concatenate([_value(t, ctx, offs).reshape(len(offs), -1) for t in it.terms], axis=1).ravel()


class PlainBuilder:
    """Item by item, concatenating; histories as lists of every committed float32 record."""

    def __init__(self, spec: ObsSpec):
        self.spec = spec
        self.reset()

    def reset(self):
        self.history = {i: [] for i, it in enumerate(self.spec.items) if isinstance(it, HistoryGroup)}
        self.pending = {}

    def _window(self, h: HistoryGroup, i: int, parts: list) -> list:
        """The group's records as its options define them, from the full list of past records."""
        parts = [p.astype(np.float32) for p in parts]
        record = np.concatenate(parts)
        committed = self.history[i]
        kept = h.length - 1 if h.include_current else h.length
        past = committed[-kept:] if kept else []
        first = committed[0] if committed else record
        pad = np.zeros_like(record) if h.fill == "zeros" else first
        window = [pad] * (kept - len(past)) + past + ([record] if h.include_current else [])
        if h.order == "newest_first":
            window = window[::-1]
        self.pending[i] = record
        if h.layout == "step":
            return window
        bounds = np.cumsum([0] + [p.size for p in parts])
        return [w[a:b] for a, b in zip(bounds[:-1], bounds[1:]) for w in window]

    def build(self, ctx):
        out, self.pending = [], {}
        for i, item in enumerate(self.spec.items):
            if isinstance(item, HistoryGroup):
                out.extend(self._window(item, i, [_item_value(it, ctx) for it in item.terms]))
            else:
                out.append(_item_value(item, ctx))
        return np.concatenate(out).astype(np.float32)

    def commit(self):
        for i, record in self.pending.items():
            self.history[i].append(record)
        self.pending = {}


class PoseReference(LibReference):
    """A clip that also answers body_pose (with the root's pose), for the motion_anchor terms."""

    def body_pose(self, body, times):
        s = self.state(times)
        return s.root_pos.astype(np.float64), s.root_quat_wxyz.astype(np.float64)


# --- random specs and states ----------------------------------------------------------------------


BODIES = ("torso_link", "pelvis", "left_ankle_roll_link")
JOINT_NAMES = tuple(f"joint_{i}" for i in range(NJ))


def _random_params(rng, name: str) -> dict:
    """Params a term needs, and now and then the optional ones."""
    t = TERMS[name]
    p = {}
    if "bodies" in t.params:
        p["bodies"] = [BODIES[i] for i in rng.choice(3, size=rng.integers(1, 4), replace=False)]
    if "zero" in t.params and rng.uniform() < 0.5:
        p["zero"] = [0, 4, 5]
    if "joints" in t.params and rng.uniform() < 0.3:
        p["joints"] = [JOINT_NAMES[i] for i in rng.choice(NJ, size=8, replace=False)]
        p.pop("zero", None)
    for key in ("body", "anchor"):
        if key in t.params and rng.uniform() < 0.3:
            p[key] = BODIES[rng.integers(3)]
    if "frame" in t.params and rng.uniform() < 0.4:
        p["frame"] = ["body", "heading"][rng.integers(2)]
    for key in ("unique", "aligned"):
        if key in t.params and rng.uniform() < 0.5:
            p[key] = True
    return p


def _random_term(rng, kind: str) -> TermSpec:
    names = [n for n, t in TERMS.items() if t.kind == kind]
    name = names[rng.integers(len(names))]
    params = _random_params(rng, name)
    full = TERMS[name].dim(NJ, NJ, params)
    components = None
    if rng.uniform() < 0.4:
        components = sorted(rng.choice(full, size=rng.integers(1, full + 1), replace=False).tolist())
        if rng.uniform() < 0.3:
            components = components[::-1] + components[:1]  # any order, repeats allowed
    size = full if components is None else len(components)
    scale = [1.0, 0.05, -2.5][rng.integers(3)]
    if rng.uniform() < 0.3:
        scale = rng.uniform(-3, 3, size=size).round(3).tolist()
    clip = [-0.5, 0.7] if rng.uniform() < 0.2 else None
    return TermSpec(name, scale, components, params, clip)


def _random_group(rng) -> ReferenceGroup:
    offsets = sorted(rng.choice(60, size=rng.integers(1, 8), replace=False).tolist())
    if rng.uniform() < 0.3:
        offsets = offsets[::-1] + offsets[:1]  # unsorted, a repeat
    return ReferenceGroup(offsets, [_random_term(rng, "reference") for _ in range(rng.integers(1, 5))])


def _random_history(rng, shared: list[TermSpec]) -> HistoryGroup:
    items = [shared[rng.integers(len(shared))] for _ in range(rng.integers(1, 3))]
    items += [_random_term(rng, ["robot", "reference"][rng.integers(2)]) for _ in range(rng.integers(0, 3))]
    if rng.uniform() < 0.3:
        items.insert(rng.integers(len(items) + 1), _random_group(rng))
    pick = lambda options: options[rng.integers(len(options))]  # noqa: E731
    return HistoryGroup(int(rng.integers(1, 5)), items, layout=pick(["step", "term"]),
                        include_current=bool(rng.integers(2)), fill=pick(["zeros", "first"]),
                        order=pick(["oldest_first", "newest_first"]))  # fmt: skip


def _random_spec(rng) -> ObsSpec:
    items = []
    shared = [_random_term(rng, "robot") for _ in range(3)]  # repeated: standalone and in histories
    for _ in range(rng.integers(3, 9)):
        r = rng.uniform()
        if r < 0.3:
            items.append(_random_term(rng, "robot"))
        elif r < 0.45:
            items.append(shared[rng.integers(len(shared))])
        elif r < 0.6:
            items.append(_random_term(rng, "reference"))
        elif r < 0.8:
            items.append(_random_group(rng))
        else:
            items.append(_random_history(rng, shared))
    return ObsSpec("random", items)


def _unit(rng, shape=()) -> np.ndarray:
    q = rng.normal(size=shape + (4,))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _context(rng, step: int, reference) -> ObsContext:
    return ObsContext(
        step=step, control_dt=0.02, joint_pos=rng.normal(size=NJ), joint_vel=rng.normal(size=NJ),
        default_pos=rng.normal(size=NJ), imu_quat=_unit(rng), imu_gyro=rng.normal(size=3),
        imu_lin_vel=rng.normal(size=3), last_action=rng.normal(size=NJ).astype(np.float32),
        root_pos=rng.normal(size=3), root_quat=_unit(rng), root_lin_vel=rng.normal(size=3),
        body_pose={b: (rng.normal(size=3), _unit(rng)) for b in BODIES}, key_body_pos=rng.normal(size=(9, 3)),
        reference=reference, motion_time=None if step % 3 else 0.37 * step, joint_names=JOINT_NAMES,
        ref_joint_index=None if step % 2 else np.arange(NJ)[::-1].copy(),
    )  # fmt: skip


@pytest.fixture(scope="module", params=[np.float32, np.float64], ids=["float32", "float64"])
def reference(request, robot23):
    return PoseReference(MotionLib([walking_motion(seconds=2.0)], robot23, dtype=request.param))


def _compare(spec: ObsSpec, reference, rng, steps: int = 12, prefetch: bool = False) -> None:
    fast, plain = ObsBuilder(spec, NJ, NJ), PlainBuilder(spec)
    for step in range(steps):
        if step == steps // 2:
            fast.reset()
            plain.reset()
        seed = rng.integers(1 << 30)  # two equal contexts: each caches its own reference queries
        ctx, twin = (_context(np.random.default_rng(seed), step, reference) for _ in range(2))
        if prefetch:
            ctx.prefetch([*fast.reference_offsets, (0,)])
        obs = fast.build(ctx)
        assert obs.shape == (fast.size,) and obs.dtype == np.float32
        np.testing.assert_array_equal(obs, plain.build(twin), err_msg=f"{spec} step {step}")
        if rng.uniform() < 0.8:  # a step may also end without committing (e.g. the episode failed)
            fast.commit()
            plain.commit()


def test_random_specs_match_plain_evaluation(reference):
    rng = np.random.default_rng(7)
    for _ in range(40):
        _compare(_random_spec(rng), reference, rng)


def test_specs_of_terms_only_match_plain_evaluation(reference):
    """Specs of distinct plain terms are built by one concatenation instead of writers."""
    rng = np.random.default_rng(13)
    for _ in range(40):
        terms = [_random_term(rng, ["robot", "reference"][rng.integers(2)]) for _ in range(rng.integers(1, 9))]
        spec = ObsSpec("terms", list({json.dumps(asdict(t), sort_keys=True): t for t in terms}.values()))
        assert ObsBuilder(spec, NJ, NJ)._values is not None
        _compare(spec, reference, rng)


@pytest.mark.parametrize("name", sorted(BUILTIN_SPECS))
def test_builtin_specs_match_plain_evaluation(name, reference):
    _compare(BUILTIN_SPECS[name], reference, np.random.default_rng(3), steps=30, prefetch=True)


def test_prefetch_gives_each_tuple_its_own_query(reference):
    rng = np.random.default_rng(11)
    tuples = [(1, 5, 10), (0,), (1,), (7, 3, 3), (40, 2)]
    for step in range(10):
        seed = rng.integers(1 << 30)
        ctx = _context(np.random.default_rng(seed), step, reference)
        ctx.prefetch(tuples)
        plain = _context(np.random.default_rng(seed), step, reference)
        for offsets in tuples:
            a, b = ctx.ref_state(offsets), plain.ref_state(offsets)
            for field in ("root_pos", "root_quat_wxyz", "joint_pos", "root_lin_vel", "root_ang_vel",
                          "joint_vel", "key_body_pos"):  # fmt: skip
                np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=f"{offsets} {field}")


def test_commit_without_build_and_twice_is_a_no_op():
    spec = ObsSpec("h", [HistoryGroup(2, [TermSpec("base_ang_vel")])])
    b = ObsBuilder(spec, NJ, NJ)
    ctx = _context(np.random.default_rng(0), 0, None)
    b.commit()  # nothing built yet
    np.testing.assert_array_equal(b.build(ctx), np.zeros(6))
    b.commit()
    b.commit()  # the second commit must not append the record again
    np.testing.assert_array_equal(b.build(ctx)[:3], np.zeros(3))
    np.testing.assert_array_equal(b.build(ctx)[3:], ctx.imu_gyro.astype(np.float32))


# --- quaternion helpers against the textbook formulas (numpy's np.stack etc.) -----------------------


def _mul(a, b):
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    w = aw * bw - ax * bx - ay * by - az * bz
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    return np.stack([w, x, y, z], axis=-1)


def _cross(a, b):
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _rotate(q, v):
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * _cross(u, v)
    return v + w * t + _cross(u, t)


def _to_matrix(q):
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    m = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                  2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                  2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1)  # fmt: skip
    return m.reshape(q.shape[:-1] + (3, 3))


def _roll_pitch(q):
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    return np.stack([roll, pitch], axis=-1)


def _slerp(a, b, t):
    dot = np.einsum("...i,...i->...", a, b)
    sign = np.where(dot < 0, -1.0, 1.0).astype(a.dtype)
    dot = np.minimum(np.abs(dot), 1.0)
    theta = np.arccos(dot)
    sin_theta = np.sin(theta)
    near = sin_theta < 1e-6
    inv = 1.0 / np.where(near, 1.0, sin_theta)
    wa = np.where(near, 1 - t, np.sin((1 - t) * theta) * inv)
    wb = np.where(near, t, np.sin(t * theta) * inv) * sign
    out = a * wa[..., None] + b * wb[..., None]
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def _same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype, (a.shape, b.shape, a.dtype, b.dtype)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(np.signbit(a), np.signbit(b))  # even the signs of zeros


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("shape", [(), (1,), (20,), (3, 5)])
def test_quaternion_helpers_are_the_textbook_formulas(dtype, shape):
    rng = np.random.default_rng(5)
    q, p = _unit(rng, shape).astype(dtype), _unit(rng, shape).astype(dtype)
    v = rng.normal(size=shape + (3,)).astype(dtype)
    one, bodies = _unit(rng).astype(dtype), rng.normal(size=shape + (9, 3)).astype(dtype)
    _same(quat.mul(q, p), _mul(q, p))
    _same(quat.mul(one, p), _mul(np.broadcast_to(one, p.shape), p))  # one quaternion broadcasts
    _same(quat.rotate(q, v), _rotate(q, v))
    _same(quat.rotate_inv(q, v), _rotate(quat.conj(q), v))
    heading = np.broadcast_to(quat.conj(q)[..., None, :], shape + (9, 4))
    _same(quat.rotate_inv(q[..., None, :], bodies), _rotate(heading, bodies))
    _same(quat.to_matrix(q), _to_matrix(q))
    conj = np.array([1.0, -1.0, -1.0, -1.0], dtype=dtype)
    _same(quat.conj(q), q * conj)
    _same(quat.relative_rot6d(q, p), _to_matrix(_mul(q * conj, p))[..., :, :2].reshape(shape + (6,)))
    ones = np.broadcast_to(one * conj, p.shape)  # one quaternion against many: it broadcasts
    _same(quat.relative_rot6d(one, p), _to_matrix(_mul(ones, p))[..., :, :2].reshape(shape + (6,)))
    _same(quat.rotate_inv(one, v), _rotate(np.broadcast_to(one * conj, shape + (4,)), v))
    _same(quat.roll_pitch(q), _roll_pitch(q))
    _same(np.stack(quat.to_euler_xyz(q)[:2], axis=-1), _roll_pitch(q))
    half = quat.yaw(q) / 2
    zeros = np.zeros_like(half)
    _same(quat.yaw_quat(q), np.stack([np.cos(half), zeros, zeros, np.sin(half)], axis=-1))
    _same(quat.normalize(2 * q), 2 * q / np.linalg.norm(2 * q, axis=-1, keepdims=True))
    for other in (p, -q, (q + 1e-4 * p) / np.linalg.norm(q + 1e-4 * p, axis=-1, keepdims=True), q):
        other = other.astype(dtype)
        for t in (rng.uniform(size=shape).astype(dtype), np.zeros(shape, dtype), np.ones(shape, dtype)):
            _same(quat.slerp(q, other, t), _slerp(q, other, t))
    up = np.broadcast_to(np.array([0.0, 0.0, 1.0]), shape + (3,))
    _same(tilt_angle(q), np.arccos(np.clip(_rotate(q, up)[..., 2], -1.0, 1.0)))


def test_step_record_yaw_rates_are_the_rotations_they_replace():
    rng = np.random.default_rng(9)
    for _ in range(500):
        q, v = _unit(rng), rng.normal(size=3) * 3
        kinematics = np.zeros((1, 31))
        kinematics[0, :4], kinematics[0, 4:7] = q, v  # the root's quaternion and body-frame angular velocity
        assert float(_feet_and_yaw(kinematics)[2][0]) == float(_rotate(q, v)[2])
        # the reference's yaw rate: its angular velocity in its heading frame, z
        for dtype in (np.float32, np.float64):
            qr, vr = q.astype(dtype), v.astype(dtype)
            assert float(vr[2]) == float(quat.rotate_inv(quat.yaw_quat(qr), vr)[2])
