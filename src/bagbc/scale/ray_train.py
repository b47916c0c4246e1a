"""``bagbc train --ray``: the ensemble's members split across Ray workers.

Worker w trains members [a, b) as its own small run in RUN/members/a-b (its log beside it in
RUN/members/a-b.log), with the same member streams (initialisation, bootstrap, dropout, augmentation) they would
have in one process, so the assembled ensemble in RUN/model equals a single-process run's. A worker
that dies is retried by Ray and resumes from its last checkpoint; the others go on undisturbed.
With ``--wandb`` only the driver logs to W&B: the merged metrics, at their steps, when the workers
are done (the workers start no W&B run).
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


def train_share(cfg_dict: dict, a: int, b: int, sub: str, threads: int) -> str:
    """One worker's share, members [a, b) (runs inside a Ray worker process)."""
    import torch

    from bagbc.logs import output_to_log
    from bagbc.model.io import WEIGHTS
    from bagbc.train.checkpoint import latest_checkpoint
    from bagbc.train.config import config_from_dict
    from bagbc.train.run import train_here

    sub_path = Path(sub)
    sub_path.parent.mkdir(parents=True, exist_ok=True)
    # beside the share's run folder (which a fresh start replaces): pid and log of each attempt
    sub_path.with_suffix(".pid").write_text(str(os.getpid()))
    with output_to_log(sub_path.with_suffix(".log")):
        torch.set_num_threads(threads)
        cfg = config_from_dict(cfg_dict, members=b - a, first_member=a, out=sub_path, ray=None, ray_workers=None,
                               overwrite=True, resume=None, wandb=None, wandb_entity=None, wandb_name=None,
                               wandb_mode=None)  # W&B: the driver's
        finished = (sub_path / "model" / WEIGHTS).exists()
        if finished:
            return sub  # already done (a re-run of a finished share)
        if latest_checkpoint(sub_path) is not None:
            print(f"worker {os.getpid()}: resuming members {a}..{b - 1} from their last checkpoint", flush=True)
            cfg = dataclasses.replace(cfg, resume=sub_path, overwrite=False)
        print(f"worker {os.getpid()}: training members {a}..{b - 1}", flush=True)
        train_here(cfg)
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
    from bagbc.train.config import effective_settings
    from bagbc.train.data import open_datasets
    from bagbc.train.run import prepare_run

    cfg, run, resuming = prepare_run(dataclasses.replace(cfg))
    open_datasets(cfg.data)  # fail early, here, on bad datasets
    settings = effective_settings(cfg)
    wandb = None
    if cfg.log.wandb is not None:  # started before the workers: a W&B problem shows before the training
        from bagbc.train.config import config_dict
        from bagbc.train.wandb_log import WandbLog

        cdict = {**config_dict(cfg), "data": [str(Path(p).resolve()) for p in cfg.data]}
        wandb = WandbLog(cfg.log, run, {**cdict, "resolved": dataclasses.asdict(settings)}, resuming)
    try:
        _train_shares(cfg, run, settings)
    except BaseException:
        if wandb is not None:
            wandb.finish(False)
        raise
    if wandb is not None:  # the merged metrics, row by row at their steps
        for line in (run / "metrics.jsonl").read_text().splitlines():
            wandb.write(json.loads(line))
        wandb.finish(True)
    return run


def _train_shares(cfg, run: Path, settings) -> None:
    from bagbc.model.io import load_model, save_model
    from bagbc.progress import console, progress
    from bagbc.scale.cluster import default_workers, ray_init, wait_all, worker_resources
    from bagbc.train.config import config_dict

    ray = ray_init(cfg.ray)
    workers = min(settings.members, cfg.ray_workers or default_workers(ray, settings.members))
    res = worker_resources(ray, workers)
    shares = _chunks(settings.members, workers)
    subs = [run / "members" / f"{a:03d}-{b - 1:03d}" for a, b in shares]
    cdict = {**config_dict(cfg), "data": [str(Path(p).resolve()) for p in cfg.data]}
    # a share has fewer members than the whole: settings that default by member count are fixed here
    share_cfg = {**cdict, "bootstrap": settings.bootstrap, "feature_diversity": settings.feature_diversity}
    (run / "run.json").write_text(json.dumps({"config": cdict, "ray_workers": workers,
                                              "shares": [list(s) for s in shares]}, indent=1))
    remote = ray.remote(max_retries=3, retry_exceptions=False)(train_share).options(**res)
    threads = int(res.get("num_cpus", 1))
    pending = [remote.remote(share_cfg, a, b, str(sub), threads) for (a, b), sub in zip(shares, subs)]
    total = settings.steps * len(subs)
    t0 = time.time()
    with progress() as bar:
        task = bar.add_task(f"train {run.name} on {workers} Ray worker(s)", total=total, info="")

        def show(running: int) -> None:
            steps = 0
            for sub in subs:
                f = sub / "metrics.jsonl"
                if f.exists():
                    lines = f.read_text().splitlines()
                    steps += json.loads(lines[-1])["step"] if lines else 0
            bar.update(task, completed=steps, info=f"{running} share(s) running")

        wait_all(ray, pending, on_poll=show, failure="a Ray worker failed")
    loaded = [load_model(sub / "model") for sub in subs]
    model = type(loaded[0][0]).assemble([m for m, _ in loaded])  # the family's own class
    meta = dict(loaded[0][1])
    meta.pop("model_config", None)
    save_model(model, run / "model", meta)
    _merge_metrics(subs, [b - a for a, b in shares], run / "metrics.jsonl")
    sub_run = json.loads((subs[0] / "run.json").read_text())
    (run / "run.json").write_text(json.dumps({
        "config": cdict, "resolved": sub_run["resolved"] | {"members": settings.members},
        "model_config": model.cfg.to_dict(), "parameters_per_member": model.num_parameters(),
        "device": sub_run["device"], "datasets": sub_run["datasets"], "ray_workers": workers,
        "shares": [list(s) for s in shares],
    }, indent=1))
    console.print(f"trained {settings.members} member(s) on {workers} Ray worker(s) in {time.time() - t0:.0f} s -> {run / 'model'}")
