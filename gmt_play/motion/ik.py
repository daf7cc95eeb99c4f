"""Whole-body differential IK on a MuJoCo model: one dense QP per iteration, solved by daqp.

The one IK layer of gmt_play: the keyframe synthesis (`motion.synth`) and the retargeter
(`retarget.ik`) both state their tasks as a `TaskQP`.
Why this solver and not mink: fewer numpy calls an iteration (the retargeter's speed) and soft
floor / collision rows, while mink's frame, CoM and posture tasks map onto it with the same fixed points.

Each iteration minimises, over the displacement dq,
  sum_k w_k² |J_k dq + e_k|² + sum_j r_j² (dq_j + (q ⊖ q_ref)_j)² + damping |dq|²
over three kinds of task rows, stacked in one block:
  * points fixed to bodies (a body origin, a site, a sole point), world-frame position errors
    with a cost per world axis;
  * body rotations, errors log(R_targetᵀ R_body) in the body frame with a cost per body axis (a
    pelvis held in yaw and roll with its pitch free, a foot held flat);
  * optionally the centre of mass of the whole tree, with a cost per world axis;
plus a diagonal regulariser toward a reference configuration `q_ref` (a posture, or the pose a
pass starts from), under
  * joint ranges (less `limit_margin`; a `joint_limit_gain` share of the way to a limit per
    iteration) and a per-iteration step bound, as simple bounds on dq;
  * optional soft inequality rows G dq <= gain · gap from a row source (`SoftRows`; the
    retargeter's floor and self-collision rows): daqp lets them give way, least violated, when
    they cannot all hold with the joint bounds.
Jacobians of many points at once come from mujoco's `cdof` (`BodyJacobians`), so the cost of an
iteration is set by the number of numpy calls, not by the number of tasks.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, cast

import daqp
import mujoco
import numpy as np

from gmt_play.motion.kinematics import world_points
from gmt_play.robot.robot import Robot

INF = 1e30  # daqp's "no bound"
SOFT = 8  # daqp's sense flag for a row that may give way when the rows and bounds conflict


class BodyJacobians:
    """Jacobians of world points, body rotations and the centre of mass, many bodies at once.

    mujoco's `mj_jac` reads `cdof` (each DoF's motion axis, angular then linear about the tree's
    centre of mass): a point p on body b moves by lin_j + rot_j x (p - com) per unit of DoF j,
    for the DoFs on b's path to the root. Done here for all points in a handful of array
    operations instead of one `mj_jac` call per point. Needs `mj_kinematics` and `mj_comPos`.
    """

    def __init__(self, model: mujoco.MjModel):
        chain = np.zeros((model.nbody, model.nv))
        for body in range(1, model.nbody):
            b = body
            while b > 0:
                adr, num = model.body_dofadr[b], model.body_dofnum[b]
                chain[body, adr : adr + num] = 1.0
                b = model.body_parentid[b]
        self.chain = chain  # (nbody, nv): 1 where the DoF moves the body; the world's row is 0
        roots = set(model.body_rootid[1:].tolist())
        if len(roots) != 1:
            raise ValueError(f"BodyJacobians: one kinematic tree expected, the model has roots {sorted(roots)}")
        self.root = roots.pop()
        self._tree = np.arange(1, model.nbody)  # every body but the world: the root's subtree
        self._mass_share = model.body_mass[1:] / model.body_subtreemass[self.root]
        # skew(o) as a flat 3x3: entries (0,1), (0,2), (1,0), (1,2), (2,0), (2,1) = -z, y, z, -x, -y, x
        self._skew_at = np.array([1, 2, 3, 5, 6, 7])
        self._skew_from = np.array([2, 1, 2, 0, 1, 0])
        self._skew_sign = np.array([-1.0, 1.0, 1.0, -1.0, -1.0, 1.0])

    def points(
        self, data: mujoco.MjData, bodies: np.ndarray, points: np.ndarray, out: np.ndarray | None = None
    ) -> np.ndarray:
        """(N, 3, nv) translation Jacobians of world points (N, 3) fixed to `bodies` (N,), into
        `out` when given."""
        n = len(points)
        o = points - data.subtree_com[self.root]
        skew = np.zeros((n, 9))
        skew[:, self._skew_at] = o[:, self._skew_from] * self._skew_sign
        cdof = data.cdof
        # lin + rot x o = lin - skew(o) rot for every DoF column: one (3N x 3) @ (3 x nv) product.
        jac = (skew.reshape(3 * n, 3) @ cdof[:, :3].T).reshape(n, 3, -1)
        out = np.subtract(cdof[:, 3:].T, jac, out=out if out is not None else jac)
        out *= self.chain[bodies][:, None, :]
        return out

    def rotations(self, data: mujoco.MjData, bodies: np.ndarray) -> np.ndarray:
        """(N, 3, nv) rotation Jacobians of `bodies` in their own frames (body-axis angular velocity)."""
        world = self.chain[bodies][:, None, :] * data.cdof[:, :3].T
        return data.xmat[bodies].reshape(-1, 3, 3).transpose(0, 2, 1) @ world

    def com(self, data: mujoco.MjData) -> np.ndarray:
        """(3, nv) Jacobian of the tree's centre of mass (`subtree_com` of the root), as
        `mj_jacSubtreeCom`: the mass-weighted mean of every body's centre-of-mass Jacobian."""
        return np.tensordot(self._mass_share, self.points(data, self._tree, data.xipos[self._tree]), axes=1)


def target_quats(rots: np.ndarray) -> np.ndarray:
    """(..., 4) conjugate quaternions of rotation matrices (..., 3, 3): q_target⁻¹ for the errors."""
    flat = np.ascontiguousarray(rots).reshape(-1, 9)
    out = np.empty((flat.shape[0], 4))
    for i, m in enumerate(flat):  # once per clip, a µs a matrix
        mujoco.mju_mat2Quat(out[i], m)
    out[:, 1:] *= -1.0
    return out.reshape(rots.shape[:-2] + (4,))


def orientation_errors(data: mujoco.MjData, bodies: np.ndarray, target_conj: np.ndarray, out: np.ndarray) -> None:
    """Body-frame rotation vectors log(R_targetᵀ R_body) of `bodies` into out (3 N,)."""
    tmp = np.empty(4)
    xquat = data.xquat
    for i, b in enumerate(bodies):
        mujoco.mju_mulQuat(tmp, target_conj[i], xquat[b])
        mujoco.mju_quat2Vel(out[3 * i : 3 * i + 3], tmp, 1.0)


def posture_costs(robot: Robot, legs: float, waist: float, arms: float, wrists: float | None = None) -> np.ndarray:
    """(nv,) regulariser costs by joint group (hips, knees, ankles / waist / wrists / the rest of
    the arms); the floating base 0. Wrists take the arms' cost when `wrists` is None."""
    cost = np.zeros(robot.model.nv)
    for name, dof in zip(robot.joint_names, robot.dof_adr, strict=True):
        if "hip" in name or "knee" in name or "ankle" in name:
            cost[dof] = legs
        elif "waist" in name:
            cost[dof] = waist
        elif "wrist" in name and wrists is not None:
            cost[dof] = wrists
        else:
            cost[dof] = arms
    return cost


class SoftRows(Protocol):
    """Inequality rows recomputed at a configuration: `rows(data, jac)` gives (G, gap) or None,
    and G dq <= gain · gap is asked of the step (soft: the least violating step when they conflict)."""

    gain: float

    def rows(self, data: mujoco.MjData, jac: BodyJacobians) -> tuple[np.ndarray, np.ndarray] | None: ...


class TaskQP:
    """Point, rotation and centre-of-mass tasks with a regulariser, one QP step per `iterate`.

    Built once per clip; per frame the caller sets the targets and weights in place
    (`point_target`, `point_w2`, `rotation_conj`, `rotation_w2`, `com_target`, `com_w2`,
    `reference`) and iterates. Weights are squared costs, one per task row.
    """

    def __init__(
        self,
        robot: Robot,
        point_bodies: Sequence[int] | np.ndarray,
        point_offsets: np.ndarray,
        rotation_bodies: Sequence[int],
        reference_cost: np.ndarray,
        damping: float,
        *,
        com: bool = False,
        joint_limit_gain: float = 0.95,
        limit_margin: float = 0.0,
        model: mujoco.MjModel | None = None,
        soft_rows: SoftRows | None = None,
    ):
        self.robot = robot
        self.model = model if model is not None else robot.model
        self.data = mujoco.MjData(self.model)
        self.nv = self.model.nv
        self.jac = BodyJacobians(self.model)
        self.soft_rows = soft_rows
        self.qadr, self.dadr = robot.qpos_adr, robot.dof_adr
        lo, hi = robot.joint_ranges.T
        self.lo, self.hi = lo + limit_margin, hi - limit_margin
        self.joint_limit_gain = joint_limit_gain

        self.point_bodies = np.asarray(point_bodies, dtype=np.int64)
        self.point_offsets = np.asarray(point_offsets, dtype=np.float64).reshape(-1, 3)
        self.rotation_bodies = np.asarray(rotation_bodies, dtype=np.int64)
        k3, r3 = 3 * len(self.point_bodies), 3 * len(self.rotation_bodies)
        self._k3, self._kr = k3, k3 + r3
        self._com = com
        rows = k3 + r3 + (3 if com else 0)
        self._a = np.zeros((rows, self.nv))  # stacked task Jacobians: points, rotations, CoM
        self._a_points = self._a[:k3].reshape(-1, 3, self.nv)  # a view: the points' block
        self._r = np.zeros(rows)  # ... and errors
        self.w2 = np.zeros(rows)  # ... and squared costs; the views below name its parts
        self.point_w2 = self.w2[:k3].reshape(-1, 3)
        self.rotation_w2 = self.w2[k3 : k3 + r3].reshape(-1, 3)
        self.com_w2 = self.w2[k3 + r3 :]
        self.point_target = np.zeros((len(self.point_bodies), 3))
        self.rotation_conj = np.tile([1.0, 0.0, 0.0, 0.0], (len(self.rotation_bodies), 1))
        self.com_target = np.zeros(3)
        self.reference = np.zeros(self.model.nq)
        self.reference_w2 = np.asarray(reference_cost, dtype=np.float64) ** 2
        self._diag = self.reference_w2 + damping
        self._dq = np.zeros(self.nv)
        self._h: np.ndarray | None = None
        self._wa: np.ndarray | None = None

        self._lower = np.full(self.nv, -INF)
        self._upper = np.full(self.nv, INF)
        self._rows: tuple[np.ndarray, np.ndarray] | None = None
        self._moved = np.zeros(self.nv)  # Σ dq since the rows were computed
        self.relaxed = 0  # iterations in which a soft row had to give way
        self.fallbacks = 0  # iterations daqp could not solve (taken without the soft rows)

    def update(self) -> None:
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)

    def set_q(self, q: np.ndarray) -> None:
        self.data.qpos[:] = q
        self.update()

    def set_rotation_targets(self, quat_wxyz: np.ndarray) -> None:
        """Rotation targets as quaternions (R, 4), w, x, y, z."""
        self.rotation_conj[:] = quat_wxyz
        self.rotation_conj[:, 1:] *= -1.0

    def iterate(self, step: float = INF, relinearize: bool = True) -> np.ndarray:
        """One QP step from the current configuration; returns dq.

        `relinearize` False keeps the task Jacobians and soft rows of the last relinearised
        step (the errors are always fresh, so the fixed point is the same): most of a step's
        cost, and a warm-started frame moves little. `step` bounds every joint's move."""
        d, k3, kr, a, r = self.data, self._k3, self._kr, self._a, self._r
        pts = world_points(d, self.point_bodies, self.point_offsets)
        r[:k3] = (pts - self.point_target).ravel()
        orientation_errors(d, self.rotation_bodies, self.rotation_conj, r[k3:kr])
        if self._com:
            r[kr:] = d.subtree_com[self.jac.root] - self.com_target
        relinearize = relinearize or self._h is None
        if relinearize:
            self.jac.points(d, self.point_bodies, pts, out=self._a_points)
            a[k3:kr] = self.jac.rotations(d, self.rotation_bodies).reshape(kr - k3, self.nv)
            if self._com:
                a[kr:] = self.jac.com(d)
            self._wa = a * self.w2[:, None]
            self._h = a.T @ self._wa
            self._h.flat[:: self.nv + 1] += self._diag
        h, wa = cast(np.ndarray, self._h), cast(np.ndarray, self._wa)  # set by the first relinearization
        c = r @ wa
        mujoco.mj_differentiatePos(self.model, self._dq, 1.0, self.reference, d.qpos)
        c += self.reference_w2 * self._dq
        return self.step(h, c, step, fresh_rows=relinearize)

    def _bounds(self, step: float) -> tuple[np.ndarray, np.ndarray]:
        """Simple bounds on dq: the joints stay in range (a `joint_limit_gain` share of the way to
        a limit per iteration) and move at most `step` rad; the floating base is free."""
        q = self.data.qpos[self.qadr]
        gain = self.joint_limit_gain
        upper = np.minimum(gain * (self.hi - q), step)
        lower = np.maximum(gain * (self.lo - q), -step)
        self._upper[self.dadr] = np.maximum(upper, lower)  # never crossed, even from outside the range
        self._lower[self.dadr] = lower
        return self._lower, self._upper

    def step(self, h: np.ndarray, c: np.ndarray, step: float, fresh_rows: bool = True) -> np.ndarray:
        """Solve min ½ dqᵀ h dq + cᵀ dq under the bounds, integrate dq and return it.

        `fresh_rows`: recompute the soft rows here; otherwise keep the last ones, their gaps
        moved by the linear prediction of the steps taken since (-G · Σ dq)."""
        lower, upper = self._bounds(step)
        if fresh_rows and self.soft_rows is not None:
            self._rows = self.soft_rows.rows(self.data, self.jac)
            self._moved[:] = 0.0
        rows = self._rows
        if rows is None:
            a, bu, bl, sense = np.empty((0, self.nv)), upper, lower, np.zeros(self.nv, dtype=np.int32)
            b = None
        else:
            a, gap = rows
            b = cast(SoftRows, self.soft_rows).gain * (gap if fresh_rows else gap - a @ self._moved)
            n = b.size
            bu = np.concatenate([upper, b])
            bl = np.concatenate([lower, np.full(n, -INF)])
            sense = np.concatenate([np.zeros(self.nv, dtype=np.int32), np.full(n, SOFT, dtype=np.int32)])
        dq, _, flag, _ = daqp.solve(h, c, a, bu, bl, sense)
        if flag < 0:  # not expected with soft rows; the joint bounds alone are always feasible
            self.fallbacks += 1
            dq, _, flag, _ = daqp.solve(h, c, np.empty((0, self.nv)), upper, lower, np.zeros(self.nv, dtype=np.int32))
            if flag < 0:
                dq = np.zeros(self.nv)
        elif b is not None and float(np.max(a @ dq - b)) > 1e-5:
            self.relaxed += 1
        self._moved += dq
        mujoco.mj_integratePos(self.model, self.data.qpos, dq, 1.0)
        self.update()
        return dq
