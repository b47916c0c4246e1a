"""Where every stage asks about a task: ``get_task(env_id)`` -> its :class:`~bagbc.registry.TaskSpec`.

Looking a task up loads every declaration first (bagbc's env modules and the ManiSkill3 table,
both under :mod:`bagbc.envs`). An env id nobody declared gets a sensible default: no expert, no
object splits, the masks ``objects`` and ``robot``, the env id as its object's name. A user's
masks (``--groups``, see :func:`bagbc.registry.user_groups`) take the place of either's groups.
"""

from __future__ import annotations

from bagbc.registry import TaskSpec, declared_task, declared_tasks, with_user_groups


def _load_declarations() -> None:
    import bagbc.envs  # noqa: F401  (declares bagbc's tasks and ManiSkill3's)


def get_task(env_id: str) -> TaskSpec:
    _load_declarations()
    return with_user_groups(declared_task(env_id) or TaskSpec(env_id))


def expert_env_ids() -> list[str]:
    """The env ids that have an expert (what ``bagbc collect --list`` prints)."""
    _load_declarations()
    return sorted(t.env_id for t in declared_tasks() if t.expert is not None)


def split_env_ids() -> list[str]:
    """The env ids that have object splits."""
    _load_declarations()
    return [t.env_id for t in declared_tasks() if t.splits]
