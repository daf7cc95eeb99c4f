"""A loaded G1: MuJoCo model plus the name-to-index maps every other module needs.

Works the same for the built-in model and for an external MJCF (e.g. GMT's own g1.xml), which is
validated on load: every joint of the requested joint set must exist by name.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from gmt_play.robot import g1_data as g1
from gmt_play.robot.mjcf import VARIANTS, ModelOptions, build_mjcf

try:  # what np.einsum calls when not optimising, without its Python-level dispatch
    from numpy._core.multiarray import c_einsum as _einsum
except ImportError:  # pragma: no cover - other numpy layouts
    _einsum = np.einsum


class RobotModelError(ValueError):
    """An MJCF that cannot serve as the G1 (missing joints, no free base, ...)."""


@dataclass
class Robot:
    model: mujoco.MjModel
    variant: str
    joint_names: tuple[str, ...]
    qpos_adr: np.ndarray  # (J,) qpos index of each joint, in joint_names order
    dof_adr: np.ndarray  # (J,) qvel index of each joint
    key_body_ids: np.ndarray  # (K,) body id of each key body
    key_body_offsets: np.ndarray  # (K, 3) point in that body's frame
    source: str  # "built-in" or the MJCF path

    @property
    def nj(self) -> int:
        return len(self.joint_names)

    @property
    def key_body_names(self) -> tuple[str, ...]:
        """Name of each key body, in key_body_ids order (wrap_model builds them from this list)."""
        return g1.KEY_BODY_NAMES

    @property
    def joint_ranges(self) -> np.ndarray:
        jids = [self.model.joint(n).id for n in self.joint_names]
        return self.model.jnt_range[jids].copy()

    def body_id(self, name: str) -> int:
        return self.model.body(name).id

    def key_body_positions(self, data: mujoco.MjData) -> np.ndarray:
        """(K, 3) world positions of the key bodies after mj_kinematics / mj_forward."""
        return self.key_body_positions_of(data.xpos, data.xmat)

    def key_body_positions_of(self, xpos: np.ndarray, xmat: np.ndarray) -> np.ndarray:
        """key_body_positions from the data's xpos (nbody, 3) and xmat (nbody, 9)."""
        # take: the rows fancy indexing gives, at half its cost (this runs once per policy step)
        rot = xmat.take(self.key_body_ids, axis=0).reshape(-1, 3, 3)
        return xpos.take(self.key_body_ids, axis=0) + _einsum("kij,kj->ki", rot, self.key_body_offsets)

    def set_qpos(self, data: mujoco.MjData, root_pos, root_quat_wxyz, joint_pos) -> None:
        data.qpos[:3] = root_pos
        data.qpos[3:7] = root_quat_wxyz
        data.qpos[self.qpos_adr] = joint_pos


def load_robot(
    variant: str = "g1_23dof",
    xml_path: str | Path | None = None,
    options: ModelOptions | None = None,
) -> Robot:
    """Load the built-in model (default) or an external MJCF for `variant`'s joint set."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown robot variant {variant!r}; known: {sorted(VARIANTS)}")
    if xml_path is None:
        opts = options or ModelOptions(variant=variant)
        if opts.variant != variant:
            raise ValueError(f"options are for {opts.variant}, asked for {variant}")
        model = mujoco.MjModel.from_xml_string(build_mjcf(opts))
        source = "built-in"
    else:
        path = Path(xml_path)
        if not path.is_file():
            raise FileNotFoundError(f"robot MJCF {path} not found")
        try:
            model = mujoco.MjModel.from_xml_path(str(path))
        except ValueError as err:
            raise RobotModelError(f"{path}: MuJoCo could not load it: {err}") from err
        source = str(path)
    return wrap_model(model, variant, source)


def wrap_model(model: mujoco.MjModel, variant: str, source: str = "model") -> Robot:
    joints = VARIANTS[variant]
    hinge = {model.joint(i).name for i in range(model.njnt) if model.jnt_type[i] == mujoco.mjtJoint.mjJNT_HINGE}
    missing = [j for j in joints if j not in hinge]
    extra = sorted(hinge - set(joints))
    problems = []
    if missing:
        problems.append(f"missing joints {missing}")
    if model.njnt == 0 or model.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE:
        problems.append("the first joint must be the pelvis free joint")
    # Extra hinge joints are only a problem when they would be left unactuated silently.
    if extra and variant == "g1_29dof":
        problems.append(f"unexpected extra joints {extra}")
    if problems:
        raise RobotModelError(
            f"{source}: not a {variant} G1: " + "; ".join(problems) + f" (expected joints: {list(joints)})"
        )
    jids = [model.joint(j).id for j in joints]
    kb_ids, kb_off = [], []
    body_names = {model.body(i).name for i in range(model.nbody)}
    for _, body, offset in g1.KEY_BODIES:
        if body not in body_names and body in g1.HAND_OFFSETS:
            # Models without a hand body (e.g. mjlab's): the same point on the wrist yaw link.
            parent = body.replace("rubber_hand", "wrist_yaw_link")
            kb_ids.append(model.body(parent).id)
            kb_off.append(np.add(g1.HAND_OFFSETS[body], offset))
            continue
        if body not in body_names:
            raise RobotModelError(f"{source}: key body {body!r} not in the model")
        kb_ids.append(model.body(body).id)
        kb_off.append(offset)
    return Robot(
        model=model,
        variant=variant,
        joint_names=joints,
        qpos_adr=model.jnt_qposadr[jids].copy(),
        dof_adr=model.jnt_dofadr[jids].copy(),
        key_body_ids=np.array(kb_ids),
        key_body_offsets=np.array(kb_off, dtype=np.float64),
        source=source,
    )


def robot_info(robot: Robot) -> dict:
    """Everything `gmt-play robot info` prints: joints, bodies, masses, key bodies, presets."""
    from gmt_play.robot.presets import PRESETS

    m = robot.model
    return {
        "variant": robot.variant,
        "source": robot.source,
        "nq": int(m.nq),
        "nv": int(m.nv),
        "nu": int(m.nu),
        "total_mass": float(m.body_mass.sum()),
        "physics_dt": float(m.opt.timestep),
        "joints": [
            {"index": i, "name": n, "range": [float(v) for v in r]}
            for i, (n, r) in enumerate(zip(robot.joint_names, robot.joint_ranges))
        ],
        "bodies": [
            {"name": m.body(i).name, "parent": m.body(int(m.body_parentid[i])).name, "mass": float(m.body_mass[i])}
            for i in range(1, m.nbody)
        ],
        "key_bodies": [
            {"name": n, "body": m.body(int(b)).name, "offset": [float(v) for v in off]}
            for (n, _, _), b, off in zip(g1.KEY_BODIES, robot.key_body_ids, robot.key_body_offsets)
        ],
        "sensors": [m.sensor(i).name for i in range(m.nsensor)],
        "presets": {name: p.to_dict() for name, p in PRESETS.items()},
    }
