"""The commands that choose where their work runs: ``bagbc train`` and ``bagbc eval`` run in this
process, or on Ray workers with ``--ray``. They sit above ``scale`` so that nothing below it
imports Ray's side; training and evaluation take the backend as an argument."""

from __future__ import annotations

from pathlib import Path

from bagbc.evaluate.evaluate import EvalConfig, evaluate
from bagbc.train.config import TrainConfig


def train(cfg: TrainConfig) -> Path:
    """Train ``cfg``'s run here, or its members on Ray workers with ``--ray``; returns the run folder."""
    if cfg.config is not None:
        from bagbc.train.config import apply_saved_config

        cfg = apply_saved_config(cfg)
    if cfg.ray is not None:  # the driver writes the run folder: it holds the lock (train_here takes its own)
        from bagbc.lock import folder_lock
        from bagbc.scale.ray_train import train_on_ray

        with folder_lock(cfg.resume if cfg.resume is not None else cfg.out, "bagbc train"):
            return train_on_ray(cfg)
    from bagbc.train.run import train_here

    return train_here(cfg)


def eval_command(cfg: EvalConfig) -> dict:
    """Evaluate ``cfg``'s model with local env processes, or on Ray workers with ``--ray``."""
    runner = None
    if cfg.ray is not None and cfg.offline is None:
        from functools import partial

        from bagbc.scale.ray_eval import run_episodes_on_ray

        runner = partial(run_episodes_on_ray, cfg.ray)
    return evaluate(cfg, runner=runner)


COMMANDS = {"train": (TrainConfig, train), "eval": (EvalConfig, eval_command)}
