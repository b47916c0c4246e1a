"""Procedural swivel chairs: an integer id -> a chair, the same on every machine.

A stand-in for the ManiSkill Challenge's PartNet-Mobility chairs (a download not every machine can
make): a star base of 4-6 legs, each ending in a caster (a fork on a vertical swivel joint, a
wheel on a horizontal axle: both revolute, so the chair rolls in any direction once the casters
turn), a central post, and a seat on a revolute swivel joint at the top of the post carrying the
back (four shapes) and, for some ids, two arm rests. Sizes, the number of legs, the back's shape
and recline, the masses and the joints' friction and damping all vary with the id.

Frames: the chair's origin is the centre of its star base on the floor; +z is up; at swivel angle
0 the seat faces +x (its back toward -x).

Splits are fixed and disjoint, as the cabinets': training ids 0..39, validation 2000..2009,
test 1000..1009.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

import numpy as np

from bagbc.envs.shapes import Box
from bagbc.streams import chair_rng

TRAIN_IDS: tuple[int, ...] = tuple(range(40))
VAL_IDS: tuple[int, ...] = tuple(range(2000, 2050))
TEST_IDS: tuple[int, ...] = tuple(range(1000, 1050))
SPLIT_IDS = {"train": TRAIN_IDS, "val": VAL_IDS, "test": TEST_IDS}

BACK_SHAPES = ("rect", "curved", "headrest", "tapered")


@dataclass(frozen=True)
class CasterSpec:
    wheel_radius: float
    wheel_half_width: float  # half the wheel's width along its axle (a capsule's half length)
    drop: float  # how far the wheel centre hangs below the swivel pivot
    trail: float  # horizontal offset of the wheel centre behind the pivot
    wheel_mass: float
    fork_mass: float
    swivel_damping: float
    swivel_friction: float
    axle_damping: float
    axle_friction: float

    @property
    def pivot_z(self) -> float:
        """Height of the swivel pivot (the leg's underside) above the floor."""
        return self.wheel_radius + self.drop


@dataclass(frozen=True)
class ChairSpec:
    chair_id: int
    # star base
    legs: int
    leg_reach: float  # horizontal distance from the centre to each caster pivot
    leg_width: float
    leg_height: float
    leg_phase: float  # angle of the first leg in the base frame (rad)
    hub_radius: float
    post_radius: float
    base_mass: float  # star, hub and lower post
    caster: CasterSpec
    # seat and what it carries
    seat_width: float  # along y
    seat_depth: float  # along x
    seat_thickness: float
    seat_height: float  # height of the seat's top above the floor
    back_shape: str  # one of BACK_SHAPES
    back_width: float
    back_height: float
    back_thickness: float
    back_gap: float  # from the seat's top to the back's lower edge
    back_recline: float  # backward tilt of the back (rad)
    arms: bool
    arm_height: float  # arm pads' top above the seat's top
    arm_length: float
    seat_mass: float  # seat, back, arms and upper post
    swivel_damping: float
    swivel_friction: float
    seat_color: tuple[float, float, float]
    frame_color: tuple[float, float, float]
    wheel_color: tuple[float, float, float]

    @property
    def swivel_z(self) -> float:
        """Height of the seat's swivel joint (the top of the lower post)."""
        return self.seat_height - self.seat_thickness - 0.06

    @property
    def leg_z(self) -> float:
        """Height of the legs' centre line."""
        return self.caster.pivot_z + self.leg_height / 2

    @property
    def mass(self) -> float:
        c = self.caster
        return self.base_mass + self.seat_mass + self.legs * (c.wheel_mass + c.fork_mass)

    def leg_angles(self) -> np.ndarray:
        return self.leg_phase + 2 * np.pi * np.arange(self.legs) / self.legs


def _color(rng, sat=(0.2, 0.7), val=(0.25, 0.9)) -> tuple[float, float, float]:
    return tuple(float(c) for c in colorsys.hsv_to_rgb(rng.uniform(0, 1), rng.uniform(*sat), rng.uniform(*val)))


def generate(chair_id: int) -> ChairSpec:
    """The chair with this id. Deterministic."""
    rng = chair_rng(chair_id)
    u = rng.uniform
    caster = CasterSpec(
        wheel_radius=float(u(0.025, 0.035)), wheel_half_width=float(u(0.008, 0.014)), drop=float(u(0.025, 0.04)),
        trail=float(u(0.018, 0.03)), wheel_mass=float(u(0.12, 0.25)), fork_mass=float(u(0.06, 0.12)),
        # rolling resistance: at 0.5 m/s an aligned chair slows by ~0.1 m/s^2 at the least damping
        swivel_damping=float(u(0.001, 0.006)), swivel_friction=float(u(0.0, 0.01)),
        axle_damping=float(u(2e-4, 1.5e-3)), axle_friction=float(u(0.0, 0.005)),
    )
    legs = int(rng.integers(4, 7))
    seat_width = float(u(0.42, 0.54))
    back_shape = str(rng.choice(BACK_SHAPES))
    return ChairSpec(
        chair_id=int(chair_id), legs=legs, leg_reach=float(u(0.26, 0.33)), leg_width=float(u(0.035, 0.05)),
        leg_height=float(u(0.025, 0.04)), leg_phase=float(u(0, 2 * np.pi / legs)), hub_radius=float(u(0.045, 0.065)),
        post_radius=float(u(0.022, 0.03)), base_mass=float(u(2.5, 5.0)), caster=caster,
        seat_width=seat_width, seat_depth=float(u(0.4, 0.5)), seat_thickness=float(u(0.05, 0.09)),
        seat_height=float(u(0.42, 0.52)), back_shape=back_shape, back_width=float(u(0.75, 1.0) * seat_width),
        back_height=float(u(0.4, 0.55) if back_shape != "headrest" else u(0.35, 0.45)),
        back_thickness=float(u(0.035, 0.06)), back_gap=float(u(0.04, 0.1)), back_recline=float(u(0.05, 0.25)),
        arms=bool(rng.uniform() < 0.5), arm_height=float(u(0.18, 0.25)), arm_length=float(u(0.2, 0.28)),
        seat_mass=float(u(4.0, 8.0)), swivel_damping=float(u(0.5, 3.0)), swivel_friction=float(u(0.02, 0.2)),
        seat_color=_color(rng), frame_color=_color(rng, sat=(0.0, 0.2), val=(0.1, 0.5)),
        wheel_color=_color(rng, sat=(0.0, 0.1), val=(0.05, 0.3)),
    )


def seat_boxes(spec: ChairSpec) -> list[Box]:
    """The seat link's boxes, in the seat frame (at the swivel joint, +x the seat's front)."""
    top = spec.seat_height - spec.swivel_z  # the seat's top above the swivel
    t = spec.seat_thickness
    boxes = [Box((0.0, 0.0, top - t / 2), (spec.seat_depth / 2, spec.seat_width / 2, t / 2)),  # cushion
             Box((0.0, 0.0, (top - t) / 2), (spec.post_radius * 1.3, spec.post_radius * 1.3, (top - t) / 2))]  # sleeve
    # the back: leaning back by the recline about its lower edge, behind the cushion
    rec, bt = spec.back_recline, spec.back_thickness
    x0, z0 = -spec.seat_depth / 2 - bt / 2, top + spec.back_gap  # lower edge's centre

    def panel(z_from: float, z_to: float, half_w: float, y: float = 0.0, yaw: float = 0.0, dx: float = 0.0) -> Box:
        mid = (z_from + z_to) / 2  # along the back's own (reclined) up direction
        return Box((x0 - np.sin(rec) * mid + dx, y, z0 + np.cos(rec) * mid), (bt / 2, half_w, (z_to - z_from) / 2),
                   yaw=yaw, pitch=-rec)

    h, w = spec.back_height, spec.back_width
    if spec.back_shape == "rect":
        boxes.append(panel(0.0, h, w / 2))
    elif spec.back_shape == "curved":  # a centre panel and two wings angled forward
        wing = 0.22 * w
        boxes.append(panel(0.0, h, w / 2 - wing))
        ang = 0.45
        for s in (1, -1):
            y = s * (w / 2 - wing + np.cos(ang) * wing / 2)
            boxes.append(panel(0.0, h, wing / 2, y=y, yaw=-s * ang, dx=np.sin(ang) * wing / 2))
    elif spec.back_shape == "headrest":  # the back and a narrower headrest above a gap
        boxes.append(panel(0.0, h, w / 2))
        boxes.append(panel(h + 0.04, h + 0.04 + 0.12, 0.3 * w))
    else:  # tapered: three bands narrowing upward
        for i, f in enumerate((1.0, 0.85, 0.65)):
            boxes.append(panel(i * h / 3, (i + 1) * h / 3, f * w / 2))
    # the back's support: a strut from under the cushion up the back
    boxes.append(Box((-spec.seat_depth / 2 + 0.03, 0.0, top - t - 0.012), (0.06, 0.03, 0.012)))
    boxes.append(Box((x0 - bt / 2 - 0.012, 0.0, z0 - 0.01), (0.012, 0.03, (spec.back_gap + t) / 2 + 0.01)))
    if spec.arms:
        for s in (1, -1):
            y = s * (spec.seat_width / 2 + 0.025)
            boxes.append(Box((0.0, y, top + spec.arm_height / 2 - 0.01), (0.02, 0.015, spec.arm_height / 2 + 0.01)))
            boxes.append(Box((-0.02, y, top + spec.arm_height), (spec.arm_length / 2, 0.035, 0.015)))
    return boxes


def base_boxes(spec: ChairSpec) -> list[Box]:
    """The base link's boxes (legs, hub, lower post), in the chair frame."""
    lz = spec.leg_z
    boxes = []
    for a in spec.leg_angles():
        r = (spec.leg_reach + spec.hub_radius * 0.5) / 2
        length = spec.leg_reach - spec.hub_radius * 0.5 + spec.leg_width / 2
        boxes.append(Box((r * np.cos(a), r * np.sin(a), lz), (length / 2, spec.leg_width / 2, spec.leg_height / 2),
                         yaw=float(a)))
    hub_h = spec.leg_height + 0.02
    boxes.append(Box((0.0, 0.0, lz), (spec.hub_radius, spec.hub_radius, hub_h / 2)))
    post_low = lz + hub_h / 2
    boxes.append(Box((0.0, 0.0, (post_low + spec.swivel_z) / 2),
                     (spec.post_radius, spec.post_radius, (spec.swivel_z - post_low) / 2)))
    return boxes
