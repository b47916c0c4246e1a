"""``bagbc train`` arguments, and the training presets that reproduce the papers' settings."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import tyro

from bagbc.errors import UserError
from bagbc.train.augment import AugmentConfig

#: What every paper preset takes from ManiSkill-Learn's BC (haosulab/ManiSkill-Learn), where the
#: papers say nothing else: the MSE on raw actions (mani_skill_learn/methods/brl/bc.py: the loss is
#: F.mse_loss of the policy's tanh-scaled action against the recorded action) and the raw agent
#: state (mani_skill_learn/networks/backbones/pointnet.py: PointNetWithInstanceInfoV0 feeds the
#: state to its state MLP and into every PointNet as it is; no observation normalisation in the
#: BC configs), all the data trained on (neither paper holds any out), and several datasets pooled
#: into one replay buffer sampled uniformly (mani_skill_learn/env/replay_buffer.py).
PAPER_DATA = dict(loss="raw", state_input="raw", val_fraction=0.0, task_sampling="pooled")

#: Training presets: the model preset and the optimisation of each paper setting. Where each
#: setting comes from (paper, ManiSkill-Learn, bagbc): docs/training.md.
TRAIN_PRESETS: dict[str, dict] = {
    # ManiSkill-Learn's challenge baseline: Adam lr 3e-4 (wd 5e-6), batch 128, 150k steps.
    "baseline": dict(model="baseline", optimizer="adam", schedule="constant", lr=3e-4, weight_decay=5e-6,
                     batch_size=128, steps=150_000, **PAPER_DATA),
    # the ensemble paper §2.3: batch 1024 and head dropout 0.15.
    "robust": dict(model="robust", optimizer="adam", schedule="constant", lr=3e-4, weight_decay=5e-6,
                   batch_size=1024, steps=150_000, **PAPER_DATA),
    # the ensemble paper §2.4: 20 robust learners, bootstrap resamples, feature-diversity bases.
    "ensemble": dict(model="robust", optimizer="adam", schedule="constant", lr=3e-4, weight_decay=5e-6,
                     batch_size=1024, steps=150_000, members=20, bootstrap=True, feature_diversity=True,
                     **PAPER_DATA),
    # the super-convergence paper §2: AdamW + OneCycle, 75k steps. The paper names neither max_lr
    # nor weight decay: 1e-3 and 1e-2 are bagbc's choices (1e-2 is AdamW's PyTorch default).
    "onecycle": dict(model="baseline", optimizer="adamw", schedule="onecycle", lr=1e-3, weight_decay=1e-2,
                     batch_size=128, steps=75_000, **PAPER_DATA),
    # the super-convergence paper §3: multi-task with a task one-hot, OneCycle, on-the-fly augmentation.
    "multitask": dict(model="baseline", optimizer="adamw", schedule="onecycle", lr=1e-3, weight_decay=1e-2,
                      batch_size=128, steps=75_000, augment=True, **PAPER_DATA),
    # the super-convergence paper §3.4 (Multi-task++): the large model.
    "multitask-large": dict(model="large", optimizer="adamw", schedule="onecycle", lr=1e-3, weight_decay=1e-2,
                            batch_size=128, steps=75_000, augment=True, **PAPER_DATA),
    # A useful policy in minutes on a 2-core CPU: bagbc's own settings throughout, none a paper's:
    # standardised state and actions (the loss on standardised actions), 10% of the episodes held
    # out for a validation loss (announced when the run starts and saved in run.json), tasks in
    # equal shares of each batch.
    "cpu-small": dict(model="small", optimizer="adamw", schedule="onecycle", lr=2e-3, weight_decay=1e-2,
                      batch_size=64, steps=3000, loss="standardised", state_input="standardised",
                      val_fraction=0.1, task_sampling="balanced"),
    # The privileged-state baseline, on ManiSkill3's state vector (bagbc convert --obs.mode state):
    # ManiSkill3's state BC recipe (examples/baselines/bc/bc.py): the state-mlp model (an MLP
    # 256-256), Adam at lr 3e-4 without weight decay, a constant rate, batch 1024, MSE on the raw
    # actions, the raw state in (its normalize_states defaults off), every demonstration trained
    # on. 10,000 steps: the --total-iters of ManiSkill3's examples.sh for PushCube and PickCube
    # (bc.py's own default is 1,000,000). Pooled task sampling is bagbc's (ManiSkill3's trains one task).
    "state-mlp": dict(model="state-mlp", optimizer="adam", schedule="constant", lr=3e-4, weight_decay=0.0,
                      batch_size=1024, steps=10_000, loss="raw", state_input="raw", val_fraction=0.0,
                      task_sampling="pooled"),
}


@dataclass
class ModelOverrides:
    """Architecture fields that replace the preset's (unset: the preset's value). All but
    mlp_hidden are the PointNet+Transformer's; mlp_hidden is the state MLP's alone."""

    pn_hidden: int | None = None
    embed_dim: int | None = None
    heads: int | None = None
    head_dim: int | None = None
    mlp_dim: int | None = None
    blocks: int | None = None
    dropout: float | None = None
    attn_prob_dropout: float | None = None
    attn_out_dropout: float | None = None
    head_hidden: int | None = None
    head_dropout: float | None = None
    xyz_scale: float | None = None
    mlp_hidden: tuple[int, ...] | None = None
    """The state MLP's hidden widths (state-mlp: 256 256)."""


@dataclass
class OptimConfig:
    """How the weights move: steps, batch, optimiser and learning-rate schedule (unset: the preset's)."""

    steps: int | None = None
    """Gradient steps (preset default)."""
    batch_size: int | None = None
    """Samples per step per member (preset default)."""
    optimizer: Literal["adam", "adamw"] | None = None
    """Optimiser (preset default)."""
    schedule: Literal["constant", "onecycle"] | None = None
    """Learning-rate schedule (preset default)."""
    lr: float | None = None
    """Learning rate: the constant rate, or OneCycle's max_lr (preset default)."""
    weight_decay: float | None = None
    """Weight decay (preset default)."""
    pct_start: float = 0.3
    """OneCycle: fraction of steps spent warming up."""
    div_factor: float = 25.0
    """OneCycle: initial lr = max_lr / div_factor."""
    final_div_factor: float = 1e4
    """OneCycle: final lr = initial lr / final_div_factor."""


@dataclass
class EnsembleConfig:
    """The members and what makes them differ (the ensemble paper's bagging and feature diversity)."""

    members: int | None = None
    """Ensemble members M (preset default; 1 is a single learner)."""
    bootstrap: bool | None = None
    """Each member trains on its own bootstrap resample (default: on when members > 1)."""
    feature_diversity: bool | None = None
    """Per-member orthogonal projection of the global feature (default: on when members > 1)."""
    first_member: int = 0
    """Index of this run's first member within a larger ensemble (set for each Ray worker's share)."""


@dataclass
class InputsConfig:
    """What the network learns from and in which units: validation data, task shares, augmentation,
    the scaling of state and actions (each augmentation's size: ``TrainConfig.aug``)."""

    loss: Literal["raw", "standardised"] | None = None
    """MSE on raw actions (ManiSkill-Learn's BC; the paper presets) or on per-dimension standardised
    actions (bagbc's; cpu-small). Preset default; saved with the model."""
    state_input: Literal["raw", "standardised"] | None = None
    """Agent state into the network raw (ManiSkill-Learn; the paper presets) or standardised with
    the training data's statistics (bagbc's; cpu-small). Preset default; saved with the model."""
    val_fraction: float | None = None
    """Share of each dataset's episodes held out of training for the validation loss (preset
    default: 0 for the paper presets, which train on everything, as the papers do; 0.1 for cpu-small)."""
    val_data: Annotated[list[Path], tyro.conf.UseAppendAction] = field(default_factory=list)
    """Validation dataset(s), apart from the training data (repeat for several tasks; each must be
    of a task trained on). With it, no episode of the training data is held out."""
    task_sampling: Literal["balanced", "pooled"] | None = None
    """Multi-task batches: 'balanced' gives every task an equal share of each batch (bagbc's
    choice; cpu-small); 'pooled' shares each batch in proportion to the tasks' training frames, as
    uniform sampling from all datasets pooled (ManiSkill-Learn's single replay buffer; the paper
    presets). Neither paper says how tasks are mixed."""
    augment: bool | None = None
    """All three augmentations at the super-convergence paper's sizes (preset default); --aug.* refine it."""
    augment_share: float = 1.0
    """Share of each batch that is augmented (its last samples); the rest is trained on as recorded."""


@dataclass
class LogConfig:
    """What a run writes as it trains: metrics, checkpoints, periodic rollouts, Weights & Biases."""

    log_every: int = 50
    """Steps between logged metrics (loss, lr, validation loss)."""
    checkpoint_every: int = 500
    """Steps between checkpoints (also written at the end)."""
    keep: int = 2
    """Checkpoints kept: the newest N (RUN/best/, the best by periodic evaluation, is kept apart)."""
    eval_every: int = 0
    """Steps between rollouts in the simulator during training (0: none): every task, on its
    validation objects where it has object splits; the checkpoint with the best mean success over
    tasks is kept in RUN/best/ (a model folder: bagbc eval RUN/best)."""
    eval_episodes: int = 10
    """Episodes per periodic evaluation."""
    wandb: str | None = None
    """Also log to Weights & Biases, in this project: the run's config and the scalars TensorBoard
    gets, at the same steps (needs the extra: pip install 'bagbc[wandb]'). The W&B run's id is kept
    in RUN/wandb-run.json, so --resume continues it; with --ray the driver logs the merged metrics
    when the workers are done."""
    wandb_entity: str | None = None
    """W&B entity (user or team) of the project (default: your W&B default entity)."""
    wandb_name: str | None = None
    """W&B run name (default: the run folder's name)."""
    wandb_mode: Literal["online", "offline"] | None = None
    """W&B mode: offline keeps the run in RUN/wandb/ for wandb sync (default: $WANDB_MODE, else online)."""


@dataclass
class DistillFields:
    """Distillation's part of a run, set by ``bagbc distill`` (kept in run.json for --resume)."""

    teacher: Path | None = None
    """The targets are this model's mean action on each (augmented) frame instead of the recorded action."""
    dagger_episodes: int = 0
    """Episodes per task and DAgger round (0: none; see bagbc.train.dagger)."""
    dagger_rounds: int = 1
    """DAgger rounds (round 0 rolls the teacher out, later ones the student)."""
    dagger_max_steps: int | None = None
    """Step limit of a DAgger episode (default: evaluation's, 1.2 x the longest demonstration, at
    most the task's own limit)."""


@dataclass
class TrainConfig:
    """Train a policy (one learner or a bagged ensemble) on one or more datasets."""

    data: Annotated[list[Path], tyro.conf.UseAppendAction] = field(default_factory=list)
    """Dataset folder; repeat (--data A --data B) for a multi-task model of tasks with one action space."""
    out: Path = Path("runs/run")
    """Run folder: config, checkpoints, TensorBoard logs, metrics and the final model."""
    preset: str = "cpu-small"
    """Training preset: baseline, robust, ensemble, onecycle, multitask, multitask-large, cpu-small
    (point clouds), or state-mlp (ManiSkill3's state vector: datasets converted with --obs.mode state)."""
    seed: int = 0
    """Run seed: initialisation, bootstrap, batches, augmentation, dropout."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    """Where to train (auto: CUDA when present)."""
    resume: Path | None = None
    """Continue the run in this folder from its last checkpoint."""
    overwrite: bool = False
    """Replace an existing run folder."""
    config: Path | None = None
    """Start from a saved run's config (RUN/run.json or RUN): rerun it, or change it with the options
    given here, which override the saved ones (e.g. --config runs/a/run.json --out runs/b --seed 1)."""
    ray: str | None = None
    """Train the members on Ray workers: 'local' starts a local Ray instance, else a cluster address."""
    ray_workers: int | None = None
    """Ray workers to spread the members over (default: one per GPU, else per CPU, at most M)."""
    optim: Annotated[OptimConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=OptimConfig)
    """How the weights move (unset: the preset's)."""
    ensemble: Annotated[EnsembleConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=EnsembleConfig)
    """The members and what makes them differ."""
    inputs: Annotated[InputsConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=InputsConfig)
    """What the network learns from, and in which units."""
    aug: AugmentConfig = field(default_factory=AugmentConfig)
    """Individual augmentations (override --augment)."""
    model: ModelOverrides = field(default_factory=ModelOverrides)
    """Architecture overrides."""
    log: Annotated[LogConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=LogConfig)
    """What the run writes as it trains."""
    distill: tyro.conf.Suppress[DistillFields] = field(default_factory=DistillFields)
    """Distillation's settings (bagbc distill sets them)."""


#: TrainConfig's groups by concern. On the command line, in run.json and in the studies' and
#: sweeps' keys their fields go by their own names (``--lr``, ``"lr"``): the saved form is flat.
GROUPS: dict[str, type] = {"optim": OptimConfig, "ensemble": EnsembleConfig, "inputs": InputsConfig,
                           "log": LogConfig, "distill": DistillFields}
#: The group of each grouped field.
GROUP_OF: dict[str, str] = {f.name: g for g, c in GROUPS.items() for f in dataclasses.fields(c)}


def setting_of(cfg: TrainConfig, name: str):
    """A field of ``cfg`` by its flat name (``"lr"`` is ``cfg.optim.lr``)."""
    return getattr(getattr(cfg, GROUP_OF[name]), name) if name in GROUP_OF else getattr(cfg, name)


def replace_fields(cfg: TrainConfig, **flat) -> TrainConfig:
    """``cfg`` with fields replaced by their flat names (``replace_fields(cfg, lr=1e-3, seed=1)``)."""
    top = {f.name for f in dataclasses.fields(TrainConfig)} - set(GROUPS)
    unknown = sorted(set(flat) - top - set(GROUP_OF))
    if unknown:
        raise TypeError(f"TrainConfig has no field {', '.join(unknown)}")
    parts: dict[str, dict] = {}
    for k, v in flat.items():
        if k in GROUP_OF:
            parts.setdefault(GROUP_OF[k], {})[k] = v
    groups = {g: dataclasses.replace(getattr(cfg, g), **kv) for g, kv in parts.items()}
    return dataclasses.replace(cfg, **{k: v for k, v in flat.items() if k in top}, **groups)


def train_config(**flat) -> TrainConfig:
    """A :class:`TrainConfig` from flat field names (``train_config(data=[ds], steps=5, members=3)``)."""
    return replace_fields(TrainConfig(), **flat)


#: Fields that may differ between a run and its resumption.
RESUME_FREE = {"resume", "overwrite", "out", "log_every", "eval_every", "eval_episodes", "device", "ray",
               "ray_workers", "keep", "config", "wandb", "wandb_entity", "wandb_name", "wandb_mode"}


@dataclass
class EffectiveSettings:
    """The effective settings after the preset and overrides are applied (saved in the run as "resolved")."""

    model_preset: str
    steps: int
    batch_size: int
    members: int
    bootstrap: bool
    feature_diversity: bool
    optimizer: str
    schedule: str
    lr: float
    weight_decay: float
    augment: AugmentConfig
    loss: str = "standardised"
    state_input: str = "standardised"
    val_fraction: float = 0.0
    task_sampling: str = "balanced"


def effective_settings(cfg: TrainConfig) -> EffectiveSettings:
    if cfg.preset not in TRAIN_PRESETS:
        raise UserError(f"unknown training preset '{cfg.preset}'; choose from {', '.join(TRAIN_PRESETS)}")
    preset_values = TRAIN_PRESETS[cfg.preset]

    def setting(name: str, default=None):
        """The command line's value, else the preset's, else ``default``."""
        given = setting_of(cfg, name)
        return given if given is not None else preset_values.get(name, default)

    members = setting("members", 1)
    aug = AugmentConfig(rgb_permute=True, color_jitter=0.025, xyz_jitter=0.001) if setting("augment", False) else AugmentConfig()
    if cfg.aug != AugmentConfig():
        aug = cfg.aug
    settings = EffectiveSettings(
        model_preset=preset_values["model"], steps=setting("steps"), batch_size=setting("batch_size"), members=members,
        bootstrap=setting("bootstrap", members > 1), feature_diversity=setting("feature_diversity", members > 1),
        optimizer=setting("optimizer"), schedule=setting("schedule"), lr=setting("lr"),
        weight_decay=setting("weight_decay"), augment=aug, loss=setting("loss", "standardised"),
        state_input=setting("state_input", "standardised"),
        val_fraction=0.0 if cfg.inputs.val_data and cfg.inputs.val_fraction is None else setting("val_fraction", 0.0),
        task_sampling=setting("task_sampling", "balanced"),
    )
    if settings.steps < 1 or settings.batch_size < 1 or settings.members < 1:
        raise UserError("--steps, --batch-size and --members must be at least 1")
    if not 0 <= settings.val_fraction < 1:
        raise UserError("--val-fraction must be in [0, 1)")
    if cfg.inputs.val_data and settings.val_fraction > 0:
        raise UserError("give either --val-data or --val-fraction, not both: validation comes from a "
                        "separate dataset or from held-out training episodes")
    return settings


def check_arguments(cfg: TrainConfig) -> None:
    """Values no run can use, refused before anything is read or written."""
    o, log = cfg.optim, cfg.log
    if log.log_every < 1 or log.checkpoint_every < 1:
        raise UserError("--log-every and --checkpoint-every must be at least 1")
    if log.keep < 1:
        raise UserError("--keep must be at least 1 (checkpoints kept)")
    if log.eval_every < 0:
        raise UserError("--eval-every must be 0 (none) or more")
    if log.eval_episodes < 1:
        raise UserError("--eval-episodes must be at least 1")
    if o.lr is not None and not o.lr > 0:
        raise UserError(f"--lr must be positive, not {o.lr}")
    if o.weight_decay is not None and not o.weight_decay >= 0:
        raise UserError(f"--weight-decay must be 0 or more, not {o.weight_decay}")
    if not 0 < o.pct_start < 1:
        raise UserError("--pct-start must be in (0, 1)")
    if not (o.div_factor > 0 and o.final_div_factor > 0):
        raise UserError("--div-factor and --final-div-factor must be positive")
    if cfg.ensemble.first_member < 0:
        raise UserError("--first-member must be 0 or more")
    if cfg.ray_workers is not None and cfg.ray_workers < 1:
        raise UserError("--ray-workers must be at least 1")
    if not 0 < cfg.inputs.augment_share <= 1:
        raise UserError(f"--augment-share must be in (0, 1], not {cfg.inputs.augment_share}")
    from bagbc.train.wandb_log import check_wandb

    check_wandb(log)
    d = cfg.distill
    if d.teacher is not None and cfg.ray is not None:
        raise UserError("distillation trains in this process; it does not run on Ray")
    if d.dagger_episodes:
        from bagbc.train.dagger import check_dagger

        if d.teacher is None:
            raise UserError("DAgger needs a teacher: it is part of bagbc distill")
        check_dagger(d.dagger_episodes, d.dagger_rounds, d.dagger_max_steps)


def config_dict(cfg: TrainConfig) -> dict:
    """``cfg`` as JSON holds it, in the flat form (the groups' fields by their own names; ``aug`` and
    ``model`` nested): what run.json saves and what resumption, reuse and sweeps compare."""
    def conv(v):
        if isinstance(v, Path):
            return str(v)
        if isinstance(v, (list, tuple)):  # as JSON holds them (a saved run compares equal)
            return [conv(x) for x in v]
        if dataclasses.is_dataclass(v):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        return v

    d = conv(cfg)
    for g in GROUPS:
        d.update(d.pop(g))
    return d


def with_defaults(saved: dict) -> dict:
    """A saved :func:`config_dict` (a run.json's config) as this code reads it: the fields added
    since it was written, nested ones too (``model.mlp_hidden``), take their defaults, which is what
    that run trained with. Entries this code does not know are kept."""

    def fill(d: dict, default: dict) -> dict:
        out = dict(default)
        for k, v in d.items():
            out[k] = fill(v, default[k]) if isinstance(v, dict) and isinstance(default.get(k), dict) else v
        return out

    return fill(saved, config_dict(TrainConfig()))


def config_from_dict(d: dict, strict: bool = False, **fields) -> TrainConfig:
    """The :class:`TrainConfig` of a :func:`config_dict` (a run.json, a Ray share, a sweep cell);
    ``fields`` replace entries. ``strict``: a field TrainConfig does not know is a UserError (a grid
    cell's typo); else it is ignored (a run folder written by another version)."""
    d = {**d, **fields}
    known = ({f.name for f in dataclasses.fields(TrainConfig)} - set(GROUPS)) | set(GROUP_OF)
    unknown = sorted(set(d) - known)
    if unknown and strict:
        raise UserError(f"a grid cell has a field TrainConfig does not know: {', '.join(unknown)}")
    d = {k: v for k, v in d.items() if k in known}
    try:
        for name in ("data", "val_data"):
            d[name] = [Path(p) for p in d.get(name, [])]
        d["out"] = Path(d.get("out", TrainConfig.out))
        for name in ("resume", "teacher", "config"):
            d[name] = Path(d[name]) if d.get(name) else None
        d["aug"] = d["aug"] if isinstance(d.get("aug"), AugmentConfig) else AugmentConfig(**d.get("aug", {}))
        if not isinstance(d.get("model"), ModelOverrides):
            model = dict(d.get("model", {}))
            if model.get("mlp_hidden") is not None:
                model["mlp_hidden"] = tuple(model["mlp_hidden"])
            d["model"] = ModelOverrides(**model)
    except TypeError as e:
        if not strict:
            raise
        raise UserError(f"a grid cell has a field TrainConfig does not know or a value of another type: {e}") from None
    return train_config(**d)


def apply_saved_config(cfg: TrainConfig) -> TrainConfig:
    """``--config RUN/run.json``: the saved run's config, with the options given on this command
    line on top (a config made in code: its fields that differ from the defaults)."""
    import json

    from bagbc.given import given_fields

    path = Path(cfg.config)
    if path.is_dir():
        path = path / "run.json"
    try:
        saved = json.loads(path.read_text())["config"]
        if not isinstance(saved, dict):
            raise TypeError
    except FileNotFoundError:
        raise UserError(f"--config {cfg.config}: no run.json there (a run folder or its run.json)") from None
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as e:
        raise UserError(f"--config {path} is not a bagbc run.json ({type(e).__name__})") from None
    if cfg.resume is not None:
        raise UserError("--config with --resume: --resume alone continues a run with its own config")
    mine, default = config_dict(cfg), config_dict(TrainConfig())
    typed = given_fields(cfg)

    def given(name: str) -> bool:
        if typed is not None:
            return name in typed or any(p.startswith(name + ".") for p in typed)
        top, _, sub = name.partition(".")
        return (mine[top] if not sub else mine[top][sub]) != (default[top] if not sub else default[top][sub])

    merged = {k: (dict(v) if isinstance(v, dict) else v) for k, v in saved.items()}
    for k, v in mine.items():
        if isinstance(v, dict):
            for kk, vv in v.items():
                if given(f"{k}.{kk}"):
                    merged.setdefault(k, {})[kk] = vv
        elif given(k):
            merged[k] = v
    merged.update(resume=None, overwrite=cfg.overwrite, config=str(path))
    out = config_from_dict(merged)
    check_arguments(out)
    return out
