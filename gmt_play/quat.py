"""Vectorised quaternion helpers. Every quaternion here is w, x, y, z (MuJoCo's order).

The control loop calls these on one quaternion or a few dozen, where numpy's per-call overhead,
not arithmetic, is the cost. So they avoid the Python-level wrappers np.stack, np.clip,
np.linalg.norm and np.cross, and gather components with index tables instead of one numpy call per
component. Every product and sum is still the textbook formula's, in its order, so the results
are bit for bit those of the plain implementations (tests/test_obs_fastpath.py checks this).
"""

from __future__ import annotations

import numpy as np

# The cross product a x b = (a1 b2 - a2 b1, a2 b0 - a0 b2, a0 b1 - a1 b0) with one gather per
# operand: row 0 of the gathered products holds the first terms, row 1 the second.
_CROSS_A = np.array([[1, 2, 0], [2, 0, 1]])
_CROSS_B = np.array([[2, 0, 1], [1, 2, 0]])


def _norm(v: np.ndarray) -> np.ndarray:
    """np.linalg.norm(v, axis=-1, keepdims=True) for real arrays (the same computation, without its checks)."""
    return np.sqrt(np.add.reduce(v * v, axis=-1, keepdims=True))


def normalize(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q)
    return q / _norm(q)


def xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 3:4], q[..., :3]], axis=-1)


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def conj(q: np.ndarray) -> np.ndarray:
    if q.dtype is _F64 and q.size == 4:  # one quaternion
        w, x, y, z = q.ravel().tolist()
        return np.array([w, -x, -y, -z]).reshape(q.shape)  # x * -1 == -x, signed zeros too
    return q * np.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


# Products of two quaternions' components, p[..., 4 i + j] = a_i b_j (w, x, y, z = 0, 1, 2, 3), and
# sums of them, term by term in the order of the textbook formulas below, so that every rounding
# is the same; multiplying by a sign of +-1 is exact, and so is x + (-y) == x - y.
#   w = a0 b0 - a1 b1 - a2 b2 - a3 b3        x = a0 b1 + a1 b0 + a2 b3 - a3 b2
#   y = a0 b2 - a1 b3 + a2 b0 + a3 b1        z = a0 b3 + a1 b2 - a2 b1 + a3 b0
_MUL_FIRST = np.array([0, 1, 2, 3])
_MUL_REST = np.array([[5, 4, 7, 6], [10, 11, 8, 9], [15, 14, 13, 12]])
_MUL_SIGN = np.array([[-1.0, 1.0, -1.0, 1.0], [-1.0, 1.0, 1.0, -1.0], [-1.0, -1.0, 1.0, 1.0]])
# Rotation matrix entries, row by row, as c + 2 (p[A] + sign p[B]) with c = 1 - 2(...) on the diagonal:
#   1 - 2(yy + zz)   2(xy - wz)       2(xz + wy)
#   2(xy + wz)       1 - 2(xx + zz)   2(yz - wx)
#   2(xz - wy)       2(yz + wx)       1 - 2(xx + yy)
_MAT_A = np.array([10, 6, 7, 6, 5, 11, 7, 11, 5])
_MAT_B = np.array([15, 3, 2, 3, 15, 1, 2, 1, 10])
_MAT_SIGN = np.array([1.0, -1.0, 1.0, 1.0, 1.0, -1.0, -1.0, 1.0, 1.0])
_MAT_DIAG = np.array([0, 4, 8])


# One float64 quaternion (or one with one vector) is the loop's usual case; there the same formulas
# run on Python floats, term by term in the order of the array versions: float64 +, - and * are the
# same IEEE operations on either, so the results are the same bit for bit, at a fraction of the cost.
_F64 = np.dtype(np.float64)


def _one(values: list[float], a: np.ndarray, b: np.ndarray, last: int = 4) -> np.ndarray:
    """The values with the array version's shape: a and b's leading dims broadcast, then `last`."""
    lead = a.shape[:-1] if a.ndim >= b.ndim else b.shape[:-1]
    return np.array(values).reshape(lead + (last,))


def _mul_floats(a: list[float], b: list[float]) -> list[float]:
    a0, a1, a2, a3 = a
    b0, b1, b2, b3 = b
    return [
        a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
        a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
        a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
        a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0,
    ]


def _rotate_floats(w: float, x: float, y: float, z: float, v0: float, v1: float, v2: float) -> list[float]:
    """v rotated by (w, x, y, z): v + w t + u x t with t = 2 u x v, as `_rotate`."""
    t0, t1, t2 = 2.0 * (y * v2 - z * v1), 2.0 * (z * v0 - x * v2), 2.0 * (x * v1 - y * v0)
    return [v0 + w * t0 + (y * t2 - z * t1), v1 + w * t1 + (z * t0 - x * t2), v2 + w * t2 + (x * t1 - y * t0)]


def _matrix_floats(w: float, x: float, y: float, z: float) -> list[float]:
    return [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]  # fmt: skip


def _products(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 16): every a_i b_j, in one numpy call instead of sixteen."""
    p = a[..., :, None] * b[..., None, :]
    return p.reshape(p.shape[:-2] + (16,))


def mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype is _F64 and b.dtype is _F64 and a.size == 4 and b.size == 4:
        return _one(_mul_floats(a.ravel().tolist(), b.ravel().tolist()), a, b)
    p = _products(a, b)
    rest = p.take(_MUL_REST, axis=-1) * _MUL_SIGN.astype(p.dtype, copy=False)  # (..., 3, 4)
    return p.take(_MUL_FIRST, axis=-1) + rest[..., 0, :] + rest[..., 1, :] + rest[..., 2, :]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    p = a.take(_CROSS_A, axis=-1) * b.take(_CROSS_B, axis=-1)  # (..., 2, 3)
    return p[..., 0, :] - p[..., 1, :]


def _rotate(w: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """v rotated by the unit quaternion with scalar part w (..., 1) and vector part u (..., 3)."""
    t = 2.0 * _cross(u, v)
    return v + w * t + _cross(u, t)


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4)."""
    q, v = np.asarray(q), np.asarray(v)
    if q.dtype is _F64 and v.dtype is _F64 and q.size == 4 and v.size == 3:
        w, x, y, z = q.ravel().tolist()
        return _one(_rotate_floats(w, x, y, z, *v.ravel().tolist()), q, v, 3)
    return _rotate(q[..., :1], q[..., 1:], v)


def rotate_inv(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    q, v = np.asarray(q), np.asarray(v)
    if q.dtype is _F64 and v.dtype is _F64 and q.size == 4 and v.size == 3:
        # _rotate_floats(w, -x, -y, -z, v) written out: this runs several times per policy step
        w, x, y, z = q.ravel().tolist()
        x, y, z = -x, -y, -z
        v0, v1, v2 = v.ravel().tolist()
        t0, t1, t2 = 2.0 * (y * v2 - z * v1), 2.0 * (z * v0 - x * v2), 2.0 * (x * v1 - y * v0)
        out = np.array(
            [v0 + w * t0 + (y * t2 - z * t1), v1 + w * t1 + (z * t0 - x * t2), v2 + w * t2 + (x * t1 - y * t0)]
        )
        return out if q.ndim == 1 and v.ndim == 1 else out.reshape((q if q.ndim >= v.ndim else v).shape[:-1] + (3,))
    return _rotate(q[..., :1], -q[..., 1:], v)  # the conjugate, as conj(q) computes it


def to_matrix(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q)
    if q.dtype is _F64 and q.size == 4:
        return np.array(_matrix_floats(*q.ravel().tolist())).reshape(q.shape[:-1] + (3, 3))
    p = _products(q, q)
    m = 2 * (p.take(_MAT_A, axis=-1) + p.take(_MAT_B, axis=-1) * _MAT_SIGN.astype(p.dtype, copy=False))
    m[..., _MAT_DIAG] = 1 - m[..., _MAT_DIAG]
    return m.reshape(q.shape[:-1] + (3, 3))


def relative_rot6d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 6): the first two columns, row by row, of the rotation conj(a)·b (b in a's frame), as
    to_matrix(mul(conj(a), b))[..., :, :2] computes them."""
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype is _F64 and b.dtype is _F64 and a.size == 4 and b.size == 4:
        # _matrix_floats(*_mul_floats(conj(a), b)), columns 0 and 1, written out (once per step)
        a0, a1, a2, a3 = a.ravel().tolist()
        a1, a2, a3 = -a1, -a2, -a3
        b0, b1, b2, b3 = b.ravel().tolist()
        w = a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3
        x = a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2
        y = a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1
        z = a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0
        out = np.array([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * y + w * z),
                        1 - 2 * (x * x + z * z), 2 * (x * z - w * y), 2 * (y * z + w * x)])  # fmt: skip
        return out if a.ndim == 1 and b.ndim == 1 else out.reshape((a if a.ndim >= b.ndim else b).shape[:-1] + (6,))
    m = to_matrix(mul(conj(a), b))[..., :, :2]
    return m.reshape(m.shape[:-2] + (6,))


def from_euler_xyz(roll, pitch, yaw) -> np.ndarray:
    """Intrinsic z-y-x (yaw, then pitch, then roll): q = qz(yaw)·qy(pitch)·qx(roll)."""
    roll, pitch, yaw = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (roll, pitch, yaw)))
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def to_euler_xyz(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(roll, pitch, yaw) with q = qz(yaw)·qy(pitch)·qx(roll)."""
    roll, pitch = _roll_pitch(np.asarray(q))
    return roll, pitch, yaw(q)


def _roll_pitch(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w, x, y, z = (q[..., 0], q[..., 1], q[..., 2], q[..., 3])
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.minimum(np.maximum(2 * (w * y - z * x), -1.0), 1.0))  # np.clip, without its wrapper
    return roll, pitch


def roll_pitch(q: np.ndarray) -> np.ndarray:
    """(..., 2): roll and pitch of `to_euler_xyz`, side by side (the yaw is not computed)."""
    q = np.asarray(q)
    if q.dtype is _F64 and q.shape == (4,):  # the IMU's: the arithmetic on floats, the same ufuncs after
        w, x, y, z = q.tolist()
        roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = np.arcsin(min(max(2 * (w * y - z * x), -1.0), 1.0))  # NaN passes through either way
        return np.array([roll, pitch])
    roll, pitch = _roll_pitch(q)
    out = np.empty(np.shape(roll) + (2,), dtype=np.result_type(roll))
    out[..., 0], out[..., 1] = roll, pitch
    return out


def yaw(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q)
    w, x, y, z = (q[..., 0], q[..., 1], q[..., 2], q[..., 3])
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def yaw_quat(q: np.ndarray) -> np.ndarray:
    """The heading (yaw-only) part of q."""
    half = yaw(q) / 2
    out = np.zeros(np.shape(half) + (4,), dtype=np.result_type(half))
    out[..., 0], out[..., 3] = np.cos(half), np.sin(half)
    return out


def from_axis_angle(axis_angle: np.ndarray) -> np.ndarray:
    angle = np.linalg.norm(axis_angle, axis=-1, keepdims=True)
    half = angle / 2
    # sin(half)/angle -> 1/2 as angle -> 0
    scale = np.where(angle > 1e-9, np.sin(half) / np.maximum(angle, 1e-12), 0.5)
    return np.concatenate([np.cos(half), axis_angle * scale], axis=-1)


def to_axis_angle(q: np.ndarray) -> np.ndarray:
    q = np.where(q[..., :1] < 0, -q, q)  # shortest rotation
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2 * np.arctan2(s, q[..., :1])
    scale = np.where(s > 1e-9, angle / np.maximum(s, 1e-12), 2.0)
    return v * scale


def slerp(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Spherical interpolation of unit quaternions; t has a's shape without the last axis.

    Weights are computed on scalars and applied once, which keeps the batched hot path cheap.
    """
    t = np.asarray(t, dtype=a.dtype)
    if t.ndim == a.ndim:
        t = t[..., 0]
    dot = np.einsum("...i,...i->...", a, b)
    flip = dot < 0  # b in the other hemisphere: interpolate towards -b, the same rotation
    dot = np.minimum(np.abs(dot), 1.0)
    theta = np.arccos(dot)
    sin_theta = np.sin(theta)
    near = sin_theta < 1e-6  # (nearly) the same rotation: linear weights
    s = 1 - t
    if near.any():
        inv = 1.0 / np.where(near, 1.0, sin_theta)
        wa = np.where(near, s, np.sin(s * theta) * inv)
        wb = np.where(near, t, np.sin(t * theta) * inv)
    else:  # the usual case: the same weights without the selections
        inv = 1.0 / sin_theta
        wa = np.sin(s * theta) * inv
        wb = np.sin(t * theta) * inv
    wb = np.where(flip, -wb, wb)
    out = a * wa[..., None]
    out += b * wb[..., None]
    out /= _norm(out)
    return out


def angular_velocity(q: np.ndarray, fps: float) -> np.ndarray:
    """World-frame angular velocity between consecutive frames, (T-1, 3), as an axis-angle rate."""
    dq = mul(q[1:], conj(q[:-1]))
    return to_axis_angle(dq) * fps
