"""Weights & Biases beside TensorBoard: ``bagbc train --wandb PROJECT`` (the extra ``bagbc[wandb]``).

The W&B run gets the run's config (run.json's ``config``, with the preset's values resolved under
``resolved``) and every row of metrics.jsonl at its training step (loss, val_loss, lr,
samples_per_s, eval_success...), the scalars TensorBoard gets. Its id is kept in
``RUN/wandb-run.json``, so ``--resume RUN`` continues the same W&B run (offline, W&B keeps the
resumption as a second local run of that id); W&B's own files go to
``RUN/wandb/`` (``$WANDB_DIR/wandb/`` where that is set). With ``--ray`` only the driver logs: the
merged metrics, once the workers are done (the workers never start a W&B run).
"""

from __future__ import annotations

import importlib.util
import json
import os
from pathlib import Path

from bagbc.errors import UserError

#: The file in a run folder that holds its W&B run's id.
ID_FILE = "wandb-run.json"

INSTALL = "pip install 'bagbc[wandb]'"


def check_wandb(cfg) -> None:
    """The W&B options of ``cfg`` (a run's :class:`~bagbc.train.config.LogConfig`), refused before anything is read or written."""
    if cfg.wandb is None:
        companions = [f"--{n.replace('_', '-')}" for n in ("wandb_entity", "wandb_name", "wandb_mode")
                      if getattr(cfg, n) is not None]
        if companions:
            raise UserError(f"{', '.join(companions)} without --wandb PROJECT: give the W&B project too")
        return
    if not cfg.wandb.strip():
        raise UserError("--wandb needs a project name (e.g. --wandb bagbc)")
    if importlib.util.find_spec("wandb") is None:
        raise UserError(f"--wandb needs the wandb package, which is not installed: {INSTALL}")


def _read_id(run: Path) -> str | None:
    try:
        return str(json.loads((run / ID_FILE).read_text())["id"])
    except FileNotFoundError:
        return None
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as e:
        raise UserError(f"{run / ID_FILE} is unreadable ({type(e).__name__}); delete it to log to a new "
                        "W&B run") from None


class WandbLog:
    """One W&B run, continued from its id on --resume; rows go to it at their training step."""

    def __init__(self, cfg, run: Path, config: dict, resuming: bool):
        """``cfg``: the run's :class:`~bagbc.train.config.LogConfig`."""
        try:
            import wandb
            from wandb.errors import Error as WandbError
        except ImportError as e:  # installed, but broken (a dependency missing or of another version)
            raise UserError(f"--wandb: the wandb package does not import ({e}); reinstall it: {INSTALL}") from None
        run_id = _read_id(run) if resuming else None
        if run_id is None:
            from wandb.sdk.lib.runid import generate_id

            run_id = generate_id()
            # before W&B starts: a run killed at any point after this resumes into the same W&B run
            tmp = run / f".{ID_FILE}.tmp"
            tmp.write_text(json.dumps({"id": run_id, "project": cfg.wandb, "entity": cfg.wandb_entity}, indent=1))
            os.replace(tmp, run / ID_FILE)
        try:
            self.run = wandb.init(
                project=cfg.wandb, entity=cfg.wandb_entity, name=cfg.wandb_name or run.resolve().name,
                id=run_id, resume="allow" if resuming else None, mode=cfg.wandb_mode,
                dir=None if os.environ.get("WANDB_DIR") else str(run),
                # the console is bagbc's progress display; W&B's copy of it would be a log of redraws
                settings=wandb.Settings(console="off"),
            )
            self.run.config.update(config, allow_val_change=True)
        except WandbError as e:
            raise UserError(f"W&B did not start ({e}); `wandb login`, or --wandb-mode offline to log locally "
                            "(wandb sync uploads it later)") from None
        # a resumed online run has its history up to the killed attempt's last row: the rows
        # from the checkpoint up to there are not logged twice (W&B refuses steps that go back)
        self.first = int(self.run.step)

    def write(self, row: dict) -> None:
        if row["step"] < self.first:
            return
        self.run.log({k: v for k, v in row.items() if k not in ("step", "time")}, step=row["step"])

    def finish(self, ok: bool) -> None:
        """``ok``: the run got to its end (else W&B shows it failed)."""
        self.run.finish(exit_code=0 if ok else 1)
