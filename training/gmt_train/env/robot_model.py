"""The training G1: the built-in 23-DoF model plus sensors that let one batched rollout return every
quantity observations and rewards need (no per-environment Python), and the randomised model pool."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import mujoco
import numpy as np

from gmt_play.robot.g1_data import FOOT_BODIES, KEY_BODY_NAMES
from gmt_play.robot.mjcf import ModelOptions, build_mjcf
from gmt_play.robot.presets import get_preset
from gmt_play.robot.robot import Robot, wrap_model
from gmt_train.env.config import EnvConfig, RandomizationConfig

HFIELD_SIZE = 20.0  # m, half-extent of the terrain heightfield
HFIELD_RES = 200


def training_xml(config: EnvConfig) -> str:
    opts = ModelOptions(variant="g1_23dof", preset="gmt", actuators="position", self_collision=False)
    root = ET.fromstring(build_mjcf(opts))
    option = root.find("option")
    option.set("timestep", f"{config.physics_dt:g}")
    option.set("integrator", "implicitfast")  # stiff PD at 200 Hz needs implicit damping
    option.set("solver", "Newton")
    option.set("iterations", "10")
    option.set("ls_iterations", "20")
    sensor = root.find("sensor")
    for name in KEY_BODY_NAMES:
        ET.SubElement(sensor, "framepos", name=f"kb_{name}", objtype="site", objname=f"key_{name}")
    for i, body in enumerate(FOOT_BODIES):
        ET.SubElement(sensor, "framepos", name=f"foot{i}_pos", objtype="body", objname=body)
        ET.SubElement(sensor, "framelinvel", name=f"foot{i}_vel", objtype="body", objname=body)
    ET.SubElement(sensor, "framequat", name="torso_quat", objtype="body", objname="torso_link")
    if config.randomization.terrain:
        asset = root.find("asset")
        ET.SubElement(asset, "hfield", name="terrain", nrow=str(HFIELD_RES), ncol=str(HFIELD_RES),
                      size=f"{HFIELD_SIZE} {HFIELD_SIZE} {max(config.randomization.terrain_height[1], 1e-3)} 0.1")  # fmt: skip
        floor = root.find("worldbody/geom[@name='floor']")
        floor.set("type", "hfield")
        floor.set("hfield", "terrain")
        floor.attrib.pop("size", None)
    return ET.tostring(root, encoding="unicode")


@dataclass
class ModelVariant:
    """One randomised copy of the model and the privileged parameters that describe it."""

    model: mujoco.MjModel
    params: np.ndarray  # (6,): base mass delta, base COM offset (3), friction, gravity-z offset
    kp_scale: np.ndarray  # (23,)
    kd_scale: np.ndarray  # (23,)


class ModelPool:
    def __init__(self, config: EnvConfig, rng: np.random.Generator):
        self.config = config
        self._xml = training_xml(config)
        self.base = mujoco.MjModel.from_xml_string(self._xml)
        self.robot: Robot = wrap_model(self.base, "g1_23dof", "training")
        preset = get_preset("gmt")
        self.kp = preset.array("kp")
        self.kd = preset.array("kd")
        self.tau = preset.array("torque_limit")
        self.act = np.array([self.base.actuator(j).id for j in self.robot.joint_names])
        self.pelvis = self.base.body("pelvis").id
        self.variants = [self._variant(rng, i == 0 and config.randomization.model_pool == 1)
                         for i in range(max(1, config.randomization.model_pool))]  # fmt: skip

    def _variant(self, rng: np.random.Generator, nominal: bool) -> ModelVariant:
        r: RandomizationConfig = self.config.randomization
        m = mujoco.MjModel.from_xml_string(self._xml)  # a fresh copy: variants must not share arrays
        params = np.zeros(6)
        kp_s = np.ones(23)
        kd_s = np.ones(23)
        if not nominal:
            if r.terrain:
                m.hfield_data[:] = rng.uniform(0.0, 1.0, size=m.hfield_data.shape)  # scaled by the hfield's z size
            if r.friction:
                params[4] = rng.uniform(*r.friction_range)
                m.geom_friction[:, 0] = params[4]
            if r.base_mass:
                params[0] = rng.uniform(*r.base_mass_range)
                m.body_mass[self.pelvis] += params[0]
            if r.base_com:
                params[1:4] = rng.uniform(*r.base_com_range, size=3)
                m.body_ipos[self.pelvis] += params[1:4]
            if r.gravity:
                g = rng.uniform(*r.gravity_range, size=3)
                m.opt.gravity[:] += g
                params[5] = g[2]
            if r.motor_strength:
                kp_s = rng.uniform(*r.motor_strength_range, size=23)
                kd_s = rng.uniform(*r.motor_strength_range, size=23)
        if not r.friction:
            params[4] = 1.0
        self._set_gains(m, kp_s, kd_s)
        return ModelVariant(m, params, kp_s, kd_s)

    def _set_gains(self, m: mujoco.MjModel, kp_s: np.ndarray, kd_s: np.ndarray) -> None:
        """Position actuators = the PD law: force = kp(ctrl − q) − kd·q̇, clipped to ± the torque limit."""
        m.actuator_gainprm[self.act, 0] = self.kp * kp_s
        m.actuator_biasprm[self.act, 1] = -self.kp * kp_s
        m.actuator_biasprm[self.act, 2] = -self.kd * kd_s
        m.actuator_forcerange[self.act] = np.stack([-self.tau, self.tau], axis=1)
        m.actuator_forcelimited[self.act] = 1
        m.actuator_ctrllimited[self.act] = 0

    def sensor_slices(self) -> dict[str, slice]:
        m = self.base
        out = {}
        for i in range(m.nsensor):
            a = int(m.sensor_adr[i])
            out[m.sensor(i).name] = slice(a, a + int(m.sensor_dim[i]))
        return out
