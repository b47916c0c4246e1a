"""A training run on this machine: its folder, resumption, checkpoints, logs and periodic evaluation.

The run drives a :class:`~bagbc.train.learner.Learner` through the steps: it prepares (or checks,
when resuming) the run folder, restores the last checkpoint, writes ``run.json``, feeds the
learner prefetched batches, and logs metrics (``metrics.jsonl``, TensorBoard and, with ``--wandb``,
Weights & Biases: :mod:`bagbc.train.wandb_log`), the validation loss
and, every ``eval_every`` steps, rollouts in the simulator. A Ray worker runs the same function for
its members (:mod:`bagbc.scale.ray_train`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
from pathlib import Path

import torch

from bagbc.device import select_device
from bagbc.errors import UserError
from bagbc.files import field, read_object, write_text_atomic
from bagbc.given import given_fields
from bagbc.train.config import (RESUME_FREE, TrainConfig, check_arguments, config_dict, config_from_dict,
                                effective_settings, replace_fields, setting_of)


#: What a run folder holds (one of them marks a folder that --overwrite may replace).
RUN_MARKERS = ("run.json", "metrics.jsonl", "checkpoints", "model", "tb")


def prepare_run(cfg: TrainConfig) -> tuple[TrainConfig, Path, bool]:
    """Returns (effective config, run folder, resuming)."""
    check_arguments(cfg)
    if cfg.resume is None:
        return cfg, _fresh_run_folder(cfg), False
    return _resumed_config(cfg)


def _fresh_run_folder(cfg: TrainConfig) -> Path:
    """--out made ready for a new run: refused where it would touch an input or a folder that is not
    a run; a run stopped before its first checkpoint, or one --overwrite replaces, removed."""
    from bagbc.safety import refuse_overlap

    run = Path(cfg.out)
    inputs = list(cfg.data) + [p for p in (cfg.distill.teacher, cfg.config) if p is not None]
    if cfg.config is not None and Path(cfg.config).name == "run.json":
        inputs.append(Path(cfg.config).parent)  # the saved run itself (its evaluations, its model)
    refuse_overlap(run, inputs)
    if run.exists() and not run.is_dir():
        raise UserError(f"--out {run} is a file, not a run folder; choose another --out")
    if run.exists() and any(run.iterdir()) and not cfg.overwrite and _stopped_before_first_checkpoint(run):
        from bagbc.progress import console

        console.print(f"{run} holds a run stopped before its first checkpoint: starting it again")
        shutil.rmtree(run)
    if run.exists() and any(run.iterdir()):
        if not cfg.overwrite:
            raise UserError(f"{run} exists; choose another --out, pass --overwrite, or --resume {run}")
        if not any((run / n).exists() for n in RUN_MARKERS):
            raise UserError(f"--out {run} is not a bagbc run folder; --overwrite replaces only runs: "
                            "choose another --out")
        shutil.rmtree(run)
    try:
        run.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot create run folder {run}: {e.strerror}") from None
    return run


def _resumed_config(cfg: TrainConfig) -> tuple[TrainConfig, Path, bool]:
    """--resume RUN: the run's saved config, with what may change on a resume (--log-every, ...)
    taken from ``cfg``; any other setting given otherwise than the run was trained with is refused."""
    run = Path(cfg.resume)
    named = given_fields(cfg)
    if named is not None and "out" in named and Path(cfg.out).resolve() != run.resolve():
        raise UserError(f"--resume {run} continues that run in its own folder; --out {cfg.out} names another: "
                        "leave --out out")
    saved_path = run / "run.json"
    if not saved_path.exists():
        raise UserError(f"{run} is not a bagbc run folder (no run.json)")
    fix = "the run cannot be resumed (train it again with --overwrite)"
    saved = field(read_object(saved_path, fix), saved_path, "config", dict, fix)
    given = config_dict(cfg)
    default = config_dict(TrainConfig())
    typed = given_fields(cfg)  # None: a config made in code; then a non-default value counts as given

    def was_given(path: str) -> bool:
        if typed is not None:
            return path in typed or any(p.startswith(path + ".") for p in typed)
        return _at(given, path) != _at(default, path)

    diffs = []
    for k in given:
        if k in RESUME_FREE or k not in saved or not was_given(k):
            continue
        paths = [k] if not isinstance(given[k], dict) else [f"{k}.{kk}" for kk in given[k]]
        for path in paths:
            if not was_given(path):
                continue
            v, have = _at(given, path), _at(saved, path)
            if k == "data":  # the data is checked by content (its hashes), not by path: see _resume
                continue
            if v != have:
                diffs.append(f"{path}: run has {have!r}, given {v!r}")
    if diffs:
        raise UserError(f"{run} was trained with another config; differing: " + "; ".join(diffs))
    merged = config_from_dict(saved)
    for k in RESUME_FREE:
        if k in ("resume", "out"):
            continue
        if was_given(k) or k not in saved:  # else the run's own value (its --log-every, ...)
            merged = replace_fields(merged, **{k: setting_of(cfg, k)})
    if was_given("data"):
        merged.data = cfg.data
    merged.resume, merged.out = run, run
    check_arguments(merged)
    return merged, run, True


def _stopped_before_first_checkpoint(run: Path) -> bool:
    """A run folder with nothing worth keeping: a run's files, no checkpoint, no model, no evaluation."""
    from bagbc.train.checkpoint import latest_checkpoint

    names = {p.name for p in run.iterdir()}
    return (bool(names & {"run.json", "metrics.jsonl", "tb"}) and not names & {"model", "eval", BEST}
            and not any((run / "checkpoints").glob("step_*")) and latest_checkpoint(run) is None)


def _at(d: dict, path: str):
    for k in path.split("."):
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def _resume(learner, run: Path, meta: dict, device) -> int:
    """Restore the learner and the global RNG from the run's last checkpoint; returns its step."""
    from bagbc.progress import console
    from bagbc.train.checkpoint import latest_checkpoint, load_checkpoint

    ck = latest_checkpoint(run)
    if ck is None:  # stopped before its first checkpoint: the resumption is the start
        console.print(f"{run} has no checkpoint yet: starting it from step 0")
        return 0
    saved_model, saved_meta, state = load_checkpoint(ck, device)
    if saved_model.cfg != learner.model.cfg:
        raise UserError(f"{run}: its checkpoint's model differs from this config's")
    trained_on = [d.get("content_hash") for d in saved_meta.get("datasets", [])]
    given = [d["content_hash"] for d in meta["datasets"]]
    if trained_on != given:
        raise UserError(f"{run} was trained on other data (content hashes "
                        f"{', '.join(str(h)[:12] for h in trained_on)}; given {', '.join(h[:12] for h in given)}): "
                        "resume with the data it was trained on (a moved copy is fine), or train a new run")
    if saved_meta.get("group_names") != meta["group_names"]:
        raise UserError(f"the datasets' groups {meta['group_names']} differ from the run's {saved_meta.get('group_names')}")
    learner.load_trainer_state(saved_model.state_dict(), state)
    torch.set_rng_state(state["rng_cpu"])
    if state.get("rng_cuda") is not None and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["rng_cuda"])
    start = int(state["step"])
    console.print(f"resuming {run} from step {start}")
    return start


def _row_step(line: str) -> float:
    try:
        return json.loads(line)["step"]
    except (json.JSONDecodeError, KeyError, TypeError):
        return float("inf")  # a torn last line: dropped


class _MetricsLog:
    """metrics.jsonl, TensorBoard where installed, and W&B where asked for (``wandb``)."""

    def __init__(self, run: Path, purge_step: int | None, wandb=None):
        self.wandb = wandb
        self.writer = None
        try:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(run / "tb"), purge_step=purge_step)
        except ImportError:
            pass
        path = run / "metrics.jsonl"
        if purge_step is not None and path.exists():
            # resuming from step ``purge_step``: the rows logged after it are logged again
            keep = [l for l in path.read_text().splitlines() if l.strip() and _row_step(l) <= purge_step]
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_text("".join(l + "\n" for l in keep))
            os.replace(tmp, path)
        self.file = open(path, "a")

    def write(self, row: dict) -> None:
        self.file.write(json.dumps(row) + "\n")
        self.file.flush()
        if self.writer is not None:
            for key, v in row.items():
                if key not in ("step", "time"):
                    self.writer.add_scalar(key, v, row["step"])
        if self.wandb is not None:
            self.wandb.write(row)

    def close(self, ok: bool = True) -> None:
        """``ok``: the run got to its end (else W&B marks its run failed)."""
        self.file.close()
        if self.writer is not None:
            self.writer.close()
        if self.wandb is not None:
            self.wandb.finish(ok)


#: The best checkpoint by periodic evaluation (a model folder), as ManiSkill3's baselines'
#: ``save_on_best_metrics``: the mean success over the run's tasks, on validation objects where a
#: task has them; a tie keeps the earlier checkpoint.
BEST = "best"


def _best_success(run: Path) -> float | None:
    try:
        return float(json.loads((run / BEST / "model.json").read_text())["best"]["eval_success"])
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError):
        return None


def _keep_best(run: Path, model, meta: dict, row: dict, best: float | None) -> float | None:
    """Save the model to RUN/best/ (atomically) when this evaluation beats the best so far."""
    from bagbc.model.io import save_model

    score = row.get("eval_success")
    if score is None or (best is not None and not score > best):
        return best
    evals = {k: v for k, v in row.items() if k.startswith("eval_")}
    save_model(model, run / BEST, {**meta, "step": row["step"], "best": {"step": row["step"], **evals}})
    return float(score)


def train_here(cfg: TrainConfig) -> Path:
    """Train in this process (one learner or a stacked ensemble); returns the run folder. A fresh
    run that fails before its first checkpoint is removed (a retry starts clean); one that has a
    checkpoint stays, for --resume. The run folder's write lock is held throughout (one writer
    per folder)."""

    from bagbc.lock import folder_lock
    from bagbc.train.checkpoint import latest_checkpoint

    with folder_lock(cfg.resume if cfg.resume is not None else cfg.out, "bagbc train"):
        cfg, run, resuming = prepare_run(cfg)
        try:
            return _train_in(cfg, run, resuming)
        except BaseException:
            # a fresh run that failed before its first checkpoint leaves nothing that blocks a retry
            if not resuming and latest_checkpoint(run) is None:
                shutil.rmtree(run, ignore_errors=True)
            raise


def _train_in(cfg: TrainConfig, run: Path, resuming: bool) -> Path:
    """Train ``cfg`` into ``run`` (its folder prepared, its lock held): from step 0, or resumed exactly."""
    from bagbc.model.io import save_model
    from bagbc.progress import console
    from bagbc.train.data import open_datasets, to_torch

    datasets = open_datasets(cfg.data)
    settings = effective_settings(cfg)
    device = select_device(cfg.device)
    learner, meta, target = _learner(cfg, settings, datasets, device)
    start = _resume(learner, run, meta, device) if resuming else 0
    saved_config = _write_run_json(cfg, run, settings, learner, device, meta)
    segments = _Segments(cfg, settings, run, datasets, learner.model, meta, target, device)
    if settings.val_fraction > 0:
        held = sum(len(v) for v in segments.streams.val_frames)
        console.print(f"validation: {held} frames of held-out episodes ({settings.val_fraction:.0%} of each dataset's "
                      "episodes), not trained on; --val-fraction 0 trains on all, --val-data validates apart")
    val = segments.streams.val_batch()
    val = to_torch(val, device) if val is not None else None
    wandb = None
    if cfg.log.wandb is not None:
        from bagbc.train.wandb_log import WandbLog

        wandb = WandbLog(cfg.log, run, {**saved_config, "resolved": dataclasses.asdict(settings)}, resuming)
    log = _MetricsLog(run, purge_step=start if resuming else None, wandb=wandb)
    evaluator = None
    if cfg.log.eval_every > 0:
        from bagbc.evaluate.periodic import PeriodicEval

        evaluator = PeriodicEval(meta, cfg.log.eval_episodes, device, seed=cfg.seed)
    finished = False
    try:
        _steps(cfg, settings, run, learner, segments, start, val, log, evaluator, meta,
               _best_success(run) if resuming else None)
        finished = True
    finally:
        log.close(ok=finished)
    save_model(learner.model, run / "model", {**meta, "step": settings.steps})
    what = f"distilled {meta['distilled_from']['path']} into" if target is not None else "trained"
    console.print(f"{what} {settings.members} member(s) x {settings.steps} steps -> {run / 'model'}")
    return run


def _learner(cfg: TrainConfig, settings, datasets, device):
    """The learner (seeded), the model's metadata and, when distilling, the teacher's target."""
    from bagbc.train.data import model_meta
    from bagbc.train.learner import Learner

    meta = model_meta(datasets)
    target = None
    d = cfg.distill
    if d.teacher is not None:  # distillation: the same learner, the teacher's actions as its target
        from bagbc.train.teacher import load_teacher

        target = load_teacher(d.teacher, meta, device)
        dagger = ({"dagger_episodes": d.dagger_episodes, "dagger_rounds": d.dagger_rounds}
                  if d.dagger_episodes else {})
        meta = {**meta, "distilled_from": {**target.info, **dagger}}
    torch.manual_seed(cfg.seed)
    return Learner(cfg, settings, datasets, device, target=target), meta, target


def _write_run_json(cfg: TrainConfig, run: Path, settings, learner, device, meta: dict) -> dict:
    """RUN/run.json: the config as given (datasets as absolute paths), the settings it resolved to,
    the model, the device, the datasets' identities; returns the saved config."""
    extra = {"distilled_from": meta["distilled_from"]} if "distilled_from" in meta else {}
    saved_config = {**config_dict(cfg), "data": [str(Path(p).resolve()) for p in cfg.data]}
    write_text_atomic(run / "run.json", json.dumps({
        "config": saved_config,
        "resolved": dataclasses.asdict(settings),
        "model_config": learner.model.cfg.to_dict(),
        "parameters_per_member": learner.model.num_parameters(),
        "device": str(device),
        "datasets": meta["datasets"],
        **extra,
    }, indent=1))
    return saved_config


class _Segments:
    """The batches of training, segment by segment: one segment, or with DAgger (distillation only)
    one per round, from whose first step on that round's frames join the pool."""

    def __init__(self, cfg: TrainConfig, settings, run: Path, datasets, model, meta: dict, target, device):
        from bagbc.train.data import TaskStreams, open_datasets

        self.cfg, self.settings, self.run, self.datasets = cfg, settings, run, datasets
        self.model, self.meta, self.target, self.device = model, meta, target, device
        self.val_datasets = open_datasets(cfg.inputs.val_data) if cfg.inputs.val_data else None
        self.streams = TaskStreams(datasets, settings.members, cfg.seed, settings.bootstrap, settings.val_fraction,
                                   member_offset=cfg.ensemble.first_member, task_sampling=settings.task_sampling,
                                   val_datasets=self.val_datasets)
        self.rounds = cfg.distill.dagger_rounds if target is not None and cfg.distill.dagger_episodes > 0 else 0
        if self.rounds:
            from bagbc.train.dagger import round_starts

            self.bounds = round_starts(settings.steps, self.rounds) + [settings.steps]
        else:
            self.bounds = [0, settings.steps]

    def __call__(self, k: int):
        """(the prefetcher of the segment holding step ``k``, from ``k`` to its end; the end)."""
        from bagbc.train.data import Prefetcher, TaskStreams

        cfg, settings, bounds = self.cfg, self.settings, self.bounds
        r = max(j for j in range(len(bounds) - 1) if bounds[j] <= k)
        cur = self.streams
        if self.rounds:
            from bagbc.train.dagger import FramePool, collect_round

            got = []
            for j in range(r + 1):
                path = self.run / "dagger" / f"round_{j}.npz"
                if not path.exists() and k != bounds[j]:
                    raise UserError(f"{path} is missing: the run cannot resume exactly; start it again")
                got.append(collect_round(path, self.target.teacher if j == 0 else self.model, self.target, self.meta,
                                         j, cfg.distill.dagger_episodes, cfg.distill.dagger_max_steps, self.device))
            pools = [FramePool(ds, [g[t] for g in got]) for t, ds in enumerate(self.datasets)]
            cur = TaskStreams(pools, settings.members, cfg.seed, settings.bootstrap, settings.val_fraction,
                              member_offset=cfg.ensemble.first_member, task_sampling=settings.task_sampling,
                              val_datasets=self.val_datasets)
        return Prefetcher(cur, settings.batch_size, k, bounds[r + 1]), bounds[r + 1]


def _steps(cfg: TrainConfig, settings, run: Path, learner, segments: _Segments, start: int, val, log, evaluator,
           meta: dict, best) -> None:
    """The training steps from ``start``: metrics every --log-every, checkpoints every --checkpoint-every."""
    from bagbc.progress import progress
    from bagbc.train.checkpoint import save_checkpoint
    from bagbc.train.data import to_torch

    model, device = learner.model, segments.device
    model.train()
    samples_per_step = settings.members * settings.batch_size
    t_last, k_last = time.perf_counter(), start
    loss_acc, n_acc = 0.0, 0
    prefetch = None
    try:
        prefetch, stop = segments(start)
        with progress() as bar:
            task_bar = bar.add_task(f"train {run.name}", total=settings.steps, completed=start, info="")
            for k in range(start, settings.steps):
                if k == stop:  # the next DAgger round
                    prefetch.close()
                    prefetch, stop = segments(k)
                out = learner.train_on_batch(to_torch(prefetch.get(k), device), k)
                loss_acc += out["loss"]
                n_acc += 1
                step = k + 1
                if step % cfg.log.log_every == 0 or step == settings.steps:
                    now = time.perf_counter()
                    sps = (step - k_last) * samples_per_step / max(now - t_last, 1e-9)
                    row = {"step": step, "loss": loss_acc / n_acc, "lr": out["lr"], "samples_per_s": sps}
                    row.update(learner.validation_loss(val))
                    if evaluator is not None and (step % cfg.log.eval_every == 0 or step == settings.steps):
                        row.update(evaluator(model))
                        best = _keep_best(run, model, meta, row, best)
                    row["time"] = time.time()
                    log.write(row)
                    info = f"loss {row['loss']:.4f}" + (f" val {row['val_loss']:.4f}" if "val_loss" in row else "")
                    bar.update(task_bar, info=f"{info} lr {out['lr']:.2e} {sps:.0f} samples/s")
                    t_last, k_last, loss_acc, n_acc = now, step, 0.0, 0
                bar.advance(task_bar)  # after the step's metrics: a log file's line carries them
                if step % cfg.log.checkpoint_every == 0 or step == settings.steps:
                    save_checkpoint(run, step, model, learner.optimizer, learner.scheduler, meta, keep=cfg.log.keep)
    finally:
        if prefetch is not None:
            prefetch.close()
