"""bagbc's own ManiSkill3 tasks; importing this package registers them with gymnasium."""

#: env id -> the object splits it supports (tasks with training and unseen objects).
SPLITS: dict[str, list[str]] = {}
