"""Procedural cabinets: an integer id -> a cabinet, the same on every machine.

A stand-in for the ManiSkill challenge's PartNet-Mobility cabinets (a download not every machine
can make): a box body with 1-3 drawers (prismatic joints) or 1-2 doors (revolute, hinged left or
right), each with its own handle (bar, knob or a recessed edge lip) on its own link, so that the
handle gets its own segmentation id. Size, handle type/size/offset, joint range, damping, friction
and colours all vary with the id.

Frames: the cabinet's origin is at the centre of its base; its front faces -x (toward the robot),
+z is up. Drawers slide toward -x; doors swing toward -x about a vertical hinge at a front edge.

Splits are fixed and disjoint: training ids 0..TRAIN_COUNT-1, validation ids 2000..2009 (for
choosing a recipe: neither trained on nor reported as the result) and test ids 1000..1009 (ten
unseen cabinets per task, like the challenge).
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

import numpy as np

from bagbc.streams import cabinet_rng

TRAIN_COUNT = 40
TRAIN_IDS: tuple[int, ...] = tuple(range(TRAIN_COUNT))
TEST_IDS: tuple[int, ...] = tuple(range(1000, 1050))
VAL_IDS: tuple[int, ...] = tuple(range(2000, 2050))
SPLIT_IDS = {"train": TRAIN_IDS, "val": VAL_IDS, "test": TEST_IDS}

WALL = 0.012  # body wall thickness (m)
FRONT = 0.015  # drawer front / door thickness (m)
GAP = 0.004  # clearance around moving parts (m)


@dataclass(frozen=True)
class HandleSpec:
    kind: str  # "bar" | "knob" | "edge"
    length: float  # along y (lateral)
    thickness: float  # square cross-section of the grip (m)
    standoff: float  # distance from the front surface to the grip's centre (m)
    z_offset: float  # vertical offset from the part's centre (drawers) (m)
    y_offset: float  # lateral offset of the grip's centre: from the part centre (drawers), from the free edge (doors)


@dataclass(frozen=True)
class PartSpec:
    """One drawer or door, in the cabinet frame."""

    center: tuple[float, float, float]  # centre of the front plate at q = 0
    size: tuple[float, float]  # (width along y, height along z) of the front plate
    depth: float  # drawer tray depth along x (drawers)
    hinge: str  # "left" (+y edge) | "right" (-y edge) | "" (drawers)
    handle: HandleSpec


@dataclass(frozen=True)
class CabinetSpec:
    cabinet_id: int
    kind: str  # "drawer" | "door"
    width: float
    height: float
    depth: float
    parts: tuple[PartSpec, ...]
    plinth: float  # height of the solid base below the lowest part
    joint_range: float  # metres (drawers) or radians (doors)
    damping: float
    friction: float
    body_color: tuple[float, float, float]
    front_color: tuple[float, float, float]
    handle_color: tuple[float, float, float]

    @property
    def front_x(self) -> float:
        return -self.depth / 2


def _color(rng, sat=(0.15, 0.6), val=(0.35, 0.95)) -> tuple[float, float, float]:
    return tuple(float(c) for c in colorsys.hsv_to_rgb(rng.uniform(0, 1), rng.uniform(*sat), rng.uniform(*val)))


def _handle(rng, part_width: float, part_height: float, kind_of_part: str, top: bool = True) -> HandleSpec:
    kind = str(rng.choice(["bar", "knob", "edge"], p=[0.5, 0.25, 0.25]))
    if kind == "edge" and (not top or kind_of_part == "door"):  # a lip needs free space above it:
        kind = "bar"  # only top drawers have one
    if kind == "bar":
        length = float(rng.uniform(0.08, min(0.16, part_width - 0.06)))
        thick = float(rng.uniform(0.012, 0.018))
        standoff = float(rng.uniform(0.04, 0.05))
    elif kind == "knob":
        length = float(rng.uniform(0.025, 0.035))
        thick = float(rng.uniform(0.018, 0.024))
        standoff = float(rng.uniform(0.04, 0.045))
    else:  # a lip along the top of the front, grasped like a bar
        length = float(part_width - 0.04) if kind_of_part == "drawer" else float(rng.uniform(0.08, 0.12))
        thick = float(rng.uniform(0.010, 0.014))
        standoff = float(rng.uniform(0.03, 0.036))
    if kind_of_part == "drawer":
        z_off = part_height / 2 - thick / 2 - 0.005 if kind == "edge" else float(rng.uniform(-0.2, 0.2) * part_height)
        y_off = float(rng.uniform(-0.15, 0.15) * (part_width - length)) if kind != "edge" else 0.0
    else:
        z_off = float(rng.uniform(-0.15, 0.15) * part_height)
        y_off = float(rng.uniform(0.035, 0.06)) + length / 2  # from the free edge
    return HandleSpec(kind, length, thick, standoff, z_off, y_off)


def generate(cabinet_id: int, kind: str) -> CabinetSpec:
    """The cabinet with this id, for the task kind ('drawer' or 'door'). Deterministic."""
    if kind not in ("drawer", "door"):
        raise ValueError(f"kind must be 'drawer' or 'door', not {kind!r}")
    rng = cabinet_rng(cabinet_id, kind)
    depth = float(rng.uniform(0.26, 0.34))
    parts = []
    if kind == "drawer":
        n = int(rng.integers(1, 4))
        slot_h = float(rng.uniform(0.13, 0.17))
        width = float(rng.uniform(0.34, 0.5))
        plinth = float(rng.uniform(0.05, 0.09))  # the body's base: keeps the lowest handle off the table
        height = plinth + n * slot_h + (n + 1) * WALL
        inner_w = width - 2 * WALL
        for i in range(n):
            zc = plinth + WALL + i * (slot_h + WALL) + slot_h / 2
            w, h = inner_w - 2 * GAP, slot_h - 2 * GAP
            parts.append(PartSpec(center=(-depth / 2 - FRONT / 2, 0.0, zc), size=(w, h), depth=depth - 2 * WALL,
                                  hinge="", handle=_handle(rng, w, h, "drawer", top=i == n - 1)))
        joint_range = float(rng.uniform(0.18, 0.26))
    else:
        n = int(rng.integers(1, 3))
        door_w = float(rng.uniform(0.2, 0.27))
        width = n * door_w + 2 * WALL
        height = float(rng.uniform(0.26, 0.4))
        hinges = ["left", "right"] if n == 2 else [str(rng.choice(["left", "right"]))]
        for i in range(n):
            # from the robot's view, part 0 is the left door (+y side)
            yc = (width / 2 - WALL - door_w / 2) - i * door_w
            w, h = door_w - 2 * GAP, height - 2 * WALL - 2 * GAP
            parts.append(PartSpec(center=(-depth / 2 - FRONT / 2, yc, height / 2), size=(w, h), depth=0.0,
                                  hinge=hinges[i], handle=_handle(rng, w, h, "door")))
        joint_range = float(rng.uniform(1.35, 1.6))
        plinth = 0.0
    return CabinetSpec(
        cabinet_id=int(cabinet_id), kind=kind, width=width, height=height, depth=depth, parts=tuple(parts),
        # damping holds a part where the gripper leaves it; a door's is per radian at a lever arm of
        # ~0.2 m, so it is set lower for a similar force at the handle
        plinth=plinth, joint_range=joint_range,
        damping=float(rng.uniform(3.0, 8.0) if kind == "drawer" else rng.uniform(0.2, 0.5)),
        friction=float(rng.uniform(0.0, 0.3) if kind == "drawer" else rng.uniform(0.0, 0.03)),
        body_color=_color(rng), front_color=_color(rng), handle_color=_color(rng, sat=(0.0, 0.3), val=(0.1, 0.9)),
    )


def handle_center(spec: CabinetSpec, part: PartSpec) -> np.ndarray:
    """The handle grip's centre in the cabinet frame at q = 0."""
    h = part.handle
    x = part.center[0] - FRONT / 2 - h.standoff
    if part.hinge == "":
        return np.array([x, part.center[1] + h.y_offset, part.center[2] + h.z_offset])
    w = part.size[0]
    free_edge = part.center[1] - w / 2 if part.hinge == "left" else part.center[1] + w / 2
    y = free_edge + h.y_offset if part.hinge == "left" else free_edge - h.y_offset
    return np.array([x, y, part.center[2] + h.z_offset])


def hinge_point(spec: CabinetSpec, part: PartSpec) -> np.ndarray:
    """A point on a door's hinge axis (vertical), at the back of the door plate, cabinet frame."""
    w = part.size[0]
    y = part.center[1] + w / 2 if part.hinge == "left" else part.center[1] - w / 2
    return np.array([part.center[0] + FRONT / 2, y, part.center[2]])
