"""One session's 3D view: a viser server with the simulated G1 (mjviser) and a see-through ghost
of the reference (plain viser: mjviser has no per-copy opacity).

In A/B mode the view holds two robots: both are drawn from batched primitives tinted per side
(mjviser has no per-copy colour either, so its own robot meshes are hidden meanwhile), each with
its reference ghost and a label; the second one stands `offset` metres to the side, or one of the
two is shown alone."""

from __future__ import annotations

from typing import Any, cast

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
# A/B tints (the page's plots use the same two colours) and how much of a geom's own colour gives
# way to them: the robot's light and dark parts stay told apart.
A_TINT = (37, 99, 235)
B_TINT = (234, 88, 12)
TINT_SHARE = 0.6
LABEL_HEIGHT = 0.75  # above the pelvis (m)
AB_SHOW = ("both", "a", "b")


class BodyDrawing:
    """A robot pose drawn as batched primitives under `path`: visual spheres and cylinders in two
    handles (a capsule is a cylinder and two spheres), so an update is a few array writes instead of
    one per body; other geom types (meshes, boxes) get one handle per body.

    `color`: one colour for every part (the ghost), or None for the geoms' own colours mixed with
    `tint`."""

    def __init__(self, server: viser.ViserServer, model: mujoco.MjModel, path: str,
                 color: tuple[int, int, int] | None = None, tint: tuple[int, int, int] | None = None,
                 opacity: float | None = None):  # fmt: skip
        import trimesh

        self.model, self.data = model, mujoco.MjData(model)
        m = model
        visual = [g for g in range(m.ngeom) if m.geom_group[g] == VISUAL_GROUP and m.geom_bodyid[g] > 0]
        caps = [g for g in visual if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE]
        cyls = caps + [g for g in visual if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER]
        sphs = [g for g in visual if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE]
        other = [g for g in visual if g not in cyls and g not in sphs]
        self._cyl = np.array(cyls, dtype=int)
        self._sph = np.array(sphs, dtype=int)
        self._cap = np.array(caps, dtype=int)

        def colors(geoms: list[int]):
            if color is not None:
                return color
            own = m.geom_rgba[np.array(geoms, dtype=int), :3].astype(np.float64) * 255.0
            mixed = (1.0 - TINT_SHARE) * own + TINT_SHARE * np.asarray(tint or A_TINT, dtype=np.float64)
            return np.clip(np.round(mixed), 0, 255).astype(np.uint8)

        style: dict[str, Any] = dict(opacity=opacity, cast_shadow=opacity is None, receive_shadow=False, lod="off")
        self.handles: list = []
        self._sph_h = self._cyl_h = None
        sph_geoms = sphs + caps + caps
        if sph_geoms:
            ball = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
            n = len(sph_geoms)
            self._sph_h = server.scene.add_batched_meshes_simple(
                f"{path}/spheres", ball.vertices, ball.faces, batched_wxyzs=np.tile([1.0, 0, 0, 0], (n, 1)),
                batched_positions=np.zeros((n, 3)), batched_scales=np.ones(n), batched_colors=colors(sph_geoms),
                **style,
            )  # fmt: skip
            self.handles.append(self._sph_h)
        if cyls:
            tube = trimesh.creation.cylinder(radius=1.0, height=2.0, sections=16)  # unit radius, half-height 1
            self._cyl_h = server.scene.add_batched_meshes_simple(
                f"{path}/cylinders", tube.vertices, tube.faces, batched_wxyzs=np.tile([1.0, 0, 0, 0], (len(cyls), 1)),
                batched_positions=np.zeros((len(cyls), 3)), batched_scales=np.ones((len(cyls), 3)),
                batched_colors=colors(cyls), **style,
            )  # fmt: skip
            self.handles.append(self._cyl_h)
        self._other: list[tuple[int, viser.BatchedMeshHandle]] = []
        by_body: dict[int, list[int]] = {}
        for g in other:
            by_body.setdefault(int(m.geom_bodyid[g]), []).append(g)
        for b, geoms in by_body.items():
            mesh = merge_geoms(m, geoms)
            h = server.scene.add_batched_meshes_simple(
                f"{path}/{m.body(b).name}", mesh.vertices, mesh.faces, batched_wxyzs=np.array([[1.0, 0, 0, 0]]),
                batched_positions=np.zeros((1, 3)), batched_colors=cast(np.ndarray, colors(geoms[:1]))[:1] if color is None else color,
                **style,
            )  # fmt: skip
            self._other.append((b, h))
            self.handles.append(h)
        size = m.geom_size
        if self._sph_h is not None:
            self._sph_h.batched_scales = np.concatenate([size[self._sph, 0], size[self._cap, 0], size[self._cap, 0]])
        if self._cyl_h is not None:
            self._cyl_h.batched_scales = np.stack([size[self._cyl, 0], size[self._cyl, 0], size[self._cyl, 1]], axis=1)
        self.visible = True

    def pose(self, qpos: np.ndarray) -> mujoco.MjData:
        """Forward kinematics of `qpos` (full MuJoCo qpos) into this drawing's own MjData."""
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)
        return self.data

    def update(self, qpos: np.ndarray, shift: np.ndarray | None = None) -> None:
        """Draw the robot at `qpos`, moved by `shift` (world, m)."""
        m, d = self.model, self.pose(qpos)
        xpos = d.geom_xpos if shift is None else d.geom_xpos + shift
        xmat = d.geom_xmat.reshape(-1, 3, 3)
        if self._cyl_h is not None:
            q: np.ndarray = np.empty((len(self._cyl), 4))
            for i, g in enumerate(self._cyl):
                mujoco.mju_mat2Quat(q[i], d.geom_xmat[g])
            self._cyl_h.batched_positions = xpos[self._cyl]
            self._cyl_h.batched_wxyzs = q
        if self._sph_h is not None:
            axis = xmat[self._cap, :, 2] * m.geom_size[self._cap, 1:2]  # capsule ends along its z axis
            self._sph_h.batched_positions = np.concatenate(
                [xpos[self._sph], xpos[self._cap] + axis, xpos[self._cap] - axis]
            )
        for b, h in self._other:
            h.batched_positions = (d.xpos[b] if shift is None else d.xpos[b] + shift)[None]
            h.batched_wxyzs = d.xquat[b][None]

    def set_visible(self, visible: bool) -> None:
        if visible != self.visible:
            self.visible = visible
            for h in self.handles:
                h.visible = visible

    def remove(self) -> None:
        for h in self.handles:
            h.remove()
        self.handles = []


class _ABDrawing:
    """What A/B mode adds to the view: both robots tinted, B's ghost, a label over each robot."""

    def __init__(self, server: viser.ViserServer, robot_a: Robot, robot_b: Robot, label_a: str, label_b: str):
        self.a = BodyDrawing(server, robot_a.model, "/fixed_bodies/ab/a", tint=A_TINT)
        self.b = BodyDrawing(server, robot_b.model, "/fixed_bodies/ab/b", tint=B_TINT)
        self.ghost_b = BodyDrawing(server, robot_b.model, "/fixed_bodies/ab/ghost_b", color=GHOST_COLOR,
                                   opacity=GHOST_OPACITY)  # fmt: skip
        label: dict[str, Any] = dict(font_size_mode="screen", anchor="bottom-center", depth_test=False)
        self.label_a = server.scene.add_label("/fixed_bodies/ab/label_a", label_a, **label)
        self.label_b = server.scene.add_label("/fixed_bodies/ab/label_b", label_b, **label)
        self.pelvis_a, self.pelvis_b = robot_a.model.body("pelvis").id, robot_b.model.body("pelvis").id

    def remove(self) -> None:
        for part in (self.a, self.b, self.ghost_b):
            part.remove()
        self.label_a.remove()
        self.label_b.remove()


class SessionScene:
    def __init__(self, robot: Robot, label: str = "gmt-play", port: int = 0):
        self.robot = robot
        # Always on loopback: browsers reach it directly only when the playground itself is local;
        # otherwise through the FastAPI proxy under /viser/<session>/. A taken port moves to the next.
        self.server = viser.ViserServer(host="127.0.0.1", port=port, label=label, verbose=False)
        self.server.gui.configure_theme(control_layout="collapsible", control_width="small", show_logo=False)
        self.scene = ViserMujocoScene(self.server, robot.model, num_envs=1)
        self.data = mujoco.MjData(robot.model)
        self.ghost = BodyDrawing(self.server, robot.model, "/fixed_bodies/ghost", color=GHOST_COLOR,
                                 opacity=GHOST_OPACITY)  # fmt: skip
        self.ghost_visible = True
        self.ab: _ABDrawing | None = None
        self.ab_offset = 1.0
        self.ab_show = "both"
        self._hidden: list = []  # mjviser's handles hidden while A/B draws both robots itself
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

    def update(self, qpos: np.ndarray, ghost_qpos: np.ndarray | None) -> None:
        """Draw the robot at `qpos` and the reference ghost at `ghost_qpos` (full MuJoCo qpos).

        Nothing is sent while no browser is connected to this view: the scene is redrawn in full
        for a client when it connects."""
        if not self.server.get_clients():
            self._pending = (self.update, (qpos.copy(), None if ghost_qpos is None else ghost_qpos.copy()))
            return
        self._pending = None
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.robot.model, self.data)
        with self.server.atomic():
            self.scene.update_from_mjdata(self.data)
            if ghost_qpos is not None and self.ghost_visible:
                self.ghost.update(ghost_qpos)

    # -- A/B ---------------------------------------------------------------------------------------

    def set_ab(self, robot_b: Robot | None, label_a: str = "A", label_b: str = "B") -> None:
        """Start drawing two robots (B of `robot_b`), or with None go back to the one-robot view."""
        if self.ab is not None:
            self.ab.remove()
            self.ab = None
        for h in self._hidden:
            h.visible = True
        self._hidden = []
        if robot_b is None:
            self.ghost.set_visible(self.ghost_visible)
            return
        mjv = self.scene
        self._hidden = [h for h in [*(g.handle for g in mjv._mesh_groups), *mjv.site_handles_by_group.values()]
                        if h.visible]  # fmt: skip
        for h in self._hidden:
            h.visible = False
        self.ab = _ABDrawing(self.server, self.robot, robot_b, label_a, label_b)
        self._apply_ab_visibility()

    def set_ab_view(self, offset: float | None = None, show: str | None = None) -> None:
        """B's sideways offset (m) while both robots show, and which robots show: both, a or b."""
        if offset is not None:
            self.ab_offset = float(offset)
        if show is not None:
            if show not in AB_SHOW:
                raise ValueError(f"show must be one of {', '.join(AB_SHOW)}, got {show!r}")
            self.ab_show = show
        self._apply_ab_visibility()

    def _apply_ab_visibility(self) -> None:
        ab = self.ab
        if ab is None:
            return
        show_a, show_b = self.ab_show in ("both", "a"), self.ab_show in ("both", "b")
        ab.a.set_visible(show_a)
        ab.b.set_visible(show_b)
        self.ghost.set_visible(show_a and self.ghost_visible)
        ab.ghost_b.set_visible(show_b and self.ghost_visible)
        ab.label_a.visible, ab.label_b.visible = show_a, show_b

    def update_ab(self, qpos_a: np.ndarray, ghost_a: np.ndarray | None, qpos_b: np.ndarray,
                  ghost_b: np.ndarray | None) -> None:  # fmt: skip
        """Draw A and B (robots and ghosts, full MuJoCo qpos of each side's own model)."""
        ab = self.ab
        if ab is None:
            return
        if not self.server.get_clients():
            self._pending = (self.update_ab, tuple(None if q is None else q.copy()
                                                   for q in (qpos_a, ghost_a, qpos_b, ghost_b)))  # fmt: skip
            return
        self._pending = None
        shift = np.array([0.0, self.ab_offset, 0.0]) if self.ab_show == "both" else None
        up = np.array([0.0, 0.0, LABEL_HEIGHT])
        with self.server.atomic():
            if ab.a.visible:
                ab.a.update(qpos_a)
                ab.label_a.position = ab.a.data.xpos[ab.pelvis_a] + up
                if ghost_a is not None and self.ghost.visible:
                    self.ghost.update(ghost_a)
            if ab.b.visible:
                ab.b.update(qpos_b, shift)
                ab.label_b.position = ab.b.data.xpos[ab.pelvis_b] + up + (0.0 if shift is None else shift)
                if ghost_b is not None and ab.ghost_b.visible:
                    ab.ghost_b.update(ghost_b, shift)
            # mjviser moves the world so that the followed robot stays at the origin (its own meshes
            # are hidden: this sets only that offset), so the camera follows B when B shows alone.
            self.scene.update_from_mjdata(ab.b.data if self.ab_show == "b" else ab.a.data)

    # -- the rest ----------------------------------------------------------------------------------

    def redraw_if_needed(self) -> None:
        """Send the last pose skipped while nobody was watching, once somebody is (session thread)."""
        if self._pending is not None and self.server.get_clients():
            fn, args = self._pending
            fn(*args)

    def set_ghost_visible(self, visible: bool) -> None:
        self.ghost_visible = visible
        if self.ab is None:
            self.ghost.set_visible(visible)
        else:
            self._apply_ab_visibility()

    def set_follow(self, follow: bool) -> None:
        self.scene.camera_tracking_enabled = bool(follow)

    def num_clients(self) -> int:
        return len(self.server.get_clients())

    def close(self) -> None:
        self.server.stop()
