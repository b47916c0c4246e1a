"""``bagbc train``: the caller that chooses where a run trains (this process, or Ray workers)."""

from __future__ import annotations

from pathlib import Path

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


from bagbc.train.assemble import COMMANDS as _ASSEMBLE  # noqa: E402
from bagbc.train.distill import COMMANDS as _DISTILL  # noqa: E402

COMMANDS = {"train": (TrainConfig, train), **_DISTILL, **_ASSEMBLE}
