"""Scene objects of the simulated cell and their ground truth.

Every object has a true pose ``T_world_obj`` in the world (station) frame, which moves when the
gripper carries it (``held_by``). Shapes are defined in their own frame:
  Plane     rectangle in its x-y plane, normal +z, centred at the origin; optional texture image
            covering the rectangle (texture row 0 at +y edge, column 0 at -x edge, i.e. the image
            as seen looking down -z onto the plane with x right, y up).
  Box       axis-aligned box centred at the origin, ``size`` = (sx, sy, sz).
  Cylinder  axis along z, centred at the origin, ``radius``, ``height``.
  Sphere    centred at the origin, ``radius``.
Materials carry what each sensor needs: BGR colour (for cameras), and laser reflectivity
(0 = black, no laser return, as the seed paper's Fig. 7).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Material:
    color: tuple[int, int, int] = (180, 180, 180)  # BGR
    reflectivity: float = 0.8  # laser return strength 0..1; below ~0.1 no return
    texture: np.ndarray | None = None  # (H, W, 3) uint8 BGR, planes only
    # texture pixels darker than this (0-255 grey) give no laser/structured-light return
    dark_threshold: int = 40


@dataclass
class SceneObject:
    name: str
    T_world_obj: np.ndarray
    material: Material = field(default_factory=Material)
    movable: bool = False  # can be grasped
    held_by: str | None = None  # "gripper" while carried
    tags: tuple[str, ...] = ()
    # free-form extras from the cell file (e.g. texture spec, QR text, button travel); additive
    meta: dict = field(default_factory=dict)

    @property
    def kind(self) -> str:
        return type(self).__name__.lower()


@dataclass
class Plane(SceneObject):
    size: tuple[float, float] = (0.1, 0.1)  # (sx along x, sy along y), m


@dataclass
class Box(SceneObject):
    size: tuple[float, float, float] = (0.1, 0.1, 0.1)


@dataclass
class Cylinder(SceneObject):
    radius: float = 0.05
    height: float = 0.1


@dataclass
class Sphere(SceneObject):
    radius: float = 0.019


@dataclass
class Scene:
    objects: list[SceneObject] = field(default_factory=list)

    def get(self, name: str) -> SceneObject:
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(f"no scene object '{name}'")

    def add(self, obj: SceneObject) -> SceneObject:
        if any(o.name == obj.name for o in self.objects):
            raise ValueError(f"duplicate scene object name '{obj.name}'")
        self.objects.append(obj)
        return obj

    def remove(self, name: str) -> None:
        self.objects = [o for o in self.objects if o.name != name]

    def with_tag(self, tag: str) -> list[SceneObject]:
        return [o for o in self.objects if tag in o.tags]
