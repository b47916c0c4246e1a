"""``bagbc eval``, the command: it chooses where the episodes run (local env processes, or Ray
workers with ``--ray``) and passes that down to the evaluation."""

from bagbc.evaluate.evaluate import EvalConfig, evaluate


def eval_command(cfg: EvalConfig) -> dict:
    runner = None
    if cfg.ray is not None and cfg.offline is None:
        from functools import partial

        from bagbc.scale.ray_eval import run_episodes_on_ray

        runner = partial(run_episodes_on_ray, cfg.ray)
    return evaluate(cfg, runner=runner)


COMMANDS = {"eval": (EvalConfig, eval_command)}
