"""Shapes of bagbc's procedural objects, as plain data (no simulator): generators describe links
with them, the env modules build them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Box:
    """A box shape of a link, in the link's frame: centre, half sizes, orientation Rz(yaw) Ry(pitch) (rad)."""

    center: tuple[float, float, float]
    half: tuple[float, float, float]
    yaw: float = 0.0
    pitch: float = 0.0

    @property
    def volume(self) -> float:
        return 8 * float(np.prod(self.half))
