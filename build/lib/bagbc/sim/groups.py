"""Segmentation groups: which simulator entities become which semantic mask of the point cloud.

The challenge baseline feeds C segmentation masks (for the cabinet tasks: handle, target link,
robot) and treats every other point as background. A :class:`GroupSpec` says, per task, which
entities form each mask (each task's spec is declared with it, see bagbc.registry), which are removed from the cloud altogether (the ground, the table),
and below which height unassigned points count as ground.

Patterns match entity names with ``fnmatch``. Two special forms resolve against the live env:

- ``@robot``: every link of the agent (and any camera mount on it);
- ``@attr:NAME``: the actor(s) or link(s) held in ``env.unwrapped.NAME`` (a task that picks its
  target per episode, such as a cabinet's target handle, exposes it this way).

A user may give a task other masks in the same language (``--groups``, see bagbc.sim.usergroups).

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


def check_pattern(pattern: str) -> None:
    """A pattern that starts with ``@`` must be one of the special forms."""
    if pattern.startswith("@") and pattern != "@robot" and not (pattern.startswith("@attr:") and pattern[6:]):
        raise UserError(f"group pattern '{pattern}': the special patterns are @robot and @attr:NAME")


def assign_codes(env, spec: GroupSpec, matched: dict[int, set[int]] | None = None) -> dict[int, int]:
    """The group code (mask index, background, or DROP) of every segmentation id of ``env``.

    Later patterns never override earlier groups; explicit patterns win over the ``*`` wildcard;
    dropped entities are dropped whatever else matches them. ``matched``, when given, receives
    each mask's ids that its patterns match, whether or not the mask keeps them.
    """
    base = env.unwrapped
    id_map = base.segmentation_id_map
    codes = {i: spec.background for i in id_map}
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
            if getattr(o, "per_scene_id", None) is None:
                raise UserError(f"group pattern '@attr:{name}': env.unwrapped.{name} is a {type(o).__name__}, "
                                "not an actor or link")
            out.update(_entity_ids(o))
        return out

    wildcard = []
    for g, patterns in enumerate(spec.patterns):
        for pat in patterns:
            check_pattern(pat)
            if pat == "*":
                wildcard.append(g)
                continue
            if pat == "@robot":
                ids = robot_ids
            elif pat.startswith("@attr:"):
                ids = resolve_attr(pat[len("@attr:"):])
            else:
                ids = {i for i, o in id_map.items() if fnmatch.fnmatch(o.name, pat)}
            if matched is not None:
                matched.setdefault(g, set()).update(i for i in ids if i in codes)
            for i in ids:
                if codes.get(i) == spec.background:
                    codes[i] = g
    for g in wildcard:
        for i in id_map:
            if codes[i] == spec.background and i not in robot_ids:
                codes[i] = g
                if matched is not None:
                    matched.setdefault(g, set()).add(i)
    for i, o in id_map.items():
        if any(fnmatch.fnmatch(o.name, pat) for pat in spec.drop):
            codes[i] = DROP
    return codes


def build_lut(env, spec: GroupSpec) -> np.ndarray:
    """Map every segmentation id of ``env`` to a group code (see :func:`assign_codes`); id 0, no
    entity (the sky, whose points have no depth either), is dropped."""
    codes = assign_codes(env, spec)
    lut = np.full(max(codes, default=0) + 1, spec.background, dtype=np.uint8)
    lut[0] = DROP
    for i, c in codes.items():
        if i > 0:
            lut[i] = c
    return lut


def entity_kind(obj) -> str:
    """'link' for a link of an articulation (a robot's, a cabinet's), else 'actor'."""
    return "link" if type(obj).__name__ == "Link" else "actor"


def grouped_entities(env, spec: GroupSpec) -> tuple[dict[int, list[tuple[str, str]]], dict[int, list[str]]]:
    """``(code -> [(entity name, 'actor' | 'link'), ...], mask -> [entity name, ...])`` in ``env``'s
    scene now: the entities of each code in use (each mask's, the background's ``spec.background``,
    the dropped ``DROP``), and for each mask what its patterns match that an earlier mask or the
    drop list took."""
    id_map = env.unwrapped.segmentation_id_map
    matched: dict[int, set[int]] = {}
    codes = assign_codes(env, spec, matched)
    out: dict[int, list[tuple[str, str]]] = {}
    for i, c in sorted(codes.items()):
        if i > 0:
            out.setdefault(c, []).append((id_map[i].name, entity_kind(id_map[i])))
    taken = {g: [id_map[i].name for i in sorted(ids) if i > 0 and codes[i] != g] for g, ids in matched.items()}
    return out, taken
