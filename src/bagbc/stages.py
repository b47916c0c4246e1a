"""Train unless done, evaluate unless done: the stages the demo, the sweep and the studies reuse.

A run is done when its final model exists (``RUN/model/model.safetensors``); an evaluation when
the ``results.json`` of the same settings does (its folder is named by them, see
:func:`bagbc.evaluate.evaluate.eval_name`). ``runner(name, done, fn)`` decides how a stage runs (the demo prints
and times it; the default just calls ``fn`` unless ``done``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

Runner = Callable[[str, bool, Callable[[], object]], None]


def _run_unless_done(name: str, done: bool, fn: Callable[[], object]) -> None:
    if not done:
        fn()


def is_trained(run: Path) -> bool:
    from bagbc.model.io import WEIGHTS

    return (Path(run) / "model" / WEIGHTS).exists()


def trained_with(run: Path, cfg) -> bool:
    """Whether ``run`` holds a final model trained with ``cfg``'s settings (run.json's config; the
    fields that do not change what is learned, such as --log-every or --device, aside)."""
    from bagbc.train.config import RESUME_FREE, TrainConfig, config_dict

    if not is_trained(run):
        return False
    try:
        saved = json.loads((Path(run) / "run.json").read_text())["config"]
    except (OSError, json.JSONDecodeError, KeyError):
        return False
    want = {**config_dict(cfg), "data": [str(Path(p).resolve()) for p in cfg.data]}
    skip = RESUME_FREE | {"checkpoint_every"}
    default = config_dict(TrainConfig())  # a field newer than the run: it trained with its default
    return all(saved.get(k, default.get(k)) == v for k, v in want.items() if k not in skip)


def train_unless_done(cfg, name: str = "train", runner: Runner = _run_unless_done) -> Path:
    """Train ``cfg`` (a TrainConfig) unless its run folder holds a final model trained with the
    same settings (a run of other settings is replaced when ``cfg.overwrite``, else refused by
    ``train``); returns the run folder."""
    from bagbc.train.cli import train

    runner(name, trained_with(cfg.out, cfg), lambda: train(cfg))
    return Path(cfg.out)


def evaluate_unless_done(cfg, name: str = "evaluate", runner: Runner = _run_unless_done) -> dict:
    """Evaluate ``cfg`` (an EvalConfig, with its env given) unless its results exist; returns the results."""
    from bagbc.evaluate.evaluate import evaluate, results_folder, reusable_results

    if cfg.env is None:
        raise ValueError("evaluate_unless_done needs the EvalConfig's env")
    results = results_folder(cfg, cfg.env) / "results.json"
    runner(name, reusable_results(cfg, cfg.env) is not None, lambda: evaluate(cfg))
    return json.loads(results.read_text())
