"""Training checkpoints: the model (see bagbc.model.io) plus what exact resumption needs.

    RUN/checkpoints/step_000500/model/{model.safetensors, model.json}
                               /trainer.pt   optimiser, scheduler, RNG states, step
    RUN/checkpoints/latest      name of the newest complete checkpoint

A checkpoint is written under a temporary name and renamed; ``latest`` is replaced atomically
only after that, so a run killed at any moment resumes from a complete checkpoint.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import torch

from bagbc.errors import UserError

from bagbc.model.io import load_model, save_model


def save_checkpoint(run: Path, step: int, model, optimizer, scheduler, meta: dict, keep: int = 2) -> Path:
    ckdir = Path(run) / "checkpoints"
    ckdir.mkdir(parents=True, exist_ok=True)
    name = f"step_{step:07d}"
    tmp = ckdir / f".{name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    save_model(model, tmp / "model", {**meta, "step": step})
    state = {
        "step": step,
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict() if scheduler is not None else None,
        "rng_cpu": torch.get_rng_state(),
        "rng_cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
    }
    torch.save(state, tmp / "trainer.pt")
    final = ckdir / name
    shutil.rmtree(final, ignore_errors=True)
    os.replace(tmp, final)
    latest_tmp = ckdir / ".latest.tmp"
    latest_tmp.write_text(name)
    os.replace(latest_tmp, ckdir / "latest")
    # keep the newest few
    old = sorted(p for p in ckdir.iterdir() if p.is_dir() and p.name.startswith("step_"))
    for p in old[:-keep]:
        shutil.rmtree(p, ignore_errors=True)
    return final


def _complete(p: Path) -> bool:
    return (p / "trainer.pt").exists() and (p / "model" / "model.safetensors").exists()


def latest_checkpoint(run: Path) -> Path | None:
    """The checkpoint ``latest`` names; where that pointer is lost or names an incomplete one, the
    newest complete checkpoint (a run killed between writing a checkpoint and its pointer)."""
    ckdir = Path(run) / "checkpoints"
    latest = ckdir / "latest"
    try:
        p = ckdir / latest.read_text().strip()
        if _complete(p):
            return p
    except OSError:
        pass
    found = sorted(p for p in ckdir.glob("step_*") if p.is_dir() and _complete(p)) if ckdir.is_dir() else []
    if found:
        from bagbc.progress import console

        console.print(f"{latest} is missing or names no complete checkpoint: using the newest complete one, "
                      f"{found[-1].name}")
        return found[-1]
    return None


def load_checkpoint(ck: Path, device) -> tuple:
    model, meta = load_model(ck / "model", device)
    try:
        state = torch.load(ck / "trainer.pt", map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001 - a truncated or foreign file, whatever torch makes of it
        raise UserError(f"{ck / 'trainer.pt'} cannot be loaded ({type(e).__name__}): the checkpoint is damaged; "
                        "delete it to resume from the one before, or train again with --overwrite") from None
    if not isinstance(state, dict):
        raise UserError(f"{ck / 'trainer.pt'} holds no trainer state: the checkpoint is damaged")
    return model, meta, state
