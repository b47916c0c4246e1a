"""Procedural buckets: an integer id -> a bucket, the same on every machine.

A stand-in for the ManiSkill Challenge's PartNet-Mobility buckets: a round bottom and a hollow,
possibly tapered wall of box staves (convex pieces), two lugs on the rim and an arched handle on a
revolute joint through them. The radius, height, taper, wall thickness, the handle's shape
(round arch, square, trapezoid; with or without a thicker grip), its arch height and the masses
vary with the id. The handle's joint stops where the lying handle would reach into the wall (the
handle and the body are one articulation's parent and child, which PhysX never lets collide).

Frames: the bucket's origin is the centre of its bottom's underside; +z is up; the handle's axis
is the y-axis, through the lugs.

Splits are fixed and disjoint, as the cabinets' and chairs': training ids 0..39, validation
2000..2009, test 1000..1009.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

import numpy as np

from bagbc.envs.shapes import Box
from bagbc.streams import bucket_rng

TRAIN_IDS: tuple[int, ...] = tuple(range(40))
VAL_IDS: tuple[int, ...] = tuple(range(2000, 2050))
TEST_IDS: tuple[int, ...] = tuple(range(1000, 1050))
SPLIT_IDS = {"train": TRAIN_IDS, "val": VAL_IDS, "test": TEST_IDS}

HANDLE_SHAPES = ("round", "square", "trapezoid")
BALL_RADIUS = 0.05
#: The platform the bucket goes onto: half extents (0.6 x 0.6 m, 0.2 m high), as in the challenge.
PLATFORM_HALF = (0.3, 0.3, 0.1)
BALL_MASS = 0.3


@dataclass(frozen=True)
class BucketSpec:
    bucket_id: int
    radius: float  # outer radius of the bottom
    height: float  # rim height above the floor
    taper: float  # the rim's outer radius is radius * (1 + taper)
    wall: float  # wall thickness
    bottom: float  # bottom thickness
    staves: int  # wall pieces around
    mass: float  # body (bottom, wall, lugs)
    handle_shape: str  # one of HANDLE_SHAPES
    handle_rise: float  # the arch's height above the pivots
    handle_thickness: float  # square cross-section of the handle's bar
    handle_grip: bool  # a thicker grip at the top of the arch
    handle_mass: float
    handle_damping: float
    handle_friction: float
    pivot_drop: float  # the pivots below the rim
    body_color: tuple[float, float, float]
    handle_color: tuple[float, float, float]

    @property
    def rim_radius(self) -> float:
        return self.radius * (1 + self.taper)

    @property
    def pivot_z(self) -> float:
        return self.height - self.pivot_drop

    @property
    def pivot_y(self) -> float:
        """The pivots' distance from the axis: just outside the wall at their height."""
        return self.outer_radius_at(self.pivot_z) + 0.02

    def outer_radius_at(self, z: float) -> float:
        return self.radius + (self.rim_radius - self.radius) * float(np.clip(z / self.height, 0, 1))

    def inner_radius_at(self, z: float) -> float:
        return self.outer_radius_at(z) - self.wall


def _color(rng, sat=(0.3, 0.9), val=(0.35, 0.95)) -> tuple[float, float, float]:
    return tuple(float(c) for c in colorsys.hsv_to_rgb(rng.uniform(0, 1), rng.uniform(*sat), rng.uniform(*val)))


def generate(bucket_id: int) -> BucketSpec:
    """The bucket with this id. Deterministic."""
    rng = bucket_rng(bucket_id)
    u = rng.uniform
    radius = float(u(0.11, 0.16))
    return BucketSpec(
        bucket_id=int(bucket_id), radius=radius, height=float(u(0.2, 0.32)), taper=float(u(0.0, 0.3)),
        wall=float(u(0.008, 0.015)), bottom=float(u(0.01, 0.02)), staves=int(rng.integers(16, 25)),
        mass=float(u(0.6, 2.0)), handle_shape=str(rng.choice(HANDLE_SHAPES)), handle_rise=float(u(0.12, 0.22)),
        handle_thickness=float(u(0.008, 0.014)), handle_grip=bool(rng.uniform() < 0.5),
        handle_mass=float(u(0.05, 0.2)), handle_damping=float(u(0.005, 0.05)), handle_friction=float(u(0.0, 0.05)),
        pivot_drop=float(u(0.015, 0.04)), body_color=_color(rng), handle_color=_color(rng, sat=(0.0, 0.3)),
    )


def body_boxes(spec: BucketSpec) -> list[Box]:
    """The wall's staves and the lugs, in the bucket frame (the bottom is a cylinder, see the env)."""
    n, h = spec.staves, spec.height
    lean = float(np.arctan2(spec.rim_radius - spec.radius, h))  # outward tilt of the wall
    length = float(np.hypot(h - spec.bottom / 2, spec.rim_radius - spec.radius))
    mid_r = (spec.radius + spec.rim_radius) / 2 - spec.wall / 2
    width = 2 * (mid_r + spec.wall / 2) * np.tan(np.pi / n) + 0.002  # staves overlap a little: no gaps
    boxes = []
    for k in range(n):
        a = 2 * np.pi * k / n
        boxes.append(Box((mid_r * np.cos(a), mid_r * np.sin(a), (h + spec.bottom / 2) / 2),
                         (spec.wall / 2, width / 2, length / 2), yaw=float(a), pitch=lean))
    for s in (1, -1):  # lugs: from the wall out to the pivots
        r0 = spec.outer_radius_at(spec.pivot_z) - 0.004
        reach = spec.pivot_y + 0.01 - r0
        boxes.append(Box((0.0, s * (r0 + reach / 2), spec.pivot_z), (0.012, reach / 2, 0.02)))
    return boxes


def handle_path(spec: BucketSpec) -> np.ndarray:
    """(K, 2) points (y, z) of the handle's centre line in the handle frame (z up from the pivot
    axis, at angle 0: upright), from one pivot to the other: straight up past the rim, then the
    arch (``handle_rise`` above the pivots in all)."""
    w = spec.pivot_y
    z0 = spec.pivot_drop + 0.02  # clear of the rim
    r = max(spec.handle_rise - z0, 0.04)
    if spec.handle_shape == "round":
        t = np.linspace(0, np.pi, 9)
        arch = np.stack([w * np.cos(t), z0 + r * np.sin(t)], 1)
    elif spec.handle_shape == "square":
        arch = np.array([[w, z0 + r], [-w, z0 + r]])
    else:  # trapezoid: the sides lean inward
        inset = 0.35 * w
        arch = np.array([[w, z0], [w - inset, z0 + r], [-(w - inset), z0 + r], [-w, z0]])
    ends = np.array([[w, 0.0]]), np.array([[-w, 0.0]])
    if not np.allclose(arch[0], [w, z0]):
        arch = np.concatenate([[[w, z0]], arch, [[-w, z0]]])
    return np.concatenate([ends[0], arch, ends[1]])


def handle_boxes(spec: BucketSpec) -> list[Box]:
    """The handle's bars along :func:`handle_path` (and its grip), in the handle frame. A bar in the
    y-z plane is a box turned about x; expressed with :class:`Box`'s yaw/pitch: yaw pi/2 turns
    the box's x onto y, then pitch tilts it in the y-z plane."""
    pts = handle_path(spec)
    t = spec.handle_thickness
    boxes = []
    for (y0, z0), (y1, z1) in zip(pts[:-1], pts[1:]):
        seg = float(np.hypot(y1 - y0, z1 - z0))
        ang = float(np.arctan2(z1 - z0, y1 - y0))  # from +y toward +z
        boxes.append(Box(((0.0), (y0 + y1) / 2, (z0 + z1) / 2), (seg / 2 + t / 2, t / 2, t / 2),
                         yaw=np.pi / 2, pitch=-ang))
    if spec.handle_grip:
        top = float(pts[:, 1].max())
        boxes.append(Box((0.0, 0.0, top), (0.06, 0.6 * t + 0.004, 0.6 * t + 0.004), yaw=np.pi / 2))
    return boxes


def handle_limit(spec: BucketSpec, margin: float = 0.005) -> float:
    """The largest swing (rad, either way from upright) at which no point of the handle's centre
    line lies inside the wall below the rim."""
    pts = handle_path(spec)
    dense = np.concatenate([np.linspace(a, b, 12) for a, b in zip(pts[:-1], pts[1:])])
    for phi in np.linspace(0, np.pi / 2, 181):
        x = dense[:, 1] * np.sin(phi)
        z = spec.pivot_z + dense[:, 1] * np.cos(phi)
        rho = np.hypot(x, dense[:, 0])
        outer = spec.radius + (spec.rim_radius - spec.radius) * np.clip(z / spec.height, 0, 1)
        outer = outer + spec.handle_thickness / 2 + margin
        inside = (rho < outer) & (z < spec.height + spec.handle_thickness / 2 + margin)
        if inside.any():
            return float(max(phi - np.pi / 360, 0.0))
    return float(np.pi / 2)
