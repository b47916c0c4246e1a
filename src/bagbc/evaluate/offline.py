"""``bagbc eval --offline DATASET``: a policy's action error on demonstrations, no simulation.

A success rate on unseen cabinets costs minutes of rendering per 40 episodes here (~40 env steps/s
with point clouds); the error of the policy's action against the expert's on held-out
demonstrations of validation or test objects costs seconds (a forward pass per frame). It is a
different quantity — open-loop, on the expert's own states, blind to compounding error — so it is
reported beside success rates, never instead of them.

The error is the ensemble paper's loss, the squared error of the action in the env's units,
averaged over action dimensions; per episode, then mean ± standard error over episodes (frames of
one episode are not independent). For an ensemble it is given for the members' mean action (what
the policy executes) and, averaged, for the members alone: their gap is what averaging buys.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import torch

from bagbc.errors import UserError
from bagbc.sim.observe import obs_config


def offline_results(home: Path, data: Path) -> Path:
    """Where ``bagbc eval MODEL --offline DATA`` keeps its results by default:
    ``<the model's evaluation folder home>/offline-<dataset folder>-<first 8 of its content hash>/results.json``."""
    from bagbc.data.format import recorded_content_hash

    tag = (recorded_content_hash(data) or hashlib.sha256(str(Path(data).resolve()).encode()).hexdigest())[:8]
    return Path(home) / f"offline-{Path(data).resolve().name}-{tag}" / "results.json"


def check_compatible(policy, ds) -> None:
    """The dataset must observe and act as the model's training data did."""
    meta, man = policy.meta, ds.manifest
    if ds.obs_mode != policy.model.obs_mode:
        trained = {"state": "ManiSkill3 state observations", "pointcloud": "point clouds"}
        raise UserError(f"{ds.path} holds {trained[ds.obs_mode]}; the model was trained on "
                        f"{trained[policy.model.obs_mode]}: convert the demonstrations with --obs.mode "
                        f"{policy.model.obs_mode}, as its training data was")
    frame = obs_config(meta["obs"]).frame if ds.obs_mode == "pointcloud" else None
    if frame is not None and ds.obs.frame != frame:
        raise UserError(f"{ds.path} gives its points in the {ds.obs.frame} frame, the model was trained on points in "
                        f"the {frame} frame: convert the demonstrations with --obs.frame {frame}")
    rig = obs_config(meta["obs"]).rig if ds.obs_mode == "pointcloud" else None
    if rig is not None and ds.obs.rig != rig:
        raise UserError(f"{ds.path} was seen by the {ds.obs.rig} cameras, the model by the {rig} ones: convert the "
                        f"demonstrations with --obs.rig {rig}")
    if man.get("control_mode") != meta.get("control_mode"):
        raise UserError(f"{ds.path} is in control mode {man.get('control_mode')}, the model acts in "
                        f"{meta.get('control_mode')}: convert the demonstrations with --control-mode "
                        f"{meta.get('control_mode')}")
    names = (meta.get("group_names_by_task") or {}).get(ds.task, meta.get("group_names"))
    if list(man.get("group_names") or []) != list(names or man.get("group_names") or []):
        raise UserError(f"{ds.path}'s masks {man.get('group_names')} differ from the model's "
                        f"{names} for {ds.task}")
    policy.check(ds.action_dim, man["state_layout"], man.get("control_mode"))


def _se(x: np.ndarray) -> float:
    return float(x.std(ddof=1) / math.sqrt(len(x))) if len(x) > 1 else float("nan")


def offline_error(policy, ds, batch_size: int = 256) -> dict:
    """Per-episode action error of ``policy`` on every frame of the :class:`~bagbc.data.dataset.Dataset` ``ds``."""
    check_compatible(policy, ds)
    E = ds.num_episodes
    mean_sq = np.zeros(E)
    member_sq = np.zeros(E)
    frames = np.zeros(E, dtype=np.int64)
    spread = np.zeros(E)
    with torch.no_grad():
        for start in range(0, ds.num_frames, batch_size):
            idx = np.arange(start, min(start + batch_size, ds.num_frames))
            b = ds.read(idx)
            out = policy.act_frames(b)
            target = torch.as_tensor(b["action"], dtype=torch.float32)
            act = out["action"].float().cpu()
            members = out["members"].float().cpu()
            err = ((act - target) ** 2).mean(-1).numpy()  # (B,)
            merr = ((members - target[None]) ** 2).mean(-1).mean(0).numpy()  # members alone, averaged
            spr = out["spread"].float().norm(dim=-1).cpu().numpy()
            ep = b["episode"].astype(np.int64)
            np.add.at(mean_sq, ep, err)
            np.add.at(member_sq, ep, merr)
            np.add.at(spread, ep, spr)
            np.add.at(frames, ep, 1)
    keep = frames > 0
    per_ep = mean_sq[keep] / frames[keep]
    per_member = member_sq[keep] / frames[keep]
    per_spread = spread[keep] / frames[keep]
    return {
        "dataset": str(ds.path.resolve()),
        "content_hash": ds.manifest.get("content_hash"),
        "env_id": ds.env_id,
        "split": (ds.manifest.get("env_kwargs") or {}).get("split"),
        "episodes": int(keep.sum()),
        "frames": int(frames.sum()),
        "members": int(policy.model.cfg.members),
        "action_mse": float(per_ep.mean()), "action_mse_se": _se(per_ep),
        "member_action_mse": float(per_member.mean()), "member_action_mse_se": _se(per_member),
        "spread": float(per_spread.mean()),
        "per_episode": [{"seed": int(ds.episode_seed[e]), "frames": int(frames[e]), "action_mse": float(mean_sq[e] / frames[e])}
                        for e in np.flatnonzero(keep)],
    }


def summary_lines(res: dict) -> list[str]:
    """The terminal report of an offline evaluation."""
    where = f"{res['env_id']}" + (f", {res['split']} objects" if res.get("split") else "")
    lines = [f"offline action error on {res['episodes']} demonstrations ({res['frames']} frames) of {where}:",
             f"  policy (mean of {res['members']} member(s)): {res['action_mse']:.5f} ± {res['action_mse_se']:.5f}"]
    if res["members"] > 1:
        lines.append(f"  members alone (averaged):      {res['member_action_mse']:.5f} ± {res['member_action_mse_se']:.5f}")
    lines.append("  (squared error in the env's action units, mean over dimensions; per episode, mean ± s.e. over episodes)")
    return lines


def evaluate_offline(cfg) -> dict:
    """``bagbc eval MODEL --offline DATASET``: the action error of the model on that dataset's
    frames, kept in its own results folder (locked while written) and reused for the same weights."""
    import time

    from bagbc.data.dataset import Dataset
    from bagbc.evaluate.results import same_model
    from bagbc.files import read_object, write_json_atomic
    from bagbc.lock import folder_lock
    from bagbc.policy import Policy
    from bagbc.progress import console

    policy = Policy.load(cfg.model, cfg.device)
    meta, here = policy.meta, policy.source.sha256
    path = Path(cfg.out) / "results.json" if cfg.out else offline_results(policy.source.eval_home, cfg.offline)
    with folder_lock(path.parent, "bagbc eval"):
        ds = Dataset(cfg.offline)
        if ds.task not in meta["tasks"]:
            raise UserError(f"{cfg.offline} holds {ds.task} demonstrations; the model acts on {', '.join(meta['tasks'])}")
        trained = {d.get("content_hash") for d in meta.get("datasets", []) if isinstance(d, dict)}
        if ds.manifest.get("content_hash") in trained:
            console.print(f"warning: {cfg.offline} is data the model was trained on: its action error is not held "
                          "out (give demonstrations it did not train on)")
        if path.exists() and not cfg.overwrite:
            res = read_object(path, "pass --overwrite to evaluate again")
            if same_model(res, here, path, cfg.out is not None):
                console.print("\n".join(summary_lines(res)))
                console.print(f"reusing the offline evaluation of this dataset (pass --overwrite to run it again); "
                              f"results -> {path}")
                return res
        policy.set_task(ds.task)
        t0 = time.time()
        res = offline_error(policy, ds)
        res.update(model=str(policy.source.path.resolve()), model_sha256=here, offline=True, wall_seconds=time.time() - t0)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(path, res)
    console.print("\n".join(summary_lines(res)))
    console.print(f"{res['frames'] / max(res['wall_seconds'], 1e-9):.0f} frames/s; results -> {path}")
    return res
