"""bagbc's own ManiSkill3 tasks; importing this package registers them with gymnasium."""

#: env id -> the object splits it supports (tasks with training and unseen objects).
SPLITS: dict[str, list[str]] = {
    "BagbcOpenDrawer-v1": ["train", "val", "test"],
    "BagbcOpenDoor-v1": ["train", "val", "test"],
}

from bagbc.envs import open_cabinet  # noqa: E402,F401  (registers the cabinet tasks)


def _register_experts() -> None:
    from bagbc.collect.experts import EXTRA_EXPERTS
    from bagbc.envs.cabinet_expert import solve_cabinet

    EXTRA_EXPERTS.setdefault("BagbcOpenDrawer-v1", solve_cabinet)
    EXTRA_EXPERTS.setdefault("BagbcOpenDoor-v1", solve_cabinet)


_register_experts()
