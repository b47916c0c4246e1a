"""``bagbc assemble``: an ensemble stacked from learners trained apart, trained no further.

Bagging's members are independent: member j of an M-member run is what a one-member run of the
same seed and member index learns. So ensembles of any size are assembled from trained runs at no
training cost (M = 9 from nine single learners), and a "deep ensemble" (independent seeds, no
bootstrap) is an assembly of runs trained without ``--bootstrap``. The sources must share the
architecture and the data (content hashes and statistics); the assembly records them and
evaluates like any run (``bagbc eval DIR``).
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import torch
import tyro

from bagbc.errors import UserError

#: The record of an assembly, beside its model folder.
ASSEMBLY = "assembly.json"

#: What must be equal in every source's model.json for its members to act in one ensemble.
SAME_META = ("tasks", "control_mode", "obs", "group_names", "state_layout", "action_low", "action_high")


@dataclass
class AssembleConfig:
    """Stack the members of trained runs into one ensemble (no training)."""

    runs: Annotated[list[Path], tyro.conf.Positional]
    """Run folders (their final model) or model folders, of one architecture and one dataset."""
    out: Path = Path("runs/assembly")
    """Folder of the assembly: model/ (weights and model.json) and assembly.json (its sources)."""
    overwrite: bool = False
    """Replace an assembly already in --out."""


def _source(path: Path) -> tuple[Path, object, dict, str]:
    from bagbc.model.io import WEIGHTS, load_model_folder

    path = Path(path)
    if not path.exists():
        raise UserError(f"{path} does not exist")
    model, found = load_model_folder(path / "model" if (path / "model" / WEIGHTS).exists() else path)
    return found.path, model, found.meta, found.sha256


def _check_sources(sources: list) -> None:
    from bagbc.model.base import SHARED_BUFFERS

    (f0, m0, meta0, _), seen = sources[0], {}
    for folder, model, meta, sha in sources:
        if sha in seen:
            raise UserError(f"{folder} has the same weights as {seen[sha]}: a member would count twice")
        seen[sha] = folder
        if type(model) is not type(m0) or model.cfg.replace(members=1, seed=0, member_offset=0) != \
                m0.cfg.replace(members=1, seed=0, member_offset=0):
            raise UserError(f"{folder} is another architecture than {f0}: only learners of one architecture "
                            "can be assembled")
        hashes = [d.get("content_hash") for d in meta.get("datasets", [])]
        if hashes != [d.get("content_hash") for d in meta0.get("datasets", [])]:
            raise UserError(f"{folder} was trained on other data than {f0} (dataset content hashes differ): "
                            "an ensemble's members share their data")
        differ = [k for k in SAME_META if meta.get(k) != meta0.get(k)]
        if differ:
            raise UserError(f"{folder} observes or acts otherwise than {f0} ({', '.join(differ)})")
        sd, sd0 = model.state_dict(), m0.state_dict()
        if any(not torch.equal(sd[k], sd0[k]) for k in SHARED_BUFFERS if k in sd):
            raise UserError(f"{folder} normalises with other statistics than {f0}")


def assemble(cfg: AssembleConfig) -> Path:
    """Write the assembly of ``cfg.runs`` to ``cfg.out``; returns its folder."""
    from bagbc.lock import folder_lock
    from bagbc.safety import refuse_overlap

    if len(cfg.runs) < 2:
        raise UserError("give at least two runs to assemble")
    out = Path(cfg.out)
    refuse_overlap(out, list(cfg.runs))
    with folder_lock(out, "bagbc assemble"):
        if out.exists() and any(out.iterdir()):
            if not cfg.overwrite:
                raise UserError(f"{out} exists; choose another --out or pass --overwrite")
            if not (out / ASSEMBLY).exists():
                raise UserError(f"--out {out} is not an assembly; --overwrite replaces only assemblies: "
                                "choose another --out")
        return _write(cfg, out)


def _write(cfg: AssembleConfig, out: Path) -> Path:
    from bagbc.progress import console

    sources = [_source(p) for p in cfg.runs]
    _check_sources(sources)
    models = [m for _, m, _, _ in sources]
    model = type(models[0]).assemble(models)
    record = [{"path": str(f.resolve()), "model_sha256": sha, "members": m.cfg.members, "seed": m.cfg.seed,
               "member_offset": m.cfg.member_offset, "step": me.get("step")}
              for f, m, me, sha in sources]
    save_assembly(model, sources[0][2], record, out)
    console.print(f"assembled {model.cfg.members} members of {len(sources)} runs -> {out / 'model'}")
    return out


def first_members(run: Path, members: int, out: Path) -> Path:
    """The ensemble of the first ``members`` members of ``run``'s model, written to ``out`` as an
    assembly (a study's arm: M = 1, 3, 5 ... of one trained pool)."""
    folder, model, meta, sha = _source(run)
    if not 1 <= members <= model.cfg.members:
        raise UserError(f"{run} has {model.cfg.members} members; cannot take {members}")
    part = type(model).assemble([model.member(j) for j in range(members)]) if members < model.cfg.members else model
    record = [{"path": str(folder.resolve()), "model_sha256": sha, "members": model.cfg.members,
               "taken": list(range(members)), "seed": model.cfg.seed, "step": meta.get("step")}]
    save_assembly(part, meta, record, out)
    return out


def assembly_sources(out: Path) -> list[dict] | None:
    """The sources recorded in an assembly (None: no readable assembly there)."""
    try:
        return json.loads((Path(out) / ASSEMBLY).read_text())["sources"]
    except (OSError, json.JSONDecodeError, KeyError, TypeError):
        return None


def save_assembly(model, meta: dict, record: list[dict], out: Path) -> None:
    """Write ``out``/model and ``out``/assembly.json atomically (a temporary folder, then a rename)."""
    from bagbc.model.io import save_model

    meta = {k: v for k, v in meta.items() if k not in ("model_config", "step", "best", "assembled_from")}
    meta["assembled_from"] = record
    out = Path(out)
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    save_model(model, tmp / "model", meta)
    (tmp / ASSEMBLY).write_text(json.dumps({"members": model.cfg.members, "sources": record}, indent=1))
    if out.exists():
        shutil.rmtree(out)
    os.replace(tmp, out)


COMMANDS = {"assemble": (AssembleConfig, assemble)}
