"""Segmentation groups: which simulator entities become which semantic mask of the point cloud.

The challenge baseline feeds C segmentation masks (for the cabinet tasks: handle, target link,
robot) and treats every other point as background. A :class:`GroupSpec` says, per task, which
entities form each mask (each task's spec is declared with it, see bagbc.registry), which are removed from the cloud altogether (the ground, the table),
and below which height unassigned points count as ground.

Patterns match entity names with ``fnmatch``. Two special forms resolve against the live env:

- ``@robot``: every link of the agent (and any camera mount on it);
- ``@attr:NAME``: the actor(s) or link(s) held in ``env.unwrapped.NAME`` (a task that picks its
  target per episode, such as a cabinet's target handle, exposes it this way).

Group codes in the dataset: ``0..C-1`` the masks in spec order, ``C`` background, ``255`` no point
(padding).
"""

from __future__ import annotations

import fnmatch
from dataclasses import asdict, dataclass

import numpy as np

from bagbc.errors import UserError

PAD = 255
DROP = 254


@dataclass(frozen=True)
class GroupSpec:
    """Which entities make up each segmentation mask of a task's point cloud."""

    names: tuple[str, ...]
    """The masks, in order (their index is the group code)."""
    patterns: tuple[tuple[str, ...], ...]
    """For each mask, the entity-name patterns that belong to it."""
    drop: tuple[str, ...] = ("ground", "table-workspace")
    """Entities removed from the cloud."""
    ground_z: float = 1e-3
    """Background points at or below this height are dropped as ground (the baseline's filter)."""

    def __post_init__(self):
        if len(self.names) != len(self.patterns):
            raise ValueError("GroupSpec needs one pattern list per group name")
        if not 1 <= len(self.names) < DROP - 1:
            raise ValueError("GroupSpec needs between 1 and 252 groups")

    @property
    def num_groups(self) -> int:
        return len(self.names)

    @property
    def background(self) -> int:
        return len(self.names)

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "GroupSpec":
        return GroupSpec(
            names=tuple(d["names"]),
            patterns=tuple(tuple(p) for p in d["patterns"]),
            drop=tuple(d.get("drop", ())),
            ground_z=float(d.get("ground_z", 1e-3)),
        )


#: The robot's mask: every agent link and the camera mount.
ROBOT = ("@robot", "camera_link", "camera_base_link")

def _entity_ids(obj) -> list[int]:
    """Segmentation ids of a ManiSkill3 Actor/Link (possibly merged over sub-scenes)."""
    ids = getattr(obj, "per_scene_id", None)
    if ids is None:
        return []
    if hasattr(ids, "tolist"):
        ids = ids.tolist()
    return list(ids) if isinstance(ids, (list, tuple)) else [int(ids)]


def build_lut(env, spec: GroupSpec) -> np.ndarray:
    """Map every segmentation id of ``env`` to a group code (mask index, background, or DROP).

    Later patterns never override earlier groups; explicit patterns win over the ``*`` wildcard;
    dropped entities are dropped whatever else matches them.
    """
    base = env.unwrapped
    id_map = base.segmentation_id_map
    size = max(id_map.keys(), default=0) + 1
    lut = np.full(size, spec.background, dtype=np.uint8)
    lut[0] = DROP  # id 0: no entity (sky); its points have no depth either.
    robot_ids = set()
    agent = getattr(base, "agent", None)
    if agent is not None:
        for link in agent.robot.links:
            robot_ids.update(_entity_ids(link))

    def resolve_attr(name: str) -> set[int]:
        obj = getattr(base, name, None)
        if obj is None:
            raise UserError(f"group pattern '@attr:{name}': the env has no attribute '{name}'")
        objs = obj if isinstance(obj, (list, tuple)) else [obj]
        out = set()
        for o in objs:
            out.update(_entity_ids(o))
        return out

    wildcard = []
    for g, patterns in enumerate(spec.patterns):
        for pat in patterns:
            if pat == "*":
                wildcard.append(g)
                continue
            if pat == "@robot":
                ids = robot_ids
            elif pat.startswith("@attr:"):
                ids = resolve_attr(pat[len("@attr:"):])
            else:
                ids = {i for i, o in id_map.items() if fnmatch.fnmatch(o.name, pat)}
            for i in ids:
                if i < size and lut[i] == spec.background:
                    lut[i] = g
    for g in wildcard:
        for i in id_map:
            if lut[i] == spec.background and i not in robot_ids:
                lut[i] = g
    for i, o in id_map.items():
        if any(fnmatch.fnmatch(o.name, pat) for pat in spec.drop):
            lut[i] = DROP
    return lut
