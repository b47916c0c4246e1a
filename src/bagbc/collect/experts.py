"""The experts bagbc can collect demonstrations from, by env id.

ManiSkill3 ships motion-planning solutions (mplib) for its tabletop tasks; bagbc's own tasks
register theirs here too. An expert is ``solve(env, seed) -> result``: it resets ``env`` with
``seed``, drives it in its ``control_mode`` attribute (default ``pd_joint_pos``, what the motion
planners emit) and returns the step results, the last one's info last (or -1 on failure).
"""

from __future__ import annotations

from typing import Callable

#: env id -> "module:function" of ManiSkill3's bundled motion-planning solutions.
_MANISKILL_SOLUTIONS = {
    "PickCube-v1": "solvePickCube",
    "StackCube-v1": "solveStackCube",
    "PushCube-v1": "solvePushCube",
    "PullCube-v1": "solvePullCube",
    "LiftPegUpright-v1": "solveLiftPegUpright",
    "PegInsertionSide-v1": "solvePegInsertionSide",
    "PlugCharger-v1": "solvePlugCharger",
    "PlaceSphere-v1": "solvePlaceSphere",
    "PullCubeTool-v1": "solvePullCubeTool",
    "StackPyramid-v1": "solveStackPyramid",
    "DrawTriangle-v1": "solveDrawTriangle",
}

#: bagbc's own experts, filled in by bagbc.envs modules: env id -> solve function.
EXTRA_EXPERTS: dict[str, Callable] = {}

#: The control mode of an expert without a ``control_mode`` attribute (the motion planners emit joint positions).
EXPERT_CONTROL_MODE = "pd_joint_pos"


def expert_env_ids() -> list[str]:
    import bagbc.envs  # noqa: F401

    return sorted(set(_MANISKILL_SOLUTIONS) | set(EXTRA_EXPERTS))


def get_expert(env_id: str) -> Callable | None:
    import bagbc.envs  # noqa: F401

    if env_id in EXTRA_EXPERTS:
        return EXTRA_EXPERTS[env_id]
    name = _MANISKILL_SOLUTIONS.get(env_id)
    if name is None:
        return None
    from mani_skill.examples.motionplanning.panda import solutions

    return getattr(solutions, name)
