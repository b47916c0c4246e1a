"""Evaluation during training (the super-convergence paper §2 tracks reward and success on 40 trials as it trains).

Every task of a multi-task run is evaluated (on its validation objects where the task has object
splits, so that choosing the best checkpoint never looks at the test objects), and the run is
scored by the mean success over tasks, the measure :mod:`bagbc.train.run` keeps ``RUN/best/`` by.
"""

from __future__ import annotations

import numpy as np

from bagbc.evaluate.evaluate import evaluate_model


def periodic_split(task: str) -> str:
    """'val' for a task with a validation split, else 'all'."""
    from bagbc.tasks import get_task

    return "val" if "val" in get_task(task).splits else "all"


class PeriodicEval:
    def __init__(self, meta: dict, episodes: int, device, seed: int = 0):
        self.meta, self.episodes, self.device = meta, episodes, device
        self.round = 100 + seed  # seeds apart from the final evaluation's

    def __call__(self, model) -> dict:
        from bagbc.policy import Policy

        was = model.training
        policy = Policy(model, self.meta, device=self.device)
        tasks = policy.tasks
        per_task = {}
        try:
            for task in tasks:
                res = evaluate_model(policy, task, periodic_split(task), self.episodes, [self.round],
                                     label="periodic eval")
                per_task[task] = next(iter(res["summary"]["splits"].values()))
        finally:
            model.train(was)
        out = {"eval_success": float(np.mean([s["success_once"] for s in per_task.values()])),
               "eval_return": float(np.mean([s["return"] for s in per_task.values()]))}
        if len(tasks) > 1:
            for task, s in per_task.items():
                out[f"eval_success/{task}"] = s["success_once"]
        return out
