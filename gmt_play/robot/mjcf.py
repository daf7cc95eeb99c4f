"""Write the built-in G1 as MJCF text, in either variant, from the tables in `g1_data`."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass
from pathlib import Path

from gmt_play.robot import g1_data as g1
from gmt_play.robot.presets import ControlPreset, get_preset

VARIANTS = {"g1_23dof": g1.JOINTS_23, "g1_29dof": g1.JOINTS_29}
DEFAULT_PRESET = {"g1_23dof": "gmt", "g1_29dof": "mjlab"}
MESH_ENV = "GMT_PLAY_G1_MESHES"

# Collision bits: the floor collides with every robot geom; robot geoms collide with each other
# only when self-collision is on.
_FLOOR_BITS = (1, 1)
_ROBOT_BITS = {False: (2, 1), True: (3, 3)}
_COLORS = {"dark": "0.2 0.2 0.22 1", "light": "0.75 0.75 0.78 1", "collision": "0.2 0.6 0.2 0.3"}


@dataclass(frozen=True)
class ModelOptions:
    variant: str = "g1_23dof"
    preset: str | None = None  # None: the variant's own preset (gmt for 23-DoF, mjlab for 29-DoF)
    actuators: str | None = None  # "motor", "position" or "none"; None: the preset's choice
    meshes: str | None = None  # folder of Unitree STL meshes for visuals; None: $GMT_PLAY_G1_MESHES
    self_collision: bool | None = None  # None: the preset's choice
    floor: bool = True

    def resolved_preset(self) -> ControlPreset:
        return get_preset(self.preset or DEFAULT_PRESET[self.variant])

    def to_dict(self) -> dict:
        return asdict(self)


def _f(values) -> str:
    return " ".join(f"{float(v):.9g}" for v in values)


def _mesh_dir(opts: ModelOptions) -> Path | None:
    folder = opts.meshes if opts.meshes is not None else os.environ.get(MESH_ENV) or None
    if folder is None:
        return None
    path = Path(folder).expanduser().resolve()
    if not path.is_dir():
        raise FileNotFoundError(f"G1 mesh folder {path} does not exist (from --meshes or ${MESH_ENV})")
    return path


def _geom(parent: ET.Element, kind: str, size, place, **attrs) -> None:
    geom = ET.SubElement(parent, "geom", type=kind, size=_f(size), **attrs)
    geom.set("fromto" if len(place) == 6 else "pos", _f(place))


def build_mjcf(opts: ModelOptions | None = None) -> str:
    """MJCF text of the built-in G1, self-contained (mesh paths absolute when meshes are used)."""
    opts = opts or ModelOptions()
    if opts.variant not in VARIANTS:
        raise ValueError(f"unknown robot variant {opts.variant!r}; known: {sorted(VARIANTS)}")
    preset = opts.resolved_preset()
    actuators = opts.actuators or preset.actuator
    if actuators not in ("motor", "position", "none"):
        raise ValueError(f"actuators must be 'motor', 'position' or 'none', got {actuators!r}")
    joints = VARIANTS[opts.variant]
    joint_set = set(joints)
    # Presets are per joint name: a 23-DoF preset on the 29-DoF robot leaves wrists at zero gain.
    per_joint = {
        key: dict(zip(preset.joint_names, getattr(preset, key)))
        for key in ("armature", "torque_limit", "kp", "kd", "default_pos")
    }
    mesh_dir = _mesh_dir(opts)

    root = ET.Element("mujoco", model=f"gmt_play_{opts.variant}")
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    ET.SubElement(
        root, "option", timestep=f"{preset.physics_dt:g}", integrator=preset.integrator, cone="pyramidal",
        solver=preset.solver, iterations=str(preset.iterations), ls_iterations=str(preset.ls_iterations),
    )  # fmt: skip
    ET.SubElement(root, "size", memory="10M")
    visual = ET.SubElement(root, "visual")
    ET.SubElement(visual, "global", azimuth="-140", elevation="-20", offwidth="1280", offheight="720")
    asset = ET.SubElement(root, "asset")
    ET.SubElement(
        asset, "texture", name="grid", type="2d", builtin="checker", width="512", height="512",
        rgb1="0.22 0.26 0.30", rgb2="0.16 0.19 0.22",
    )  # fmt: skip
    ET.SubElement(asset, "material", name="grid", texture="grid", texrepeat="1 1", texuniform="true")
    if mesh_dir is not None:
        for body, files in g1.MESHES.items():
            for i, (fname, _) in enumerate(files):
                ET.SubElement(asset, "mesh", name=f"{body}_mesh{i}", file=str(mesh_dir / fname))
    default = ET.SubElement(root, "default")
    ET.SubElement(default, "joint", damping=f"{preset.passive_damping:g}", frictionloss=f"{preset.frictionloss:g}")
    self_collision = preset.self_collision if opts.self_collision is None else opts.self_collision
    contype, conaff = _ROBOT_BITS[self_collision]
    world = ET.SubElement(root, "worldbody")
    if opts.floor:
        ET.SubElement(world, "light", pos="0 0 3", dir="0 0 -1", directional="true")
        ET.SubElement(
            world, "geom", name="floor", type="plane", size="0 0 0.05", material="grid",
            contype=str(_FLOOR_BITS[0]), conaffinity=str(_FLOOR_BITS[1]), condim="3",
        )  # fmt: skip

    bodies: dict[str | None, ET.Element] = {None: world}
    for link in g1.LINKS:
        body = ET.SubElement(bodies[link.parent], "body", name=link.name, pos=_f(link.pos))
        if link.quat != (1.0, 0.0, 0.0, 0.0):
            body.set("quat", _f(link.quat))
        bodies[link.name] = body
        ET.SubElement(
            body, "inertial", pos=_f(link.com), quat=_f(link.iquat), mass=f"{link.mass:.9g}", diaginertia=_f(link.diag)
        )
        if link.parent is None:
            ET.SubElement(body, "freejoint", name="floating_base")
        elif link.joint and link.joint in joint_set:
            joint = ET.SubElement(
                body, "joint", name=link.joint, axis=_f(link.axis), range=_f(link.range),
                armature=f"{per_joint['armature'].get(link.joint, 0.0):.9g}",
            )  # fmt: skip
            limit = per_joint["torque_limit"].get(link.joint)
            if limit is not None:
                joint.set("actuatorfrcrange", f"{-limit:g} {limit:g}")
        _add_geoms(body, link.name, mesh_dir, contype, conaff, preset.foot_friction)
        if link.name == "pelvis":
            ET.SubElement(body, "site", name=g1.IMU_SITE, pos=_f(g1.IMU_POS), size="0.01")
        if link.name == "torso_link":
            ET.SubElement(body, "site", name="imu_in_torso", pos=_f(g1.TORSO_IMU_POS), size="0.01")
    for hand, offset in g1.HAND_OFFSETS.items():
        parent = bodies[hand.replace("rubber_hand", "wrist_yaw_link")]
        bodies[hand] = ET.SubElement(parent, "body", name=hand, pos=_f(offset))
        _add_geoms(bodies[hand], hand, mesh_dir, contype, conaff, preset.foot_friction)
    for name, body, offset in g1.KEY_BODIES:
        ET.SubElement(
            bodies[body], "site", name=f"key_{name}", pos=_f(offset), size="0.02", rgba="1 0.4 0 0.8", group="4"
        )

    if self_collision:
        contact = ET.SubElement(root, "contact")
        for a, b in g1.SELF_COLLISION_EXCLUDE:
            ET.SubElement(contact, "exclude", body1=a, body2=b)

    if actuators != "none":
        act = ET.SubElement(root, "actuator")
        for j in joints:
            limit = per_joint["torque_limit"].get(j, 0.0)
            if actuators == "motor":
                ET.SubElement(act, "motor", name=j, joint=j, ctrlrange=f"{-limit:g} {limit:g}")
            else:
                lo, hi = g1.LINK_BY_NAME[_link_of(j)].range
                ET.SubElement(
                    act, "position", name=j, joint=j, kp=f"{per_joint['kp'].get(j, 0.0):.9g}",
                    kv=f"{per_joint['kd'].get(j, 0.0):.9g}", ctrlrange=f"{lo:g} {hi:g}",
                    forcerange=f"{-limit:g} {limit:g}",
                )  # fmt: skip

    sensor = ET.SubElement(root, "sensor")
    ET.SubElement(sensor, "framequat", name="imu_quat", objtype="site", objname=g1.IMU_SITE)
    ET.SubElement(sensor, "gyro", name="imu_ang_vel", site=g1.IMU_SITE)
    ET.SubElement(sensor, "velocimeter", name="imu_lin_vel", site=g1.IMU_SITE)
    ET.SubElement(sensor, "accelerometer", name="imu_lin_acc", site=g1.IMU_SITE)

    keyframe = ET.SubElement(root, "keyframe")
    stand = [per_joint["default_pos"].get(j, 0.0) for j in joints]
    ET.SubElement(keyframe, "key", name="home", qpos=_f([0, 0, 0.793, 1, 0, 0, 0, *stand]))
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")


def _link_of(joint: str) -> str:
    return next(link.name for link in g1.LINKS if link.joint == joint)


def _add_geoms(
    body: ET.Element, link: str, mesh_dir: Path | None, contype: int, conaff: int, foot_friction: float
) -> None:
    # Feet get full frictional contacts and win the contact-parameter mix (priority); other body
    # parts touch the ground frictionlessly (condim 1), as in mjlab's G1.
    foot = link in g1.FOOT_BODIES
    contact = {"condim": "3", "priority": "1", "friction": f"{foot_friction:g}"} if foot else {"condim": "1"}
    color = _COLORS["dark"] if any(k in link for k in ("pelvis", "ankle_roll", "hip_pitch")) else _COLORS["light"]
    for kind, size, place in g1.COLLISION.get(link, []):
        _geom(body, kind, size, place, contype=str(contype), conaffinity=str(conaff), group="3",
              rgba=_COLORS["collision"], density="0", **contact)  # fmt: skip
        if mesh_dir is None:  # primitive visuals: the collision shapes, drawn opaque
            _geom(body, kind, size, place, contype="0", conaffinity="0", group="2", rgba=color, density="0")
    if mesh_dir is not None:
        for i, (_, offset) in enumerate(g1.MESHES.get(link, [])):
            ET.SubElement(body, "geom", type="mesh", mesh=f"{link}_mesh{i}", pos=_f(offset), contype="0",
                          conaffinity="0", group="2", rgba=color, density="0")  # fmt: skip
