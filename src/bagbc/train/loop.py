"""``bagbc train``: the training loop (one learner or a stacked ensemble, one or more tasks)."""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from pathlib import Path

import numpy as np
import torch

from bagbc.errors import UserError
from bagbc.train.config import RESUME_FREE, TrainConfig, config_dict, resolve


# -- datasets -----------------------------------------------------------------------------------
def open_datasets(paths: list[Path]):
    from bagbc.data import Dataset

    if not paths:
        raise UserError("give at least one dataset with --data")
    datasets = [Dataset(p) for p in paths]
    first = datasets[0]
    for ds in datasets[1:]:
        if ds.action_dim != first.action_dim or ds.manifest["control_mode"] != first.manifest["control_mode"]:
            raise UserError(
                f"datasets with different action spaces cannot train one model: {first.path} has "
                f"{first.action_dim} actions in {first.manifest['control_mode']}, {ds.path} has "
                f"{ds.action_dim} in {ds.manifest['control_mode']}"
            )
        if ds.group_names != first.group_names:
            raise UserError(f"datasets with different segmentation groups: {first.path} has {first.group_names}, "
                            f"{ds.path} has {ds.group_names}")
        if ds.manifest["state_layout"] != first.manifest["state_layout"]:
            raise UserError(f"datasets with different agent-state layouts: {first.path} and {ds.path}")
        if ds.points != first.points:
            raise UserError(f"datasets with different point budgets: {first.path} ({first.points}) and {ds.path} ({ds.points})")
    tasks = [ds.task for ds in datasets]
    if len(set(tasks)) != len(tasks):
        raise UserError(f"two datasets of the same task ({', '.join(tasks)}): merge them at collection time instead")
    return datasets


def pooled_stats(datasets) -> dict:
    """Mean and std over all datasets' frames (each weighted by its frame count)."""
    out = {}
    for key in ("state", "action"):
        n = np.array([ds.num_frames for ds in datasets], dtype=np.float64)
        means = np.array([ds.stats[key]["mean"] for ds in datasets])
        stds = np.array([ds.stats[key]["std"] for ds in datasets])
        mean = (means * n[:, None]).sum(0) / n.sum()
        var = ((stds**2 + (means - mean) ** 2) * n[:, None]).sum(0) / n.sum()
        out[key] = (mean, np.sqrt(var))
    return out


def model_meta(datasets) -> dict:
    """What evaluation needs to observe the env as the data was made."""
    first = datasets[0].manifest
    return {
        "tasks": [ds.task for ds in datasets],
        "env_ids": [ds.env_id for ds in datasets],
        "env_kwargs": {ds.task: ds.manifest.get("env_kwargs", {}) for ds in datasets},
        "max_episode_steps": {ds.task: ds.manifest.get("max_episode_steps") for ds in datasets},
        "control_mode": first["control_mode"],
        "obs": first["obs"],
        "group_spec": first["group_spec"],
        "group_names": first["group_names"],
        "state_layout": first["state_layout"],
        "cameras": first.get("cameras"),
        "action_low": first["action_low"],
        "action_high": first["action_high"],
        "train_seeds": {ds.task: sorted(set(int(s) for s in ds.episode_seed)) for ds in datasets},
        "demo_length": {ds.task: {"max": int(ds.episode_length.max()), "mean": float(ds.episode_length.mean())}
                        for ds in datasets},
        "objects": {ds.task: ds.manifest.get("objects", []) for ds in datasets},
        "datasets": [{"path": str(ds.path.resolve()), "task": ds.task, "content_hash": ds.manifest["content_hash"],
                      "frames": ds.num_frames, "episodes": ds.num_episodes} for ds in datasets],
    }


# -- run folder -----------------------------------------------------------------------------------
def _prepare_run(cfg: TrainConfig) -> tuple[TrainConfig, Path, bool]:
    """Returns (effective config, run folder, resuming)."""
    if cfg.resume is None:
        run = Path(cfg.out)
        if run.exists() and any(run.iterdir()):
            if not cfg.overwrite:
                raise UserError(f"{run} exists; choose another --out, pass --overwrite, or --resume {run}")
            shutil.rmtree(run)
        try:
            run.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise UserError(f"cannot create run folder {run}: {e.strerror}") from None
        return cfg, run, False
    run = Path(cfg.resume)
    saved_path = run / "run.json"
    if not saved_path.exists():
        raise UserError(f"{run} is not a bagbc run folder (no run.json)")
    saved = json.loads(saved_path.read_text())["config"]
    given = config_dict(cfg)
    default = config_dict(TrainConfig())
    diffs = []
    for k, v in given.items():
        if k in RESUME_FREE or k not in saved:
            continue
        if k == "data" and v:
            v = [str(Path(p).resolve()) for p in v]
        if v != default.get(k) and v != saved[k]:
            diffs.append(f"{k}: run has {saved[k]!r}, given {v!r}")
    if diffs:
        raise UserError(f"{run} was trained with another config; differing: " + "; ".join(diffs))
    merged = _from_dict(saved)
    for k in RESUME_FREE:
        if k in ("resume", "out"):
            continue
        setattr(merged, k, getattr(cfg, k))
    merged.resume, merged.out = run, run
    return merged, run, True


def _from_dict(d: dict) -> TrainConfig:
    from bagbc.train.augment import AugmentConfig
    from bagbc.train.config import ModelOverrides

    d = dict(d)
    d["data"] = [Path(p) for p in d.get("data", [])]
    d["out"] = Path(d["out"])
    d["resume"] = Path(d["resume"]) if d.get("resume") else None
    d["aug"] = AugmentConfig(**d.get("aug", {}))
    d["model"] = ModelOverrides(**d.get("model", {}))
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    return TrainConfig(**{k: v for k, v in d.items() if k in names})


# -- the loop -------------------------------------------------------------------------------------
def build_model(cfg: TrainConfig, r, datasets):
    from bagbc.model import Ensemble, preset

    T = len(datasets)
    ov = {k: v for k, v in dataclasses.asdict(cfg.model).items() if v is not None}
    mcfg = preset(r.model_preset, state_dim=datasets[0].state_dim, action_dim=datasets[0].action_dim,
                  num_groups=datasets[0].num_groups, num_tasks=T if T > 1 else 0, members=r.members,
                  feature_diversity=r.feature_diversity, seed=cfg.seed, member_offset=cfg.first_member, **ov)
    if mcfg.embed_dim % 2 or mcfg.pn_hidden % 2:
        raise UserError("pn_hidden and embed_dim must be even (max/mean pooling splits them in halves)")
    model = Ensemble(mcfg)
    st = pooled_stats(datasets)
    model.set_normalization(st["state"][0], st["state"][1], st["action"][0], st["action"][1],
                            datasets[0].manifest["action_low"], datasets[0].manifest["action_high"])
    return model


def make_optimizer(model, r, cfg: TrainConfig):
    cls = torch.optim.AdamW if r.optimizer == "adamw" else torch.optim.Adam
    try:
        opt = cls(model.parameters(), lr=r.lr, weight_decay=r.weight_decay, fused=True)
    except (RuntimeError, TypeError):  # fused kernels missing for this device/dtype
        opt = cls(model.parameters(), lr=r.lr, weight_decay=r.weight_decay)
    sched = None
    if r.schedule == "onecycle":
        sched = torch.optim.lr_scheduler.OneCycleLR(
            opt, max_lr=r.lr, total_steps=r.steps, pct_start=cfg.pct_start,
            div_factor=cfg.div_factor, final_div_factor=cfg.final_div_factor,
        )
    return opt, sched


def step_generator(seed: int, step: int, member: int = 0) -> torch.Generator:
    """Augmentation randomness of one member at one step."""
    state = np.random.SeedSequence([seed, step, member, 0xA06]).generate_state(1)[0]
    return torch.Generator().manual_seed(int(state))


def batch_loss(model, batch: dict, cfg_aug, seed: int, step: int, device, autocast: bool):
    """Per-member MSE (M,) on standardised actions; augmentation and dropout draw from per-member
    streams of (seed, member, step), so a member trains alike alone or stacked with others."""
    from bagbc.train.augment import augment

    rgb = batch["rgb"].float() / 255.0
    xyz = batch["xyz"]
    if cfg_aug.any:
        first = model.cfg.member_offset
        pairs = [augment(xyz[m], rgb[m], batch["group"][m], cfg_aug, step_generator(seed, step, first + m))
                 for m in range(xyz.shape[0])]
        xyz = torch.stack([p[0] for p in pairs])
        rgb = torch.stack([p[1] for p in pairs])
    model.set_step(step)
    task = batch["task"] if model.cfg.num_tasks > 1 else None
    with torch.autocast(device_type="cuda", dtype=torch.bfloat16, enabled=autocast):
        pred = model(xyz, rgb, batch["group"], batch["state"], task)
    target = model.normalize_action(batch["action"].float())
    per_member = ((pred.float() - target) ** 2).mean(dim=(1, 2))  # (M,)
    return per_member


@torch.no_grad()
def validation_loss(model, val: dict | None, device) -> dict:
    if val is None:
        return {}
    was = model.training
    model.eval()
    b = {k: v[0] for k, v in val.items()}  # one copy of the frames, shared by all members
    task = b["task"] if model.cfg.num_tasks > 1 else None
    pred = model(b["xyz"], b["rgb"], b["group"], b["state"], task).float()
    target = model.normalize_action(b["action"].float())
    member = ((pred - target) ** 2).mean(dim=(1, 2))
    ens = ((pred.mean(0) - target) ** 2).mean()
    model.train(was)
    return {"val_loss": float(member.mean()), "val_loss_ensemble": float(ens)}


def train(cfg: TrainConfig) -> Path:
    from bagbc.progress import console, progress
    from bagbc.train.checkpoint import latest_checkpoint, load_checkpoint, save_checkpoint
    from bagbc.train.data import Prefetcher, TaskStreams, to_torch

    if cfg.ray is not None:
        from bagbc.scale.ray_train import train_on_ray

        return train_on_ray(cfg)
    cfg, run, resuming = _prepare_run(cfg)
    datasets = open_datasets(cfg.data)
    r = resolve(cfg)
    if cfg.device == "cuda" and not torch.cuda.is_available():
        raise UserError("--device cuda, but CUDA is not available here")
    device = torch.device("cuda" if (cfg.device == "cuda" or (cfg.device == "auto" and torch.cuda.is_available())) else "cpu")
    autocast = device.type == "cuda"
    torch.manual_seed(cfg.seed)
    model = build_model(cfg, r, datasets).to(device)
    opt, sched = make_optimizer(model, r, cfg)
    meta = model_meta(datasets)
    start = 0
    if resuming:
        ck = latest_checkpoint(run)
        if ck is None:
            raise UserError(f"{run} has no complete checkpoint to resume from")
        saved_model, saved_meta, state = load_checkpoint(ck, device)
        if saved_model.cfg != model.cfg:
            raise UserError(f"{run}: its checkpoint's model differs from this config's")
        if saved_meta.get("group_names") != meta["group_names"]:
            raise UserError(f"the datasets' groups {meta['group_names']} differ from the run's {saved_meta.get('group_names')}")
        model.load_state_dict(saved_model.state_dict())
        opt.load_state_dict(state["optimizer"])
        if sched is not None and state["scheduler"] is not None:
            sched.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["rng_cpu"])
        if state.get("rng_cuda") is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["rng_cuda"])
        start = int(state["step"])
        console.print(f"resuming {run} from step {start}")
    (run / "run.json").write_text(json.dumps({
        "config": {**config_dict(cfg), "data": [str(Path(p).resolve()) for p in cfg.data]},
        "resolved": dataclasses.asdict(r),
        "model_config": model.cfg.to_dict(),
        "parameters_per_member": model.num_parameters(),
        "device": str(device),
        "datasets": meta["datasets"],
    }, indent=1))

    streams = TaskStreams(datasets, r.members, cfg.seed, r.bootstrap, cfg.val_fraction, member_offset=cfg.first_member)
    val = streams.val_batch()
    val = to_torch(val, device) if val is not None else None
    writer = None
    try:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(run / "tb"), purge_step=start if resuming else None)
    except ImportError:
        pass
    metrics_f = open(run / "metrics.jsonl", "a")
    evaluator = None
    if cfg.eval_every > 0:
        from bagbc.evaluate.periodic import PeriodicEval

        evaluator = PeriodicEval(meta, cfg.eval_episodes, device, seed=cfg.seed)

    model.train()
    prefetch = Prefetcher(streams, r.batch_size, start, r.steps)
    samples_per_step = r.members * r.batch_size
    t_last, k_last = time.perf_counter(), start
    loss_acc, n_acc = 0.0, 0
    try:
        with progress() as bar:
            task_bar = bar.add_task(f"train {run.name}", total=r.steps, completed=start, info="")
            for k in range(start, r.steps):
                batch = to_torch(prefetch.get(k), device)
                per_member = batch_loss(model, batch, r.augment, cfg.seed, k, device, autocast)
                loss = per_member.sum()
                if not torch.isfinite(loss):
                    raise UserError(f"the loss became {loss.item()} at step {k} (learning rate {opt.param_groups[0]['lr']:.3g} "
                                    "too high?); the last checkpoint is intact")
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                lr = opt.param_groups[0]["lr"]
                if sched is not None:
                    sched.step()
                loss_acc += float(per_member.detach().mean())
                n_acc += 1
                step = k + 1
                bar.advance(task_bar)
                if step % cfg.log_every == 0 or step == r.steps:
                    now = time.perf_counter()
                    sps = (step - k_last) * samples_per_step / max(now - t_last, 1e-9)
                    row = {"step": step, "loss": loss_acc / n_acc, "lr": lr, "samples_per_s": sps}
                    row.update(validation_loss(model, val, device))
                    if evaluator is not None and (step % cfg.eval_every == 0 or step == r.steps):
                        row.update(evaluator(model))
                    row["time"] = time.time()
                    metrics_f.write(json.dumps(row) + "\n")
                    metrics_f.flush()
                    if writer is not None:
                        for key, v in row.items():
                            if key not in ("step", "time"):
                                writer.add_scalar(key, v, step)
                    info = f"loss {row['loss']:.4f}" + (f" val {row['val_loss']:.4f}" if "val_loss" in row else "")
                    bar.update(task_bar, info=f"{info} lr {lr:.2e} {sps:.0f} samples/s")
                    t_last, k_last, loss_acc, n_acc = now, step, 0.0, 0
                if step % cfg.checkpoint_every == 0 or step == r.steps:
                    save_checkpoint(run, step, model, opt, sched, meta)
    finally:
        prefetch.close()
        metrics_f.close()
        if writer is not None:
            writer.close()
    from bagbc.model.io import save_model

    save_model(model, run / "model", {**meta, "step": r.steps})
    console.print(f"trained {r.members} member(s) x {r.steps} steps -> {run / 'model'}")
    return run
