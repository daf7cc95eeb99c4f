"""Robot models for `gmt-play check`: the validation model with mesh collision, and what a model collides with.

The built-in G1 collides through primitives (capsules, spheres) and draws Unitree's STL meshes only as
visuals. The validation model is the same MJCF with the meshes made the floor-contact geometry: every
mesh geom touches the floor (feet with the foot contact parameters, other links frictionless, as the
primitives they replace), and the primitives keep only self-collision where the preset has it (mesh
hulls of neighbouring links overlap at rest, so mesh-on-mesh self-contact would push the joints).

Collision bits (the floor is contype 1, conaffinity 1): meshes (0, 1) meet the floor and nothing else;
self-collision primitives (4, 4) meet each other only; the other primitives (8, 0) meet nothing. The
primitives keep a non-zero contype on purpose: the simulator's start-height adjustment looks at the
geoms with one, and the primitives' exact bottoms (the soles sit where the meshes' soles do) are what
it can measure; a mesh's bottom it would estimate from its bounding box, tens of millimetres too low.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import mujoco

from gmt_play.robot import g1_data as g1
from gmt_play.robot.mjcf import MESH_ENV, ModelOptions, build_mjcf

# Collision bits (contype, conaffinity) of the validation model; the module docstring says why.
MESH_BITS = (0, 1)
SELF_BITS = (4, 4)
INERT_BITS = (8, 0)


@dataclass
class ModelNote:
    """Which robot model a setting ran and what it collides with (shown in the report)."""

    source: str  # "built-in", "built-in, mesh collision" or an MJCF path
    collision: str  # "primitive", "mesh" or "mixed"
    collision_geoms: int
    mesh_geoms: int
    path: str | None = None  # the MJCF file when one was written or given

    def describe(self) -> str:
        where = f" ({self.path})" if self.path else ""
        return f"{self.source}{where}: {self.collision} collision, {self.collision_geoms} geoms touch the floor"


def find_meshes(explicit: str | None = None) -> Path | None:
    """The G1 mesh folder: `explicit`, else $GMT_PLAY_G1_MESHES, else ../shared/robots/g1_meshes beside
    the checkout when it is there; None when there is none."""
    for candidate in (explicit, os.environ.get(MESH_ENV)):
        if candidate:
            path = Path(candidate).expanduser()
            if not path.is_dir():
                raise FileNotFoundError(f"G1 mesh folder {path} does not exist (--meshes or ${MESH_ENV})")
            return path.resolve()
    beside = Path(__file__).resolve().parents[2].parent / "shared" / "robots" / "g1_meshes"
    return beside if beside.is_dir() else None


def mesh_collision_mjcf(variant: str, preset: str | None, meshes: Path) -> str:
    """The built-in G1 (position actuators, as the runtime builds it) with mesh collision against the floor."""
    missing = sorted({f for files in g1.MESHES.values() for f, _ in files if not (meshes / f).is_file()})
    if missing:
        raise FileNotFoundError(f"G1 mesh folder {meshes}: missing {missing[:3]}{' ...' if len(missing) > 3 else ''}")
    xml = build_mjcf(ModelOptions(variant=variant, preset=preset, actuators="position", meshes=str(meshes)))
    root = ET.fromstring(xml)
    opts = ModelOptions(variant=variant, preset=preset)
    foot_friction = opts.resolved_preset().foot_friction
    for body in root.iter("body"):
        foot = body.get("name") in g1.FOOT_BODIES
        for geom in body.findall("geom"):
            if geom.get("type") == "mesh":
                geom.set("contype", str(MESH_BITS[0]))
                geom.set("conaffinity", str(MESH_BITS[1]))
                if foot:
                    geom.set("condim", "3")
                    geom.set("priority", "1")
                    geom.set("friction", f"{foot_friction:g}")
                else:
                    geom.set("condim", "1")
            elif geom.get("contype", "1") != "0":
                # A collision primitive: self-collision only, or nothing when the preset has none.
                bits = SELF_BITS if geom.get("contype") == "3" else INERT_BITS
                geom.set("contype", str(bits[0]))
                geom.set("conaffinity", str(bits[1]))
    return ET.tostring(root, encoding="unicode")


def write_validation_model(out_dir: Path, variant: str, preset: str | None, meshes: Path) -> Path:
    """Write the mesh-collision model into `out_dir` (the check's output folder) and return its path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"validation_{variant}_mesh.xml"
    path.write_text(mesh_collision_mjcf(variant, preset, meshes))
    mujoco.MjModel.from_xml_path(str(path))  # fail here, with MuJoCo's message, rather than in every job
    return path


def describe_model(model: mujoco.MjModel, source: str, path: str | None = None) -> ModelNote:
    """What the robot's geoms collide with: those that can touch a floor (contype & 1 or conaffinity & 1)."""
    floor_bits = 1
    robot = [g for g in range(model.ngeom) if model.geom_bodyid[g] > 0]
    touching = [g for g in robot if (model.geom_contype[g] & floor_bits) or (model.geom_conaffinity[g] & floor_bits)]
    mesh = [g for g in touching if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH]
    kind = "mesh" if touching and len(mesh) == len(touching) else "mixed" if mesh else "primitive"
    return ModelNote(source, kind, len(touching), len(mesh), path)
