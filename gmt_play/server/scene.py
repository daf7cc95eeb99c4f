"""One session's 3D view: a viser server with the simulated G1 (mjviser) and a see-through ghost
of the reference (plain viser: mjviser has no per-copy opacity)."""

from __future__ import annotations

import mujoco
import numpy as np
import viser
from mjviser import ViserMujocoScene
from mjviser.conversions import merge_geoms

from gmt_play.robot.robot import Robot

# First view of a browser: the robot (1.3 m) fills about half the view's height. Relative to the
# pelvis, which the view follows by default (mjviser keeps the tracked body at the origin).
CAMERA_FOV_DEG = 50.0
CAMERA_LOOK_AT = np.array([0.0, 0.0, -0.15])
CAMERA_OFFSET = np.array([2.0, -2.0, 0.8])
GHOST_COLOR = (90, 170, 255)
GHOST_OPACITY = 0.35
VISUAL_GROUP = 2


class SessionScene:
    def __init__(self, robot: Robot, label: str = "gmt-play", port: int = 0):
        self.robot = robot
        # Always on loopback: browsers reach it directly only when the playground itself is local;
        # otherwise through the FastAPI proxy under /viser/<session>/. A taken port moves to the next.
        self.server = viser.ViserServer(host="127.0.0.1", port=port, label=label, verbose=False)
        self.server.gui.configure_theme(control_layout="collapsible", control_width="small", show_logo=False)
        self.scene = ViserMujocoScene(self.server, robot.model, num_envs=1)
        self.data = mujoco.MjData(robot.model)
        self.ghost_data = mujoco.MjData(robot.model)
        self._add_ghost()
        self.ghost_visible = True
        # Uploads from inside the 3D view (viser's own upload button), beside the page's file input.
        self.upload_button = self.server.gui.add_upload_button(
            "Upload motion", icon=viser.Icon.UPLOAD, hint="a motion file: .npz, .pkl or .csv (with a .json fps sidecar)"
        )
        self.upload_status = self.server.gui.add_markdown("")
        self._pending: tuple | None = None
        # A new browser's first view: the robot, close enough to see it move (viser's own default
        # camera shows it at a tenth of the view's height).
        cam = self.server.initial_camera
        cam.fov = np.radians(CAMERA_FOV_DEG)
        cam.up = (0.0, 0.0, 1.0)
        cam.look_at = tuple(CAMERA_LOOK_AT)
        cam.position = tuple(CAMERA_LOOK_AT + CAMERA_OFFSET)

    @property
    def port(self) -> int:
        return int(self.server.get_port())

    def _add_ghost(self) -> None:
        """Visual primitives become two batched handles (spheres, cylinders; a capsule is a cylinder
        and two spheres), so a ghost update is four array writes instead of one per body. Other geom
        types (meshes, boxes) get one handle per body."""
        import trimesh

        m = self.robot.model
        visual = [g for g in range(m.ngeom) if m.geom_group[g] == VISUAL_GROUP and m.geom_bodyid[g] > 0]
        caps = [g for g in visual if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE]
        cyls = caps + [g for g in visual if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER]
        sphs = [g for g in visual if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE]
        other = [g for g in visual if g not in cyls and g not in sphs]
        self._cyl = np.array(cyls, dtype=int)
        self._sph = np.array(sphs, dtype=int)
        self._cap = np.array(caps, dtype=int)
        style = dict(
            batched_colors=GHOST_COLOR, opacity=GHOST_OPACITY, cast_shadow=False, receive_shadow=False, lod="off"
        )
        self._handles: list = []
        n_sph = len(sphs) + 2 * len(caps)
        if n_sph:
            ball = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
            self._sph_h = self.server.scene.add_batched_meshes_simple(
                "/fixed_bodies/ghost/spheres", ball.vertices, ball.faces, batched_wxyzs=np.tile([1.0, 0, 0, 0], (n_sph, 1)),
                batched_positions=np.zeros((n_sph, 3)), batched_scales=np.ones(n_sph), **style,
            )  # fmt: skip
            self._handles.append(self._sph_h)
        if len(cyls):
            tube = trimesh.creation.cylinder(radius=1.0, height=2.0, sections=16)  # unit radius, half-height 1
            self._cyl_h = self.server.scene.add_batched_meshes_simple(
                "/fixed_bodies/ghost/cylinders", tube.vertices, tube.faces,
                batched_wxyzs=np.tile([1.0, 0, 0, 0], (len(cyls), 1)), batched_positions=np.zeros((len(cyls), 3)),
                batched_scales=np.ones((len(cyls), 3)), **style,
            )  # fmt: skip
            self._handles.append(self._cyl_h)
        self._other: list[tuple[int, object]] = []
        by_body: dict[int, list[int]] = {}
        for g in other:
            by_body.setdefault(int(m.geom_bodyid[g]), []).append(g)
        for b, geoms in by_body.items():
            mesh = merge_geoms(m, geoms)
            h = self.server.scene.add_batched_meshes_simple(
                f"/fixed_bodies/ghost/{m.body(b).name}", mesh.vertices, mesh.faces,
                batched_wxyzs=np.array([[1.0, 0, 0, 0]]), batched_positions=np.zeros((1, 3)), **style,
            )  # fmt: skip
            self._other.append((b, h))
            self._handles.append(h)
        size = m.geom_size
        self._sph_scale = np.concatenate([size[self._sph, 0], size[self._cap, 0], size[self._cap, 0]])
        self._cyl_scale = np.stack([size[self._cyl, 0], size[self._cyl, 0], size[self._cyl, 1]], axis=1)
        if n_sph:
            self._sph_h.batched_scales = self._sph_scale
        if len(cyls):
            self._cyl_h.batched_scales = self._cyl_scale

    def _update_ghost(self, ghost_qpos: np.ndarray) -> None:
        m, d = self.robot.model, self.ghost_data
        d.qpos[:] = ghost_qpos
        mujoco.mj_kinematics(m, d)
        xpos, xmat = d.geom_xpos, d.geom_xmat.reshape(-1, 3, 3)
        if len(self._cyl):
            q = np.empty((len(self._cyl), 4))
            for i, g in enumerate(self._cyl):
                mujoco.mju_mat2Quat(q[i], d.geom_xmat[g])
            self._cyl_h.batched_positions = xpos[self._cyl]
            self._cyl_h.batched_wxyzs = q
        if len(self._sph) + len(self._cap):
            axis = xmat[self._cap, :, 2] * m.geom_size[self._cap, 1:2]  # capsule ends along its z axis
            ends = np.concatenate([xpos[self._sph], xpos[self._cap] + axis, xpos[self._cap] - axis])
            self._sph_h.batched_positions = ends
        for b, h in self._other:
            h.batched_positions = d.xpos[b][None]
            h.batched_wxyzs = d.xquat[b][None]

    def update(self, qpos: np.ndarray, ghost_qpos: np.ndarray | None) -> None:
        """Draw the robot at `qpos` and the reference ghost at `ghost_qpos` (full MuJoCo qpos).

        Nothing is sent while no browser is connected to this view: the scene is redrawn in full
        for a client when it connects."""
        if not self.server.get_clients():
            self._pending = (qpos.copy(), None if ghost_qpos is None else ghost_qpos.copy())
            return
        self._pending = None
        m = self.robot.model
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(m, self.data)
        with self.server.atomic():
            self.scene.update_from_mjdata(self.data)
            if ghost_qpos is not None and self.ghost_visible:
                self._update_ghost(ghost_qpos)

    def redraw_if_needed(self) -> None:
        """Send the last pose skipped while nobody was watching, once somebody is (session thread)."""
        if self._pending is not None and self.server.get_clients():
            self.update(*self._pending)

    def set_ghost_visible(self, visible: bool) -> None:
        self.ghost_visible = visible
        for h in self._handles:
            h.visible = visible

    def set_follow(self, follow: bool) -> None:
        self.scene.camera_tracking_enabled = bool(follow)

    def num_clients(self) -> int:
        return len(self.server.get_clients())

    def close(self) -> None:
        self.server.stop()
