"""The G1 replaying `Motion`s in the browser: mjviser draws the MuJoCo model, viser the controls.

Where mjviser fell short: its `Viewer` steps physics and has no timeline, so playback and its
controls are plain viser, as are the key-body spheres (not sites in every model) and a grid for
models without a floor plane (mjviser draws only the model's own planes).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import mujoco
import numpy as np
import trimesh
import viser
from mjviser import ViserMujocoScene

from gmt_play.motion.motion import Motion, sample, to_dof
from gmt_play.robot.robot import Robot

TICK_HZ = 50.0
KEY_BODY_RADIUS = 0.035
KEY_BODY_COLOR = (255, 110, 20)
CAMERA_OFFSET = np.array([2.0, -1.1, 0.35])  # initial camera position relative to the pelvis


@dataclass
class Playback:
    """Clip time under play/pause, speed and loop. No server, so it can be tested alone."""

    duration: float
    time: float = 0.0
    speed: float = 1.0
    loop: bool = True
    playing: bool = True

    def advance(self, dt: float) -> float:
        if not self.playing:
            return self.time
        t = self.time + dt * self.speed
        if t >= self.duration:
            if self.loop and self.duration > 0:
                t %= self.duration
            else:  # a non-looping clip stops on its last frame
                t, self.playing = self.duration, False
        self.time = t
        return t

    def seek(self, t: float) -> None:
        self.time = float(np.clip(t, 0.0, self.duration))


def demo_motion(robot: Robot, seconds: float = 4.0, fps: float = 50.0) -> Motion:
    """A clip to look at without files: both arms waving over the model's home pose."""
    home = robot.model.key_qpos[0] if robot.model.nkey else np.r_[0.0, 0.0, 0.793, 1.0, np.zeros(robot.model.nq - 4)]
    t = np.arange(int(seconds * fps) + 1) / fps
    joints = np.tile(home[robot.qpos_adr], (t.size, 1))
    wave = np.sin(2 * np.pi * 0.75 * t)
    col = {n: i for i, n in enumerate(robot.joint_names)}
    joints[:, col["left_shoulder_roll_joint"]] = 1.2 + 0.5 * wave
    joints[:, col["right_shoulder_roll_joint"]] = -1.2 + 0.5 * wave
    joints[:, col["left_elbow_joint"]] = 0.3 - 0.3 * wave
    joints[:, col["right_elbow_joint"]] = 0.3 + 0.3 * wave
    return Motion(
        fps=fps, root_pos=np.tile(home[:3], (t.size, 1)), root_quat_wxyz=np.tile(home[3:7], (t.size, 1)),
        joint_pos=joints, joint_set=robot.variant, name="demo wave", source="gmt_play.viewer.app.demo_motion",
        description="Both arms waving over the home pose.",
    )  # fmt: skip


def _info_markdown(m: Motion) -> str:
    lines = [
        f"**{m.name or 'unnamed motion'}**",
        f"{m.fps:g} fps · {m.num_frames} frames · {m.duration:.2f} s · {m.joint_set}",
    ]
    if m.description:
        lines.append(m.description)
    if m.source:
        lines.append(f"<small>{m.source}</small>")
    return "\n\n".join(lines)


class MotionViewer:
    """A viser server showing `robot` replaying `motions`; a background thread plays at ~50 Hz.

    The server listens from construction on (the next free port if `port` is taken, any free one
    for 0); `start()` starts playback, `stop()` ends the thread and the server.
    """

    def __init__(
        self,
        motions: list[Motion],
        robot: Robot,
        host: str = "127.0.0.1",
        port: int = 8080,
        verbose: bool = True,
    ) -> None:
        if not motions:
            raise ValueError("no motions to view")
        self.robot = robot
        self.motions = [to_dof(m, robot.nj) for m in motions]  # e.g. a 29-DoF clip on the 23-DoF robot
        self.index = 0
        self.playback = Playback(self.motion.duration)
        self.data = mujoco.MjData(robot.model)
        self.verbose = verbose
        self._lock = threading.RLock()  # playback state and MjData: GUI callbacks vs the playback thread
        self._halt = threading.Event()
        self._thread: threading.Thread | None = None
        self._server_stopped = False

        self.server = viser.ViserServer(host=host, port=port, label="gmt-play view", verbose=verbose)
        self.scene = ViserMujocoScene(self.server, robot.model, num_envs=1)
        if not np.any(robot.model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE):
            # Under mjviser's world frame, so it moves with the world when the camera follows.
            self.server.scene.add_grid(
                "/fixed_bodies/ground", infinite_grid=True, fade_distance=50.0, shadow_opacity=0.2
            )
        sphere = trimesh.creation.icosphere(subdivisions=2, radius=KEY_BODY_RADIUS)
        k = len(robot.key_body_ids)
        self._keys = self.server.scene.add_batched_meshes_simple(
            "/key_bodies", sphere.vertices, sphere.faces,
            batched_wxyzs=np.tile([1.0, 0.0, 0.0, 0.0], (k, 1)), batched_positions=np.zeros((k, 3)),
            batched_colors=KEY_BODY_COLOR, lod="off", cast_shadow=False,
        )  # fmt: skip
        self._build_gui()
        with self._lock:
            self._render()
        self.server.initial_camera.look_at = self._pelvis_in_view()
        self.server.initial_camera.position = self._pelvis_in_view() + CAMERA_OFFSET

    @property
    def motion(self) -> Motion:
        return self.motions[self.index]

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.server.get_port()}"

    # -- GUI -----------------------------------------------------------------------------------

    def _build_gui(self) -> None:
        gui = self.server.gui
        tabs = gui.add_tab_group()
        with tabs.add_tab("Playback", icon=viser.Icon.PLAYER_PLAY):
            if len(self.motions) > 1:
                self._labels = [f"{i + 1}. {m.name or 'motion'}" for i, m in enumerate(self.motions)]
                picker = gui.add_dropdown("Motion", self._labels, initial_value=self._labels[0])
                picker.on_update(lambda _: self.select(self._labels.index(picker.value)))
            self._info = gui.add_markdown(_info_markdown(self.motion))
            self._play = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE)
            self._play.on_click(lambda _: self.set_playing(not self.playback.playing))
            self._timeline = gui.add_slider("Time (s)", min=0.0, max=self._slider_max(), step=0.01, initial_value=0.0)
            self._timeline.on_update(self._on_scrub)
            speed = gui.add_slider("Speed", min=0.1, max=2.0, step=0.05, initial_value=1.0)
            speed.on_update(lambda _: setattr(self.playback, "speed", float(speed.value)))
            loop = gui.add_checkbox("Loop", initial_value=True)
            loop.on_update(lambda _: setattr(self.playback, "loop", loop.value))
            keys = gui.add_checkbox("Key bodies", initial_value=True)
            keys.on_update(lambda _: setattr(self._keys, "visible", keys.value))
            ground = gui.add_checkbox("Ground", initial_value=True)
            ground.on_update(lambda _: setattr(self.scene.fixed_bodies_frame, "visible", ground.value))
            follow = gui.add_checkbox("Camera follows pelvis", initial_value=self.scene.camera_tracking_enabled)
            follow.on_update(lambda _: self.set_follow(follow.value))
        # mjviser's own panels: frames/COM/joint overlays, and geom groups (3 = collision shapes).
        with tabs.add_tab("Visualization", icon=viser.Icon.EYE):
            self.scene.create_overlay_gui()
        with tabs.add_tab("Groups", icon=viser.Icon.LAYERS_INTERSECT):
            self.scene.create_groups_gui()
        self.scene.set_refresh_handler(self._refresh)

    def _slider_max(self) -> float:
        return max(round(self.motion.duration, 2), 0.01)

    def _on_scrub(self, event: viser.GuiEvent) -> None:
        if event.client is None:  # our own per-tick update of the slider, not the user
            return
        self.seek(float(self._timeline.value))

    def _sync_gui(self) -> None:
        """Timeline and play button from the playback state (outside the lock: these send messages)."""
        self._timeline.value = round(self.playback.time, 3)
        playing = self.playback.playing
        self._play.label = "Pause" if playing else "Play"
        self._play.icon = viser.Icon.PLAYER_PAUSE if playing else viser.Icon.PLAYER_PLAY

    # -- Playback ------------------------------------------------------------------------------

    def _pelvis_in_view(self) -> np.ndarray:
        """The pelvis where the browser draws it (mjviser shifts the world to follow it)."""
        root = self.robot.model.jnt_bodyid[0]
        return self.data.xpos[root] + np.asarray(self.scene.fixed_bodies_frame.position)

    def _render(self) -> None:
        """Pose the robot at the playback time and send it (caller holds the lock)."""
        frame = sample(self.motion, np.array([self.playback.time]))
        self.robot.set_qpos(self.data, frame.root_pos[0], frame.root_quat_wxyz[0], frame.joint_pos[0])
        # Position stage: kinematics plus COM and contacts for mjviser's overlays.
        mujoco.mj_fwdPosition(self.robot.model, self.data)
        with self.server.atomic():
            self.scene.update_from_mjdata(self.data)
            offset = np.asarray(self.scene.fixed_bodies_frame.position)
            self._keys.batched_positions = (self.robot.key_body_positions(self.data) + offset).astype(np.float32)

    def _refresh(self) -> None:
        with self._lock:
            self._render()

    def tick(self, dt: float) -> float:
        """Advance playback by `dt` wall seconds, redraw, and return the clip time."""
        with self._lock:
            was_playing = self.playback.playing
            t = self.playback.advance(dt)
            if was_playing:
                self._render()
        if was_playing:
            self._sync_gui()
        return t

    def seek(self, t: float) -> None:
        with self._lock:
            self.playback.seek(t)
            self._render()
        self._sync_gui()

    def set_playing(self, playing: bool) -> None:
        with self._lock:
            if playing and self.playback.time >= self.playback.duration:
                self.playback.time = 0.0  # Play at the end of a non-looping clip starts over
            self.playback.playing = playing
        self._sync_gui()

    def select(self, index: int) -> None:
        """Show motion `index` from its start, keeping speed, loop and play state."""
        with self._lock:
            self.index = index
            old = self.playback
            self.playback = Playback(self.motion.duration, speed=old.speed, loop=old.loop, playing=old.playing)
            self._render()
        self._timeline.max = self._slider_max()
        self._info.content = _info_markdown(self.motion)
        self._sync_gui()

    def set_follow(self, follow: bool) -> None:
        """Toggle mjviser's world offset; move each camera with the pelvis so the view does not jump."""
        with self._lock:
            before = self._pelvis_in_view()
            self.scene.camera_tracking_enabled = follow
            self._render()
            shift = self._pelvis_in_view() - before
        for client in self.server.get_clients().values():
            with client.atomic():
                client.camera.look_at = client.camera.look_at + shift
                client.camera.position = client.camera.position + shift

    # -- Lifecycle -----------------------------------------------------------------------------

    def _run(self) -> None:
        period = 1.0 / TICK_HZ
        last = time.perf_counter()
        while not self._halt.wait(max(0.0, last + period - time.perf_counter())):
            now = time.perf_counter()
            self.tick(now - last)
            last = now

    def start(self) -> MotionViewer:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="gmt-play-view", daemon=True)
            self._thread.start()
            if self.verbose:
                print(f"gmt-play view: {self.url}  ({len(self.motions)} motion(s); Ctrl-C to stop)", flush=True)
        return self

    def stop(self) -> None:
        """End the playback thread and the viser server (idempotent)."""
        self._halt.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if not self._server_stopped:
            self._server_stopped = True
            self.server.stop()

    def serve_forever(self) -> None:
        """Start, block until Ctrl-C, stop."""
        try:  # start() prints the URL: a Ctrl-C right after it must still stop the server threads
            self.start()
            self._halt.wait()
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()

    def __enter__(self) -> MotionViewer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
