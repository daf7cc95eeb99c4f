"""Read the pelvis IMU as the policy sees it: named sensors when the model has them, else computed."""

from __future__ import annotations

import mujoco
import numpy as np

QUAT_NAMES = ("imu_quat", "orientation")
GYRO_NAMES = ("imu_ang_vel", "angular-velocity")
VEL_NAMES = ("imu_lin_vel",)


def _sensor_adr(model: mujoco.MjModel, names: tuple[str, ...]) -> slice | None:
    for n in names:
        i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, n)
        if i >= 0:
            a = model.sensor_adr[i]
            return slice(a, a + model.sensor_dim[i])
    return None


class ImuReader:
    def __init__(self, model: mujoco.MjModel, site: str = "imu_in_pelvis"):
        self.model = model
        self.site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
        if self.site < 0:
            raise ValueError(f"the robot model has no IMU site {site!r}")
        self.quat = _sensor_adr(model, QUAT_NAMES)
        self.gyro = _sensor_adr(model, GYRO_NAMES)
        self.vel = _sensor_adr(model, VEL_NAMES)
        self._vel6 = np.zeros(6)
        self._q = np.zeros(4)
        # All three as sensors: one copy of the span that holds them, and views of it.
        self._span = None
        if self.quat is not None and self.gyro is not None and self.vel is not None:
            lo = min(self.quat.start, self.gyro.start, self.vel.start)
            hi = max(self.quat.stop, self.gyro.stop, self.vel.stop)
            self._span = (slice(int(lo), int(hi)),
                          *(slice(int(s.start - lo), int(s.stop - lo)) for s in (self.quat, self.gyro, self.vel)))  # fmt: skip

    def read(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(quat wxyz world, gyro in site frame, linear velocity in site frame)."""
        if self._span is not None:
            span, q, g, v = self._span
            c = data.sensordata[span].copy()
            return c[q], c[g], c[v]  # views of one copy
        if self.quat is not None:
            q = data.sensordata[self.quat].copy()
        else:
            mujoco.mju_mat2Quat(self._q, data.site_xmat[self.site])
            q = self._q.copy()
        if self.gyro is None or self.vel is None:
            mujoco.mj_objectVelocity(self.model, data, mujoco.mjtObj.mjOBJ_SITE, self.site, self._vel6, 1)
        gyro = data.sensordata[self.gyro].copy() if self.gyro is not None else self._vel6[:3].copy()
        vel = data.sensordata[self.vel].copy() if self.vel is not None else self._vel6[3:].copy()
        return q, gyro, vel
