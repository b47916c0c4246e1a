"""The learner: what one training step does to a batch (robomimic's ``train_on_batch``).

A :class:`Learner` holds the model, its optimiser and learning-rate schedule, and computes the
loss: per-member MSE on actions (raw, as ManiSkill-Learn's BC, or standardised: ``--loss``; the
model holds the choice, see :meth:`bagbc.model.ensemble.Ensemble.set_normalization`), with augmentation and dropout drawn from each
member's own streams (:mod:`bagbc.streams`), so a member trains alike alone or stacked with
others. It knows nothing of run folders, logs or Ray: :mod:`bagbc.train.run` drives it.

The model reads the frame arrays its family names (``model.inputs``: xyz, rgb, group and state
of a point cloud; the state vector of a ManiSkill3 state), as keyword arguments; the family is
the one the data's observation mode calls for (:func:`build_model`).

The target of the loss is the recorded (expert) action of each frame, or, given a ``target``
function, what that function says of the frame as the model sees it (after augmentation):
distillation (:mod:`bagbc.train.distill`) is this learner with the teacher ensemble's mean action
as its target, not another training loop. A target function takes one member's inputs as
keyword arguments (a point cloud's ``xyz (B,P,3), rgb (B,P,3) float in [0,1], group (B,P),
state (B,S)``; a state's ``state (B,S)``) and ``task`` ((B,) or None), and returns actions
(B, A) in the env's units; the loss compares them in the learner's own units
(``model.normalize_action``), as it does the recorded actions.
"""

from __future__ import annotations

import dataclasses

import torch

from bagbc.errors import UserError
from bagbc.streams import augmentation_generator
from bagbc.train.config import EffectiveSettings, TrainConfig
from bagbc.train.data import pooled_stats


def check_family(cfg: TrainConfig, settings: EffectiveSettings, datasets) -> None:
    """The model the preset names must read what the data holds (the data's observation mode
    chooses the family), and only its own architecture overrides may be given."""
    from bagbc.model.config import PRESETS, ModelConfig

    mode = datasets[0].obs_mode
    model = ModelConfig(**PRESETS.get(settings.model_preset, {}))
    family = model.family
    if model.obs_mode != mode:
        if mode == "state":
            raise UserError(f"{datasets[0].path} holds ManiSkill3 state observations (--obs.mode state); preset "
                            f"{cfg.preset} builds a point-cloud model: train it with --preset state-mlp")
        raise UserError(f"{datasets[0].path} holds point clouds; preset {cfg.preset} builds a model of ManiSkill3 "
                        "states (convert with --obs.mode state for it), or choose a point-cloud preset")
    given = [k for k, v in dataclasses.asdict(cfg.model).items() if v is not None]
    wrong = [k for k in given if k in model.foreign_fields()]
    if wrong:
        what = "the state MLP's" if family == "mlp" else "the PointNet+Transformer's"
        raise UserError(f"--model.{wrong[0].replace('_', '-')} does not apply to {what} architecture "
                        f"(preset {cfg.preset})")
    if mode == "state" and settings.augment.any:
        raise UserError("augmentation perturbs point clouds; a model of ManiSkill3 states trains without it "
                        "(bagbc train: leave out --augment and --aug.*; bagbc distill: pass --no-augment)")


def build_model(cfg: TrainConfig, settings: EffectiveSettings, datasets):
    from bagbc.model import make_model, preset

    check_family(cfg, settings, datasets)
    T = len(datasets)
    ov = {k: v for k, v in dataclasses.asdict(cfg.model).items() if v is not None}
    mcfg = preset(settings.model_preset, state_dim=datasets[0].state_dim, action_dim=datasets[0].action_dim,
                  num_groups=datasets[0].num_groups, num_tasks=T if T > 1 else 0, members=settings.members,
                  feature_diversity=settings.feature_diversity, seed=cfg.seed, member_offset=cfg.ensemble.first_member,
                  loss=settings.loss, state_input=settings.state_input, **ov)
    if mcfg.family == "pointnet-transformer" and (mcfg.embed_dim % 2 or mcfg.pn_hidden % 2):
        raise UserError("pn_hidden and embed_dim must be even (max/mean pooling splits them in halves)")
    model = make_model(mcfg)
    st = pooled_stats(datasets)
    model.set_normalization(st["state"][0], st["state"][1], st["action"][0], st["action"][1],
                            datasets[0].manifest["action_low"], datasets[0].manifest["action_high"])
    return model


def make_optimizer(model, settings: EffectiveSettings, cfg: TrainConfig):
    cls = torch.optim.AdamW if settings.optimizer == "adamw" else torch.optim.Adam
    try:
        opt = cls(model.parameters(), lr=settings.lr, weight_decay=settings.weight_decay, fused=True)
    except (RuntimeError, TypeError):  # fused kernels missing for this device/dtype
        opt = cls(model.parameters(), lr=settings.lr, weight_decay=settings.weight_decay)
    sched = None
    if settings.schedule == "onecycle":
        sched = torch.optim.lr_scheduler.OneCycleLR(
            opt, max_lr=settings.lr, total_steps=settings.steps, pct_start=cfg.optim.pct_start,
            div_factor=cfg.optim.div_factor, final_div_factor=cfg.optim.final_div_factor,
        )
    return opt, sched


def batch_loss(model, batch: dict, cfg_aug, seed: int, step: int, autocast: bool, target=None,
               augment_share: float = 1.0):
    """Per-member MSE (M,) in the model's action units (``model.cfg.loss``: raw or standardised);
    augmentation and dropout draw from per-member
    streams of (seed, member, step), so a member trains alike alone or stacked with others.

    ``target``: None (the batch's recorded actions) or a target function (see the module's
    docstring), called on each member's inputs as augmented. ``augment_share``: the share of each
    member's batch that is augmented (its last samples); the first stay as recorded."""
    from bagbc.train.augment import augment

    x = model.select_inputs(batch)
    if cfg_aug.any:
        xyz, rgb = x["xyz"], x["rgb"]
        first = model.cfg.member_offset
        pairs = [augment(xyz[m], rgb[m], x["group"][m], cfg_aug, augmentation_generator(seed, step, first + m))
                 for m in range(xyz.shape[0])]
        xa = torch.stack([p[0] for p in pairs])
        ra = torch.stack([p[1] for p in pairs])
        if augment_share < 1.0:
            B = xyz.shape[1]
            clean = (torch.arange(B, device=xyz.device) < B - round(augment_share * B)).view(1, B, 1, 1)
            xa, ra = torch.where(clean, xyz, xa), torch.where(clean, rgb, ra)
        x["xyz"], x["rgb"] = xa, ra
    model.set_step(step)
    task = batch["task"] if model.cfg.num_tasks > 1 else None
    with torch.autocast(device_type="cuda", dtype=torch.bfloat16, enabled=autocast):
        pred = model(**x, task=task)
    if target is None:
        actions = batch["action"].float()
    else:  # labelled on the input the model sees, member by member (each has its own augmentation)
        actions = torch.stack([target(**{k: v[m] for k, v in x.items()}, task=None if task is None else task[m]).float()
                               for m in range(batch["action"].shape[0])])
    goal = model.normalize_action(actions)  # in the learner's units, whatever gave the actions
    per_member = ((pred.float() - goal) ** 2).mean(dim=(1, 2))  # (M,)
    return per_member


@torch.no_grad()
def validation_loss(model, val: dict | None, target_actions: torch.Tensor | None = None) -> dict:
    """The loss on the validation frames: against their recorded actions, or against
    ``target_actions`` (B, A, env units: a teacher's), when given; then ``val_loss_expert`` is
    the loss against the recorded actions."""
    if val is None:
        return {}
    was = model.training
    model.eval()
    b = {k: v[0] for k, v in val.items()}  # one copy of the frames, shared by all members
    task = b["task"] if model.cfg.num_tasks > 1 else None
    pred = model(**{k: b[k] for k in model.inputs}, task=task).float()
    expert = model.normalize_action(b["action"].float())
    target = expert if target_actions is None else model.normalize_action(target_actions.float())
    member = ((pred - target) ** 2).mean(dim=(1, 2))
    ens = ((pred.mean(0) - target) ** 2).mean()
    model.train(was)
    out = {"val_loss": float(member.mean()), "val_loss_ensemble": float(ens)}
    if target_actions is not None:
        out["val_loss_expert"] = float(((pred - expert) ** 2).mean())
    return out


class Learner:
    """The model, its optimiser and schedule, and one training step on a batch."""

    def __init__(self, cfg: TrainConfig, settings: EffectiveSettings, datasets, device, target=None):
        self.seed = cfg.seed
        self.augment = settings.augment
        self.augment_share = cfg.inputs.augment_share
        self.target = target  # None: the recorded actions; else a target function (module docstring)
        self._val_target = None  # the target function's actions on the (fixed) validation frames
        self.autocast = torch.device(device).type == "cuda"
        self.model = build_model(cfg, settings, datasets).to(device)
        self.optimizer, self.scheduler = make_optimizer(self.model, settings, cfg)

    def train_on_batch(self, batch: dict, step: int) -> dict:
        """One optimiser step on ``batch`` (arrays shaped (M, B, ...)) as training step ``step``.
        Returns the members' mean loss and the learning rate the step used."""
        per_member = batch_loss(self.model, batch, self.augment, self.seed, step, self.autocast, self.target,
                                self.augment_share)
        loss = per_member.sum()
        opt = self.optimizer
        if not torch.isfinite(loss):
            raise UserError(f"the loss became {loss.item()} at step {step} (learning rate {opt.param_groups[0]['lr']:.3g} "
                            "too high?); the last checkpoint is intact")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        lr = opt.param_groups[0]["lr"]
        if self.scheduler is not None:
            self.scheduler.step()
        return {"loss": float(per_member.detach().mean()), "lr": lr}

    def validation_loss(self, val: dict | None) -> dict:
        if val is None or self.target is None:
            return validation_loss(self.model, val)
        if self._val_target is None:  # the validation frames never change: label them once
            b = {k: v[0] for k, v in val.items()}
            task = b["task"] if self.model.cfg.num_tasks > 1 else None
            self._val_target = self.target(**self.model.select_inputs(b), task=task)
        return validation_loss(self.model, val, self._val_target)

    def load_trainer_state(self, model_state: dict, trainer_state: dict) -> None:
        """Restore weights, optimiser and schedule from a checkpoint (see bagbc.train.checkpoint)."""
        self.model.load_state_dict(model_state)
        self.optimizer.load_state_dict(trainer_state["optimizer"])
        if self.scheduler is not None and trainer_state["scheduler"] is not None:
            self.scheduler.load_state_dict(trainer_state["scheduler"])
