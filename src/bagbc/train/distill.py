"""``bagbc distill``: one learner trained to act as a trained ensemble does.

A 20-member ensemble costs 20 learners at every control step; its student costs one. The student
is an ordinary :class:`~bagbc.train.learner.Learner` in an ordinary run (:mod:`bagbc.train.run`:
the same folder, checkpoints, logs, bit-exact ``--resume``), whose loss has another target: the
teacher ensemble's mean action on each frame instead of the recorded (expert) action.

What the student trains on:

- the teacher's training frames: the datasets its run trained on (its run.json, else its model's
  meta), split into training and validation episodes as the teacher's run split them (same seed
  and ``val_fraction``, unless given), so the validation frames are unseen by both; or, with
  ``--data``, other datasets observed alike (the same demonstrations converted otherwise, e.g.
  without their still leading frames), split the same way;
- perturbed frames: in each batch, the last ``--augment-share`` of the samples (default half) go
  through the on-the-fly augmentation of the super-convergence paper (RGB channel permutation,
  colour jitter 0.025, xyz jitter 1 mm, :mod:`bagbc.train.augment`; ``--aug.*`` to change it), and
  are labelled by the teacher on the perturbed input, not with the clean frame's action.

Units: the teacher's targets are its mean action in the env's units (:meth:`Ensemble.act`); the
student's loss compares them in the student's own units (its ``loss`` setting: standardised with
the training data's statistics for cpu-small, raw for the paper presets), as ``bagbc train``
compares the recorded actions. ``val_loss`` in metrics.jsonl is the student's error to the
teacher on the validation frames, ``val_loss_expert`` its error to the recorded actions.

The student is a normal model (``bagbc eval``/``report`` take it); its model.json and run.json
record ``distilled_from`` (the teacher's model folder, members, step). The teacher as a target
function: :mod:`bagbc.train.teacher`. Optionally, DAgger with the teacher
(``--dagger-episodes K --dagger-rounds R``): frames visited in the simulator, labelled by the
teacher, join the training frames (:mod:`bagbc.train.dagger`: rounds, seeds and mixing).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import tyro

from bagbc.errors import UserError
from bagbc.train.augment import AugmentConfig
from bagbc.train.config import ModelOverrides, TrainConfig, config_from_dict, replace_fields, train_config

@dataclass
class DistillConfig:
    """Distil a trained ensemble into one learner (its mean action on the training frames and on perturbed ones)."""

    teacher: Annotated[Path | None, tyro.conf.Positional] = None
    """The teacher: a run folder (its datasets and training settings come from its run.json), a
    checkpoint or a model folder (datasets from its model.json, settings from --preset)."""
    out: Path = Path("runs/student")
    """The student's run folder (as `bagbc train --out`)."""
    data: list[Path] = field(default_factory=list)
    """The frames the student learns from, each labelled by the teacher (default: the teacher's own
    training datasets). Other datasets must be observed as the teacher's were (same tasks, control
    mode, points, groups): e.g. the teacher's demonstrations converted with --drop-idle-start, so
    that the student never sees the still leading frames a teacher's data taught it to stall on."""
    preset: str | None = None
    """The student's training preset (and so its model preset). Default: the teacher's, with its
    architecture overrides and optimisation settings, at --members."""
    members: int = 1
    """Members of the student (1: a single fast learner)."""
    steps: int | None = None
    """Gradient steps (default: the teacher run's, else the preset's)."""
    batch_size: int | None = None
    """Samples per step (default: the teacher run's, else the preset's)."""
    lr: float | None = None
    """Learning rate (default: the teacher run's, else the preset's)."""
    augment: bool = True
    """Perturbed frames (the super-convergence paper's augmentation), labelled by the teacher."""
    aug: AugmentConfig = field(default_factory=AugmentConfig)
    """Individual augmentations (override --augment)."""
    augment_share: float = 0.5
    """Share of each batch that is perturbed; the rest are the training frames as recorded."""
    dagger_episodes: int = 0
    """DAgger with the teacher: episodes per task and round rolled out in the simulator, every
    visited frame labelled by the teacher and added to the training frames (0: none)."""
    dagger_rounds: int = 1
    """DAgger rounds: the steps are split into this many segments; before each, its episodes are
    rolled out (round 0 by the teacher, later rounds by the student trained so far)."""
    dagger_max_steps: int | None = None
    """Step limit of a DAgger episode (default: evaluation's, 1.2 x the longest demonstration, at most the
    task's own limit)."""
    model: ModelOverrides = field(default_factory=ModelOverrides)
    """Architecture overrides of the student."""
    seed: int | None = None
    """Run seed (default: the teacher run's, so the same validation episodes are held out)."""
    log_every: int = 50
    """Steps between logged metrics."""
    checkpoint_every: int = 500
    """Steps between checkpoints (also written at the end)."""
    eval_every: int = 0
    """Steps between rollouts of the student during training (0: none)."""
    eval_episodes: int = 10
    """Episodes per periodic evaluation."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    """Where to train (auto: CUDA when present)."""
    resume: Path | None = None
    """Continue the distillation in this student run folder from its last checkpoint."""
    overwrite: bool = False
    """Replace an existing student run folder."""


#: Options that may come with --resume (the rest is the run's).
_RESUME_OPTIONS = {"resume", "log_every", "eval_every", "eval_episodes", "device"}


def _teacher_run(path: Path) -> dict | None:
    """The teacher's run.json (a run folder, or a model/checkpoint inside one), else None."""
    path = Path(path)
    for cand in (path, path.parent, path.parent.parent, path.parent.parent.parent):
        rj = cand / "run.json"
        if rj.exists():
            try:
                return json.loads(rj.read_text())
            except (OSError, json.JSONDecodeError):
                raise UserError(f"{rj} is unreadable; give the teacher's model folder and --preset instead") from None
    return None


def student_config(cfg: DistillConfig) -> TrainConfig:
    """The ``TrainConfig`` of the student's run."""
    from bagbc.given import given_fields
    from bagbc.model.io import find_model_folder

    if cfg.resume is not None:
        typed = given_fields(cfg)
        extra = sorted((typed or set()) - _RESUME_OPTIONS - {p for p in (typed or set()) if p.startswith("resume")})
        if cfg.teacher is not None or extra:
            raise UserError("--resume continues the student's run as it was set up; give only --resume and "
                            "--log-every, --eval-every, --eval-episodes or --device"
                            + (f" (not {', '.join('--' + e.replace('_', '-') for e in extra)})" if extra else ""))
        return train_config(resume=cfg.resume, log_every=cfg.log_every, eval_every=cfg.eval_every,
                            eval_episodes=cfg.eval_episodes, device=cfg.device)
    if cfg.teacher is None:
        raise UserError("give the teacher: bagbc distill RUN --out STUDENT (or --resume STUDENT)")
    if cfg.members < 1:
        raise UserError("--members must be at least 1")
    from bagbc.safety import refuse_overlap

    folder = find_model_folder(cfg.teacher)
    refuse_overlap(cfg.out, [cfg.teacher, folder])  # --overwrite must never touch the teacher
    run = _teacher_run(cfg.teacher)
    if run is not None and "config" in run:
        base = config_from_dict(run["config"])
    else:
        base = TrainConfig()
    meta = json.loads((folder / "model.json").read_text())
    data = list(cfg.data) or [Path(d["path"]) for d in meta.get("datasets", [])] or list(base.data)
    if not data:
        raise UserError(f"{folder} records no training datasets; cannot distil it (give the student's with --data)")
    missing = [str(p) for p in data if not p.exists()]
    if missing:
        whose = "--data" if cfg.data else "the teacher's training data"
        raise UserError(f"{whose} not found: {', '.join(missing)}")
    if cfg.preset is not None:  # another student: the preset's settings, not the teacher run's, but the
        # teacher's validation episodes held out alike (its resolved share, whatever the new preset's)
        resolved = (run or {}).get("resolved", {})
        given = base.inputs
        val_fraction = given.val_fraction if given.val_data else resolved.get("val_fraction", given.val_fraction)
        base = train_config(val_fraction=val_fraction, val_data=given.val_data, task_sampling=given.task_sampling,
                            seed=base.seed, preset=cfg.preset)
    aug_given = cfg.aug != AugmentConfig()
    return replace_fields(
        base, data=data, out=cfg.out, members=cfg.members, bootstrap=None, feature_diversity=None,
        steps=cfg.steps if cfg.steps is not None else base.optim.steps,
        batch_size=cfg.batch_size if cfg.batch_size is not None else base.optim.batch_size,
        lr=cfg.lr if cfg.lr is not None else base.optim.lr,
        augment=cfg.augment, aug=cfg.aug if aug_given else AugmentConfig(), augment_share=cfg.augment_share,
        model=_merge_overrides(base.model, cfg.model),
        seed=cfg.seed if cfg.seed is not None else base.seed,
        log_every=cfg.log_every, checkpoint_every=cfg.checkpoint_every, eval_every=cfg.eval_every,
        eval_episodes=cfg.eval_episodes, device=cfg.device, resume=None, overwrite=cfg.overwrite, ray=None,
        ray_workers=None, first_member=0, teacher=folder.resolve(),
        wandb=None, wandb_entity=None, wandb_name=None, wandb_mode=None,  # not the teacher's W&B project
        dagger_episodes=cfg.dagger_episodes, dagger_rounds=cfg.dagger_rounds, dagger_max_steps=cfg.dagger_max_steps,
    )


def _merge_overrides(base: ModelOverrides, given: ModelOverrides) -> ModelOverrides:
    return ModelOverrides(**{f.name: getattr(given, f.name) if getattr(given, f.name) is not None
                             else getattr(base, f.name) for f in dataclasses.fields(ModelOverrides)})


def distill(cfg: DistillConfig) -> Path:
    """Train the student here (the run of ``bagbc train``, with the teacher as its target)."""
    from bagbc.train.run import train_here

    return train_here(student_config(cfg))


COMMANDS = {"distill": (DistillConfig, distill)}
