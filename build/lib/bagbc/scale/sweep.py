"""``bagbc sweep GRID``: a grid over training settings, each cell trained and evaluated (on Ray
workers with ``--ray``, else one after another), then one report over all cells.

A grid file (YAML)::

    name: ensemble-table2
    base:                     # TrainConfig fields shared by every cell
      preset: cpu-small
      steps: 2000
    grid:                     # every combination of these; dotted names reach nested fields
      batch_size: [128, 256, 512, 1024]
      model.head_dropout: [0.0, 0.15]
    exclude:                  # optional: combinations left out (each a partial cell)
      - {batch_size: 128, model.head_dropout: 0.15}
    eval: {episodes: 50, seeds: [0, 1], split: all}

Instead of ``grid``, ``cells`` lists the cells one by one (a paper's rows), each a mapping of
fields (dotted names too) set over ``base``; ``label`` names a cell (default: its fields). The
eval mapping's ``episodes`` counts episodes per seed and split; ``episodes_per_object`` instead
counts per training object of the task (the super-convergence paper's "10 trials per environment").

Ready-made grids (``bagbc sweep ensemble-table2`` etc.) live in bagbc/scale/grids. A cell is
identified by all of its settings: one whose run (same settings, per its run.json) and results
(same evaluation settings) exist is skipped, so a re-run finishes what is missing; one whose
settings changed (``--steps 30`` after 20) is retrained. ``--dry-run`` checks every cell as the
real run does. Each cell is a run folder
OUT/<cell>, its log OUT/<cell>.log.
"""

from __future__ import annotations

import itertools
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import tyro

from bagbc.errors import UserError
from bagbc.safety import safe_component

GRIDS = Path(__file__).resolve().parent / "grids"

#: Former names of the ready-made grids (accepted for one release, with a note).
GRID_ALIASES = {"seed000-table2": "ensemble-table2", "seed000-table3": "ensemble-table3",
                "seed001-table1": "superconvergence-table1"}


@dataclass
class SweepConfig:
    """Train and evaluate every cell of a grid of settings, then report them side by side."""

    grid: Annotated[str, tyro.conf.Positional]
    """A grid YAML file, or the name of a ready-made one: ensemble-table2, ensemble-table3, superconvergence-table1."""
    data: Annotated[list[Path], tyro.conf.UseAppendAction] = field(default_factory=list)
    """Dataset(s) for every cell (replace the grid's base.data)."""
    out: Path | None = None
    """Sweep folder (default: sweeps/<grid name>)."""
    ray: str | None = None
    """Run the cells as Ray tasks: 'local' or a cluster address."""
    steps: int | None = None
    """Replace the grid's base steps (cells that set their own steps keep them)."""
    episodes: int | None = None
    """Override the evaluation episodes per seed (and per split). The ready-made grids default to
    their paper's count: ensemble-table2/-table3 200 episodes per cell on the training objects (the
    ensemble paper §3.3), superconvergence-table1 10 per training object (the super-convergence
    paper Table 1). On a 2-core CPU a cabinet episode takes several seconds, so a ready-made
    grid's evaluations alone take hours: pass --episodes for a smaller look."""
    dry_run: bool = False
    """Print the cells and exit."""


def load_grid(name: str) -> dict:
    import yaml

    path = Path(name)
    if not path.exists() and name in GRID_ALIASES:
        import sys

        print(f"bagbc: note: grid '{name}' is now '{GRID_ALIASES[name]}'; the old name goes in the next release",
              file=sys.stderr)
        name = GRID_ALIASES[name]
    if not path.exists():
        path = GRIDS / f"{name}.yaml"
    if not path.exists():
        known = ", ".join(sorted(p.stem for p in GRIDS.glob("*.yaml")))
        raise UserError(f"no grid file {name!r}; ready-made grids: {known}")
    try:
        grid = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise UserError(f"{path} is not valid YAML: {problem}{where}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise UserError(f"cannot read grid file {path}: {e}") from None
    if not isinstance(grid, dict) or ("grid" in grid) == ("cells" in grid):
        raise UserError(f"{path}: a grid file needs a 'grid' mapping or a 'cells' list, one of them "
                        "(and optionally 'base', 'exclude', 'eval', 'name')")
    if "grid" in grid and not isinstance(grid["grid"], dict):
        raise UserError(f"{path}: 'grid' must be a mapping of field -> values")
    if "cells" in grid and not isinstance(grid["cells"], list):
        raise UserError(f"{path}: 'cells' must be a list of mappings")
    unknown = sorted(set(grid) - {"name", "base", "grid", "cells", "exclude", "eval"})
    if unknown:
        raise UserError(f"{path}: unknown top-level key(s) {', '.join(unknown)}; a grid file has name, base, "
                        "grid or cells, exclude, eval")
    for key in ("base", "eval"):
        if not isinstance(grid.get(key, {}), dict):
            raise UserError(f"{path}: '{key}' must be a mapping")
    grid.setdefault("name", path.stem)
    return grid


def _set(d: dict, dotted: str, value) -> None:
    keys = dotted.split(".")
    for k in keys[:-1]:
        d = d.setdefault(k, {})
    d[keys[-1]] = value


def _listed_cells(grid: dict) -> list[tuple[str, dict]]:
    """A grid's explicit ``cells`` list: each a mapping of fields over ``base``."""
    out = []
    for i, cell in enumerate(grid["cells"]):
        if not isinstance(cell, dict):
            raise UserError(f"grid cell {i + 1} is not a mapping of fields: {cell!r}")
        cell = dict(cell)
        label = cell.pop("label", None)
        cfg = json.loads(json.dumps(grid.get("base", {})))
        for k, v in cell.items():
            _set(cfg, k, v)
        label = label or "-".join(f"{k.split('.')[-1]}={v}" for k, v in cell.items()) or "base"
        out.append((safe_component(str(label).replace("/", "_"), "a cell label"), cfg))
    return out


def _excluded(combo: dict, exclude: list[dict]) -> bool:
    return any(all(combo.get(k) == v for k, v in ex.items()) for ex in exclude)


def cells(grid: dict) -> list[tuple[str, dict]]:
    if "cells" in grid:
        return _listed_cells(grid)
    exclude = grid.get("exclude") or []
    names = list(grid["grid"])
    values = [v if isinstance(v, list) else [v] for v in grid["grid"].values()]
    out = []
    for combo in itertools.product(*values):
        if _excluded(dict(zip(names, combo)), exclude):
            continue
        cfg = json.loads(json.dumps(grid.get("base", {})))
        parts = []
        for k, v in zip(names, combo):
            if isinstance(v, dict):  # one value that sets several fields at once
                for kk, vv in v.items():
                    _set(cfg, kk, vv)
                parts.append("-".join(str(x) for x in v.values()))
            else:
                _set(cfg, k, v)
                parts.append(f"{k.split('.')[-1]}={v}")
        out.append(("-".join(parts).replace("/", "_"), cfg))
    return out


def cell_config(d: dict, out: Path):
    """A grid cell's TrainConfig, trained into ``out`` (a field TrainConfig does not know is a UserError)."""
    from bagbc.train.config import config_from_dict

    return config_from_dict(d, strict=True, out=out, overwrite=True)


EVAL_KEYS = {"episodes", "episodes_per_object", "seeds", "split", "max_steps", "until_success"}


def eval_config(eval_cfg: dict, run: Path, task: str | None, objects: int = 1):
    """The EvalConfig of a grid's ``eval`` mapping (unknown keys and invalid values are UserErrors);
    ``episodes_per_object`` is multiplied by ``objects``, the task's number of training objects."""
    from bagbc.evaluate.evaluate import EvalConfig, check_args

    unknown = sorted(set(eval_cfg) - EVAL_KEYS)
    if unknown:
        raise UserError(f"eval has unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(EVAL_KEYS))}")
    split = eval_cfg.get("split", "all")
    if split not in ("train", "val", "test", "all"):
        raise UserError(f"eval split must be train, val, test or all, not {split!r}")
    try:
        seeds = eval_cfg.get("seeds", [0])
        episodes = int(eval_cfg.get("episodes", 20))
        if eval_cfg.get("episodes_per_object"):
            episodes = int(eval_cfg["episodes_per_object"]) * max(1, objects)
        cfg = EvalConfig(model=run, env=task, split=split, episodes=episodes,
                         seeds=[int(x) for x in (seeds if isinstance(seeds, list) else [seeds])],
                         max_steps=None if eval_cfg.get("max_steps") is None else int(eval_cfg["max_steps"]),
                         until_success=bool(eval_cfg.get("until_success", True)))
    except (TypeError, ValueError) as e:
        raise UserError(f"eval has an invalid value ({e})") from None
    check_args(cfg)
    return cfg


def check_cell(label: str, cfg_dict: dict, eval_cfg: dict, out: Path) -> None:
    """Everything about a cell that the real run would reject, without training it: its fields,
    their values and the preset, and the evaluation settings; the error names the cell."""
    from bagbc.train.config import check_arguments, effective_settings

    try:
        cfg = cell_config(cfg_dict, out / label)
        check_arguments(cfg)
        effective_settings(cfg)
        for name in ("pn_hidden", "embed_dim"):
            v = getattr(cfg.model, name)
            if v is not None and (v < 2 or v % 2):
                raise UserError(f"model.{name} must be even and at least 2, not {v}")
        eval_config(eval_cfg, out / label, None)
    except UserError as e:
        raise UserError(f"cell {label}: {e}") from None


def run_cell(label: str, cfg_dict: dict, eval_cfg: dict, cell_dir: str) -> dict:
    """Train (unless a run with exactly these settings is done) and evaluate (unless done) one cell;
    runs in a Ray task or inline. A cell whose folder holds a run of other settings is retrained."""
    from bagbc.logs import output_to_log
    from bagbc.model.io import load_model
    from bagbc.stages import evaluate_unless_done, train_unless_done

    run = Path(cell_dir)  # the cell's run folder; its log sits beside it (a fresh run replaces the folder)
    run.parent.mkdir(parents=True, exist_ok=True)
    try:
        with output_to_log(run.with_name(run.name + ".log")):
            train_unless_done(cell_config(cfg_dict, run))
            _, meta = load_model(run)
            results = {}
            for task in meta["tasks"]:
                objects = len(meta.get("objects", {}).get(task) or [])
                res = evaluate_unless_done(eval_config(eval_cfg, run, task, objects))
                results[task] = res["summary"]
            return {"label": label, "run": str(run), "summary": results}
    except UserError as e:
        raise UserError(f"cell {label}: {e}") from None


def sweep(cfg: SweepConfig) -> Path:
    from bagbc.progress import console, progress
    from bagbc.report.report import ReportConfig, report

    grid = load_grid(cfg.grid)
    if cfg.data:
        grid.setdefault("base", {})["data"] = [str(p) for p in cfg.data]
    if cfg.steps is not None:
        grid.setdefault("base", {})["steps"] = cfg.steps
    eval_cfg = dict(grid.get("eval", {}))
    if cfg.episodes is not None:
        eval_cfg["episodes"] = cfg.episodes
        eval_cfg.pop("episodes_per_object", None)
    todo = cells(grid)
    labels = [label for label, _ in todo]
    dup = sorted({x for x in labels if labels.count(x) > 1})
    if dup:
        raise UserError(f"two grid cells have the same name {dup[0]!r}; give their values distinct names")
    out = Path(cfg.out or Path("sweeps") / grid["name"])
    for label, c in todo:  # every cell, as the real run would check it (the dry run too)
        check_cell(label, c, eval_cfg, out)
    if cfg.dry_run:
        for label, c in todo:
            print(label, json.dumps(c))
        print(f"{len(todo)} cells valid")
        return Path(".")
    if not grid.get("base", {}).get("data"):
        raise UserError("the grid has no datasets: give --data (or base.data in the grid file)")
    from bagbc.train.data import open_datasets

    open_datasets([Path(p) for p in grid["base"]["data"]])  # fail early on bad datasets
    out.mkdir(parents=True, exist_ok=True)
    (out / "grid.json").write_text(json.dumps(grid, indent=1))
    t0 = time.time()
    results = []
    with progress() as bar:
        task = bar.add_task(f"sweep {grid['name']}", total=len(todo), info="")
        if cfg.ray is not None:
            from bagbc.scale.cluster import ray_init, wait_all

            ray = ray_init(cfg.ray)
            remote = ray.remote(max_retries=2, num_cpus=1)(run_cell)
            refs = [remote.remote(label, c, eval_cfg, str(out / label)) for label, c in todo]

            def finished(result: dict) -> None:
                results.append(result)
                bar.advance(task)

            wait_all(ray, refs, on_result=finished, failure="a sweep cell failed",
                     hint=f" (see the cell's .log under {out})")
        else:
            for label, c in todo:
                results.append(run_cell(label, c, eval_cfg, str(out / label)))
                bar.advance(task)
    order = {label: i for i, (label, _) in enumerate(todo)}
    results.sort(key=lambda r: order[r["label"]])
    (out / "results.json").write_text(json.dumps(results, indent=1))
    report(ReportConfig(runs=[Path(r["run"]) for r in results], out=out / "report", title=f"sweep {grid['name']}"))
    console.print(f"{len(results)} cells in {time.time() - t0:.0f} s -> {out / 'report' / 'report.md'}")
    return out


COMMANDS = {"sweep": (SweepConfig, sweep)}
