"""Train unless done, evaluate unless done: the stages the demo, the sweep and the studies reuse.

A run is done when its final model exists (``RUN/model/model.safetensors``); an evaluation when
the ``results.json`` of the same settings does (its folder is named by them, see
:func:`bagbc.evaluate.results.eval_name`). ``runner(name, done, fn)`` decides how a stage runs (the demo prints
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


def settings_differ(run: Path, cfg) -> list[str] | None:
    """The settings (TrainConfig fields) in which the final model in ``run`` was trained otherwise
    than ``cfg`` says, the fields that do not change what is learned (--log-every, --device, ...)
    aside; a field newer than the run counts with its default; ``"data (its content since)"`` when a
    dataset at the same path now holds other frames. None: no final model (or no readable
    run.json) there."""
    if not is_trained(run):
        return None
    return _differences(run, cfg)


def _differences(run: Path, cfg) -> list[str] | None:
    from bagbc.train.config import RESUME_FREE, config_dict, with_defaults

    try:
        saved = with_defaults(json.loads((Path(run) / "run.json").read_text())["config"])
    except (OSError, json.JSONDecodeError, KeyError, TypeError, AttributeError):
        return None
    want = {**config_dict(cfg), "data": [str(Path(p).resolve()) for p in cfg.data]}
    skip = RESUME_FREE | {"checkpoint_every"}
    differ = [k for k, v in want.items() if k not in skip and saved.get(k) != v]
    trained, now = _trained_hashes(run), _hashes(cfg.data)
    if "data" in differ and trained and trained == now:
        differ.remove("data")  # the same frames elsewhere (a moved or re-made study folder)
    elif "data" not in differ and trained and None not in now and trained != now:
        differ.append("data (its content since)")
    return differ


def _trained_hashes(run: Path) -> list | None:
    """The content hashes of the datasets the run's final model trained on, in order (model.json)."""
    try:
        return [d["content_hash"] for d in json.loads((Path(run) / "model" / "model.json").read_text())["datasets"]]
    except (OSError, json.JSONDecodeError, KeyError, TypeError):
        return None


def _hashes(data) -> list:
    """Each dataset's recorded content hash (None where unreadable). A re-collected or re-converted
    dataset with other frames makes a finished run stale whatever its settings; the same frames at
    another path do not."""
    from bagbc.data.format import recorded_content_hash

    return [recorded_content_hash(p) for p in data]


def trained_with(run: Path, cfg) -> bool:
    """Whether ``run`` holds a final model trained with ``cfg``'s settings (see :func:`settings_differ`)."""
    return settings_differ(run, cfg) == []


def train_unless_done(cfg, name: str = "train", runner: Runner = _run_unless_done, replace: bool = True,
                      train=None) -> Path:
    """Train ``cfg`` (a TrainConfig) unless its run folder holds a final model trained with the
    same settings; returns the run folder. A finished run of other settings is replaced when
    ``cfg.overwrite`` and ``replace`` (a sweep's changed cell), else refused: ``replace=False``
    keeps a long study's finished runs from being deleted by a changed recipe or code. ``train``:
    the backend (default: this process; a sweep on Ray passes Ray's)."""
    from bagbc.errors import UserError

    if train is None:
        train = local_train

    differ = settings_differ(cfg.out, cfg)
    if differ and not replace:
        raise UserError(f"{cfg.out} holds a finished run trained with other settings ({', '.join(differ)}): "
                        "use another output folder, or delete that run to retrain it")
    runner(name, differ == [], lambda: train(_resumed(cfg) or cfg))
    return Path(cfg.out)


def local_train(cfg) -> Path:
    """Train in this process (:func:`bagbc.train.run.train_here`, which holds the run's lock)."""
    from bagbc.train.run import train_here

    return train_here(cfg)


def _resumed(cfg):
    """``cfg`` as a resumption of its run folder, when that holds an unfinished run of the same
    settings with a complete checkpoint (a stopped study loses only the steps since it); else None."""
    from bagbc.train.checkpoint import latest_checkpoint
    from bagbc.train.config import train_config

    run = Path(cfg.out)
    if cfg.resume is not None or is_trained(run) or not run.is_dir() or latest_checkpoint(run) is None:
        return None
    if _differences(run, cfg) != []:
        return None
    return train_config(resume=run, log_every=cfg.log.log_every, device=cfg.device)


def evaluate_unless_done(cfg, name: str = "evaluate", runner: Runner = _run_unless_done) -> dict:
    """Evaluate ``cfg`` (an EvalConfig, with its env given) unless its results exist; returns the results."""
    from bagbc.evaluate.evaluate import evaluate
    from bagbc.evaluate.results import ResultStore, requested_settings
    from bagbc.model.io import open_model

    if cfg.env is None:
        raise ValueError("evaluate_unless_done needs the EvalConfig's env")
    found = open_model(cfg.model)
    store = ResultStore.for_eval(cfg, cfg.env, found.eval_home)
    done = store.reusable(requested_settings(cfg, cfg.env), found.sha256, cfg.overwrite) is not None
    runner(name, done, lambda: evaluate(cfg))
    return json.loads(store.path.read_text())
