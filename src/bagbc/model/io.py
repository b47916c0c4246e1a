"""Saving and loading models: safetensors weights + a JSON description (LeRobot's split).

A model folder holds ``model.safetensors`` and ``model.json``; the JSON has the model config and
everything evaluation needs to observe the env exactly as the data was made (env ids, control
mode, cameras, point budget, groups, state layout), taken from the training datasets' manifests.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import torch

from bagbc.errors import UserError
from bagbc.files import field, read_object
from bagbc.model.base import StackedModel
from bagbc.model.config import ModelConfig

WEIGHTS = "model.safetensors"
META = "model.json"
#: What to do about a damaged model folder.
DAMAGED = "the model folder is damaged: copy it again or train it again"


def save_model(model: StackedModel, folder: Path, meta: dict) -> Path:
    """Write atomically: into ``folder.tmp`` first, then rename."""
    from safetensors.torch import save_file

    folder = Path(folder)
    tmp = folder.with_name(folder.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    save_file({k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}, str(tmp / WEIGHTS))
    (tmp / META).write_text(json.dumps({"model_config": model.cfg.to_dict(), **meta}, indent=1))
    if folder.exists():
        old = folder.with_name(folder.name + ".old")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(folder, old)
        os.replace(tmp, folder)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, folder)
    return folder


def find_model_folder(path: Path) -> Path:
    """A model folder, a checkpoint folder, or a run folder (its final model, else its latest checkpoint)."""
    path = Path(path)
    if (path / WEIGHTS).exists():
        return path
    if (path / "model" / WEIGHTS).exists():
        return path / "model"
    latest = path / "checkpoints" / "latest"
    if latest.exists():
        cand = path / "checkpoints" / latest.read_text().strip() / "model"
        if (cand / WEIGHTS).exists():
            return cand
    if (path / "model").exists() and (path / "model" / WEIGHTS).exists():
        return path / "model"
    raise UserError(f"{path} holds no bagbc model (no {WEIGHTS} in it, in model/, or in a checkpoint)")


def weights_hash(folder: Path) -> str:
    """The sha256 of a model folder's weights file: the identity of what an evaluation measured."""
    h = hashlib.sha256()
    with open(Path(folder) / WEIGHTS, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def eval_home(folder: Path) -> Path:
    """Where the evaluations of the model in ``folder`` live by default: never inside something that
    is replaced or rotated (a model folder is replaced when saved again, a checkpoint is rotated).
    RUN/model -> RUN/eval; RUN/checkpoints/step_N/model -> RUN/eval/step_N; RUN/best -> RUN/eval/best;
    a model folder on its own -> FOLDER/eval."""
    folder = Path(folder)
    if folder.parent.name.startswith("step_") and folder.parent.parent.name == "checkpoints":
        return folder.parent.parent.parent / "eval" / folder.parent.name
    if folder.name == "model":
        return folder.parent / "eval"
    if (folder.parent / "run.json").exists():
        return folder.parent / "eval" / folder.name
    return folder / "eval"


def read_meta(folder: Path) -> dict:
    """A model folder's model.json, checked to be a JSON object."""
    return read_object(Path(folder) / META, DAMAGED)


@dataclass(frozen=True)
class ModelFolder:
    """A model on disk, found once: its folder, its description (model.json) and the sha256 of its
    weights file, the identity an evaluation records of what it measured."""

    path: Path
    meta: dict
    sha256: str

    @property
    def eval_home(self) -> Path:
        """Where this model's evaluations live by default (:func:`eval_home`)."""
        return eval_home(self.path)


def open_model(path: Path) -> ModelFolder:
    """The model at ``path`` (see :func:`find_model_folder`), its description read and weights hashed,
    without loading it."""
    folder = find_model_folder(path)
    return ModelFolder(folder, read_meta(folder), weights_hash(folder))


def load_model(path: Path, device: str | torch.device = "cpu") -> tuple[StackedModel, dict]:
    """The model (of the family its config names) and its meta."""
    model, found = load_model_folder(path, device)
    return model, found.meta


def load_model_folder(path: Path, device: str | torch.device = "cpu") -> tuple[StackedModel, ModelFolder]:
    """The model and where it came from; the hash is of the very bytes loaded, so that an evaluation's
    record names the weights it ran even if the folder is saved again meanwhile."""
    from safetensors.torch import load

    from bagbc.model import FAMILIES

    folder = find_model_folder(path)
    meta = read_meta(folder)
    try:
        cfg = ModelConfig.from_dict(field(meta, folder / META, "model_config", dict, DAMAGED))
    except (KeyError, TypeError, ValueError) as e:
        raise UserError(f"{folder / META}: its model_config does not fit this bagbc ({e}); {DAMAGED}") from None
    if cfg.family not in FAMILIES:
        raise UserError(f"{folder}: a model of family {cfg.family!r}, which this bagbc does not know: update bagbc")
    model = FAMILIES[cfg.family](cfg)
    try:
        data = (folder / WEIGHTS).read_bytes()
        model.load_state_dict(load(data))
    except Exception as e:  # a truncated or foreign file
        raise UserError(f"{folder / WEIGHTS} cannot be loaded: {e}") from None
    return model.to(device).eval(), ModelFolder(folder, meta, hashlib.sha256(data).hexdigest())
