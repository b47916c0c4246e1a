"""``bagbc study``: run a declared study (``run CONFIG.yaml``) or write its tables and results page
from its record (``report DIR``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import tyro

from bagbc.errors import UserError


@dataclass
class StudyCommand:
    """Run a study declared in YAML (experiments/*.yaml), or report one from its record."""

    action: Annotated[Literal["run", "report"], tyro.conf.Positional]
    """run: execute the study's stages (finished ones reused); report: tables and page from a record."""
    target: Annotated[Path, tyro.conf.Positional]
    """run: the study's YAML config; report: the study's folder (holding study.json)."""
    out: Path | None = None
    """run: the study's folder (default: studies/<name>, outside git: demonstrations, datasets and
    runs are regenerated, only tables and headline weights are shipped under results/)."""
    table_only: bool = False
    """run: start nothing; tabulate the training seeds whose stages have all finished."""
    page: Path | None = None
    """report: also write the results page here (e.g. docs/results/bagging.md)."""
    plan: bool = False
    """run: start nothing; print what the study costs (members, episodes, hours at the rates below)."""
    member_minutes: float = 7.0
    """--plan: minutes to train one member (cpu-small, 2500 steps x 128 on 2 CPU cores: 6.5-8.8)."""
    episode_seconds: float = 6.5
    """--plan: seconds per evaluation episode (cabinets on 2 CPU cores: about 6.5)."""


def study(cfg: StudyCommand) -> Path:
    from bagbc.experiments.config import load_study
    from bagbc.experiments.runner import load_record, run_study
    from bagbc.progress import console
    from bagbc.report.page import study_page

    if cfg.action == "run":
        if cfg.page is not None:
            raise UserError("--page belongs to `bagbc study report`")
        sc = load_study(cfg.target)
        if cfg.plan:
            from bagbc.experiments.runner import plan

            c = plan(sc, cfg.member_minutes, cfg.episode_seconds)
            console.print(f"{sc.name}: {c['members']} members to train ({c['train_hours']:.1f} h at "
                          f"{c['member_minutes']:g} min each), {c['episodes']} episodes to evaluate "
                          f"({c['eval_hours']:.1f} h at {c['episode_seconds']:g} s each): {c['hours']:.1f} h in all")
            return Path(cfg.target)
        out = cfg.out or Path("studies") / sc.name
        record = run_study(sc, out, dry=cfg.table_only, command=f"bagbc study run {cfg.target} --out {out}")
    else:
        if cfg.table_only or cfg.out is not None:
            raise UserError("--table-only and --out belong to `bagbc study run`")
        out = Path(cfg.target)
        _, record = load_record(out)
    text = study_page(record)
    _write(out / "table.md", text)
    if cfg.page is not None:
        _write(cfg.page, text)
    p = record.get("primary")
    console.print(f"primary endpoint: {p['arm']} - {p['reference']} on {p['task']} {p['split']}: {p['value']:+.3f} "
                  f"[{p['ci95'][0]:+.3f}, {p['ci95'][1]:+.3f}]" if p else "primary endpoint: not finished yet")
    console.print(f"tables -> {out / 'table.md'}" + (f"; page -> {cfg.page}" if cfg.page else ""))
    return out


def _write(path: Path, text: str) -> None:
    import os

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as e:
        raise UserError(f"cannot write {path}: {e.strerror}") from None


COMMANDS = {"study": (StudyCommand, study)}
