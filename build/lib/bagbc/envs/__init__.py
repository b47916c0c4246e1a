"""The tasks bagbc knows: importing this package registers bagbc's own ManiSkill3 envs with
gymnasium and declares every task (bagbc's beside their env classes, ManiSkill3's in one table)
with bagbc's task registry (see bagbc.registry; stages look tasks up with bagbc.tasks.get_task)."""

from bagbc.envs import maniskill, move_bucket, open_cabinet, push_chair  # noqa: F401  (declare the tasks)
