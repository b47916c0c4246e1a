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


def latest_checkpoint(run: Path) -> Path | None:
    latest = Path(run) / "checkpoints" / "latest"
    if not latest.exists():
        return None
    p = latest.parent / latest.read_text().strip()
    return p if (p / "trainer.pt").exists() else None


def load_checkpoint(ck: Path, device) -> tuple:
    model, meta = load_model(ck / "model", device)
    state = torch.load(ck / "trainer.pt", map_location="cpu", weights_only=False)
    return model, meta, state
