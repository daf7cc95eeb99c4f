"""Unitree G1 kinematic and inertial parameters (facts from Unitree's G1 description).

One kinematic tree serves both variants: the 29-DoF tree below, with the six wrist joints made
rigid for the 23-DoF (GMT) variant. Quaternions here are MuJoCo's w, x, y, z.
"""

from __future__ import annotations

from dataclasses import dataclass

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


@dataclass(frozen=True)
class Link:
    name: str
    parent: str | None
    pos: Vec3
    quat: Quat
    mass: float
    com: Vec3
    iquat: Quat
    diag: Vec3
    joint: str | None = None
    axis: Vec3 = (0.0, 0.0, 1.0)
    range: tuple[float, float] = (0.0, 0.0)


LINKS: list[Link] = [
    Link(
        "pelvis",
        None,
        pos=(0.0, 0.0, 0.793),
        quat=(1.0, 0.0, 0.0, 0.0),
        mass=3.813,
        com=(0.0, 0.0, -0.07605),
        iquat=(1.0, 0.0, -0.000399148, 0.0),
        diag=(0.010549, 0.0093089, 0.0079184),
    ),
    Link(
        "left_hip_pitch_link",
        "pelvis",
        pos=(0.0, 0.064452, -0.1027),
        quat=(1.0, 0.0, 0.0, 0.0),
        mass=1.35,
        com=(0.002741, 0.047791, -0.02606),
        iquat=(0.954862, 0.293964, 0.0302556, 0.030122),
        diag=(0.00181517, 0.00153422, 0.00116212),
        joint="left_hip_pitch_joint",
        axis=(0.0, 1.0, 0.0),
        range=(-2.5307, 2.8798),
    ),
    Link(
        "left_hip_roll_link",
        "left_hip_pitch_link",
        pos=(0.0, 0.052, -0.030465),
        quat=(0.996179, 0.0, -0.0873386, 0.0),
        mass=1.52,
        com=(0.029812, -0.001045, -0.087934),
        iquat=(0.977808, -1.97119e-05, 0.205576, -0.0403793),
        diag=(0.00254986, 0.00241169, 0.00148755),
        joint="left_hip_roll_joint",
        axis=(1.0, 0.0, 0.0),
        range=(-0.5236, 2.9671),
    ),
    Link(
        "left_hip_yaw_link",
        "left_hip_roll_link",
        pos=(0.025001, 0.0, -0.12412),
        quat=(1.0, 0.0, 0.0, 0.0),
        mass=1.702,
        com=(-0.057709, -0.010981, -0.15078),
        iquat=(0.600598, 0.15832, 0.223482, 0.751181),
        diag=(0.00776166, 0.00717575, 0.00160139),
        joint="left_hip_yaw_joint",
        axis=(0.0, 0.0, 1.0),
        range=(-2.7576, 2.7576),
    ),
    Link(
        "left_knee_link",
        "left_hip_yaw_link",
        pos=(-0.078273, 0.0021489, -0.17734),
        quat=(0.996179, 0.0, 0.0873386, 0.0),
        mass=1.932,
        com=(0.005457, 0.003964, -0.12074),
        iquat=(0.923418, -0.0327699, 0.0158246, 0.382067),
        diag=(0.0113804, 0.0112778, 0.00146458),
        joint="left_knee_joint",
        axis=(0.0, 1.0, 0.0),
        range=(-0.087267, 2.8798),
    ),
    Link(
        "left_ankle_pitch_link",
        "left_knee_link",
        pos=(0.0, -9.4445e-05, -0.30001),
        quat=(1.0, 0.0, 0.0, 0.0),
        mass=0.074,
        com=(-0.007269, 0.0, 0.011137),
        iquat=(0.603053, 0.369225, 0.369225, 0.603053),
        diag=(1.89e-05, 1.40805e-05, 6.9195e-06),
        joint="left_ankle_pitch_joint",
        axis=(0.0, 1.0, 0.0),
        range=(-0.87267, 0.5236),
    ),
    Link(
        "left_ankle_roll_link",
        "left_ankle_pitch_link",
        pos=(0.0, 0.0, -0.017558),
        quat=(1.0, 0.0, 0.0, 0.0),
        mass=0.608,
        com=(0.026505, 0.0, -0.016425),
        iquat=(-0.000481092, 0.728482, -0.000618967, 0.685065),
        diag=(0.00167218, 0.0016161, 0.000217621),
        joint="left_ankle_roll_joint",
        axis=(1.0, 0.0, 0.0),
        range=(-0.2618, 0.2618),
    ),
    Link(
        "right_hip_pitch_link",
        "pelvis",
        pos=(0.0, -0.064452, -0.1027),
        quat=(1.0, 0.0, 0.0, 0.0),
        mass=1.35,
        com=(0.002741, -0.047791, -0.02606),
        iquat=(0.954862, -0.293964, 0.0302556, -0.030122),
        diag=(0.00181517, 0.00153422, 0.00116212),
        joint="right_hip_pitch_joint",
        axis=(0.0, 1.0, 0.0),
        range=(-2.5307, 2.8798),
    ),
    Link(
        "right_hip_roll_link",
        "right_hip_pitch_link",
        pos=(0.0, -0.052, -0.030465),
        quat=(0.996179, 0.0, -0.0873386, 0.0),
        mass=1.52,
        com=(0.029812, 0.001045, -0.087934),
        iquat=(0.977808, 1.97119e-05, 0.205576, 0.0403793),
        diag=(0.00254986, 0.00241169, 0.00148755),
        joint="right_hip_roll_joint",
        axis=(1.0, 0.0, 0.0),
        range=(-2.9671, 0.5236),
    ),
    Link(
        "right_hip_yaw_link",
        "right_hip_roll_link",
        pos=(0.025001, 0.0, -0.12412),
        quat=(1.0, 0.0, 0.0, 0.0),
        mass=1.702,
        com=(-0.057709, 0.010981, -0.15078),
        iquat=(0.751181, 0.223482, 0.15832, 0.600598),
        diag=(0.00776166, 0.00717575, 0.00160139),
        joint="right_hip_yaw_joint",
        axis=(0.0, 0.0, 1.0),
        range=(-2.7576, 2.7576),
    ),
    Link(
        "right_knee_link",
        "right_hip_yaw_link",
        pos=(-0.078273, -0.0021489, -0.17734),
        quat=(0.996179, 0.0, 0.0873386, 0.0),
        mass=1.932,
        com=(0.005457, -0.003964, -0.12074),
        iquat=(0.923439, 0.0345276, 0.0116333, -0.382012),
        diag=(0.011374, 0.0112843, 0.00146452),
        joint="right_knee_joint",
        axis=(0.0, 1.0, 0.0),
        range=(-0.087267, 2.8798),
    ),
    Link(
        "right_ankle_pitch_link",
        "right_knee_link",
        pos=(0.0, 9.4445e-05, -0.30001),
        quat=(1.0, 0.0, 0.0, 0.0),
        mass=0.074,
        com=(-0.007269, 0.0, 0.011137),
        iquat=(0.603053, 0.369225, 0.369225, 0.603053),
        diag=(1.89e-05, 1.40805e-05, 6.9195e-06),
        joint="right_ankle_pitch_joint",
        axis=(0.0, 1.0, 0.0),
        range=(-0.87267, 0.5236),
    ),
    Link(
        "right_ankle_roll_link",
        "right_ankle_pitch_link",
        pos=(0.0, 0.0, -0.017558),
        quat=(1.0, 0.0, 0.0, 0.0),
        mass=0.608,
        com=(0.026505, 0.0, -0.016425),
        iquat=(0.000481092, 0.728482, 0.000618967, 0.685065),
        diag=(0.00167218, 0.0016161, 0.000217621),
        joint="right_ankle_roll_joint",
        axis=(1.0, 0.0, 0.0),
        range=(-0.2618, 0.2618),
    ),
    Link(
        "waist_yaw_link",
        "pelvis",
        pos=(0.0, 0.0, 0.0),
        quat=(1.0, 0.0, 0.0, 0.0),
        mass=0.214,
        com=(0.003494, 0.000233, 0.018034),
        iquat=(0.289697, 0.591001, -0.337795, 0.672821),
        diag=(0.000163531, 0.000107714, 0.000102205),
        joint="waist_yaw_joint",
        axis=(0.0, 0.0, 1.0),
        range=(-2.618, 2.618),
    ),
    Link(
        "waist_roll_link",
        "waist_yaw_link",
        pos=(-0.0039635, 0.0, 0.044),
        quat=(1.0, 0.0, 0.0, 0.0),
        mass=0.086,
        com=(0.0, 2.3e-05, 0.0),
        iquat=(0.5, 0.5, -0.5, 0.5),
        diag=(8.245e-06, 7.079e-06, 6.339e-06),
        joint="waist_roll_joint",
        axis=(1.0, 0.0, 0.0),
        range=(-0.52, 0.52),
    ),
    Link(
        "torso_link",
        "waist_roll_link",
        pos=(0.0, 0.0, 0.0),
        quat=(1.0, 0.0, 0.0, 0.0),
        mass=7.818,
        com=(0.00203158, 0.000339683, 0.184568),
        iquat=(0.999803, -6.03319e-05, 0.0198256, 0.00131986),
        diag=(0.121847, 0.109825, 0.0273735),
        joint="waist_pitch_joint",
        axis=(0.0, 1.0, 0.0),
        range=(-0.52, 0.52),
    ),
    Link(
        "left_shoulder_pitch_link",
        "torso_link",
        pos=(0.0039563, 0.10022, 0.24778),
        quat=(0.990264, 0.139201, 1.38722e-05, -9.86868e-05),
        mass=0.718,
        com=(0.0, 0.035892, -0.011628),
        iquat=(0.654152, 0.0130458, -0.326267, 0.68225),
        diag=(0.000465864, 0.000432842, 0.000406394),
        joint="left_shoulder_pitch_joint",
        axis=(0.0, 1.0, 0.0),
        range=(-3.0892, 2.6704),
    ),
    Link(
        "left_shoulder_roll_link",
        "left_shoulder_pitch_link",
        pos=(0.0, 0.038, -0.013831),
        quat=(0.990268, -0.139172, 0.0, 0.0),
        mass=0.643,
        com=(-0.000227, 0.00727, -0.063243),
        iquat=(0.701256, -0.0196223, -0.00710317, 0.712604),
        diag=(0.000691311, 0.000618011, 0.000388977),
        joint="left_shoulder_roll_joint",
        axis=(1.0, 0.0, 0.0),
        range=(-1.5882, 2.2515),
    ),
    Link(
        "left_shoulder_yaw_link",
        "left_shoulder_roll_link",
        pos=(0.0, 0.00624, -0.1032),
        quat=(1.0, 0.0, 0.0, 0.0),
        mass=0.734,
        com=(0.010773, -0.002949, -0.072009),
        iquat=(0.716879, -0.0964829, -0.0679942, 0.687134),
        diag=(0.00106187, 0.00103217, 0.000400661),
        joint="left_shoulder_yaw_joint",
        axis=(0.0, 0.0, 1.0),
        range=(-2.618, 2.618),
    ),
    Link(
        "left_elbow_link",
        "left_shoulder_yaw_link",
        pos=(0.015783, 0.0, -0.080518),
        quat=(1.0, 0.0, 0.0, 0.0),
        mass=0.6,
        com=(0.064956, 0.004454, -0.010062),
        iquat=(0.541765, 0.636132, 0.388821, 0.388129),
        diag=(0.000443035, 0.000421612, 0.000259353),
        joint="left_elbow_joint",
        axis=(0.0, 1.0, 0.0),
        range=(-1.0472, 2.0944),
    ),
    Link(
        "left_wrist_roll_link",
        "left_elbow_link",
        pos=(0.1, 0.00188791, -0.01),
        quat=(1.0, 0.0, 0.0, 0.0),
        mass=0.085445,
        com=(0.0171394, 0.000537591, 4.8864e-07),
        iquat=(0.575338, 0.411667, -0.574906, 0.411094),
        diag=(5.48211e-05, 4.96646e-05, 3.57798e-05),
        joint="left_wrist_roll_joint",
        axis=(1.0, 0.0, 0.0),
        range=(-1.97222, 1.97222),
    ),
    Link(
        "left_wrist_pitch_link",
        "left_wrist_roll_link",
        pos=(0.038, 0.0, 0.0),
        quat=(1.0, 0.0, 0.0, 0.0),
        mass=0.48405,
        com=(0.0229999, -0.00111685, -0.00111658),
        iquat=(0.249998, 0.661363, 0.293036, 0.643608),
        diag=(0.000430353, 0.000429873, 0.000164648),
        joint="left_wrist_pitch_joint",
        axis=(0.0, 1.0, 0.0),
        range=(-1.61443, 1.61443),
    ),
    Link(
        "left_wrist_yaw_link",
        "left_wrist_pitch_link",
        pos=(0.046, 0.0, 0.0),
        quat=(1.0, 0.0, 0.0, 0.0),
        mass=0.254576,
        com=(0.0708244, 0.000191745, 0.00161742),
        iquat=(0.510571, 0.526295, 0.468078, 0.493188),
        diag=(0.000646113, 0.000559993, 0.000147566),
        joint="left_wrist_yaw_joint",
        axis=(0.0, 0.0, 1.0),
        range=(-1.61443, 1.61443),
    ),
    Link(
        "right_shoulder_pitch_link",
        "torso_link",
        pos=(0.0039563, -0.10021, 0.24778),
        quat=(0.990264, -0.139201, 1.38722e-05, 9.86868e-05),
        mass=0.718,
        com=(0.0, -0.035892, -0.011628),
        iquat=(0.68225, -0.326267, 0.0130458, 0.654152),
        diag=(0.000465864, 0.000432842, 0.000406394),
        joint="right_shoulder_pitch_joint",
        axis=(0.0, 1.0, 0.0),
        range=(-3.0892, 2.6704),
    ),
    Link(
        "right_shoulder_roll_link",
        "right_shoulder_pitch_link",
        pos=(0.0, -0.038, -0.013831),
        quat=(0.990268, 0.139172, 0.0, 0.0),
        mass=0.643,
        com=(-0.000227, -0.00727, -0.063243),
        iquat=(0.712604, -0.00710317, -0.0196223, 0.701256),
        diag=(0.000691311, 0.000618011, 0.000388977),
        joint="right_shoulder_roll_joint",
        axis=(1.0, 0.0, 0.0),
        range=(-2.2515, 1.5882),
    ),
    Link(
        "right_shoulder_yaw_link",
        "right_shoulder_roll_link",
        pos=(0.0, -0.00624, -0.1032),
        quat=(1.0, 0.0, 0.0, 0.0),
        mass=0.734,
        com=(0.010773, 0.002949, -0.072009),
        iquat=(0.687134, -0.0679942, -0.0964829, 0.716879),
        diag=(0.00106187, 0.00103217, 0.000400661),
        joint="right_shoulder_yaw_joint",
        axis=(0.0, 0.0, 1.0),
        range=(-2.618, 2.618),
    ),
    Link(
        "right_elbow_link",
        "right_shoulder_yaw_link",
        pos=(0.015783, 0.0, -0.080518),
        quat=(1.0, 0.0, 0.0, 0.0),
        mass=0.6,
        com=(0.064956, -0.004454, -0.010062),
        iquat=(0.388129, 0.388821, 0.636132, 0.541765),
        diag=(0.000443035, 0.000421612, 0.000259353),
        joint="right_elbow_joint",
        axis=(0.0, 1.0, 0.0),
        range=(-1.0472, 2.0944),
    ),
    Link(
        "right_wrist_roll_link",
        "right_elbow_link",
        pos=(0.1, -0.00188791, -0.01),
        quat=(1.0, 0.0, 0.0, 0.0),
        mass=0.085445,
        com=(0.0171394, -0.000537591, 4.8864e-07),
        iquat=(0.411667, 0.575338, -0.411094, 0.574906),
        diag=(5.48211e-05, 4.96646e-05, 3.57798e-05),
        joint="right_wrist_roll_joint",
        axis=(1.0, 0.0, 0.0),
        range=(-1.97222, 1.97222),
    ),
    Link(
        "right_wrist_pitch_link",
        "right_wrist_roll_link",
        pos=(0.038, 0.0, 0.0),
        quat=(1.0, 0.0, 0.0, 0.0),
        mass=0.48405,
        com=(0.0229999, 0.00111685, -0.00111658),
        iquat=(0.643608, 0.293036, 0.661363, 0.249998),
        diag=(0.000430353, 0.000429873, 0.000164648),
        joint="right_wrist_pitch_joint",
        axis=(0.0, 1.0, 0.0),
        range=(-1.61443, 1.61443),
    ),
    Link(
        "right_wrist_yaw_link",
        "right_wrist_pitch_link",
        pos=(0.046, 0.0, 0.0),
        quat=(1.0, 0.0, 0.0, 0.0),
        mass=0.254576,
        com=(0.0708244, -0.000191745, 0.00161742),
        iquat=(0.493188, 0.468078, 0.526295, 0.510571),
        diag=(0.000646113, 0.000559993, 0.000147566),
        joint="right_wrist_yaw_joint",
        axis=(0.0, 0.0, 1.0),
        range=(-1.61443, 1.61443),
    ),
]

JOINTS_29: tuple[str, ...] = tuple(link.joint for link in LINKS if link.joint)
WRIST_JOINTS: tuple[str, ...] = tuple(j for j in JOINTS_29 if "wrist" in j)
JOINTS_23: tuple[str, ...] = tuple(j for j in JOINTS_29 if j not in WRIST_JOINTS)
LINK_BY_NAME: dict[str, Link] = {link.name: link for link in LINKS}

# Massless end-of-chain hand bodies (Unitree's "rubber hand"), fixed to the wrist yaw link.
HAND_OFFSETS: dict[str, Vec3] = {
    "left_rubber_hand": (0.0415, 0.003, 0.0),
    "right_rubber_hand": (0.0415, -0.003, 0.0),
}

# The 9 key bodies used for targets, rewards and E_mpkpe: (name, body, offset in body frame).
# The head is a point 0.4 m above the torso origin along the torso's z axis.
KEY_BODIES: tuple[tuple[str, str, Vec3], ...] = (
    ("left_hand", "left_rubber_hand", (0.0, 0.0, 0.0)),
    ("right_hand", "right_rubber_hand", (0.0, 0.0, 0.0)),
    ("left_ankle", "left_ankle_roll_link", (0.0, 0.0, 0.0)),
    ("right_ankle", "right_ankle_roll_link", (0.0, 0.0, 0.0)),
    ("left_knee", "left_knee_link", (0.0, 0.0, 0.0)),
    ("right_knee", "right_knee_link", (0.0, 0.0, 0.0)),
    ("left_elbow", "left_elbow_link", (0.0, 0.0, 0.0)),
    ("right_elbow", "right_elbow_link", (0.0, 0.0, 0.0)),
    ("head", "torso_link", (0.0, 0.0, 0.4)),
)
KEY_BODY_NAMES: tuple[str, ...] = tuple(k[0] for k in KEY_BODIES)

IMU_SITE = "imu_in_pelvis"
IMU_POS: Vec3 = (0.04525, 0.0, -0.08339)
TORSO_IMU_POS: Vec3 = (-0.03959, -0.00224, 0.14792)
FOOT_BODIES = ("left_ankle_roll_link", "right_ankle_roll_link")

# Unitree mesh files per link (visual only). Torso carries logo and head meshes at an offset.
MESHES: dict[str, list[tuple[str, Vec3]]] = {
    "pelvis": [("pelvis.STL", (0, 0, 0)), ("pelvis_contour_link.STL", (0, 0, 0))],
    "waist_yaw_link": [("waist_yaw_link_rev_1_0.STL", (0, 0, 0))],
    "waist_roll_link": [("waist_roll_link_rev_1_0.STL", (0, 0, 0))],
    "torso_link": [
        ("torso_link_rev_1_0.STL", (0, 0, 0)),
        ("logo_link.STL", (0.0039635, 0, -0.044)),
        ("head_link.STL", (0.0039635, 0, -0.044)),
    ],
    "left_rubber_hand": [("left_rubber_hand.STL", (0, 0, 0))],
    "right_rubber_hand": [("right_rubber_hand.STL", (0, 0, 0))],
}
for _link in LINKS:
    MESHES.setdefault(_link.name, [(f"{_link.name}.STL", (0, 0, 0))])

# Collision primitives per link, written for this project: (type, size, fromto-or-pos).
# Feet: five thin capsules along the sole (bottom at 3.5 cm below the ankle-roll origin, the
# same sole height as Unitree's models) so that the support polygon and toe/heel rolling are right.
_FOOT = [("capsule", (0.01,), (-0.050, y, -0.025, 0.125, y, -0.025)) for y in (-0.026, -0.013, 0.0, 0.013, 0.026)]


def _mirror(geoms):
    out = []
    for kind, size, p in geoms:
        p = list(p)
        p[1] = -p[1]
        if len(p) == 6:
            p[4] = -p[4]
        out.append((kind, size, tuple(p)))
    return out


_LEFT: dict[str, list] = {
    "left_hip_roll_link": [("capsule", (0.06,), (0.02, 0, 0, 0.02, 0, -0.08))],
    "left_hip_yaw_link": [("capsule", (0.055,), (0.0, 0, -0.03, -0.06, 0, -0.17))],
    "left_knee_link": [
        ("capsule", (0.045,), (0.01, 0, 0, 0.01, 0, -0.15)),
        ("capsule", (0.03,), (0.01, 0, -0.2, 0.01, 0, -0.28)),
    ],
    "left_ankle_roll_link": _FOOT,
    "left_shoulder_yaw_link": [("capsule", (0.035,), (0, 0, -0.08, 0, 0, 0.05))],
    "left_elbow_link": [("capsule", (0.035,), (-0.01, 0, -0.01, 0.08, 0, -0.01))],
    "left_wrist_pitch_link": [("capsule", (0.035,), (-0.01, 0, 0, 0.06, 0, 0))],
    "left_wrist_yaw_link": [("capsule", (0.035,), (0.07, 0, 0, 0.15, -0.02, 0))],
}
COLLISION: dict[str, list] = {
    "pelvis": [("sphere", (0.07,), (0, 0, -0.08))],
    "torso_link": [
        ("capsule", (0.09,), (0.01, 0, 0.08, 0.01, 0, 0.2)),
        ("sphere", (0.06,), (0, 0, 0.43)),
    ],
}
for _name, _geoms in _LEFT.items():
    COLLISION[_name] = _geoms
    # Right-side feet are symmetric already; the hand capsule tilts the other way.
    COLLISION[_name.replace("left_", "right_")] = _geoms if "ankle" in _name else _mirror(_geoms)

# Pairs that touch at rest and must not collide with each other when self-collision is on.
SELF_COLLISION_EXCLUDE = (
    ("pelvis", "left_hip_roll_link"),
    ("pelvis", "right_hip_roll_link"),
    ("left_elbow_link", "left_wrist_pitch_link"),
    ("right_elbow_link", "right_wrist_pitch_link"),
    ("torso_link", "left_shoulder_yaw_link"),
    ("torso_link", "right_shoulder_yaw_link"),
)
