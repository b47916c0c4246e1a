"""``bagbc report``: training curves, success per object (train vs unseen) and comparison tables.

Runs that differ in a few settings are laid out as the papers' ablation tables: one row per
setting, the varied knobs as columns (the ensemble paper Tables 2-3: batch B, dropout D, members M,
feature diversity F; the super-convergence paper Table 1: schedule and steps), then success per task and split.
Runs that differ only by their training seed share one row: the mean over seeds ± its standard error.

A run may hold several evaluations (``RUN/eval/<settings>/results.json``). For each run, task and
split the report uses the one with the most episodes of that split (ties: the newest), or only
those whose folder name matches ``--eval``; it names the folder and episode count of every figure.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
import tyro

from bagbc.errors import UserError
from bagbc.files import read_object


@dataclass
class ReportConfig:
    """Write a Markdown report with plots comparing runs."""

    runs: Annotated[list[Path], tyro.conf.Positional]
    """Run folders (each with run.json, metrics.jsonl and eval/*/results.json)."""
    out: Path = Path("report")
    """Report folder (report.md and PNG plots)."""
    title: str = "bagbc report"
    """Report title."""
    eval: str | None = None
    """Use only the evaluations whose folder name (made of their settings) matches this glob,
    e.g. '*-50ep-*' or 'PickCube-v1-test-*'; default: all, the most episodes win."""


#: Knobs shown as table columns when they vary between runs: (label, getter).
KNOBS = [
    ("B", lambda r: r["resolved"]["batch_size"]),
    ("D", lambda r: "✓" if r["model_config"].get("head_dropout", 0) > 0 else "✗"),  # (a state MLP has none)
    ("M", lambda r: r["resolved"]["members"]),
    ("F", lambda r: "✓" if r["resolved"]["feature_diversity"] else "✗"),
    ("bootstrap", lambda r: "✓" if r["resolved"]["bootstrap"] else "✗"),
    ("schedule", lambda r: f"{r['resolved']['optimizer']}+{r['resolved']['schedule']}"),
    ("steps", lambda r: r["resolved"]["steps"]),
    ("model", lambda r: r["resolved"]["model_preset"]),
    ("tasks", lambda r: "+".join(d["task"] for d in r["datasets"])),
    ("augment", lambda r: "✓" if any(r["resolved"]["augment"].values()) else "✗"),
]


def _metrics(path: Path) -> list[dict]:
    """metrics.jsonl's rows; a torn or foreign line (a run killed mid-write) is left out."""
    rows = []
    for line in path.read_text(errors="replace").splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict):
            rows.append(row)
    return rows


def _assembly_run(path: Path) -> dict:
    """An assembled ensemble read as a run: its first source's run.json, with the assembly's member
    count and its sources' seeds (so assemblies of other seeds pool into one row)."""
    from bagbc.train.assemble import assembly_sources

    sources = assembly_sources(path)
    if not sources:
        raise UserError(f"{path}/assembly.json is damaged: assemble it again")
    members = sum(len(s.get("taken", range(s["members"]))) for s in sources)
    run_json = Path(sources[0]["path"]).parent / "run.json"
    if not run_json.exists():
        raise UserError(f"{path} is assembled from {sources[0]['path']}, which has no run.json beside it: "
                        "the report reads a learner's recipe from its run")
    run = read_object(run_json, "the assembly's source run is damaged: train it again")
    seeds = sorted({s["seed"] for s in sources})
    run["config"] = {**run.get("config", {}), "members": members, "seed": seeds[0] if len(seeds) == 1 else seeds}
    run["resolved"] = {**run["resolved"], "members": members}
    return run


def load_run(path: Path) -> dict:
    """A run folder (run.json) or an assembly (``bagbc assemble``'s assembly.json), with its
    training metrics and every evaluation it holds."""
    from bagbc.train.assemble import ASSEMBLY

    path = Path(path)
    rj = path / "run.json"
    if rj.exists():
        run = read_object(rj, "the run folder is damaged: train it again")
    elif (path / ASSEMBLY).exists():
        run = _assembly_run(path)
    else:
        raise UserError(f"{path} is not a bagbc run folder (no run.json) nor an assembly (no {ASSEMBLY})")
    run["path"] = path
    run["name"] = path.name
    mf = path / "metrics.jsonl"  # an assembly trained nothing: no curve of its own
    run["metrics"] = _metrics(mf) if mf.exists() else []
    run["evals"] = []
    for res in sorted(path.glob("eval/*/results.json")):
        ev = read_object(res, "remove it or evaluate again with --overwrite")
        if ev.get("offline"):  # the action error on demonstrations (bagbc eval --offline): no rollouts
            continue
        ev["source"] = res.parent.name
        ev["mtime"] = res.stat().st_mtime
        run["evals"].append(ev)
    return run


#: Fields of a run's config that do not change what is learned (besides the seed, for pooling).
_NOT_IDENTITY = {"out", "resume", "overwrite", "log_every", "checkpoint_every", "eval_every", "eval_episodes",
                 "device", "ray", "ray_workers", "keep", "config"}


def choose_evals(run: dict, pattern: str | None = None) -> dict[tuple[str, str], dict]:
    """The evaluation each (env, split) figure of ``run`` comes from: the one with the most
    episodes of that split (ties: the newest results.json), among those matching ``pattern``."""
    import fnmatch

    chosen: dict[tuple[str, str], dict] = {}
    for ev in run["evals"]:
        if pattern is not None and not fnmatch.fnmatch(ev["source"], pattern):
            continue
        for split, s in ev["summary"]["splits"].items():
            key = (ev["env_id"], split)
            cur = chosen.get(key)
            rank = (s["episodes"], ev["mtime"])
            if cur is None or rank > (cur["summary"]["splits"][split]["episodes"], cur["mtime"]):
                chosen[key] = ev
    return chosen


def success_stats(s: dict) -> tuple[float, float, tuple[float, float], int]:
    """(rate, binomial s.e., Wilson 95% interval, episodes) of a summary entry; older results.json
    files without ``success_se``/``success_ci95`` get them from successes and episodes."""
    from bagbc.stats import binomial_se, wilson_interval

    n = int(s["episodes"])
    k = int(s.get("successes", round(s["success_once"] * n)))
    se = s.get("success_se")
    ci = s.get("success_ci95")
    return (s["success_once"], binomial_se(k, n) if se is None else se,
            tuple(wilson_interval(k, n)) if ci is None else tuple(ci), n)


def seed_groups(runs: list[dict]) -> list[list[dict]]:
    """Runs grouped by their config without the seed (run.json), in first-seen order."""
    from bagbc.train.config import TrainConfig, config_dict, with_defaults

    default = config_dict(TrainConfig())
    groups: dict[str, list[dict]] = {}
    for r in runs:  # a field missing from an older run.json had its default
        cfg = {k: v for k, v in with_defaults(r.get("config", {})).items()
               if k not in _NOT_IDENTITY | {"seed"} and not (k in default and v == default[k])}
        groups.setdefault(json.dumps(cfg, sort_keys=True, default=str), []).append(r)
    return list(groups.values())


def _plot_curves(runs: list[dict], out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
    for r in runs:
        m = r["metrics"]
        if not m:
            continue
        steps = [x["step"] for x in m]
        line, = ax[0].plot(steps, [x["loss"] for x in m], label=f"{r['name']} train")
        val = [(x["step"], x["val_loss"]) for x in m if "val_loss" in x]
        if val:
            ax[0].plot(*zip(*val), "--", color=line.get_color(), label=f"{r['name']} validation")
        ax[1].plot(steps, [x["lr"] for x in m], color=line.get_color(), label=r["name"])
    ax[0].set_yscale("log")
    ax[0].set_xlabel("gradient step")
    ax[0].set_ylabel("MSE on standardised actions")
    ax[0].set_title("training and validation loss")
    ax[1].set_xlabel("gradient step")
    ax[1].set_ylabel("learning rate")
    ax[1].set_title("learning-rate schedule")
    for a in ax:
        a.grid(alpha=0.3)
        if a.get_legend_handles_labels()[0]:  # runs without metrics (an assembly) draw nothing
            a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=110)
    plt.close(fig)
    files.append("curves.png")
    return files


def _plot_success(runs: list[dict], out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = []  # (run, env, split, object, success, n)
    for r in runs:
        for (env, split), ev in r["chosen"].items():
            for obj, o in ev["summary"]["splits"][split]["objects"].items():
                rows.append((r["name"], env, split, obj, o["success_once"], o["episodes"]))
    if not rows:
        return []
    labels = sorted({(env, split, obj) for _, env, split, obj, _, _ in rows})
    names = [r["name"] for r in runs if r["chosen"]]
    fig, ax = plt.subplots(figsize=(max(6, 1.2 * len(labels) * max(1, len(names)) / 2 + 3), 4.5))
    width = 0.8 / max(1, len(names))
    x = np.arange(len(labels))
    for i, name in enumerate(names):
        vals, errs = [], []
        for lab in labels:
            hit = [(s, n) for rn, env, sp, ob, s, n in rows if rn == name and (env, sp, ob) == lab]
            s, n = hit[0] if hit else (np.nan, 1)
            vals.append(s)
            errs.append(np.sqrt(s * (1 - s) / n) if hit else 0)  # binomial standard error
        ax.bar(x + i * width - 0.4 + width / 2, vals, width, yerr=errs, capsize=3, label=name)
    ax.set_xticks(x)
    ax.set_xticklabels([f"{obj}\n({split})" if split != "all" else obj for _, split, obj in labels], fontsize=8,
                       rotation=30 if len(labels) > 6 else 0)
    ax.set_ylabel("success rate (success once; ± binomial s.e.)")
    ax.set_ylim(0, 1)
    ax.set_title("success per object: training vs unseen")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "success.png", dpi=110)
    plt.close(fig)
    return ["success.png"]


def _spread_episodes(run: dict) -> list[dict]:
    """The episodes with a per-step spread of the run's chosen evaluations of more than one member."""
    seen, eps = [], []
    for ev in run["chosen"].values():
        if any(ev is e for e in seen) or ev.get("members", 1) < 2:
            continue
        seen.append(ev)
        eps += [e for e in ev.get("episodes", []) if isinstance(e.get("spread"), list) and e["spread"]]
    return eps


def _plot_spread(runs: list[dict], out: Path) -> list[str]:
    """Per run of more than one member: the members' spread over each episode's steps, successful
    episodes against failed ones (thin: each episode; thick: their mean at each step)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    for r in runs:
        eps = _spread_episodes(r)
        if not eps:
            continue
        fig, ax = plt.subplots(figsize=(7, 4.5))
        for ok, colour, label in ((True, "tab:green", "successful"), (False, "tab:red", "failed")):
            group = [e["spread"] for e in eps if bool(e["success_once"]) == ok]
            if not group:
                continue
            for sp in group:
                ax.plot(range(1, len(sp) + 1), sp, color=colour, alpha=max(0.05, min(0.4, 8 / len(group))), lw=0.8)
            longest = max(map(len, group))
            mean = [np.mean([sp[t] for sp in group if len(sp) > t]) for t in range(longest)]
            ax.plot(range(1, longest + 1), mean, color=colour, lw=2.5, label=f"{label} ({len(group)} ep., mean)")
        ax.set_xlabel("step of the episode")
        ax.set_ylabel("members' spread (norm of the action std, env units)")
        ax.set_title(f"{r['name']}: disagreement over time, successful vs failed episodes")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        name = f"spread-{r['name']}.png"
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        files.append(name)
    return files


def warning_lines(runs: list[dict]) -> list[str]:
    """Markdown: per run of more than one member, how well its spread predicts failure (AUROC)."""
    from bagbc.evaluate.warning import failure_warning

    lines = []
    for r in runs:
        eps = _spread_episodes(r)
        if not eps:
            continue
        w = failure_warning(eps)
        fmt = lambda v: "undefined" if v is None else f"{v:.3f}"  # noqa: E731
        lines.append(f"- **{r['name']}** ({w['failures']} failed of {w['episodes']} episodes): AUROC for failure of "
                     f"the episode's max spread {fmt(w['auroc_max_spread'])}, of its mean spread "
                     f"{fmt(w['auroc_mean_spread'])}; plot `spread-{r['name']}.png`.")
    return lines


def _fmt(s: dict) -> str:
    """A success rate with its binomial standard error, Wilson 95% interval and episode count."""
    p, se, (lo, hi), n = success_stats(s)
    return f"{p:.3f} ± {se:.3f} [{lo:.2f}, {hi:.2f}] ({n} ep.)"


def comparison_table(runs: list[dict]) -> str:
    """One row per run, or per group of runs that differ only by their seed (mean ± s.e. over seeds)."""
    varying = [(label, get) for label, get in KNOBS if len({str(get(r)) for r in runs}) > 1] or KNOBS[:3]
    cols = sorted({key for r in runs for key in r["chosen"]})
    head = ["#", "run"] + [l for l, _ in varying] + [f"{env} {split}".replace(" all", "") for env, split in cols]
    has_score = any("challenge_score" in ev["summary"] for r in runs for ev in r["chosen"].values())
    if has_score:
        head.append("score")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for i, group in enumerate(seed_groups(runs), 1):
        r = group[0]
        name = r["name"] if len(group) == 1 else " + ".join(g["name"] for g in group)
        cells = [str(i), name] + [str(get(r)) for _, get in varying]
        for key in cols:
            vals = [g["chosen"][key]["summary"]["splits"][key[1]] for g in group if key in g["chosen"]]
            if not vals:
                cells.append("–")
            elif len(vals) == 1:  # one run, or one seed of a group evaluated: no spread across seeds to give
                cells.append(_fmt(vals[0]) + ("" if len(group) == 1 else f" (1 of {len(group)} seeds evaluated)"))
            else:
                rates = np.array([v["success_once"] for v in vals])
                se = rates.std(ddof=1) / np.sqrt(len(rates)) if len(rates) > 1 else float("nan")
                cells.append(f"{rates.mean():.3f} ± {se:.3f} ({len(rates)} seeds)")
        if has_score:
            sc = [np.mean([ev["summary"]["challenge_score"] for ev in g["chosen"].values()
                           if "challenge_score" in ev["summary"]]) for g in group
                  if any("challenge_score" in ev["summary"] for ev in g["chosen"].values())]
            if not sc:
                cells.append("–")
            elif len(sc) == 1:
                cells.append(f"{sc[0]:.3f}")
            else:
                cells.append(f"{np.mean(sc):.3f} ± {np.std(sc, ddof=1) / np.sqrt(len(sc)):.3f} ({len(sc)} seeds)")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def score_lines(runs: list[dict]) -> list[str]:
    """Markdown: the challenge's score of the runs given, as one entry: the mean of train and test
    success over the challenge's tasks they were evaluated on (all four: drawers, doors, chairs,
    buckets, for the challenge's own figure), each task's rate over its runs as training seeds, with
    the interval of :func:`bagbc.stats.mean_of_rates`. A task whose runs are of more than one recipe
    has no single figure: the lines say so and leave the score out."""
    from bagbc.report.page import CHALLENGE_TASKS
    from bagbc.stats import mean_of_rates

    parts, covered, mixed = [], [], []
    for task in CHALLENGE_TASKS:
        evaluated = [r for r in runs if (task, "train") in r["chosen"] and (task, "test") in r["chosen"]]
        if not evaluated:
            continue
        groups = seed_groups(evaluated)
        if len(groups) > 1:
            mixed.append(f"{task} ({len(groups)} recipes: " + "; ".join(
                " + ".join(r["name"] for r in g) for g in groups) + ")")
            continue
        covered.append(f"{task} ({len(evaluated)} run{'s' if len(evaluated) > 1 else ''})")
        for split in ("train", "test"):
            stats = [success_stats(r["chosen"][(task, split)]["summary"]["splits"][split]) for r in evaluated]
            parts.append(([st[0] for st in stats], [st[3] for st in stats]))
    if mixed:
        return [f"No score: more than one recipe was evaluated on {', '.join(mixed)}; give one learner's runs "
                "per task (its training seeds) to score them."]
    if not parts:
        return []
    e = mean_of_rates(parts)
    what = ("the challenge's four-task score" if len(covered) == len(CHALLENGE_TASKS)
            else f"the score over {len(covered)} of the challenge's {len(CHALLENGE_TASKS)} tasks (the challenge's "
                 "own needs all four)")
    return [f"{what[0].upper() + what[1:]}, the mean of train and test success over {', '.join(covered)}: "
            f"**{e.value:.3f}** [{e.low:.3f}, {e.high:.3f}] (95%, {e.method})."]


def sources(runs: list[dict]) -> list[str]:
    """Which evaluation folder each figure comes from, with its episodes."""
    out = []
    for r in runs:
        for (env, split), ev in sorted(r["chosen"].items()):
            s = ev["summary"]["splits"][split]
            out.append(f"- {r['name']}, {env} {split}: `eval/{ev['source']}` ({s['episodes']} episodes = "
                       f"{ev['episodes_per_round']} x {len(ev['rounds'])} seed(s), {ev['max_steps']}-step limit)")
    return out


def _loaded_runs(cfg: ReportConfig) -> list[dict]:
    """The runs named, each once, with the evaluations the report takes from each."""
    if not cfg.runs:
        raise UserError("give at least one run folder")
    seen: dict = {}
    for p in cfg.runs:
        key = Path(p).expanduser().resolve()
        if key in seen:
            raise UserError(f"{p} is given twice (as {seen[key]}): a run would count as two seeds")
        seen[key] = p
    runs = [load_run(p) for p in cfg.runs]
    for r in runs:
        r["chosen"] = choose_evals(r, cfg.eval)
    if cfg.eval is not None and not any(r["chosen"] for r in runs):
        raise UserError(f"no evaluation folder matches --eval {cfg.eval!r}")
    return runs


def _per_object_lines(runs: list[dict]) -> list[str]:
    """Per run and evaluation, a table of each object's success, return and disagreement."""
    md = []
    for r in runs:
        seen = []
        for (env, split), ev in sorted(r["chosen"].items()):
            if any(ev is e for e in seen):
                continue
            seen.append(ev)
            splits = [sp for (e2, sp), ev2 in sorted(r["chosen"].items()) if ev2 is ev]
            md += [f"**{r['name']}** on {ev['env_id']} (`eval/{ev['source']}`: {ev['max_steps']}-step limit, "
                   f"{ev['members']} member(s), {ev['timing']['steps_per_s']:.1f} env steps/s):", "",
                   "| split | object | episodes | success once ± s.e. [95% CI] | success at end | return | ensemble disagreement |",
                   "|---|---|---|---|---|---|---|"]
            for split in splits:
                for obj, o in ev["summary"]["splits"][split]["objects"].items():
                    p, se, (lo, hi), n = success_stats(o)
                    md.append(f"| {split} | {obj} | {n} | {p:.3f} ± {se:.3f} [{lo:.2f}, {hi:.2f}] | "
                              f"{o['success_at_end']:.3f} | {o['return']:.1f} | {o['disagreement']:.4f} |")
            md.append("")
    return md


def _training_lines(runs: list[dict]) -> list[str]:
    md = []
    for r in runs:
        m = r["metrics"]
        if m:
            last = m[-1]
            val = f", validation loss {last['val_loss']:.4f}" if "val_loss" in last else ""
            md.append(f"- **{r['name']}**: {r['resolved']['members']} member(s) × {r['resolved']['steps']} steps, "
                      f"batch {r['resolved']['batch_size']}, {r['parameters_per_member']:,} parameters per member, "
                      f"final training loss {last['loss']:.4f}{val}, {last['samples_per_s']:.0f} samples/s on {r['device']}.")
    return md


def report(cfg: ReportConfig) -> Path:
    """OUT/report.md and its plots: the runs compared, per object, the warning, training."""
    from bagbc.files import write_text_atomic
    from bagbc.progress import console

    runs = _loaded_runs(cfg)
    out = Path(cfg.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot create {out}: {e.strerror}") from None
    plots = _plot_curves(runs, out) + _plot_success(runs, out) + _plot_spread(runs, out)
    md = [f"# {cfg.title}", ""]
    md += ["## Runs compared", "", comparison_table(runs), "",
           "Success is the share of evaluation episodes in which the task was solved at least once, "
           "± its binomial standard error, [the Wilson 95% interval], over all of the evaluation's episodes. "
           "Runs that differ only by their training seed share a row: mean ± standard error over the seeds. "
           "Evaluation seeds never appear in the training data (checked by `bagbc eval`).", "",
           "Each figure comes from the run's evaluation with the most episodes of that split (ties: the newest)"
           + (f", among those matching `{cfg.eval}`" if cfg.eval else "") + ":", "", *sources(runs), ""]
    score = score_lines(runs)
    if score:
        md += ["## Score", "", *score, ""]
    md += ["## Per object", "", *_per_object_lines(runs)]
    warn = warning_lines(runs)
    if warn:
        md += ["## Disagreement as a warning", "",
               "How well the members' spread predicts that an episode fails: the AUROC of each episode's "
               "maximum and mean spread (1: every failed episode spread more than every successful one; "
               "0.5: no signal; ties count one half).", "", *warn, ""]
    md += ["## Training", "", *_training_lines(runs), ""]
    for p in plots:
        md += [f"![{p}]({p})", ""]
    write_text_atomic(out / "report.md", "\n".join(md))
    print(comparison_table(runs))
    print("\n".join(sources(runs) + score))
    console.print(f"report -> {out / 'report.md'}")
    return out / "report.md"


COMMANDS = {"report": (ReportConfig, report)}
