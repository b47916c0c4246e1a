"""One runner for every study: collect -> convert -> train -> assemble -> evaluate -> tabulate.

Each stage is reused when finished with the same settings (a demonstration file, a converted
dataset of the same conversion, a run trained with the same config and data, an assembly of the
same source weights, an evaluation of the same model and settings), so a study stopped at any
moment resumes where it was; an unfinished training run resumes from its last checkpoint. Every
stage's wall time is printed and appended to OUT/timings.jsonl. The study's config is saved as
OUT/study-config.json; a different config in the same OUT is refused.

    OUT/demos/<env>/<env>.h5        expert demonstrations (training objects)
    OUT/data/<env>/                 converted point clouds
    OUT/runs/<entry>/<pool>-s<seed>/ one stacked run per pool, task entry and training seed
    OUT/arms/<entry>/<arm>-s<seed>/  each arm's ensemble (the pool's first M members) and its evaluations
    OUT/study.json                  every arm's per-episode outcomes and the tables (bagbc.experiments.tables)
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from bagbc.errors import UserError
from bagbc.files import interrupts_held, read_object, write_json_atomic
from bagbc.experiments.config import StudyConfig, grows, study_from_dict


class NotFinished(Exception):
    """A stage a table needs has not run (raised instead of running it, with ``dry``)."""


class Stages:
    """``stages(name, done, fn)`` runs ``fn`` unless ``done``, prints ``[prefix] name: N min`` and
    appends ``{"stage", "seconds", "time"}`` to ``log``. ``dry``: run nothing; a stage that is not
    done raises :class:`NotFinished`."""

    def __init__(self, prefix: str, log: Path, dry: bool = False):
        self.prefix, self.log, self.dry = prefix, Path(log), dry

    def __call__(self, name: str, done: bool, fn) -> None:
        if done:
            if not self.dry:
                print(f"[{self.prefix}] {name}: reusing the finished stage", flush=True)
            return
        if self.dry:
            raise NotFinished(name)
        print(f"[{self.prefix}] {name} ...", flush=True)
        t0 = time.time()
        fn()
        dt = time.time() - t0
        print(f"[{self.prefix}] {name}: {dt / 60:.1f} min", flush=True)
        self.log.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log, "a") as f:
            f.write(json.dumps({"stage": name, "seconds": round(dt, 1), "time": time.time()}) + "\n")


def _obs(cfg: StudyConfig):
    from bagbc.sim.observe import ObsConfig

    d = cfg.data
    return ObsConfig(points=d.points, per_group=d.per_group, frame=d.frame, tool=d.tool, rig=d.rig)


def _same_conversion(data: Path, cfg: StudyConfig) -> None:
    from bagbc.sim.observe import obs_config

    manifest = json.loads((data / "manifest.json").read_text())
    got, want = obs_config(manifest["obs"]), _obs(cfg)
    differ = [k for k in ("points", "per_group", "frame", "tool", "shading", "rig") if getattr(got, k) != getattr(want, k)]
    if cfg.data.control_mode is not None and manifest.get("control_mode") != cfg.data.control_mode:
        differ.append("control_mode")
    if differ:
        raise UserError(f"{data} was converted otherwise than the study asks ({', '.join(differ)}); "
                        "give another output folder, or delete it")


def prepare_data(cfg: StudyConfig, out: Path, task: str, stages: Stages) -> Path:
    """Collect (training objects) and convert one task's demonstrations; returns the dataset."""
    from bagbc.collect.collect import CollectConfig, collect
    from bagbc.convert.convert import ConvertConfig, convert
    from bagbc.tasks import get_task

    env = cfg.env_id(task)
    raw = out / "demos" / env / f"{env}.h5"
    data = out / "data" / env
    split = "train" if get_task(env).splits else None  # a task without objects: its own start states
    stages(f"collect {env}", raw.exists(), lambda: collect(CollectConfig(
        env=env, episodes=cfg.data.demos, out=raw.parent, split=split, action_noise=cfg.data.action_noise)))
    stages(f"convert {env}", (data / "manifest.json").exists(), lambda: convert(ConvertConfig(
        raw=raw, out=data, obs=_obs(cfg), control_mode=cfg.data.control_mode, overwrite=True)))
    _same_conversion(data, cfg)
    return data


def train_config(cfg: StudyConfig, pool, data: list[Path], run: Path, seed: int):
    """The TrainConfig of one pool's run for one training seed (on one task's dataset, or a join's)."""
    from bagbc.train.config import ModelOverrides
    from bagbc.train.config import train_config as flat

    r = cfg.recipe
    dropout = pool.head_dropout if pool.head_dropout is not None else r.head_dropout
    model = dict(pn_hidden=16, embed_dim=16, heads=1, head_dim=16, mlp_dim=32, blocks=1, head_hidden=16) \
        if r.tiny else {}
    extra = {"model": ModelOverrides(**model, head_dropout=dropout)} if model or dropout is not None else {}
    steps = pool.steps or r.steps
    return flat(data=list(data), out=run, preset=r.preset, steps=steps,
                batch_size=pool.batch_size or r.batch_size, lr=pool.lr or r.lr, members=pool.members,
                bootstrap=pool.bootstrap, feature_diversity=pool.feature_diversity, seed=seed,
                log_every=max(1, min(100, steps)), checkpoint_every=max(1, min(500, steps // 4 or 1)),
                overwrite=True, **extra)


def student_config(cfg: StudyConfig, pool, teacher: Path, data: list[Path], run: Path, seed: int):
    """The TrainConfig of a student pool's run: ``bagbc distill`` of the teacher run, at this pool's
    (else the recipe's) steps, batch and learning rate."""
    from bagbc.train.config import ModelOverrides, replace_fields
    from bagbc.train.distill import DistillConfig
    from bagbc.train.distill import student_config as distilled

    r = cfg.recipe
    steps = pool.steps or r.steps
    dropout = pool.head_dropout if pool.head_dropout is not None else r.head_dropout
    dc = DistillConfig(teacher=teacher, out=run, data=list(data), members=pool.members, steps=steps,
                       batch_size=pool.batch_size or r.batch_size, lr=pool.lr or r.lr,
                       dagger_episodes=pool.dagger_episodes, dagger_rounds=pool.dagger_rounds, seed=seed,
                       log_every=max(1, min(100, steps)),
                       checkpoint_every=max(1, min(500, steps // 4 or 1)), overwrite=True,
                       model=ModelOverrides(head_dropout=dropout))
    return replace_fields(distilled(dc), bootstrap=pool.bootstrap, feature_diversity=pool.feature_diversity)


def pool_run(out: Path, pool, entry: str, seed: int) -> Path:
    """The run of ``pool`` for a task entry and ``seed``: trained by the study, or elsewhere."""
    if pool.trained is not None:
        return Path(pool.trained.format(task=entry, seed=seed))
    return out / "runs" / entry / f"{pool.name}-s{seed}"


def make_arm(run: Path, members: int, out: Path, stages: Stages, label: str) -> Path:
    """The arm's ensemble (the run's first ``members`` members), rebuilt when the run's weights changed."""
    from bagbc.model.io import open_model
    from bagbc.train.assemble import assembly_sources, first_members

    src = assembly_sources(out)
    want = open_model(run).sha256 if (run / "model").exists() else None
    done = bool(src) and want is not None and src[0].get("model_sha256") == want and \
        len(src[0].get("taken", [])) == members
    stages(f"assemble {label}", done, lambda: first_members(run, members, out))
    return out


def _differences(old: dict, cfg: StudyConfig) -> list[str]:
    """What keeps a saved config from being ``cfg`` or grown into it ([]: the same, or only grown;
    fields added to the config since count with their defaults)."""
    try:
        return grows(study_from_dict(old), cfg)
    except UserError:
        return sorted(k for k in set(old) | set(cfg.to_dict()) if old.get(k) != cfg.to_dict().get(k)) or ["config"]


def _check_config(cfg: StudyConfig, out: Path) -> None:
    """OUT's saved config is this study's, or this study grown from it (then it is saved anew)."""
    saved = out / "study-config.json"
    if saved.exists():
        old = read_object(saved, "give another output folder")
        differ = _differences(old, cfg)
        if differ:
            raise UserError(f"{out} holds the study {old.get('name')!r} with another config (differing: "
                            f"{', '.join(differ)}); give another output folder (a study may only grow: add "
                            "pools, arms, selections, secondary endpoints or amendments after the ones it has)")
        if study_from_dict(old).to_dict() != cfg.to_dict():
            print(f"[{cfg.name}] the study grows: its finished stages are kept", flush=True)
            write_json_atomic(saved, cfg.to_dict())
    else:
        out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(saved, cfg.to_dict())


def wanted(cfg: StudyConfig, outcomes: dict, entry: str, first: bool = False, seed: int | None = None,
           win: dict | None = None, only: frozenset[str] | None = None) -> set[tuple[str, str, str]]:
    """The (label, arm, split) evaluations a task entry's training seed ``seed`` needs: every arm on
    every split, but a selection's candidates only on the selection's split (and only for the seeds
    it chooses on) until its winner is known (per task, from all of those), and then the winner on
    every split; an arm an endpoint names runs on every split. ``first``: only the primary
    endpoint's arms (a study runs those first). ``win``: the selections' winners, as assumed (a
    plan); default: as chosen from ``outcomes``. ``only``: of these arms alone (``--arms``)."""
    from bagbc.experiments.tables import choose

    named = {x for ep in [cfg.primary, *cfg.secondary] for x in (ep.arm, ep.reference)}
    primary = {cfg.primary.arm, cfg.primary.reference}
    primary |= {c for s in cfg.selections if s.name in primary for c in s.candidates}
    out = set()
    for _, label in cfg.evaluated(entry):
        won = choose(cfg, outcomes.get(label, {})) if win is None else win
        for a in cfg.arms:
            if (first and a.name not in primary) or (only is not None and a.name not in only):
                continue
            sel = cfg.selection_of(a.name)
            choosing = sel is not None and (sel.seeds is None or seed is None or seed in sel.seeds)
            out |= {(label, a.name, split) for split in (a.splits or cfg.evaluation.splits)
                    if sel is None or a.name in named or won.get(sel.name) == a.name
                    or (choosing and split == sel.split)}
    return out


def _pools_for(cfg: StudyConfig, evaluations) -> set[str]:
    """The pools that these (label, arm, split) evaluations draw on, with their students' teachers."""
    pool_of = {a.name: a.pool for a in cfg.arms}
    pools = {pool_of[arm] for _, arm, _ in evaluations}
    return pools | {cfg.pool(p).distill_from for p in pools if cfg.pool(p).distill_from}


def run_study(cfg: StudyConfig, out: Path, dry: bool = False, command: str = "", record: Path | None = None,
              only: frozenset[str] | None = None) -> dict:
    """Run (or, with ``dry``, only tabulate what has finished) the study into ``out``; returns study.json.
    ``command``: how it was started, for the record. ``record``: a folder (e.g. results/NAME) whose
    study.json keeps every finished evaluation's episodes: those are taken as they are, without
    their models, and the record is rewritten after each evaluation, so that a study too long for
    one sitting accumulates there (its working folder ``out`` may be lost between sittings; a seed
    whose arms are partly recorded trains again only the pools its missing arms are drawn from).
    ``only``: run these arms' evaluations (and their pools) alone this time (``--arms``); the
    tables are of whatever has finished."""
    from contextlib import nullcontext

    from bagbc.lock import folder_lock

    out = Path(out)
    stages = Stages(cfg.name, out / "timings.jsonl", dry=dry)
    with folder_lock(out, "bagbc study run"), \
            (folder_lock(Path(record), "bagbc study run --record") if record is not None else nullcontext()):
        for folder in cfg.evaluation.reuse:
            if not dry and not Path(folder).is_dir():
                raise UserError(f"evaluation.reuse: {folder} is not a folder (another study's output folder, "
                                "e.g. studies/bagging)")
        _check_config(cfg, out)  # under the lock: a second runner must not rewrite the config
        kept = _kept(cfg, record)
        outcomes, data_hashes = dict(kept.get("episodes", {})), dict(kept.get("data", {}))
        for first in (True, False):  # the primary endpoint's arms on every task first, then the rest
            for entry in cfg.tasks:
                _run_entry(cfg, entry, out, stages, outcomes, data_hashes, record, command, dry, first, only)
        if only is not None:
            _take_finished(cfg, out, outcomes, data_hashes, record, command, dry)
        study = _study(cfg, outcomes, data_hashes, out, record, command, dry)
        write_json_atomic(out / "study.json", study)
        if record is not None and not dry:
            _write_record(cfg, outcomes, data_hashes, out, record, command)
    return study


def _run_entry(cfg: StudyConfig, entry: str, out: Path, stages: Stages, outcomes: dict, data_hashes: dict,
               record: Path | None, command: str, dry: bool, first: bool = False,
               only: frozenset[str] | None = None) -> None:
    """One task entry's seeds: their pools trained and arms evaluated unless recorded (``first``:
    only the primary endpoint's arms). A second pass evaluates the selections' winners, known only
    once every seed's candidates ran."""
    printed = not first
    for _ in range(2):
        want = {s: wanted(cfg, outcomes, entry, first, s, only=only) for s in cfg.seeds}
        todo = [s for s in cfg.seeds if not _finished(outcomes, want[s], s)]
        if not printed and record is not None:
            for seed in sorted(s for s in cfg.seeds if s not in todo and want[s]):
                print(f"[{cfg.name}] {entry} seed {seed}: taken from {record / 'study.json'}", flush=True)
            printed = True
        if not todo:
            return
        try:
            pools = _pools_for(cfg, {w for s in todo for w in want[s]})
            needs_data = any(cfg.pool(p).trained is None for p in pools)  # demonstrations to train on
            data = [prepare_data(cfg, out, task, stages) for task, _ in cfg.evaluated(entry)] \
                if needs_data and not dry else None
        except NotFinished as e:
            print(f"[{cfg.name}] {entry}: not in the table ({e} has not finished)", flush=True)
            return
        for (task, _), d in zip(cfg.evaluated(entry), data or []):
            data_hashes[task] = _same_data(d, data_hashes.get(task), record)
        for seed in todo:
            have = {(label, a, sp) for _, label in cfg.evaluated(entry)
                    for a, splits in outcomes.get(label, {}).items() for sp, by in splits.items() if str(seed) in by}

            keep = _keeper(cfg, outcomes, data_hashes, out, record if not dry else None, command, seed)
            try:
                train_pools(cfg, out, entry, seed, data, stages, have, want[seed])
                evaluate_arms(cfg, out, entry, seed, stages, have, keep, want[seed])
            except NotFinished as e:
                print(f"[{cfg.name}] {entry} seed {seed}: not in the table ({e} has not finished)", flush=True)
        if {s: wanted(cfg, outcomes, entry, first, s, only=only) for s in cfg.seeds} == want:
            return


def _keeper(cfg: StudyConfig, outcomes: dict, data_hashes: dict, out: Path, record: Path | None, command: str,
            seed: int):
    """``keep(label, arm, split, episodes)`` of one training seed: into ``outcomes`` and, with a
    ``record``, into the record at once (the record grows with every evaluation)."""
    def keep(label, arm, split, eps):
        outcomes.setdefault(label, {}).setdefault(arm, {}).setdefault(split, {})[str(seed)] = [
            _episode(e, by_start=split == "all") for e in eps]
        if record is not None:
            with interrupts_held():  # a stop while the tables are computed would lose this evaluation
                _write_record(cfg, outcomes, data_hashes, out, record, command)
    return keep


def _take_finished(cfg: StudyConfig, out: Path, outcomes: dict, data_hashes: dict, record: Path | None,
                   command: str, dry: bool) -> None:
    """Every wanted evaluation finished in ``out`` that ``outcomes`` lacks (the arms a run with
    ``--arms`` left alone), taken as it is: nothing runs, so the tables are of whatever has finished."""
    look = Stages(cfg.name, out / "timings.jsonl", dry=True)
    for entry in cfg.tasks:
        for task, _ in cfg.evaluated(entry):
            data = out / "data" / cfg.env_id(task)
            if (data / "manifest.json").exists():
                data_hashes[task] = _same_data(data, data_hashes.get(task), record)
        for seed in cfg.seeds:
            keep = _keeper(cfg, outcomes, data_hashes, out, record if not dry else None, command, seed)
            for label, arm, split in sorted(wanted(cfg, outcomes, entry, seed=seed)):
                if str(seed) not in outcomes.get(label, {}).get(arm, {}).get(split, {}):
                    try:
                        evaluate_arms(cfg, out, entry, seed, look, keep=keep, want={(label, arm, split)})
                    except NotFinished:
                        pass


def _take_elsewhere(cfg: StudyConfig, ecfg, name: str) -> None:
    """The evaluation ``ecfg`` copied into its arm's folder from a study of ``evaluation.reuse``
    that measured the same weights alike, unless the arm has it already."""
    from bagbc.evaluate.results import ResultStore, find_elsewhere, requested_settings
    from bagbc.model.io import open_model

    found = open_model(ecfg.model)
    store = ResultStore.for_eval(ecfg, ecfg.env, found.eval_home)
    want = requested_settings(ecfg, ecfg.env)
    if store.reusable(want, found.sha256, ecfg.overwrite) is not None:
        return
    hit = find_elsewhere(cfg.evaluation.reuse, store.folder.name, want, found.sha256, ecfg.num_envs)
    if hit is not None:
        path, res = hit
        write_json_atomic(store.path, {**res, "taken_from": str(path)})
        print(f"[{cfg.name}] {name}: taken from {path}", flush=True)


def _episode(e: dict, by_start: bool = False) -> dict:
    """What a study keeps of an evaluated episode (bagbc.experiments.tables reads it). ``by_start``:
    a task without objects, whose unit is the episode's start state (its seed) in the object's place."""
    from bagbc.evaluate.warning import spread_summary

    spread, mc = e.get("spread"), e.get("dropout_spread")
    unit = f"start {e['seed']}" if by_start else e["object"]
    out = {"seed": e["seed"], "object": unit, "success": bool(e["success_once"]), "length": int(e["length"]),
           "spread": spread_summary(spread) if isinstance(spread, list) and spread else None}
    if isinstance(mc, list) and mc:
        out["dropout"] = spread_summary(mc)
    return out


def _finished(outcomes: dict, want: set, seed: int) -> bool:
    """Every wanted (label, arm, split) evaluation of training seed ``seed`` is in ``outcomes``."""
    return all(str(seed) in outcomes.get(label, {}).get(arm, {}).get(split, {}) for label, arm, split in want)


def _kept(cfg: StudyConfig, record: Path | None) -> dict:
    """The record's episodes and data hashes; {} without one. A record of another config is refused."""
    if record is None:
        return {}
    path = Path(record) / "study.json"
    if not path.exists():
        return {}
    old = read_object(path, "give another --record")
    differ = _differences(old.get("config") or {}, cfg)
    if differ:
        raise UserError(f"{path} records the study {old.get('name')!r} with another config (differing: "
                        f"{', '.join(differ)}); give another --record")
    return {"episodes": old.get("episodes", {}), "data": old.get("data", {})}


def _same_data(data: Path, recorded: str | None, record: Path | None) -> str:
    """The dataset's content hash; refused when the record's seeds were trained on other data."""
    got = json.loads((data / "manifest.json").read_text()).get("content_hash")
    if recorded is not None and got != recorded:
        raise UserError(f"{data} is not the data the seeds in {record} were trained on (content hash {got[:12]}, "
                        f"recorded {recorded[:12]}): a study's seeds must share their demonstrations")
    return got


def _study(cfg: StudyConfig, outcomes: dict, data_hashes: dict, out: Path, record: Path | None, command: str,
           dry: bool) -> dict:
    from bagbc.experiments.tables import tabulate

    outcomes = {t: {a: {sp: {int(s): eps for s, eps in by.items()} for sp, by in splits.items()}
                    for a, splits in arms.items()} for t, arms in outcomes.items()}
    log = [out / "timings.jsonl"] + ([Path(record) / "timings.jsonl"] if record is not None else [])
    study = tabulate(cfg, outcomes, _timings(*log))
    study["provenance"] = _old_provenance(out) if dry else provenance(command)
    study["plan"] = plan(cfg, PLAN_RATES["member_minutes"], PLAN_RATES["episode_seconds"])
    study["data"] = data_hashes
    study["episodes"] = {t: {a: {sp: {str(s): eps for s, eps in by.items()} for sp, by in splits.items()}
                             for a, splits in arms.items()} for t, arms in outcomes.items()}
    return study


def _write_record(cfg: StudyConfig, outcomes: dict, data_hashes: dict, out: Path, record: Path, command: str) -> None:
    """The record folder: its config, study.json, and the stage times of every sitting."""
    record = Path(record)
    record.mkdir(parents=True, exist_ok=True)
    _merge_timings(out / "timings.jsonl", record / "timings.jsonl")
    study = _study(cfg, outcomes, data_hashes, out, None, command, False)
    study["timings_seconds"] = _timings(record / "timings.jsonl")
    write_json_atomic(record / "study-config.json", cfg.to_dict())
    write_json_atomic(record / "study.json", study, compact=True)  # every episode: kept small for git


def _merge_timings(src: Path, dst: Path) -> None:
    """Append ``src``'s stage times that ``dst`` lacks (lines are unique by their time stamp)."""
    have = set(dst.read_text().splitlines()) if dst.exists() else set()
    new = [line for line in (src.read_text().splitlines() if src.exists() else []) if line and line not in have]
    if new:
        with open(dst, "a") as f:
            f.write("".join(line + "\n" for line in new))


def train_pools(cfg: StudyConfig, out: Path, entry: str, seed: int, data: list[Path] | None, stages: Stages,
                have=frozenset(), want=None) -> None:
    """Every pool's run for one task entry and training seed, trained unless done (or found
    elsewhere), or unless every wanted evaluation (``want``, a set of (label, arm, split); default
    :func:`wanted`) of an arm drawn from it is in ``have`` (the ones a record holds) and no student
    still to train learns from it. Teachers train before students."""
    from bagbc.stages import is_trained, train_unless_done

    want = wanted(cfg, {}, entry, seed=seed) if want is None else want
    missing = {arm for label, arm, split in want if (label, arm, split) not in have}
    needed = {a.pool for a in cfg.arms if a.name in missing}
    needed |= {p.distill_from for p in cfg.pools if p.name in needed and p.distill_from}
    for pool in sorted(cfg.pools, key=lambda p: p.distill_from is not None):
        if pool.name not in needed:
            continue
        run = pool_run(out, pool, entry, seed)
        if pool.trained is not None:
            if not (run / "model").exists():
                raise UserError(f"pool {pool.name}: {run} holds no trained model")
            continue
        name = f"train {entry} {run.name}"
        if data is None:  # a dry run: only a finished model counts
            stages(name, is_trained(run), lambda: None)
            continue
        tcfg = student_config(cfg, pool, pool_run(out, cfg.pool(pool.distill_from), entry, seed), data, run, seed) \
            if pool.distill_from else train_config(cfg, pool, data, run, seed)
        train_unless_done(tcfg, replace=False, runner=lambda n, done, fn, name=name: stages(name, done, fn))


def evaluate_arms(cfg: StudyConfig, out: Path, entry: str, seed: int, stages: Stages, have=frozenset(),
                  keep=None, want=None) -> dict:
    """Every arm of one task entry and training seed, assembled and evaluated on each of its tasks'
    wanted splits (``want``, default :func:`wanted`) unless done (or in ``have``, a set of (label,
    arm, split) a record holds); returns (label, arm, split) -> the evaluation's episodes, each also
    handed to ``keep(label, arm, split, episodes)`` as soon as it is measured."""
    from bagbc.evaluate.evaluate import EvalConfig
    from bagbc.stages import evaluate_unless_done
    from bagbc.tasks import get_task

    got, ev = {}, cfg.evaluation
    want = wanted(cfg, {}, entry, seed=seed) if want is None else want
    for arm in cfg.arms:
        todo = [(task, label, split) for task, label in cfg.evaluated(entry) for split in ev.splits
                if (label, arm.name, split) in want and (label, arm.name, split) not in have]
        if not todo:
            continue
        run = pool_run(out, cfg.pool(arm.pool), entry, seed)
        folder = make_arm(run, arm.members, out / "arms" / entry / f"{arm.name}-s{seed}", stages,
                          f"{entry} {arm.name}-s{seed}")
        for task, label, split in todo:
            env = cfg.env_id(task)
            n = ev.objects.get(split)
            k = n or len(get_task(env).objects(split)) or 1
            ecfg = EvalConfig(model=folder, env=env, split=split, seeds=[0],
                              episodes=k * int(ev.episodes_per_object[split]), balanced=ev.balanced, objects=n,
                              max_steps=ev.max_steps, num_envs=ev.num_envs, dropout_samples=arm.dropout_samples)
            name = f"eval {label} {folder.name} {split}"
            if ev.reuse and not stages.dry:
                _take_elsewhere(cfg, ecfg, name)
            res = evaluate_unless_done(ecfg, runner=lambda n, done, fn, name=name: stages(name, done, fn))
            got[label, arm.name, split] = res["episodes"]
            if keep is not None:
                keep(label, arm.name, split, res["episodes"])
    return got


def provenance(command: str) -> dict:
    """What made a record: the command, the commit (with "+changes" when the package's code
    differs from it), the machine, the date (UTC)."""
    import datetime
    import platform
    import subprocess

    here = Path(__file__).resolve().parent.parent  # the package's code, not the records beside it

    def git(*argv: str) -> str:
        return subprocess.run(["git", *argv], capture_output=True, text=True, timeout=10, cwd=here).stdout.strip()

    try:
        commit = git("rev-parse", "--short=12", "HEAD") or "unknown"
        if commit != "unknown" and git("status", "--porcelain", "--untracked-files=no", "--", "."):
            commit += "+changes"
    except (OSError, subprocess.SubprocessError):
        commit = "unknown"
    import torch

    device = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    return {"command": command or "bagbc study run", "commit": commit,
            "machine": f"{platform.machine()}{_cpu_model()}, {os.cpu_count()} CPU cores, {device}",
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d")}


def _cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo, as ' (NAME)', or '' where it does not say: stage
    times and speeds differ between machines that share an architecture and a core count."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and ":" in line:
                return f" ({line.split(':', 1)[1].strip()})"
    except OSError:
        pass
    return ""


def _old_provenance(out: Path) -> dict:
    try:
        return json.loads((out / "study.json").read_text()).get("provenance", {})
    except (OSError, json.JSONDecodeError):
        return {}


def _timings(*paths: Path) -> dict:
    """Seconds per stage kind (collect, convert, train, assemble, eval), summed over the logs (a
    line in more than one counted once)."""
    total: dict[str, float] = {}
    for row in _stage_rows(*paths):
        kind = row["stage"].split()[0]
        total[kind] = total.get(kind, 0.0) + float(row["seconds"])
    return total


def load_record(out: Path) -> tuple[StudyConfig, dict]:
    """A finished (or partly finished) study's config and study.json."""
    out = Path(out)
    fix = "run `bagbc study run` first, or give a study's record folder"
    cfg = study_from_dict(read_object(out / "study-config.json", fix))
    return cfg, read_object(out / "study.json", fix)


#: The rates a plan is made at by default: a cpu-small member's 2500 x 128 steps and a cabinet
#: episode in one env on a 2-core CPU (a member: 320k samples at ~1240 samples/s, ``bench_train.py
#: recipe``, and start-up; an episode: the cabinet study's timings.jsonl, ~6.5 s with lit cameras;
#: unlit ones step 1.24x faster, ``bench_eval.py shading``).
#: Two envs (``Evaluation.num_envs``) step 1.25x faster than one on that CPU (a 10-episode drawer
#: evaluation, 52.8 vs 65.9 env steps/s); more do not help (the renderer uses both cores).
PLAN_RATES = {"member_minutes": 4.5, "episode_seconds": 5.2, "two_envs_speedup": 1.25}


def _member_units(cfg: StudyConfig, pool) -> float:
    """A member of ``pool`` in members at the plan's unit of training, 2500 steps x 128."""
    r = cfg.recipe
    return (pool.steps or r.steps) * (pool.batch_size or r.batch_size) / (2500 * 128)


def _split_episodes(cfg: StudyConfig, task: str, split: str) -> int:
    """Episodes of one evaluation of ``task`` on ``split``: its objects (or 1) x episodes per object."""
    from bagbc.tasks import get_task

    ev = cfg.evaluation
    k = ev.objects.get(split) or len(get_task(cfg.env_id(task)).objects(split)) or 1
    return k * int(ev.episodes_per_object[split])


def _stage_rows(*paths: Path) -> list[dict]:
    """The stage-time rows of timings logs (a line in more than one counted once)."""
    rows, seen = [], set()
    for path in paths:
        for line in (path.read_text().splitlines() if path.exists() else []):
            if line in seen:
                continue
            seen.add(line)
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return rows


def measured_rates(cfg: StudyConfig, *logs: Path) -> dict:
    """The rates the study's own stage times give: minutes per member at 2500 x 128 steps for each
    pool that has trained (``train`` stages), and seconds per episode for each evaluated label, as
    the study's evaluations ran them (``eval`` stages, its ``num_envs`` included)."""
    ev = cfg.evaluation
    pools = {p.name: p for p in cfg.pools}
    tasks = {label: task for entry in cfg.tasks for task, label in cfg.evaluated(entry)}
    train: dict[str, list[float]] = {}
    evals: dict[str, list[float]] = {}
    for row in _stage_rows(*logs):
        kind, _, rest = str(row.get("stage", "")).partition(" ")
        seconds = float(row.get("seconds", 0.0))
        if kind == "train":
            pool = pools.get(rest.rsplit(" ", 1)[-1].rsplit("-s", 1)[0])
            if pool is not None and seconds > 0:
                train.setdefault(pool.name, [0.0, 0.0])
                train[pool.name][0] += seconds / 60
                train[pool.name][1] += pool.members * _member_units(cfg, pool)
        elif kind == "eval":
            parts = rest.rsplit(" ", 2)
            if len(parts) == 3 and parts[0] in tasks and parts[2] in ev.episodes_per_object and seconds > 0:
                label, split = parts[0], parts[2]
                evals.setdefault(label, [0.0, 0.0])
                evals[label][0] += seconds
                evals[label][1] += _split_episodes(cfg, tasks[label], split)
    return {"member_minutes": {p: m / u for p, (m, u) in train.items() if u > 0},
            "episode_seconds": {t: s / n for t, (s, n) in evals.items() if n > 0}}


def _rate(given, table: dict, key: str, default: float) -> float:
    """A plan's rate: the one given, else ``key``'s measured one, else the mean measured, else ``default``."""
    if given is not None:
        return float(given)
    if key in table:
        return table[key]
    return sum(table.values()) / len(table) if table else default


def _plan_winners(cfg: StudyConfig, outcomes: dict, labels, costliest: dict) -> dict:
    """Per selection, (winner, chosen): the candidate the record's search chose on every one of a
    task entry's ``labels``, else (not chosen yet) its costliest candidate, ``costliest``'s."""
    from bagbc.experiments.tables import choose

    decided = [choose(cfg, outcomes.get(label, {})) for label in labels]
    out = {}
    for name, worst in costliest.items():
        found = {d.get(name) for d in decided}
        chosen = next(iter(found)) if len(found) == 1 and None not in found else None
        out[name] = (chosen or worst, chosen is not None)
    return out


def plan(cfg: StudyConfig, member_minutes: float | None = None, episode_seconds: float | None = None,
         record: Path | None = None, out: Path | None = None, only: frozenset[str] | None = None,
         logs: list[Path] | None = None) -> dict:
    """What the study costs before it runs: members to train, episodes to evaluate, and the hours
    they take. Rates: ``member_minutes`` (a member's training at 2500 x 128 steps, scaled by each
    pool's steps x batch) and ``episode_seconds`` where given; else the study's own stage times in
    ``logs`` (default: the timings.jsonl of ``record`` and ``out``; :func:`measured_rates`), each
    pool and task its own or the mean of the measured ones, else :data:`PLAN_RATES`; a student pool
    not timed yet adds its DAgger rollouts at the episode rate. A selection is costed at the winner
    the record's search chose, or before it has, at its costliest candidate winning (``winners``:
    selection -> task entry -> (winner, chosen by the search)). With ``record`` (and ``out``, the working folder): only what is
    left, the evaluations the record lacks and the pools they need that ``out`` has not trained.
    ``only``: of these arms."""
    from bagbc.stages import is_trained

    outcomes = _kept(cfg, record).get("episodes", {}) if record is not None else {}
    if logs is None:
        logs = [Path(f) / "timings.jsonl" for f in (record, out) if f is not None]
    measured = measured_rates(cfg, *logs) if logs else {"member_minutes": {}, "episode_seconds": {}}
    speedup = PLAN_RATES["two_envs_speedup"] if cfg.evaluation.num_envs >= 2 else 1.0

    size = {p.name: _member_units(cfg, p) for p in cfg.pools}
    pool_of = {a.name: a.pool for a in cfg.arms}
    costliest = {s.name: max(s.candidates, key=lambda c: cfg.pool(pool_of[c]).members * size[pool_of[c]])
                 for s in cfg.selections if only is None or set(s.candidates) & only}
    members, train_min, eval_s, episodes, assumed = 0, 0.0, 0.0, 0, {}
    for entry in cfg.tasks:
        tasks = dict((label, task) for task, label in cfg.evaluated(entry))
        winners = _plan_winners(cfg, outcomes, tasks, costliest)
        for name, won in winners.items():
            assumed.setdefault(name, {})[entry] = won
        winners = {name: w for name, (w, _) in winners.items()}
        for seed in cfg.seeds:
            want = {(label, arm, split) for label, arm, split in wanted(cfg, {}, entry, seed=seed, win=winners, only=only)
                    if str(seed) not in outcomes.get(label, {}).get(arm, {}).get(split, {})}
            pools = _pools_for(cfg, want)
            trained = [cfg.pool(p) for p in pools if cfg.pool(p).trained is None
                       and not (out is not None and is_trained(pool_run(out, cfg.pool(p), entry, seed)))]
            members += sum(p.members for p in trained)
            train_min += sum(p.members * size[p.name] * _rate(member_minutes, measured["member_minutes"], p.name,
                                                              PLAN_RATES["member_minutes"]) for p in trained)
            for p in trained:  # a student's DAgger rollouts (one env), unless its own timings hold them
                if p.dagger_episodes and p.name not in measured["member_minutes"]:
                    train_min += sum(p.dagger_episodes * p.dagger_rounds * _rate(
                        episode_seconds, measured["episode_seconds"], label, PLAN_RATES["episode_seconds"])
                        for label in tasks) / 60
            for label, _, split in want:
                task = tasks[label]
                n = _split_episodes(cfg, task, split)
                episodes += n
                given = None if episode_seconds is None else episode_seconds / speedup
                eval_s += n * _rate(given, measured["episode_seconds"], label, PLAN_RATES["episode_seconds"] / speedup)
    how = ("given" if member_minutes is not None and episode_seconds is not None else
           "measured" if measured["member_minutes"] or measured["episode_seconds"] else "default")
    return {"members": members, "episodes": episodes, "train_hours": train_min / 60, "eval_hours": eval_s / 3600,
            "hours": train_min / 60 + eval_s / 3600, "rates": how, "measured": measured, "envs_speedup": speedup,
            "winners": assumed,
            "member_minutes": member_minutes, "episode_seconds": episode_seconds}
