"""A study, declared: what is compared, on which data, how it is evaluated, and the primary endpoint.

A study is a YAML file (``experiments/*.yaml``) read into :class:`StudyConfig`; the runner
(:mod:`bagbc.experiments.runner`) executes it as stages and saves this config beside its results.
Learners come from *pools*: per training seed, one run of K stacked members trained alike (the
members are independent: each has its own initialisation, bootstrap stream, basis and dropout,
all from the run seed and the member's index). An *arm* is the first M members of a pool, so
M = 1, 3, 5, 9 of one pool cost one training; every arm is evaluated on the same episodes. A
*selection* is an arm whose recipe is chosen on validation objects among candidate arms: the
candidates run on the selection's split only, the winner on every other split too, so that each arm
compared gets the same tuning effort and the test objects choose nothing.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from bagbc.errors import UserError

#: The procedural tasks by the short names studies use (any other task with an expert, such as
#: ManiSkill3's PushCube-v1, goes by its env id).
TASKS = {"drawer": "BagbcOpenDrawer-v1", "door": "BagbcOpenDoor-v1",
         "chair": "BagbcPushChair-v1", "bucket": "BagbcMoveBucket-v1"}


@dataclass
class DataSpec:
    """The demonstrations of each task and how they are converted."""

    demos: int = 100
    """Expert demonstrations per task, on training objects."""
    action_noise: float = 0.0
    """Std of the noise on the executed arm actions during collection (DART; 0: none)."""
    points: int = 512
    """Point budget per frame (bagbc convert --obs.points)."""
    per_group: int = 50
    """Points guaranteed to each mask (--obs.per-group; the challenge baseline's 50)."""
    frame: str = "centred"
    """The points' coordinates (--obs.frame): chosen on validation cabinets (docs/results/cabinets.md)."""
    tool: str = "tcp_pose"
    """Whose pose the 'centred' and 'tool' frames take (--obs.tool)."""
    rig: str = "task"
    """The cameras (--obs.rig): the task's own, or the mobile robot's panoramic three."""
    control_mode: str | None = None
    """The control mode the learners act in (bagbc convert --control-mode; None: the
    demonstrations' own). PushCube's expert plans in joint positions; its learners act in
    pd_ee_delta_pos, as the demo's."""


@dataclass
class Recipe:
    """How every learner is trained, unless its pool says otherwise."""

    preset: str = "cpu-small"
    """Training preset (bagbc train --preset)."""
    steps: int = 2500
    """Gradient steps."""
    batch_size: int = 128
    """Samples per step per member."""
    lr: float = 2e-3
    """OneCycle's max_lr (AdamW)."""
    head_dropout: float | None = None
    """Dropout before the head's last two linear layers (None: the preset's)."""
    tiny: bool = False
    """A tiny model, for the test suite only."""


@dataclass
class Pool:
    """Learners trained alike: per training seed one run of ``members`` stacked members."""

    name: str
    members: int
    """Members trained per seed (the largest arm drawn from the pool)."""
    bootstrap: bool = True
    """Each member trains on its own bootstrap resample of the frames (bagging)."""
    feature_diversity: bool = True
    """Each member's global feature goes through its own fixed orthogonal basis (the ensemble paper §2.4)."""
    steps: int | None = None
    """This pool's steps (None: the recipe's): each arm's own recipe, chosen on validation objects."""
    lr: float | None = None
    """This pool's max_lr (None: the recipe's)."""
    batch_size: int | None = None
    """This pool's batch per member (None: the recipe's)."""
    head_dropout: float | None = None
    """This pool's head dropout (None: the recipe's)."""
    trained: str | None = None
    """Runs trained elsewhere instead of training here: a path template with {task} and {seed}
    (e.g. results/cabinets/runs/{task}/single-s{seed}); relative to the working folder."""
    distill_from: str | None = None
    """A pool of students: each seed's run learns the named pool's run of the same seed (all its
    members, their mean action as the label) by ``bagbc distill``, on the same demonstrations and
    their perturbed frames; the pool's other fields are the student's."""
    dagger_episodes: int = 0
    """Students only: DAgger episodes with the teacher per task (``bagbc distill --dagger-episodes``)."""
    dagger_rounds: int = 1
    """Students only: DAgger rounds, the later ones rolled out by the student trained so far
    (``bagbc distill --dagger-rounds``)."""


@dataclass
class Arm:
    """A policy compared: the mean action of the first ``members`` members of ``pool``."""

    name: str
    pool: str
    members: int
    splits: list[str] | None = None
    """Only these of the study's splits (None: all of them); for an arm that answers a side question."""
    dropout_samples: int = 0
    """Evaluated with this many passes with dropout on per step (bagbc eval --dropout-samples): the
    learner's own uncertainty beside the members' disagreement; its actions are the plain arm's."""


@dataclass
class Selection:
    """An arm chosen on validation objects: among ``candidates`` (arms of the study, e.g. one recipe
    at 2500 and 5000 steps), per task the one with the highest mean over objects of success on
    ``split`` (training seeds pooled; a tie goes to the first listed). Only the winner is evaluated
    on the other splits; tables show it under this name."""

    name: str
    candidates: list[str]
    split: str = "val"
    """Where the choice is made: never the test split."""
    seeds: list[int] | None = None
    """The training seeds the choice is made on (None: all of the study's); the candidates train
    and run only for these, the winner for every seed."""


@dataclass
class Evaluation:
    """The evaluation design, the same for every arm: the same episodes, objects balanced."""

    splits: list[str] = field(default_factory=lambda: ["train", "val", "test"])
    """Object splits evaluated (test: only in the final table; recipes are chosen on val)."""
    episodes_per_object: dict[str, int] = field(default_factory=lambda: {"train": 1, "val": 2, "test": 2})
    """Episodes per object of each split: a split of K objects gets K x this many episodes (split
    all of a task without objects: this many start states)."""
    balanced: bool = True
    """Episode i of a split runs object i mod K (see bagbc eval --balanced)."""
    objects: dict[str, int] = field(default_factory=dict)
    """Per split, only its first N objects (default: all; >= 50 for validation and test)."""
    max_steps: int | None = None
    """Episode limit (None: bagbc eval's default, at most the task's own limit)."""
    num_envs: int = 1
    """Parallel environments (worker processes) per evaluation, the same for every arm: on a 2-core
    CPU, 2 step about 1.25x faster than 1 (``python benchmarks/bench_eval.py``); the episodes are
    the same ones either way, their outcomes may differ by a step's rounding."""
    reuse: list[str] = field(default_factory=list)
    """Other studies' folders whose finished evaluations of the same weights, with the same
    settings and envs, are taken instead of run again (e.g. a study of pools another study trained:
    its arms of those pools are that study's arms)."""


@dataclass
class Endpoint:
    """The primary endpoint, declared before the study runs: ``arm`` - ``reference`` on ``split``
    of ``task``, the mean over objects of success (paired bootstrap over objects and seeds)."""

    task: str
    arm: str
    reference: str
    split: str = "test"


@dataclass
class PaperRow:
    """A published or recorded figure the study's results page shows beside its own cell (same arm
    and split)."""

    arm: str
    task: str
    split: str
    value: float
    source: str
    """Where it is published or recorded, e.g. "the ensemble paper, Table 3, row 3 (M = 3, F)"."""


@dataclass
class StudyConfig:
    """One study: tasks x pools x training seeds, arms drawn from the pools, one evaluation design."""

    name: str
    question: str
    """The question the study answers, in one sentence (the head of its results page)."""
    tasks: list[str]
    """Short task names (drawer, door, chair, bucket), or the env id of another task with an expert
    (PushCube-v1: evaluated on the start states of split "all"); a join such as chair+bucket is one
    multi-task learner (the super-convergence paper's task one-hot) on both tasks' demonstrations,
    evaluated on each of them."""
    seeds: list[int]
    """Training seeds; every pool trains one run per seed."""
    pools: list[Pool]
    arms: list[Arm]
    primary: Endpoint
    data: DataSpec = field(default_factory=DataSpec)
    recipe: Recipe = field(default_factory=Recipe)
    evaluation: Evaluation = field(default_factory=Evaluation)
    paper: list[PaperRow] = field(default_factory=list)
    """Figures to set beside the study's own cells: a paper's, or an earlier record's (their
    protocol may differ: say how in source)."""
    selections: list[Selection] = field(default_factory=list)
    """Arms whose recipe is chosen on validation objects among candidate arms."""
    secondary: list[Endpoint] = field(default_factory=list)
    """Further comparisons declared before they run (e.g. added when the study grew): reported
    beside the primary endpoint, never instead of it, as exploratory."""
    amendments: list[str] = field(default_factory=list)
    """How the study grew after it began, one line each: the date, what had been recorded by then
    and what was added (printed on its results page, so that a reader sees which endpoints and arms
    came after which outcomes)."""

    def env_id(self, task: str) -> str:
        return TASKS.get(task, task)

    def evaluated(self, entry: str) -> list[tuple[str, str]]:
        """(task, label) for each task the learners of an entry of ``tasks`` are evaluated on: the
        label is the task's name, or for a join "chair in chair+bucket" (whose learner it was)."""
        parts = entry.split("+")
        return [(t, t if len(parts) == 1 else f"{t} in {entry}") for t in parts]

    def labels(self) -> list[str]:
        """Every evaluated (task, learner) label of the study, in order."""
        return [label for entry in self.tasks for _, label in self.evaluated(entry)]

    def pool(self, name: str) -> Pool:
        return next(p for p in self.pools if p.name == name)

    def selection_of(self, arm: str) -> Selection | None:
        """The selection ``arm`` is a candidate of (None: an arm evaluated on every split)."""
        return next((s for s in self.selections if arm in s.candidates), None)

    def only(self, names: list[str]) -> frozenset[str] | None:
        """The arms a run is limited to (``bagbc study run --arms``): each name an arm, or a
        selection standing for its candidates; None (every arm) for no names. An unknown name is
        one line."""
        if not names:
            return None
        arms = {a.name for a in self.arms}
        out = set()
        for n in names:
            sel = next((s for s in self.selections if s.name == n), None)
            if sel is None and n not in arms:
                raise UserError(f"--arms {n}: study {self.name} has no such arm or selection "
                                f"(known: {', '.join(self.compared())})")
            out |= set(sel.candidates) if sel is not None else {n}
        return frozenset(out)

    def compared(self) -> list[str]:
        """Every name a table row or an endpoint may take: the arms, then the selections."""
        return [a.name for a in self.arms] + [s.name for s in self.selections]

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _build(cls, raw, where: str):
    """``cls`` from a YAML mapping, refusing unknown keys and wrong types with one line."""
    if not isinstance(raw, dict):
        raise UserError(f"{where}: expected a mapping of {cls.__name__} fields, got {type(raw).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(raw) - set(fields))
    if unknown:
        raise UserError(f"{where}: unknown field(s) {', '.join(unknown)} (known: {', '.join(fields)})")
    nested = {"pools": Pool, "arms": Arm, "paper": PaperRow, "primary": Endpoint, "data": DataSpec,
              "recipe": Recipe, "evaluation": Evaluation, "selections": Selection, "secondary": Endpoint}
    lists = ("pools", "arms", "paper", "selections", "secondary")
    kw = {}
    for k, v in raw.items():
        if k in nested and cls is StudyConfig:
            sub = nested[k]
            if k in lists and not isinstance(v, list):
                raise UserError(f"{where}.{k}: expected a list of {sub.__name__} mappings, got {v!r}")
            kw[k] = [_build(sub, x, f"{where}.{k}[{i}]") for i, x in enumerate(v)] if k in lists \
                else _build(sub, v, f"{where}.{k}")
        else:
            kw[k] = _typed(v, fields[k], f"{where}.{k}")
    try:
        return cls(**kw)
    except TypeError as e:
        raise UserError(f"{where}: {e}") from None


def _typed(v, f, where: str):
    t = str(f.type)
    ok = {"int": lambda x: isinstance(x, int) and not isinstance(x, bool),
          "float": lambda x: isinstance(x, (int, float)) and not isinstance(x, bool),
          "bool": lambda x: isinstance(x, bool), "str": lambda x: isinstance(x, str)}
    base = t.replace(" | None", "")
    if v is None and "None" in t:
        return v
    if base in ok and not ok[base](v):
        raise UserError(f"{where}: expected {base}, got {v!r}")
    if base == "float":
        return float(v)
    if base.startswith("list[") and not isinstance(v, list):
        raise UserError(f"{where}: expected a list, got {v!r}")
    item = base[len("list["):-1] if base.startswith("list[") else None
    if item in ok and not all(ok[item](x) for x in v):
        raise UserError(f"{where}: expected a list of {item}, got {v!r}")
    if base.startswith("dict[") and not isinstance(v, dict):
        raise UserError(f"{where}: expected a mapping, got {v!r}")
    return v


def _check_pools(cfg: StudyConfig, pools: dict) -> None:
    """Every pool trains at least one member; a student learns from a pool that is no student."""
    for p in cfg.pools:
        if p.members < 1:
            raise UserError(f"study {cfg.name}: pool {p.name} needs at least one member")
        if p.distill_from is None:
            if p.dagger_episodes or p.dagger_rounds != 1:
                raise UserError(f"study {cfg.name}: pool {p.name} sets dagger_episodes or dagger_rounds but is no "
                                "student (give distill_from)")
            continue
        teacher = pools.get(p.distill_from)
        if teacher is None or teacher.distill_from is not None or p.trained is not None:
            raise UserError(f"study {cfg.name}: pool {p.name} distils from {p.distill_from!r}, which must be "
                            "another pool of the study that is no student itself (and a student is not "
                            "`trained` elsewhere)")
        if p.dagger_episodes < 0:
            raise UserError(f"study {cfg.name}: pool {p.name}: dagger_episodes must be >= 0")
        if p.dagger_rounds < 1 or (p.dagger_rounds > 1 and not p.dagger_episodes):
            raise UserError(f"study {cfg.name}: pool {p.name}: dagger_rounds must be >= 1, and more than 1 only "
                            "with dagger_episodes")


def check_study(cfg: StudyConfig) -> None:
    """What makes a study unrunnable or its comparison unfair, refused before anything runs."""
    from bagbc.safety import safe_component

    for entry in cfg.tasks:
        parts = entry.split("+")
        for t in parts:
            _check_task(cfg, t, entry)
        if len(set(parts)) != len(parts):
            raise UserError(f"study {cfg.name}: {entry!r} joins a task with itself")
    if len(set(cfg.tasks)) != len(cfg.tasks):
        raise UserError(f"study {cfg.name}: tasks must be distinct, got {cfg.tasks}")
    if not cfg.seeds or len(set(cfg.seeds)) != len(cfg.seeds) or any(s < 0 for s in cfg.seeds):
        raise UserError(f"study {cfg.name}: seeds must be distinct non-negative integers, got {cfg.seeds}")
    names = [p.name for p in cfg.pools] + cfg.compared()
    for n in names + [cfg.name]:
        safe_component(n, "a study, pool, arm or selection name")
    if len(set(p.name for p in cfg.pools)) != len(cfg.pools) or len(set(cfg.compared())) != len(cfg.compared()):
        raise UserError(f"study {cfg.name}: pool names, and arm and selection names, must be unique")
    pools = {p.name: p for p in cfg.pools}
    _check_pools(cfg, pools)
    for a in cfg.arms:
        if a.pool not in pools:
            raise UserError(f"study {cfg.name}: arm {a.name} draws from unknown pool {a.pool!r}")
        if not 1 <= a.members <= pools[a.pool].members:
            raise UserError(f"study {cfg.name}: arm {a.name} takes {a.members} members of pool {a.pool}, "
                            f"which trains {pools[a.pool].members}")
        if a.splits is not None and (not a.splits or not set(a.splits) <= set(cfg.evaluation.splits)):
            raise UserError(f"study {cfg.name}: arm {a.name} runs on splits {a.splits}, which must be some of the "
                            f"study's {cfg.evaluation.splits}")
        if a.dropout_samples == 1 or a.dropout_samples < 0:
            raise UserError(f"study {cfg.name}: arm {a.name}: dropout_samples needs 2 or more passes (0: off)")
    ev = cfg.evaluation
    for s in ev.splits:
        if s not in ("train", "val", "test", "all"):  # all: a task without objects, its start states
            raise UserError(f"study {cfg.name}: unknown split {s!r}")
        if int(ev.episodes_per_object.get(s, 0)) < 1:
            raise UserError(f"study {cfg.name}: evaluation.episodes_per_object needs at least 1 for split {s}")
    _check_selections(cfg)
    for ep in [cfg.primary, *cfg.secondary]:
        if ep.arm not in cfg.compared() or ep.reference not in cfg.compared() or ep.task not in cfg.labels():
            raise UserError(f"study {cfg.name}: an endpoint names arms {ep.arm}, {ep.reference} and task {ep.task}, "
                            f"which the study must have (tasks evaluated: {', '.join(cfg.labels())})")
        if ep.split not in ev.splits:
            raise UserError(f"study {cfg.name}: an endpoint's split {ep.split} is not evaluated")
        for name in (ep.arm, ep.reference):
            arm = next((a for a in cfg.arms if a.name == name), None)
            if arm is not None and arm.splits is not None and ep.split not in arm.splits:
                raise UserError(f"study {cfg.name}: an endpoint compares arm {name} on {ep.split}, where it does not run")


def _check_task(cfg: StudyConfig, task: str, entry: str) -> None:
    """A known task with an expert, evaluated on splits it has: its object splits, or for a task
    without them the start states of split "all"."""
    has = True  # the procedural tasks have object splits
    if task not in TASKS:
        from bagbc.tasks import expert_env_ids, get_task

        if task not in expert_env_ids():
            raise UserError(f"study {cfg.name}: unknown task {task!r} in {entry!r} (known: {', '.join(TASKS)}, a "
                            "join of them such as chair+bucket, or the env id of a task with an expert: bagbc collect --list)")
        has = bool(get_task(task).splits)
    wrong = [s for s in cfg.evaluation.splits if (s == "all") == has]
    if wrong:
        raise UserError(f"study {cfg.name}: {task} " + ("has object splits; evaluate it on them, not on 'all'"
                        if has else "has no object splits: evaluate it on the start states of split 'all', "
                        f"not on {', '.join(wrong)}"))


def _check_selections(cfg: StudyConfig) -> None:
    """A selection chooses among two or more of the study's arms, each a candidate of one selection
    only, on an evaluated split other than test."""
    arms, seen = {a.name for a in cfg.arms}, set()
    for sel in cfg.selections:
        if len(sel.candidates) < 2 or len(set(sel.candidates)) != len(sel.candidates):
            raise UserError(f"study {cfg.name}: selection {sel.name} needs two or more distinct candidates")
        for c in sel.candidates:
            if c not in arms:
                raise UserError(f"study {cfg.name}: selection {sel.name} names {c!r}, which is no arm of the study")
            if c in seen:
                raise UserError(f"study {cfg.name}: arm {c} is a candidate of two selections")
            if next(a for a in cfg.arms if a.name == c).splits is not None:
                raise UserError(f"study {cfg.name}: candidate {c} of selection {sel.name} must run on every split "
                                "(its winner does)")
            seen.add(c)
        if sel.seeds is not None and (not sel.seeds or not set(sel.seeds) <= set(cfg.seeds)):
            raise UserError(f"study {cfg.name}: selection {sel.name} chooses on seeds {sel.seeds}, which must be "
                            f"some of the study's {cfg.seeds}")
        if sel.split == "test" or sel.split not in cfg.evaluation.splits:
            raise UserError(f"study {cfg.name}: selection {sel.name} chooses on {sel.split!r}: it must be an "
                            "evaluated split other than test (test objects choose nothing)")


def grows(old: StudyConfig, new: StudyConfig) -> list[str]:
    """What keeps ``new`` from being ``old`` grown: it may add pools, arms, selections, secondary
    endpoints, amendments and paper rows, and change nothing ``old`` declared but the studies its evaluations
    are taken from ([]: it only grows). A grown study keeps every finished stage and recorded
    outcome of the old one."""
    a, b = old.to_dict(), new.to_dict()
    for d in (a, b):
        d["evaluation"] = {k: v for k, v in d.get("evaluation", {}).items() if k != "reuse"}
    grown = ("pools", "arms", "selections", "secondary", "amendments")
    differ = [k for k in a if k not in (*grown, "paper") and a[k] != b.get(k)]
    for k in grown:
        if b[k][:len(a.get(k, []))] != a.get(k, []):
            differ.append(k)
    return differ


def load_study(path: Path) -> StudyConfig:
    """A study config from YAML, checked."""
    import yaml

    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise UserError(f"{path} does not exist") from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        raise UserError(f"{path} is not a readable YAML file ({type(e).__name__})") from None
    cfg = _build(StudyConfig, raw, path.name)
    check_study(cfg)
    return cfg


def study_from_dict(d: dict) -> StudyConfig:
    cfg = _build(StudyConfig, d, "study.json")
    check_study(cfg)
    return cfg
