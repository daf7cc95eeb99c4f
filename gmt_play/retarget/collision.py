"""Self-collision for retargeting: which robot geom pairs the IK keeps apart, and the same test
on the human source.

`CollisionPairs` (in `IKConfig.self_collision_pairs`) names groups of bodies whose geoms are kept
apart by a minimum distance; `robot_pairs` expands them to geom pairs with mujoco's own contact
filter (same body, parent and child, contype / conaffinity, the model's excluded pairs), so the
IK bounds exactly pairs that the quality report's self-collision count can see. The IK takes the
distances themselves from one `mj_collision` call per frame (`ik.ContactBounds`).

Every collision geom of the built-in G1 is a capsule or a sphere (a capsule of zero length), so a
distance is the distance between two segments minus both radii: `segment_distances` computes it
for many pairs at once in numpy. `pair_distances` applies it to the robot (what mujoco's
`mj_geomDistance` gives, one Python call per pair; tests/test_retarget_quality.py compares them),
and `source_self_collision` to capsules around the scaled source skeleton's bones
(`SourceBodyConfig`), all frames at once: the frames in which the source pose itself asks for a
collision (a hand inside the torso), told apart from the ones the retargeter would cause.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import mujoco
import numpy as np

SIDES = ("left", "right")


def _sided(*names: str) -> tuple[str, ...]:
    """Expand "{side}_x" into left_x, right_x; other names as they are."""
    return tuple(n.format(side=s) for n in names for s in (SIDES if "{side}" in n else ("",)))


ARM_BODIES = ("{side}_elbow_link", "{side}_wrist_roll_link", "{side}_wrist_pitch_link", "{side}_wrist_yaw_link")
UPPER_ARM_BODIES = ("{side}_shoulder_yaw_link",)
TRUNK_BODIES = ("pelvis", "torso_link")
THIGH_BODIES = ("{side}_hip_roll_link", "{side}_hip_yaw_link")
LEG_BODIES = (*THIGH_BODIES, "{side}_knee_link", "{side}_ankle_roll_link")


def _one_side(names: tuple[str, ...], side: str) -> tuple[str, ...]:
    return tuple(n.format(side=side) for n in names)


@dataclass(frozen=True)
class CollisionPairs:
    """Every geom of the bodies in `a` kept at least `margin` (m) from every geom of those in `b`."""

    name: str
    a: tuple[str, ...]
    b: tuple[str, ...]
    margin: float


def default_collision_pairs() -> tuple[CollisionPairs, ...]:
    """Arms vs the trunk and both legs, upper arms vs the pelvis and thighs, the two arms, the two
    legs. Margins: a centimetre, more than the few mm the post-IK smoothing moves a limb, so the
    smoothed clip still clears (the refinement pass restores the rest)."""
    return (
        CollisionPairs("forearms/hands - pelvis/torso", _sided(*ARM_BODIES), TRUNK_BODIES, 0.01),
        CollisionPairs("arms - legs", _sided(*ARM_BODIES, *UPPER_ARM_BODIES), _sided(*LEG_BODIES), 0.01),
        CollisionPairs("upper arms - pelvis", _sided(*UPPER_ARM_BODIES), ("pelvis",), 0.01),
        CollisionPairs(
            "left arm - right arm",
            _one_side((*ARM_BODIES, *UPPER_ARM_BODIES), "left"),
            _one_side((*ARM_BODIES, *UPPER_ARM_BODIES), "right"),
            0.01,
        ),
        CollisionPairs("left leg - right leg", _one_side(LEG_BODIES, "left"), _one_side(LEG_BODIES, "right"), 0.01),
        CollisionPairs("torso - legs", ("torso_link",), _sided(*LEG_BODIES), 0.01),
    )


# --- segment geometry ------------------------------------------------------------------------


def geom_segments(model: mujoco.MjModel, data: mujoco.MjData, geoms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(start (G, 3), end (G, 3)) of each capsule's axis segment; a sphere is a segment of length 0."""
    axis = data.geom_xmat[geoms][:, [2, 5, 8]] * model.geom_size[geoms, 1][:, None]  # z column × half-length
    axis = np.where((model.geom_type[geoms] == int(mujoco.mjtGeom.mjGEOM_CAPSULE))[:, None], axis, 0.0)
    centre = data.geom_xpos[geoms]
    return centre - axis, centre + axis


def closest_points(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest points (N, 3) on segments p1-q1 and p2-q2 (N segments each), degenerate ones included.

    Ericson, Real-Time Collision Detection 5.1.9, vectorised: s on the first segment is the
    unconstrained optimum clipped to [0, 1], t follows from s and is clipped, then s is
    recomputed from the clipped t.
    """
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    eps = 1e-12
    a_ok, e_ok = a > eps, e > eps
    denom = a * e - b * b
    s = np.where(a_ok & e_ok & (denom > eps), np.clip((b * f - c * e) / np.where(denom > eps, denom, 1.0), 0, 1), 0.0)
    s = np.where(a_ok & ~e_ok, np.clip(-c / np.where(a_ok, a, 1.0), 0, 1), s)
    t = np.where(e_ok, (b * s + f) / np.where(e_ok, e, 1.0), 0.0)
    t_clipped = np.clip(t, 0.0, 1.0)
    # Where t was clipped, s is re-solved for the clipped t (only where the first segment has length).
    s = np.where((t != t_clipped) & a_ok, np.clip((b * t_clipped - c) / np.where(a_ok, a, 1.0), 0, 1), s)
    return p1 + d1 * s[:, None], p2 + d2 * t_clipped[:, None]


def segment_distances(
    p1: np.ndarray, q1: np.ndarray, r1: np.ndarray, p2: np.ndarray, q2: np.ndarray, r2: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(signed surface distance (N,), unit normal from the first to the second (N, 3), and the
    closest axis points on each) of N capsule pairs; negative distance is penetration depth."""
    c1, c2 = closest_points(p1, q1, p2, q2)
    v = c2 - c1
    length = np.linalg.norm(v, axis=1)
    # Coincident axes (a deep penetration) have no direction: any unit vector is a valid normal.
    normal = np.where((length > 1e-9)[:, None], v / np.maximum(length, 1e-9)[:, None], [0.0, 0.0, 1.0])
    return length - r1 - r2, normal, c1, c2


# --- the robot's constrained pairs ------------------------------------------------------------


def _bodies_geoms(model: mujoco.MjModel, bodies: tuple[str, ...]) -> list[int]:
    """Collision geoms (group 3) of the named bodies the model has (a 23-DoF robot has no wrist roll link)."""
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in bodies]
    ids = [i for i in ids if i >= 0]
    return [int(g) for g in np.flatnonzero((model.geom_group == 3) & np.isin(model.geom_bodyid, ids))]


def can_collide(
    model: mujoco.MjModel, g1: int | np.integer, g2: int | np.integer, excluded: set[int] | None = None
) -> bool:
    """mujoco's contact filter for a geom pair: not the same body, not parent and child,
    contype / conaffinity compatible, not in the model's excluded pairs (`excluded`: their
    signatures, when the caller has them already)."""
    if excluded is None:
        excluded = {int(s) for s in model.exclude_signature}
    b1, b2 = int(model.geom_bodyid[g1]), int(model.geom_bodyid[g2])
    if b1 == b2 or model.body_parentid[b1] == b2 or model.body_parentid[b2] == b1:
        return False
    if not (model.geom_contype[g1] & model.geom_conaffinity[g2] or model.geom_contype[g2] & model.geom_conaffinity[g1]):
        return False
    lo, hi = sorted((b1, b2))
    return ((lo << 16) + hi) not in excluded


@dataclass
class PairSet:
    """Geom pairs with their minimum distances, as index arrays for vectorised distance queries."""

    g1: np.ndarray  # (P,) geom ids
    g2: np.ndarray
    margin: np.ndarray  # (P,) m
    group: np.ndarray  # (P,) index into `names`
    names: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.g1.size)


def robot_pairs(model: mujoco.MjModel, groups: tuple[CollisionPairs, ...]) -> PairSet:
    """The geom pairs of `groups` that mujoco can put in contact (a pair named twice keeps the larger margin)."""
    best: dict[tuple[int, int], tuple[float, int]] = {}
    excluded = {int(s) for s in model.exclude_signature}
    for k, group in enumerate(groups):
        for a, b in itertools.product(_bodies_geoms(model, group.a), _bodies_geoms(model, group.b)):
            key = (min(a, b), max(a, b))
            if a != b and can_collide(model, a, b, excluded) and group.margin > best.get(key, (-np.inf, 0))[0]:
                best[key] = (float(group.margin), k)
    keys = sorted(best)
    return PairSet(
        g1=np.array([k[0] for k in keys], dtype=np.int64),
        g2=np.array([k[1] for k in keys], dtype=np.int64),
        margin=np.array([best[k][0] for k in keys]),
        group=np.array([best[k][1] for k in keys], dtype=np.int64),
        names=[g.name for g in groups],
    )


def all_contact_pairs(model: mujoco.MjModel) -> list[tuple[int, int]]:
    """Every pair of robot collision geoms mujoco can put in contact (what the quality check counts)."""
    geoms = np.flatnonzero((model.geom_group == 3) & (model.geom_bodyid > 0))
    excluded = {int(s) for s in model.exclude_signature}
    return [(int(a), int(b)) for a, b in itertools.combinations(geoms, 2) if can_collide(model, a, b, excluded)]


def pair_distances(model: mujoco.MjModel, data: mujoco.MjData, pairs: PairSet):
    """`segment_distances` of every pair in the current kinematics."""
    p1, q1 = geom_segments(model, data, pairs.g1)
    p2, q2 = geom_segments(model, data, pairs.g2)
    return segment_distances(p1, q1, model.geom_size[pairs.g1, 0], p2, q2, model.geom_size[pairs.g2, 0])


# --- the human source -----------------------------------------------------------------------


@dataclass(frozen=True)
class SourceBodyConfig:
    """Capsules around the scaled skeleton's bones (the human's bone directions at the G1's
    lengths), radii in m, about the G1's own (torso 9 cm, thigh 5.5-6, shin 4.5, forearm and
    wrist 3.5).

    At the robot's proportions, so the count says which frames the source pose itself asks the
    robot for a collision: there the IK has to leave the pose to keep the limbs apart. A frame
    counts when two capsules overlap by more than `tolerance`, a margin for the coarse body
    model. Pairs: forearms and hands vs the torso, the thighs and each other; the two legs.
    Upper arms are left out against the torso (they meet at the shoulder in every pose), as in
    the robot model.
    """

    torso_radius: float = 0.09  # pelvis to neck
    thigh_radius: float = 0.06
    shin_radius: float = 0.045
    foot_radius: float = 0.03
    forearm_radius: float = 0.035
    hand_radius: float = 0.035
    hand_length: float = 0.08  # m beyond the wrist, along the forearm
    tolerance: float = 0.01


def _source_capsules(roles: list[str], positions: np.ndarray, cfg: SourceBodyConfig) -> dict[str, tuple]:
    """name -> (start (T, 3), end (T, 3), radius) of each capsule the skeleton's roles allow."""
    p = {r: positions[:, k] for k, r in enumerate(roles)}
    top = next((r for r in ("neck", "spine") if r in p), None)
    caps: dict[str, tuple] = {}
    if top is not None:
        caps["torso"] = (p["pelvis"], p[top], cfg.torso_radius)
    for s in SIDES:
        caps[f"{s}_thigh"] = (p[f"{s}_hip"], p[f"{s}_knee"], cfg.thigh_radius)
        caps[f"{s}_shin"] = (p[f"{s}_knee"], p[f"{s}_ankle"], cfg.shin_radius)
        if f"{s}_foot" in p:
            caps[f"{s}_foot"] = (p[f"{s}_ankle"], p[f"{s}_foot"], cfg.foot_radius)
        wrist, elbow = p[f"{s}_wrist"], p[f"{s}_elbow"]
        caps[f"{s}_forearm"] = (elbow, wrist, cfg.forearm_radius)
        direction = (wrist - elbow) / np.maximum(np.linalg.norm(wrist - elbow, axis=1, keepdims=True), 1e-9)
        caps[f"{s}_hand"] = (wrist, wrist + cfg.hand_length * direction, cfg.hand_radius)
    return caps


SOURCE_PAIRS: tuple[tuple[str, str], ...] = (
    *((f"{s}_{arm}", other) for s in SIDES for arm in ("forearm", "hand") for other in ("torso", "left_thigh", "right_thigh")),
    *((f"left_{a}", f"right_{b}") for a in ("forearm", "hand") for b in ("forearm", "hand")),
    *((f"left_{a}", f"right_{b}") for a in ("thigh", "shin", "foot") for b in ("thigh", "shin", "foot")),
)  # fmt: skip


def source_self_collision(
    roles: list[str], positions: np.ndarray, cfg: SourceBodyConfig | None = None
) -> tuple[np.ndarray, dict[str, int]]:
    """((T,) bool: the pose penetrates itself, {capsule pair: frames}) from the scaled
    skeleton's positions (T, K, 3) of `roles`."""
    cfg = cfg or SourceBodyConfig()
    caps = _source_capsules(list(roles), np.asarray(positions, dtype=np.float64), cfg)
    hit = np.zeros(positions.shape[0], dtype=bool)
    by_pair: dict[str, int] = {}
    for a, b in SOURCE_PAIRS:
        if a not in caps or b not in caps:
            continue
        (p1, q1, r1), (p2, q2, r2) = caps[a], caps[b]
        n = p1.shape[0]
        deep = segment_distances(p1, q1, np.full(n, r1), p2, q2, np.full(n, r2))[0] < -cfg.tolerance
        if deep.any():
            by_pair[f"{a}-{b}"] = int(deep.sum())
            hit |= deep
    return hit, by_pair
