"""``bagbc train --ray``: the ensemble's members split across Ray workers.

Worker w trains members [a, b) as its own small run in RUN/members/a-b (its log beside it in
RUN/members/a-b.log), with the same member streams (initialisation, bootstrap, dropout, augmentation) they would
have in one process, so the assembled ensemble in RUN/model equals a single-process run's. A worker
that dies is retried by Ray and resumes from its last checkpoint; the others go on undisturbed.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path

from bagbc.errors import UserError


def _chunks(members: int, workers: int) -> list[tuple[int, int]]:
    bounds, a = [], 0
    for w in range(workers):
        n = members // workers + (w < members % workers)
        bounds.append((a, a + n))
        a += n
    return bounds


def _train_share(cfg_dict: dict, a: int, b: int, sub: str, threads: int) -> str:
    """One worker's share (runs inside a Ray worker process)."""
    import sys

    import torch

    from bagbc.train.checkpoint import latest_checkpoint
    from bagbc.train.loop import _from_dict, train

    sub_path = Path(sub)
    sub_path.parent.mkdir(parents=True, exist_ok=True)
    # beside the share's run folder (which a fresh start replaces): pid and log of each attempt
    sub_path.with_suffix(".pid").write_text(str(os.getpid()))
    log = open(sub_path.with_suffix(".log"), "a")
    sys.stdout = sys.stderr = log
    os.environ["BAGBC_PROGRESS"] = "0"
    torch.set_num_threads(threads)
    cfg = _from_dict(cfg_dict)
    cfg = dataclasses.replace(cfg, members=b - a, first_member=a, out=sub_path, ray=None, ray_workers=None,
                              overwrite=True, resume=None)
    if latest_checkpoint(sub_path) is not None and not (sub_path / "model" / "model.safetensors").exists():
        print(f"worker {os.getpid()}: resuming members {a}..{b - 1} from their last checkpoint", flush=True)
        cfg = dataclasses.replace(cfg, resume=sub_path, overwrite=False)
    elif (sub_path / "model" / "model.safetensors").exists():
        return sub  # already done (a re-run of a finished share)
    print(f"worker {os.getpid()}: training members {a}..{b - 1}", flush=True)
    train(cfg)
    log.flush()
    return sub


def _merge_metrics(subs: list[Path], weights: list[int], out: Path) -> None:
    rows: dict[int, list] = {}
    for sub, w in zip(subs, weights):
        f = sub / "metrics.jsonl"
        if not f.exists():
            continue
        for line in f.read_text().splitlines():
            r = json.loads(line)
            rows.setdefault(r["step"], []).append((r, w))
    with open(out, "w") as f:
        for step in sorted(rows):
            parts = rows[step]
            total = sum(w for _, w in parts)
            row = {"step": step}
            for key in parts[0][0]:
                if key in ("step", "time"):
                    continue
                vals = [(r[key], w) for r, w in parts if key in r]
                if key == "samples_per_s":
                    row[key] = sum(v for v, _ in vals)
                elif key == "lr":
                    row[key] = vals[0][0]
                else:
                    row[key] = sum(v * w for v, w in vals) / sum(w for _, w in vals)
            row["workers"] = len(parts) if total else 0
            f.write(json.dumps(row) + "\n")


def train_on_ray(cfg) -> Path:
    from bagbc.model import Ensemble
    from bagbc.model.io import load_model, save_model
    from bagbc.progress import console, progress
    from bagbc.scale.cluster import default_workers, ray_init, worker_resources
    from bagbc.train.config import config_dict, resolve
    from bagbc.train.loop import _prepare_run, open_datasets

    cfg, run, resuming = _prepare_run(dataclasses.replace(cfg))
    open_datasets(cfg.data)  # fail early, here, on bad datasets
    r = resolve(cfg)
    ray = ray_init(cfg.ray)
    workers = min(r.members, cfg.ray_workers or default_workers(ray, r.members))
    res = worker_resources(ray, workers)
    shares = _chunks(r.members, workers)
    subs = [run / "members" / f"{a:03d}-{b - 1:03d}" for a, b in shares]
    cdict = {**config_dict(cfg), "data": [str(Path(p).resolve()) for p in cfg.data]}
    # a share has fewer members than the whole: settings that default by member count are fixed here
    share_cfg = {**cdict, "bootstrap": r.bootstrap, "feature_diversity": r.feature_diversity}
    (run / "run.json").write_text(json.dumps({"config": cdict, "ray_workers": workers,
                                              "shares": [list(s) for s in shares]}, indent=1))
    remote = ray.remote(max_retries=3, retry_exceptions=False)(_train_share).options(**res)
    threads = int(res.get("num_cpus", 1))
    pending = [remote.remote(share_cfg, a, b, str(sub), threads) for (a, b), sub in zip(shares, subs)]
    total = r.steps * len(subs)
    t0 = time.time()
    with progress() as bar:
        task = bar.add_task(f"train {run.name} on {workers} Ray worker(s)", total=total, info="")
        while pending:
            done, pending = ray.wait(pending, timeout=2.0)
            for ref in done:
                try:
                    ray.get(ref)
                except Exception as e:  # a share that failed beyond its retries
                    raise UserError(f"a Ray worker failed: {type(e).__name__}: {str(e).splitlines()[0]}") from None
            steps = 0
            for sub in subs:
                f = sub / "metrics.jsonl"
                if f.exists():
                    lines = f.read_text().splitlines()
                    steps += json.loads(lines[-1])["step"] if lines else 0
            bar.update(task, completed=steps, info=f"{len(pending)} share(s) running")
    loaded = [load_model(sub / "model") for sub in subs]
    model = Ensemble.assemble([m for m, _ in loaded])
    meta = dict(loaded[0][1])
    meta.pop("model_config", None)
    save_model(model, run / "model", meta)
    _merge_metrics(subs, [b - a for a, b in shares], run / "metrics.jsonl")
    sub_run = json.loads((subs[0] / "run.json").read_text())
    (run / "run.json").write_text(json.dumps({
        "config": cdict, "resolved": sub_run["resolved"] | {"members": r.members},
        "model_config": model.cfg.to_dict(), "parameters_per_member": model.num_parameters(),
        "device": sub_run["device"], "datasets": sub_run["datasets"], "ray_workers": workers,
        "shares": [list(s) for s in shares],
    }, indent=1))
    console.print(f"trained {r.members} member(s) on {workers} Ray worker(s) in {time.time() - t0:.0f} s -> {run / 'model'}")
    return run
