"""The unseen-object study: single learner vs bagged ensemble on training, validation and unseen objects.

For each task entry (``--tasks``: drawer, door, chair, bucket, or a join such as ``chair+bucket``, one
multi-task learner with the task one-hot, as the super-convergence paper trains door + drawer), one
command does the comparison:

1. collect expert demonstrations on the training objects (bagbc's state-feedback experts: cabinets
   in pd_ee_delta_pose, the mobile robot's chair and bucket in pd_joint_delta_pos; with
   ``--action-noise`` the executed actions are perturbed and the expert's own actions recorded, so
   the data shows how to recover from small errors);
2. convert them to point clouds (agent state + the three challenge masks; no object state);
3. train, for every training seed, a single learner and an M-member bagged ensemble
   (bootstrap + feature diversity) with the same recipe; a joined entry trains on the union of its
   tasks' demonstrations;
4. evaluate each on the training, validation and unseen test objects of each of its tasks (episodes
   end at success; the limit is ``bagbc eval``'s, 1.2 x the longest demonstration, but never more
   than the task's own: the chairs' longest demonstration, 193 steps, would give 240 of the
   challenge's 200), and offline (``bagbc eval --offline``): the action error on held-out expert
   demonstrations of validation and test objects (``--held-out`` per split), a signal that costs no
   simulation;
5. write the table: success per split as mean ± standard error, and the ensemble-minus-single
   difference with a 95% interval from a hierarchical bootstrap (training seeds resampled, then
   episodes within each seed's evaluation).

The recipe (``Recipe`` below) is chosen on the validation objects (see the README's diagnostics
table); test objects are only ever evaluated, never used to choose anything. Finished stages are
reused on a re-run (so the study may be spread over sittings; a task's demonstrations are collected
once for every entry that uses it); each stage's wall time is printed and appended to
OUT/timings.jsonl. ``--table-only`` runs nothing and writes the table of the training seeds whose
stages have all finished (while a study is still running, say); where a task's datasets are not in
OUT (a fresh clone's shipped runs), it reads the finished runs' results as they were recorded.

    python benchmarks/unseen_study.py [--tasks drawer door chair bucket chair+bucket] [--out unseen-study] ...
(``make cabinets``: drawer and door, points centred on the tool, into cabinet-study-centred/; ``make mobile-study``: chair, bucket and
chair+bucket into mobile-study/). Writes OUT/table.md and OUT/study.json. ``--search`` is the recipe
search's half: single learners only, evaluated on training and validation objects only (the test
objects never), written to OUT/search-table.md and OUT/search.json; the full study of the recipe
chosen reuses its runs and evaluations. ``--distill`` adds a third learner per seed, the student:
``bagbc distill`` of that seed's ensemble into one learner of the single learner's size, evaluated
alike, with student − ensemble and student − single; it writes OUT/distill-table.md and
OUT/distill.json, so that a distillation of some seeds leaves the comparison's table of all alone.
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from common import NotFinished, Stages, run_study

from bagbc.experiments.config import DataSpec

#: The tasks with object splits, by the short name ``--tasks`` takes.
TASKS = {"drawer": "BagbcOpenDrawer-v1", "door": "BagbcOpenDoor-v1",
         "chair": "BagbcPushChair-v1", "bucket": "BagbcMoveBucket-v1"}
SPLITS = ("train", "val", "test")
#: The learner kind ``--distill`` adds: one learner distilled from the same seed's ensemble.
STUDENT = "student"


@dataclass
class Recipe(DataSpec):
    """How every learner of the study is trained (one recipe for single learners and ensembles):
    the demonstrations and their conversion (:class:`bagbc.experiments.config.DataSpec`), then
    the training."""

    frame: str = "world"
    """The points' coordinates; 'centred' is the cabinets' recipe (the Makefile's studies pass it)."""
    preset: str = "cpu-small"
    """Training preset (bagbc train --preset)."""
    steps: int = 2500
    """Gradient steps. 2500 makes a drawer seed ~49 min here (single 6.1, 3-member ensemble 19.0, six
    40-episode evaluations 3.3-4.8 each), three seeds and the data ~155 min a task, near the issue's
    150; 5000 cost ~80 min a seed. Checked on validation drawers, training seed 0: 11/40 at 2500
    steps, 14/40 at 5000 (one s.e. is ~3 episodes)."""
    batch_size: int = 128
    """Samples per step per member."""
    lr: float = 2e-3
    """OneCycle's max_lr (AdamW)."""
    members: int = 3
    """Members of the bagged ensemble."""
    extra: dict = field(default_factory=dict)
    """Further TrainConfig fields."""

    def obs(self):
        """How the study's demonstrations are converted (bagbc convert's --obs)."""
        from bagbc.sim.observe import ObsConfig

        return ObsConfig(points=self.points, per_group=self.per_group, frame=self.frame, tool=self.tool)


#: The recipe's conversion settings, which a dataset found already converted must match.
RECIPE_OBS = ("points", "per_group", "frame", "tool")


def hierarchical_bootstrap(runs_a: list[np.ndarray], runs_b: list[np.ndarray] | None = None, n: int = 10000,
                           seed: int = 0) -> tuple[float, float, float]:
    """Mean success over training seeds (each seed's episodes given as a 0/1 array) and a 95%
    interval: resample the seeds with replacement, then the episodes within each resampled seed.
    With ``runs_b``, the same for mean(a) - mean(b), a and b resampled independently."""
    rng = np.random.default_rng(seed)

    def draw(runs):
        pick = rng.integers(0, len(runs), size=(n, len(runs)))
        out = np.zeros(n)
        for j in range(len(runs)):
            for i, r in enumerate(runs):
                rows = pick[:, j] == i
                k = int(rows.sum())
                if k:
                    out[rows] += rng.binomial(len(r), r.mean(), size=k) / len(r)
        return out / len(runs)

    point = float(np.mean([r.mean() for r in runs_a]))
    boot = draw(runs_a)
    if runs_b is not None:
        point -= float(np.mean([r.mean() for r in runs_b]))
        boot = boot - draw(runs_b)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return point, float(lo), float(hi)


def seed_se(runs: list[np.ndarray]) -> float:
    """Standard error of the mean success over training seeds: across seeds when there are
    several, else the binomial one of the single evaluation."""
    means = np.array([r.mean() for r in runs])
    if len(runs) > 1:
        return float(means.std(ddof=1) / np.sqrt(len(runs)))
    r = runs[0]
    return float(np.sqrt(r.mean() * (1 - r.mean()) / len(r)))


def summarise(results: dict[str, dict[str, list[np.ndarray]]], offline: dict[str, dict[str, list[float]]],
              label: str, finished: list[int], rows: list[str], off_rows: list[str],
              splits: tuple[str, ...] = SPLITS) -> dict:
    """One task's rows of the table (appended to ``rows`` / ``off_rows``) and its entry in study.json:
    per learner kind and split the mean, s.e. and interval over seeds; with two kinds, the last minus
    the first (ensemble - single) with the hierarchical bootstrap's 95% interval; the score (mean of
    train and test) only where the test split was evaluated."""
    task_out: dict = {}
    for kind in results:
        cells, task_out[kind] = [], {}
        for split in splits:
            runs = results[kind][split]
            m, lo, hi = hierarchical_bootstrap(runs)
            se = seed_se(runs)
            task_out[kind][split] = {"mean": m, "se": se, "ci95": [lo, hi], "per_seed": [float(r.mean()) for r in runs]}
            cells.append(f"{m:.2f} ± {se:.2f}")
        score = f' {(task_out[kind]["train"]["mean"] + task_out[kind]["test"]["mean"]) / 2:.2f} |' \
            if "test" in splits else ""
        rows.append(f"| {label} | {kind} | {len(finished)} | " + " | ".join(cells) + " |" + score)
        for split, errs in offline[kind].items():
            e = np.array(errs)
            se = float(e.std(ddof=1) / np.sqrt(len(e))) if len(e) > 1 else None
            task_out[kind][f"offline_{split}"] = {"mean": float(e.mean()), "per_seed": [float(x) for x in e], "se": se}
            off_rows.append(f"| {label} | {kind} | {split} | {len(e)} | {e.mean():.5f}"
                            + (f" ± {se:.5f}" if se is not None else "") + " |")
    task_out["seeds_finished"] = finished
    if len(results) < 2:
        return task_out
    single, ens = list(results)[:2]
    pairs = [(ens, single, "difference")]  # study.json's "difference": ensemble - single
    if STUDENT in results:  # the ensemble's student against its teacher and against the single learner
        pairs += [(STUDENT, ens, f"{STUDENT} - {ens}"), (STUDENT, single, f"{STUDENT} - {single}")]
    for a, b, key in pairs:
        diff_cells, task_out[key] = [], {}
        for split in splits:
            d, lo, hi = hierarchical_bootstrap(results[a][split], results[b][split], seed=1)
            task_out[key][split] = {"mean": d, "ci95": [lo, hi]}
            diff_cells.append(f"{d:+.2f} [{lo:+.2f}, {hi:+.2f}]")
        what = "ensemble − single" if key == "difference" else f"{a} − {b}"
        rows.append(f"| {label} | {what} (95% CI) | | " + " | ".join(diff_cells) + " |"
                    + (" |" if "test" in splits else ""))
    return task_out


def _offline_target(run: Path, data: Path, split: str) -> Path:
    """Where the offline evaluation of ``run`` on the held-out ``data`` (of ``split``) keeps its
    results; without the dataset on this machine (``--table-only`` on a record), the one result of
    that split the run holds."""
    from bagbc.evaluate.offline import offline_results, recorded_offline_results

    if (data / "manifest.json").exists():
        return offline_results(run, data)
    found = recorded_offline_results(run, data, split)
    if len(found) != 1:
        raise NotFinished(f"offline {run.name} {split}")
    return found[0]


def same_recipe(data: Path, recipe: Recipe) -> None:
    """A dataset the study finds already converted must be the recipe's (:data:`RECIPE_OBS`: a study
    re-run with another --points, --per-group, --frame or --tool into the same OUT would otherwise
    train on the old conversion)."""
    from bagbc.errors import UserError
    from bagbc.sim.observe import obs_config

    manifest = data / "manifest.json"
    if not manifest.exists():
        return
    got, want = obs_config(json.loads(manifest.read_text())["obs"]), recipe.obs()
    differ = [k for k in RECIPE_OBS if getattr(got, k) != getattr(want, k)]
    if differ:
        said = lambda obs: ", ".join(f"{k.replace('_', '-')} {getattr(obs, k)}" for k in differ)  # noqa: E731
        raise UserError(f"{data} was converted with {said(got)}, the recipe asks {said(want)}: give another --out, "
                        f"or delete {data}")


def step_limit(run: Path, task: str, given: int | None) -> int | None:
    """The evaluation's episode limit: ``given`` (``--max-steps``) if set; else None (``bagbc eval``'s
    default, 1.2 x the task's longest demonstration) where that is within the task's own limit (the
    cabinets: 300 of 400 / 500), the task's limit where it is not (the chairs: 240 of 200). The same
    limit as ``bagbc eval``'s default, named as the study's earlier evaluations were, so they are reused."""
    if given is not None:
        return given
    model = run / "model" / "model.json"
    if not model.exists():  # not trained yet: nothing to evaluate, and the default is all there is to say
        return None
    from bagbc.policy import fitted_max_steps
    from bagbc.tasks import get_task

    limit = get_task(task).step_limit
    fitted = fitted_max_steps(json.loads(model.read_text()), task)
    return None if limit is None or fitted <= limit else limit


def task_entry(text: str) -> list[str]:
    """``--tasks``'s type: a short task name, or names joined by ``+`` (one multi-task learner)."""
    parts = text.split("+")
    bad = [p for p in parts if p not in TASKS]
    if bad or len(set(parts)) != len(parts):
        raise argparse.ArgumentTypeError(
            f"{text!r}: give a task of {', '.join(TASKS)}, or distinct ones joined by '+' (chair+bucket)")
    return parts


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", type=task_entry, default=[["drawer"]],
                    help=f"task entries: {', '.join(TASKS)}, or a join such as chair+bucket (one multi-task "
                         "learner on both tasks' demonstrations, evaluated on each)")
    ap.add_argument("--out", type=Path, default=Path("unseen-study"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds")
    ap.add_argument("--episodes", type=int, default=40, help="evaluation episodes per split per seed")
    ap.add_argument("--max-steps", type=int, default=None,
                    help="episode limit (default: 1.2 x the longest demonstration, at most the task's own limit)")
    ap.add_argument("--held-out", type=int, default=20,
                    help="expert demonstrations per validation / test split for the offline action error (0: none)")
    ap.add_argument("--table-only", action="store_true",
                    help="run nothing: the table of the seeds whose stages have all finished")
    for f in Recipe.__dataclass_fields__.values():
        if f.name != "extra":
            ap.add_argument(f"--{f.name.replace('_', '-')}", type=type(f.default), default=None, help=f"recipe: {f.name}")
    ap.add_argument("--search", action="store_true",
                    help="recipe search: single learners only, evaluated on the training and validation objects "
                         "only (the test objects are never evaluated, so a recipe chosen on this table is chosen "
                         "without them); the same runs are reused by the full study of that recipe")
    ap.add_argument("--distill", action="store_true",
                    help="also distil each seed's ensemble into one learner of the single learner's size (bagbc "
                         "distill's defaults: half of each batch augmented, no DAgger), evaluated like the others; "
                         "written to OUT/distill-table.md and OUT/distill.json with student − ensemble and "
                         "student − single")
    ap.add_argument("--tiny", action="store_true", help="a tiny model (for the test suite)")
    args = ap.parse_args(argv)
    if args.search and args.distill:
        from bagbc.errors import UserError

        raise UserError("--search trains single learners only; --distill needs the ensembles: give one of them")
    os.environ.setdefault("BAGBC_PROGRESS", "0")

    from bagbc.collect.collect import CollectConfig, collect
    from bagbc.convert.convert import ConvertConfig, convert
    from bagbc.evaluate.evaluate import EvalConfig, evaluate
    from bagbc.stages import evaluate_unless_done, is_trained, train_unless_done
    from bagbc.train.config import ModelOverrides, TrainConfig
    from bagbc.train.distill import DistillConfig, student_config

    recipe = Recipe(**{k: getattr(args, k) for k in Recipe.__dataclass_fields__ if getattr(args, k, None) is not None})
    if args.tiny:
        recipe.extra = dict(model=ModelOverrides(pn_hidden=16, embed_dim=16, heads=1, head_dim=16, mlp_dim=32,
                                                 blocks=1, head_hidden=16))
    out = args.out
    out.mkdir(parents=True, exist_ok=True)

    timed = Stages("study", out / "timings.jsonl", dry=args.table_only)

    study: dict = {"recipe": asdict(recipe) | {"extra": {k: str(v) for k, v in recipe.extra.items()}},
                   "seeds": args.seeds, "episodes": args.episodes, "search": args.search, "tasks": {}}
    splits = ("train", "val") if args.search else SPLITS
    rows = ["| task | learner | seeds | success, train | success, val |"
            + ("" if args.search else " success, test (unseen) | score |"),
            "|---|---|---|---|---|" + ("" if args.search else "---|---|")]
    off_rows = ["| task | learner | held-out demonstrations of | seeds | action error (MSE, env units) |",
                "|---|---|---|---|---|"]
    prepared: dict[str, tuple[Path, dict[str, Path]]] = {}

    def prepare(short: str) -> tuple[Path, dict[str, Path]]:
        """A task's converted training demonstrations and its held-out ones (split -> data), made once."""
        if short in prepared:
            return prepared[short]
        task = TASKS[short]
        data = out / "data" / task
        if args.table_only and not (data / "manifest.json").exists():
            # a record without its data (a fresh clone's shipped runs): the runs' own results, unchecked
            print(f"[study] {short}: its datasets are not in {out}; the table reads the finished runs' "
                  "results as they were recorded", flush=True)
            prepared[short] = data, {split: out / f"data-{split}" / task for split in ("val", "test")
                                     if args.held_out}
            return prepared[short]
        raw = out / "demos" / task / f"{task}.h5"
        timed(f"collect {task}", raw.exists(), lambda: collect(CollectConfig(
            env=task, episodes=recipe.demos, out=raw.parent, split="train", action_noise=recipe.action_noise)))
        timed(f"convert {task}", (data / "manifest.json").exists(), lambda: convert(ConvertConfig(
            raw=raw, out=data, obs=recipe.obs(), overwrite=True)))
        same_recipe(data, recipe)
        held_out = {}  # split -> converted held-out demonstrations (the offline action error)
        for split in [s for s in ("val", "test") if s in splits] if args.held_out else ():
            hraw = out / f"demos-{split}" / task / f"{task}.h5"
            hdata = out / f"data-{split}" / task
            try:
                timed(f"collect {task} {split} (held out)", hraw.exists(), lambda: collect(CollectConfig(
                    env=task, episodes=args.held_out, out=hraw.parent, split=split)))
                timed(f"convert {task} {split} (held out)", (hdata / "manifest.json").exists(), lambda: convert(
                    ConvertConfig(raw=hraw, out=hdata, obs=recipe.obs(),
                                  overwrite=True)))
                same_recipe(hdata, recipe)
                held_out[split] = hdata
            except NotFinished:
                pass
        prepared[short] = data, held_out
        return prepared[short]

    ens = f"ensemble{recipe.members}"
    kinds = {"single": 1} if args.search else {"single": 1, ens: recipe.members}
    if args.distill:
        kinds[STUDENT] = 1
    for entry in args.tasks:
        name = "+".join(entry)
        try:
            parts = {short: prepare(short) for short in entry}
        except NotFinished as e:
            print(f"[study] {name}: not in the table ({e} has not finished)", flush=True)
            continue
        # (task, kind) -> split -> one 0/1 array per finished seed; the same for the offline error
        results = {(t, k): {s: [] for s in splits} for t in entry for k in kinds}
        offline = {(t, k): {s: [] for s in parts[t][1]} for t in entry for k in kinds}
        finished = []
        for seed in args.seeds:
            got: dict = {}
            try:
                for kind, members in kinds.items():
                    run = out / "runs" / name / f"{kind}-s{seed}"
                    data = [parts[t][0] for t in entry]
                    have_data = all((d / "manifest.json").exists() for d in data)
                    every = dict(out=run, log_every=100, checkpoint_every=max(500, recipe.steps // 4), overwrite=True)
                    if kind == STUDENT and have_data:  # the same seed's ensemble (trained above) is the teacher
                        cfg = student_config(DistillConfig(teacher=out / "runs" / name / f"{ens}-s{seed}", **every))
                    else:
                        cfg = TrainConfig(data=data, preset=recipe.preset, steps=recipe.steps,
                                          batch_size=recipe.batch_size, lr=recipe.lr, members=members, seed=seed,
                                          **every, **recipe.extra)
                    if have_data:
                        train_unless_done(cfg, replace=False,
                                          runner=lambda n, done, fn, r=run: timed(f"train {name} {r.name}", done, fn))
                    else:  # --table-only on a record without its data: a finished model is all there is to check
                        timed(f"train {name} {run.name}", is_trained(run), lambda: None)
                    for short in entry:
                        task, where = TASKS[short], "" if len(entry) == 1 else f" {short}"
                        for split in splits:
                            ecfg = EvalConfig(model=run, env=task, split=split, episodes=args.episodes, seeds=[0],
                                              max_steps=step_limit(run, task, args.max_steps))
                            res = evaluate_unless_done(ecfg, runner=lambda n, done, fn, r=run, s=split: timed(
                                f"eval {name} {r.name}{where} {s}", done, fn))
                            got[short, kind, split] = np.array([e["success_once"] for e in res["episodes"]], float)
                        for split, hdata in parts[short][1].items():
                            ocfg = EvalConfig(model=run, env=task, offline=hdata)
                            target = _offline_target(run, hdata, split)
                            timed(f"offline {name} {run.name}{where} {split}", target.exists(),
                                  lambda c=ocfg: evaluate(c))
                            got[short, kind, "offline", split] = json.loads(target.read_text())["action_mse"]
            except NotFinished as e:
                print(f"[study] {name} seed {seed}: not in the table ({e} has not finished)", flush=True)
                continue
            finished.append(seed)
            for short in entry:
                for kind in kinds:
                    for split in splits:
                        results[short, kind][split].append(got[short, kind, split])
                    for split in parts[short][1]:
                        offline[short, kind][split].append(got[short, kind, "offline", split])
        if not finished:
            print(f"[study] {name}: no training seed has finished every stage yet", flush=True)
            continue
        for short in entry:
            label = TASKS[short] if len(entry) == 1 else f"{TASKS[short]} (learnt with {name})"
            study["tasks"][label] = summarise({k: results[short, k] for k in kinds},
                                              {k: offline[short, k] for k in kinds}, label, finished, rows, off_rows,
                                              splits)
    footer = (f"\nSuccess: mean over the finished training seeds (column 'seeds', of {args.seeds}) of each run's "
              f"success on {args.episodes} episodes per split (episodes end at success) ± the standard error across "
              "seeds (the binomial one with one seed). "
              + ("Recipe search: single learners only, the test objects not evaluated.\n" if args.search else
                 "Difference: 95% interval of a hierarchical bootstrap (seeds resampled, then episodes within each).\n"))
    if len(off_rows) > 2:
        footer += ("\nOffline (`bagbc eval --offline`, no simulation): squared action error against the expert on "
                   f"{args.held_out} held-out demonstrations per split, per episode, mean over seeds (± s.e. across "
                   "seeds).\n\n" + "\n".join(off_rows) + "\n")
    if args.distill:
        footer += ("\nStudent: `bagbc distill` of the same seed's ensemble into one learner (the ensemble's "
                   "preset and steps at one member; half of each batch augmented and labelled by the teacher).\n")
    # a search or a distillation writes its own files: either into a full study's OUT leaves that study's table
    # alone (a distillation of some seeds beside the comparison of all)
    table, record = (("search-table.md", "search.json") if args.search else
                     ("distill-table.md", "distill.json") if args.distill else ("table.md", "study.json"))
    (out / table).write_text("\n".join(rows) + "\n" + footer)
    (out / record).write_text(json.dumps(study, indent=1))
    print("\n".join(rows) + "\n" + footer)
    return study


if __name__ == "__main__":
    run_study(main, "unseen_study")
