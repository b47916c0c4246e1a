"""How a task is declared: one :class:`TaskSpec` per env id, in the spirit of ManiSkill3's
``register_env``.

A declaration says everything bagbc's stages need to know of a task:

- ``expert``: ``solve(env, seed) -> result``, the scripted demonstrator ``bagbc collect`` drives;
- ``groups``: the :class:`~bagbc.sim.groups.GroupSpec`, which entities form each point-cloud mask;
- ``splits``: the object splits (training / unseen objects) the env takes as ``split=...``, or a
  dict of each split's object ids (what balanced evaluation assigns episode by episode);
- ``object_name``: how an episode names its object (for per-object results), default the env id;
- ``step_limit``: the task's own episode limit (the challenge's 200 steps for chairs and buckets),
  which evaluation's default never runs past; None where the demonstrations alone set it.

bagbc's own tasks declare theirs beside their env class (``@register_task(...)`` above
``@register_env(...)``, see :mod:`bagbc.envs.open_cabinet`); ManiSkill3's tasks get theirs from one
table in :mod:`bagbc.envs.maniskill`. Stages look tasks up with :func:`bagbc.tasks.get_task`.

A user's masks (``--groups`` / ``--groups-file``, see :mod:`bagbc.sim.usergroups`) take the place of
the declared ones while :func:`user_groups` is in force: the lookup answers with them, for any env id.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Callable

from bagbc.sim.groups import ROBOT, GroupSpec

#: The masks of a task nobody declared: its objects (every non-robot entity) and the robot.
FALLBACK_GROUPS = GroupSpec(("objects", "robot"), (("*",), ROBOT))


@dataclass(frozen=True)
class TaskSpec:
    """What bagbc knows of one task (env id)."""

    env_id: str
    expert: Callable | None = None
    """``solve(env, seed) -> result``: resets ``env`` with ``seed``, drives it in ``expert_control_mode``
    and returns the step results, the last one's info last (or -1 on failure); None: no expert."""
    expert_control_mode: str = "pd_joint_pos"
    """The control mode the expert drives in (ManiSkill3's motion planners emit joint positions)."""
    groups: GroupSpec = FALLBACK_GROUPS
    """Which entities form each segmentation mask of the point cloud."""
    splits: tuple[str, ...] = ()
    """Object splits the env accepts as ``split=...`` (empty: the task has none)."""
    object_name: Callable | None = field(default=None, compare=False)
    """``object_name(env) -> str``: the object of the env's current episode (None: the env id)."""
    step_limit: int | None = None
    """The task's own episode limit: ``bagbc eval``'s default (1.2 x the longest demonstration) is
    capped at it, so that a success counts only within the task's steps (the chairs' longest
    demonstration, 193 steps, would give 240 of the challenge's 200). None: no cap; ManiSkill3's
    stock tasks have none here, since their registered limits (PushCube-v1: 50) are shorter than
    what bagbc's experts take (50-99 steps on PushCube)."""

    split_ids: dict = field(default_factory=dict, compare=False)
    """Each split's object ids (procedural tasks), in the order balanced evaluation assigns them."""

    def objects(self, split: str) -> tuple:
        """The object ids of ``split`` (empty where the task does not declare them)."""
        return tuple(self.split_ids.get(split, ()))

    def episode_object(self, env) -> str:
        """The name of the object in ``env``'s current episode."""
        if self.object_name is None:
            return self.env_id
        return str(self.object_name(env))


_TASKS: dict[str, TaskSpec] = {}


def register_task(env_id: str, *, expert: Callable | None = None, groups: GroupSpec = FALLBACK_GROUPS,
                  splits=(), object_name: Callable | None = None, expert_control_mode: str = "pd_joint_pos",
                  step_limit: int | None = None):
    """Declare a task. Registers at once, and returns a class decorator that leaves the class as
    it is, so a declaration can sit above an env class (or stand alone, as in a table)."""
    ids = {k: tuple(v) for k, v in splits.items()} if isinstance(splits, dict) else {}
    _TASKS[env_id] = TaskSpec(env_id, expert, expert_control_mode, groups, tuple(splits), object_name, step_limit,
                              split_ids=ids)

    def keep(cls):
        return cls

    return keep


def declared_task(env_id: str) -> TaskSpec | None:
    """The declaration made so far for ``env_id`` (see bagbc.tasks.get_task, which loads them all)."""
    return _TASKS.get(env_id)


def declared_tasks() -> list[TaskSpec]:
    return list(_TASKS.values())


_USER_GROUPS: dict[str, GroupSpec] = {}


@contextmanager
def user_groups(env_id: str, groups: GroupSpec | None):
    """While inside, the task lookup gives ``env_id`` the user's ``groups`` over its declared ones
    (None: no change). ``bagbc convert`` looks its groups up inside it; the dataset records them."""
    before = _USER_GROUPS.get(env_id)
    if groups is not None:
        _USER_GROUPS[env_id] = groups
    try:
        yield
    finally:
        if before is None:
            _USER_GROUPS.pop(env_id, None)
        else:
            _USER_GROUPS[env_id] = before


def with_user_groups(task: TaskSpec) -> TaskSpec:
    """``task`` with the user's groups for its env id, where :func:`user_groups` is in force."""
    groups = _USER_GROUPS.get(task.env_id)
    return task if groups is None else replace(task, groups=groups)
