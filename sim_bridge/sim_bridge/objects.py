"""Object catalogue: toy-sized kitchen objects built from primitives, as data used by scene building,
placement sampling, success checks and the scripted expert (one source of truth for sizes)."""
from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

import mujoco
import numpy as np


@dataclass(frozen=True)
class GeomSpec:
    type: str  # "box" | "capsule" | "cylinder" | "ellipsoid"
    size: tuple[float, ...]  # MuJoCo half-sizes
    pos: tuple[float, float, float]
    mass: float
    rgba: tuple[float, float, float, float]
    axis_x: bool = False  # capsules/cylinders lie along the body x axis instead of z


@dataclass(frozen=True)
class ObjectSpec:
    """A free body resting on the table. Its origin sits `rest_z` above the table top.

    `region` = (half_x, half_y, top_z) in the body frame: where a placed object must come to rest
    for targets (towel, plate, block top, basket interior); `grasp_x` is where along the body
    x axis the expert grasps elongated objects.
    """

    name: str
    geoms: tuple[GeomSpec, ...]
    rest_z: float
    half_height: float
    footprint: float  # radius of a disc that covers the object seen from above
    region: tuple[float, float, float] = (0.0, 0.0, 0.0)
    grasp_x: float = 0.0
    elongated: bool = False
    friction: float = 1.0

    @property
    def mass(self) -> float:
        return sum(g.mass for g in self.geoms)


_ORANGE, _LEAF, _PURPLE = (0.93, 0.45, 0.1, 1), (0.2, 0.6, 0.2, 1), (0.38, 0.16, 0.45, 1)
_YELLOW, _GREEN, _STEEL = (0.95, 0.82, 0.15, 1), (0.15, 0.7, 0.25, 1), (0.72, 0.72, 0.76, 1)


def _basket_geoms() -> tuple[GeomSpec, ...]:
    hx, hy, wall, h = 0.08, 0.065, 0.004, 0.0225
    return (
        GeomSpec("box", (hx, hy, 0.004), (0, 0, 0.004), 0.08, _YELLOW),
        GeomSpec("box", (wall, hy, h), (hx - wall, 0, h), 0.04, _YELLOW),
        GeomSpec("box", (wall, hy, h), (-hx + wall, 0, h), 0.04, _YELLOW),
        GeomSpec("box", (hx, wall, h), (0, hy - wall, h), 0.04, _YELLOW),
        GeomSpec("box", (hx, wall, h), (0, -hy + wall, h), 0.04, _YELLOW),
    )


OBJECTS: MappingProxyType[str, ObjectSpec] = MappingProxyType({o.name: o for o in (
    ObjectSpec("spoon", (
        GeomSpec("box", (0.05, 0.008, 0.009), (-0.02, 0, 0), 0.02, _STEEL),
        GeomSpec("ellipsoid", (0.026, 0.018, 0.009), (0.05, 0, 0), 0.015, _STEEL),
    ), rest_z=0.009, half_height=0.009, footprint=0.08, grasp_x=0.0, elongated=True),
    ObjectSpec("towel", (
        GeomSpec("box", (0.065, 0.055, 0.003), (0, 0, 0), 0.04, (0.3, 0.55, 0.85, 1)),
    ), rest_z=0.003, half_height=0.003, footprint=0.086, region=(0.065, 0.055, 0.003), friction=1.2),
    ObjectSpec("carrot", (
        GeomSpec("capsule", (0.014, 0.035), (0, 0, 0), 0.03, _ORANGE, axis_x=True),
        GeomSpec("box", (0.012, 0.009, 0.006), (0.058, 0, 0), 0.003, _LEAF),
    ), rest_z=0.014, half_height=0.014, footprint=0.072, grasp_x=-0.005, elongated=True),
    ObjectSpec("plate", (
        GeomSpec("cylinder", (0.07, 0.006), (0, 0, 0), 0.12, (0.95, 0.95, 0.95, 1)),
    ), rest_z=0.006, half_height=0.006, footprint=0.072, region=(0.06, 0.06, 0.006)),
    ObjectSpec("green_block", (
        GeomSpec("box", (0.015, 0.015, 0.015), (0, 0, 0), 0.02, _GREEN),
    ), rest_z=0.015, half_height=0.015, footprint=0.022),
    ObjectSpec("yellow_block", (
        GeomSpec("box", (0.022, 0.022, 0.022), (0, 0, 0), 0.06, _YELLOW),
    ), rest_z=0.022, half_height=0.022, footprint=0.032, region=(0.02, 0.02, 0.022)),
    ObjectSpec("eggplant", (
        GeomSpec("capsule", (0.02, 0.03), (0, 0, 0), 0.05, _PURPLE, axis_x=True),
        GeomSpec("cylinder", (0.008, 0.008), (0.056, 0, 0), 0.003, _LEAF, axis_x=True),
    ), rest_z=0.02, half_height=0.02, footprint=0.068, grasp_x=0.0, elongated=True),
    ObjectSpec("yellow_basket", _basket_geoms(), rest_z=0.0, half_height=0.0225, footprint=0.104,
               region=(0.072, 0.057, 0.045)),
)})

_AXIS_X_QUAT = np.array([np.sqrt(0.5), 0.0, np.sqrt(0.5), 0.0])  # rotates the geom z axis onto body x
_GEOM_TYPES = {"box": mujoco.mjtGeom.mjGEOM_BOX, "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
               "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER, "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID}


def add_objects(spec: mujoco.MjSpec, names: tuple[str, ...]) -> None:
    """Add each object as a free body `<name>` with geoms `<name>/g<i>` to the scene spec."""
    for name in names:
        obj = OBJECTS[name]
        body = spec.worldbody.add_body(name=name, pos=[0.0, 0.0, 1.0 + obj.rest_z])
        body.add_freejoint(name=f"{name}/free")
        for i, g in enumerate(obj.geoms):
            size = list(g.size) + [0.0] * (3 - len(g.size))
            geom = body.add_geom(name=f"{name}/g{i}", type=_GEOM_TYPES[g.type], size=size, pos=list(g.pos),
                                 mass=g.mass, rgba=list(g.rgba), friction=[obj.friction, 0.005, 0.0001],
                                 condim=4, solref=[0.01, 1.0])
            if g.axis_x:
                geom.quat = _AXIS_X_QUAT.copy()
