"""``bagbc study``: run a declared study (``run CONFIG.yaml``) or write its tables and results page
from its record (``report DIR``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import tyro

from bagbc.errors import UserError
from bagbc.experiments.runner import PLAN_RATES
from bagbc.files import read_object, write_text_atomic


@dataclass
class StudyCommand:
    """Run a study declared in YAML (experiments/*.yaml), or report one from its record."""

    action: Annotated[Literal["run", "report", "headline"], tyro.conf.Positional]
    """run: execute the study's stages (finished ones reused); report: tables and page from a record;
    headline: the four tasks' table (README) from unseen-object study records."""
    target: Annotated[list[Path], tyro.conf.Positional]
    """run: the study's YAML config; report: the study's folder (holding study.json); headline:
    record folders (e.g. results/cabinets results/mobile)."""
    out: Path | None = None
    """run: the study's folder (default: studies/<name>, outside git: demonstrations, datasets and
    runs are regenerated, only tables and headline weights are shipped under results/)."""
    record: Path | None = None
    """run: a record folder under results/ (e.g. results/bagging) that keeps every finished training
    seed's episodes: those are taken from it as they are, and it is rewritten after each seed, so a
    study longer than one sitting accumulates there even when --out is lost in between."""
    arms: list[str] = field(default_factory=list)
    """run: only these arms this time (a selection: its candidates), with their pools, e.g. --arms
    bagF1 bagF3 (a pool already trained: evaluations only); the rest waits for a later run. --plan
    then costs only them. Default: every arm."""
    table_only: bool = False
    """run: start nothing; tabulate the training seeds whose stages have all finished."""
    page: Path | None = None
    """report: where the results page goes (default: the study folder's table.md), e.g.
    docs/results/bagging.md."""
    retabulate: bool = False
    """report: first compute the record's tables again from the episodes it keeps, by this
    version's statistics, and rewrite its study.json (after bagbc.stats changed)."""
    plan: bool = False
    """run: start nothing; print what the study costs (members, episodes, hours at the rates below)
    and, with --record, what is left of it (what the record lacks, less the runs --out has trained)."""
    member_minutes: float | None = None
    """--plan: minutes to train one member at 2500 steps x 128 (scaled by each pool's steps x
    batch). Default: measured from the study's own stage times (--record, --out) where they have
    them, each pool its own, else 4.5 (cpu-small on 2 CPU cores)."""
    episode_seconds: float | None = None
    """--plan: seconds per evaluation episode in one env. Default: measured from the study's own
    stage times where they have them, each task its own, else 5.2 (a cabinet episode on 2 CPU cores)."""


def study(cfg: StudyCommand) -> Path:
    from bagbc.experiments.config import load_study
    from bagbc.experiments.runner import load_record, run_study
    from bagbc.progress import console
    from bagbc.report.page import study_page

    if cfg.action == "headline":
        from bagbc.report.page import headline

        print(headline([_record(p) for p in cfg.target]))
        return cfg.target[0]
    if len(cfg.target) != 1:
        raise UserError(f"`bagbc study {cfg.action}` takes one {'config' if cfg.action == 'run' else 'folder'}")
    target = cfg.target[0]
    if cfg.action == "run":
        if cfg.page is not None or cfg.retabulate:
            raise UserError("--page and --retabulate belong to `bagbc study report`")
        sc = load_study(target)
        only = sc.only(cfg.arms)
        if only is not None and cfg.table_only:
            raise UserError("--arms chooses what a run starts; --table-only starts nothing")
        if cfg.plan:
            _print_plan(cfg, sc, only)
            return target
        out = cfg.out or Path("studies") / sc.name
        rec = f" --record {cfg.record}" if cfg.record is not None else ""
        record = run_study(sc, out, dry=cfg.table_only, command=f"bagbc study run {target} --out {out}{rec}",
                           record=cfg.record, only=only)
    else:
        if cfg.table_only or cfg.out is not None or cfg.record is not None or cfg.arms:
            raise UserError("--table-only, --out, --record and --arms belong to `bagbc study run`")
        out = Path(target)
        legacy = _record(out) if not (out / "study-config.json").exists() else None
        if legacy is not None:
            from bagbc.report.page import is_unseen_record, unseen_page

            if not is_unseen_record(legacy):
                raise UserError(f"{out} holds no study-config.json: run `bagbc study run` first, or give a study's record folder")
            page = cfg.page or out / "table.md"
            write_text_atomic(page, unseen_page(legacy, out.name))
            console.print(f"page -> {page}")
            return out
        sc, record = load_record(out)
        if cfg.retabulate:
            record = _retabulated(sc, record, out)
    text = study_page(record)
    page = cfg.page or out / "table.md"
    write_text_atomic(page, text)
    p = record.get("primary")
    console.print(f"primary endpoint: {p['arm']} - {p['reference']} on {p['task']} {p['split']}: {p['value']:+.3f} "
                  f"[{p['ci95'][0]:+.3f}, {p['ci95'][1]:+.3f}]" if p else "primary endpoint: not finished yet")
    console.print(f"page -> {page}")
    return out


def _print_plan(cfg: StudyCommand, sc, only) -> None:
    """--plan: what the study (its --arms) costs, and with --record what is left of it."""
    from bagbc.experiments.runner import plan
    from bagbc.progress import console

    def say(what: str, c: dict) -> None:
        console.print(f"{what}: {c['members']} members to train ({c['train_hours']:.1f} h), {c['episodes']} episodes "
                      f"to evaluate ({c['eval_hours']:.1f} h): {c['hours']:.1f} h in all")

    out = cfg.out or Path("studies") / sc.name
    logs = [Path(f) / "timings.jsonl" for f in (cfg.record, out) if f is not None]
    whole = plan(sc, cfg.member_minutes, cfg.episode_seconds, only=only, logs=logs)
    say(sc.name + (f" ({', '.join(cfg.arms)})" if only else ""), whole)
    left = None
    if cfg.record is not None:
        left = plan(sc, cfg.member_minutes, cfg.episode_seconds, record=cfg.record, out=out, only=only)
        say("left", left)
    console.print("rates: " + _rates_line(cfg, whole))
    for name, by in (left or whole)["winners"].items():
        console.print(f"{name}: " + "; ".join(
            f"{entry} {'chosen' if known else 'not chosen yet, costed as if'} {w}{'' if known else ' wins'}"
            for entry, (w, known) in by.items()))


def _rates_line(cfg: StudyCommand, c: dict) -> str:
    """Which rates a plan was made at: given, the study's own stage times, or the defaults."""
    m, e = c["measured"]["member_minutes"], c["measured"]["episode_seconds"]
    train = (f"{cfg.member_minutes:g} min a member (given)" if cfg.member_minutes is not None else
             "a member at 2500 x 128 steps, measured (min): " + ", ".join(f"{p} {v:.1f}" for p, v in sorted(m.items())) if m else
             f"{PLAN_RATES['member_minutes']:g} min a member (default; --member-minutes)")
    evals = (f"{cfg.episode_seconds:g} s an episode (given)" if cfg.episode_seconds is not None else
             "an episode, measured (s): " + ", ".join(f"{t} {v:.1f}" for t, v in sorted(e.items())) if e else
             f"{PLAN_RATES['episode_seconds']:g} s an episode (default; --episode-seconds)")
    return f"{train}; {evals}"


def _retabulated(sc, record: dict, out: Path) -> dict:
    """--retabulate: the record's tables from its episodes, written back to its study.json with
    what recomputed them (the command, this code's commit, the date) beside the run's provenance."""
    from bagbc.experiments.runner import provenance
    from bagbc.experiments.tables import retabulate
    from bagbc.files import write_json_atomic
    from bagbc.progress import console

    try:
        new = retabulate(sc, record)
    except ValueError as e:
        raise UserError(f"{out}: {e}; only a record written by `bagbc study run --record` can be retabulated") from None
    changed = [k for k in ("tasks", "primary", "secondary") if new[k] != record.get(k)]
    if changed or "retabulated" not in record:
        p = provenance(f"bagbc study report {out} --retabulate")
        new["retabulated"] = {k: p[k] for k in ("command", "commit", "date")}
    write_json_atomic(out / "study.json", new, compact=True)
    console.print(f"retabulated {out / 'study.json'}: " + (", ".join(changed) + " changed" if changed else "unchanged"))
    return new


def _record(folder: Path) -> dict:
    return read_object(Path(folder) / "study.json", "give a study's record folder")


COMMANDS = {"study": (StudyCommand, study)}
