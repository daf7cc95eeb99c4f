"""Built-in observation layouts. `gmt-play` is this project's own policy layout, defined only here."""

from __future__ import annotations

from gmt_play.obs.spec import HistoryGroup, Item, ObsSpec, ReferenceGroup, TermSpec

GMT_ANKLES = [4, 5, 10, 11]  # 23-DoF indices of the ankle joints, whose velocity GMT hides


def gmt_proprio() -> list[TermSpec]:
    """GMT's 74-value proprioception: gyro*0.25, roll/pitch, q - default, qdot*0.05 (ankles 0), action."""
    return [
        TermSpec("base_ang_vel", scale=0.25),
        TermSpec("base_roll_pitch"),
        TermSpec("joint_pos_rel"),
        TermSpec("joint_vel", scale=0.05, params={"zero": GMT_ANKLES}),
        TermSpec("last_action"),
    ]


GMT_OFFICIAL = ObsSpec(
    name="gmt-official",
    description="The released GMT student: mimic (20 frames x 30), proprio (74), history (20 x 74) = 2154.",
    items=[
        ReferenceGroup(
            offsets=[1] + list(range(5, 100, 5)),
            name="mimic",
            terms=[
                TermSpec("ref_root_height"),
                TermSpec("ref_root_roll_pitch"),
                TermSpec("ref_root_lin_vel_local"),
                TermSpec("ref_root_ang_vel_local", components=[2]),
                TermSpec("ref_joint_pos"),
            ],
        ),
        *gmt_proprio(),
        HistoryGroup(length=20, terms=gmt_proprio(), name="proprio_history"),
    ],
)

MJLAB_TRACKING = ObsSpec(
    name="mjlab-tracking",
    description="mjlab / BeyondMimic tracking policies with the motion baked into the ONNX file (160 for G1).",
    items=[
        TermSpec("ref_joint_pos"),
        TermSpec("ref_joint_vel"),
        TermSpec("motion_anchor_pos_b", params={"body": "torso_link"}),
        TermSpec("motion_anchor_ori_b", params={"body": "torso_link"}),
        TermSpec("base_lin_vel"),
        TermSpec("base_ang_vel"),
        TermSpec("joint_pos_rel"),
        TermSpec("joint_vel"),
        TermSpec("last_action"),
    ],
)


def motion_target_terms() -> list[TermSpec]:
    """The paper's per-frame motion target g_t (59 values on the 23-DoF G1)."""
    return [
        TermSpec("ref_joint_pos"),
        TermSpec("ref_root_lin_vel_heading"),
        TermSpec("ref_root_ang_vel_local"),
        TermSpec("ref_root_roll_pitch"),
        TermSpec("ref_key_body_pos_local"),
        TermSpec("ref_root_height"),
    ]


def gmt_play_spec(next_frame: bool = True, window_offsets: list[int] | None = None, history: int = 20,
                  name: str = "gmt-play") -> ObsSpec:  # fmt: skip
    """This project's student layout; training builds its observations from the same arguments.

    proprio (74), `history` steps of proprio, the next frame g (offset 1, 59 values) and a future
    window of g at `window_offsets` (policy steps) that the policy's conv encoder reads."""
    window = GMT_PLAY_WINDOW if window_offsets is None else list(window_offsets)
    items: list[Item] = [*gmt_proprio(), HistoryGroup(length=history, terms=gmt_proprio(), name="proprio_history")]
    if next_frame:
        items.append(ReferenceGroup(offsets=[1], terms=motion_target_terms(), name="next_frame"))
    if window:
        items.append(ReferenceGroup(offsets=window, terms=motion_target_terms(), name="future_window"))
    size = 74 * (1 + history) + 59 * (int(next_frame) + len(window))
    return ObsSpec(name=name, items=items, description=f"gmt-play student: proprio 74, history {history}x74, "
                   f"next frame {59 if next_frame else 0}, window {len(window)}x59 = {size}.")  # fmt: skip


def gmt_play_teacher_spec(next_frame: bool = True, window_offsets: list[int] | None = None,
                          name: str = "gmt-play-teacher") -> ObsSpec:  # fmt: skip
    """The teacher's layout: proprio, the privileged state (at nominal dynamics when run in
    sim-to-sim), then the same motion targets as the student."""
    window = GMT_PLAY_WINDOW if window_offsets is None else list(window_offsets)
    privileged = [TermSpec("root_lin_vel_heading"), TermSpec("root_height"), TermSpec("key_body_pos_local"),
                  TermSpec("feet_contact"), TermSpec("dynamics_params"), TermSpec("motor_strength")]  # fmt: skip
    items: list[Item] = [*gmt_proprio(), *privileged]
    if next_frame:
        items.append(ReferenceGroup(offsets=[1], terms=motion_target_terms(), name="next_frame"))
    if window:
        items.append(ReferenceGroup(offsets=window, terms=motion_target_terms(), name="future_window"))
    return ObsSpec(name=name, items=items, description="gmt-play teacher: proprio 74, privileged 85, targets.")


# Default: 2 s future window, every 5th control step (20 frames).
GMT_PLAY_WINDOW = list(range(1, 101, 5))
GMT_PLAY = gmt_play_spec()

BUILTIN_SPECS: dict[str, ObsSpec] = {s.name: s for s in (GMT_OFFICIAL, MJLAB_TRACKING, GMT_PLAY)}
