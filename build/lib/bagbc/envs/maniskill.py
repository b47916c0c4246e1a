"""ManiSkill3's own tasks, declared in one table: expert (ManiSkill3's bundled mplib motion-planning
solutions) and mask groups. A task missing here still works with the default masks (see bagbc.tasks)."""

from __future__ import annotations

from bagbc.registry import register_task
from bagbc.sim.groups import ROBOT, GroupSpec


def maniskill_solution(name: str):
    """ManiSkill3's motion-planning solution ``name``, imported when first called (mplib is heavy)."""

    def solve(env, seed=None, **kw):
        from mani_skill.examples.motionplanning.panda import solutions

        return getattr(solutions, name)(env, seed=seed, **kw)

    solve.__name__ = solve.__qualname__ = name
    return solve


def _groups(*masks: tuple[str, tuple[str, ...]], drop=("ground", "table-workspace")) -> GroupSpec:
    return GroupSpec(tuple(n for n, _ in masks), tuple(p for _, p in masks), drop=tuple(drop))


#: env id -> (expert solution name or None, mask groups or None for the default).
MANISKILL_TASKS: dict[str, tuple[str | None, GroupSpec | None]] = {
    "PickCube-v1": ("solvePickCube", _groups(("cube", ("cube",)), ("goal", ("goal_site",)), ("robot", ROBOT))),
    "PushCube-v1": ("solvePushCube", _groups(("cube", ("cube",)), ("goal", ("goal_region",)), ("robot", ROBOT))),
    "PullCube-v1": ("solvePullCube", _groups(("cube", ("cube",)), ("goal", ("goal_region",)), ("robot", ROBOT))),
    "StackCube-v1": ("solveStackCube", _groups(("cubeA", ("cubeA",)), ("cubeB", ("cubeB",)), ("robot", ROBOT))),
    "LiftPegUpright-v1": ("solveLiftPegUpright", _groups(("peg", ("peg",)), ("robot", ROBOT))),
    "PegInsertionSide-v1": ("solvePegInsertionSide",
                            _groups(("peg", ("peg*",)), ("box", ("box_with_hole*",)), ("robot", ROBOT))),
    "PlugCharger-v1": ("solvePlugCharger",
                       _groups(("charger", ("charger",)), ("receptacle", ("receptacle",)), ("robot", ROBOT))),
    "PlaceSphere-v1": ("solvePlaceSphere", None),
    "PullCubeTool-v1": ("solvePullCubeTool", None),
    "StackPyramid-v1": ("solveStackPyramid", None),
    "DrawTriangle-v1": ("solveDrawTriangle", None),
    # PartNet-Mobility assets, where they can be downloaded: its handle is a mesh of the target
    # link, so the link is the mask; no expert
    "OpenCabinetDrawer-v1": (None, _groups(("target", ("@attr:handle_link",)), ("robot", ROBOT), drop=("ground",))),
}

for _env_id, (_solution, _masks) in MANISKILL_TASKS.items():
    register_task(_env_id, expert=maniskill_solution(_solution) if _solution else None,
                  **({"groups": _masks} if _masks is not None else {}))
