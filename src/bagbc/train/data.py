"""Training data: opening and checking the datasets, their pooled statistics and what evaluation
needs to know of them, and the batches drawn from one or several datasets (multi-task), per
ensemble member.

Each task keeps its own bootstrap sampler; a member's batch takes a fixed share from every task.
How the shares are set is ``task_sampling`` (neither paper says how its tasks are mixed):

- ``balanced``: equal shares, so a small task is not drowned by a large one (bagbc's choice);
- ``pooled``: shares in proportion to each task's training frames, the expected make-up of a
  batch drawn uniformly from all the datasets pooled, as ManiSkill-Learn's single replay buffer
  does (stratified: every batch has that make-up, without the batch-to-batch variation).

Batch k of member m is a pure function of (seed, m, k): resuming draws exactly the same batches.
Validation frames come from held-out episodes (``val_fraction``) or from separate validation
datasets (``val_datasets``), never both.
"""

from __future__ import annotations

import queue
import threading
import time
from pathlib import Path

import numpy as np
import torch

from bagbc.data import BootstrapSampler, Dataset
from bagbc.errors import UserError


def open_datasets(paths: list[Path]):
    if not paths:
        raise UserError("give at least one dataset with --data")
    datasets = [Dataset(p) for p in paths]
    for ds in datasets:
        warning = ds.action_bounds_warning()
        if warning:
            import sys

            print(f"bagbc: warning: {warning}", file=sys.stderr)
    first = datasets[0]
    for ds in datasets[1:]:
        if ds.obs_mode != first.obs_mode:
            raise UserError(f"{first.path} holds {_observed(first)}, {ds.path} {_observed(ds)}: one model observes "
                            "one way; convert them alike (bagbc convert --obs.mode)")
        if ds.action_dim != first.action_dim or ds.manifest["control_mode"] != first.manifest["control_mode"]:
            raise UserError(
                f"datasets with different action spaces cannot train one model: {first.path} has "
                f"{first.action_dim} actions in {first.manifest['control_mode']}, {ds.path} has "
                f"{ds.action_dim} in {ds.manifest['control_mode']}"
            )
        check_group_roles(first, ds)
        if ds.manifest["state_layout"] != first.manifest["state_layout"]:
            raise UserError(f"datasets with different agent-state layouts: {first.path} and {ds.path}")
        if ds.points != first.points:
            raise UserError(f"datasets with different point budgets: {first.path} ({first.points}) and {ds.path} ({ds.points})")
        if ds.obs.frame != first.obs.frame:
            raise UserError(f"datasets with points in different frames: {first.path} ({first.obs.frame}) and "
                            f"{ds.path} ({ds.obs.frame}); convert them alike (--obs.frame)")
        if ds.obs_mode == "pointcloud" and ds.obs.rig != first.obs.rig:
            raise UserError(f"datasets seen by different cameras: {first.path} ({first.obs.rig}) and {ds.path} "
                            f"({ds.obs.rig}); evaluation observes every task as the first dataset (--obs.rig)")
        if ds.obs.sampling != first.obs.sampling:
            raise UserError(f"datasets with different point sampling: {first.path} ({first.obs.sampling}) and "
                            f"{ds.path} ({ds.obs.sampling}); evaluation observes every task as the first dataset")
    tasks = [ds.task for ds in datasets]
    if len(set(tasks)) != len(tasks):
        raise UserError(f"two datasets of the same task ({', '.join(tasks)}): merge them at collection time instead")
    return datasets


def check_group_roles(first, ds) -> None:
    """A multi-task model reads its masks by position: the tasks' groups must be as many, and a name
    both tasks use must sit at the same position. Different names at one position are one role
    (the chair and the bucket, the chair's target and the bucket's platform; the task one-hot tells
    the tasks apart); each task keeps its own names (the model's ``group_names_by_task``)."""
    a, b = first.group_names, ds.group_names
    if len(a) != len(b):
        raise UserError(f"datasets with different numbers of segmentation groups: {first.path} has {a}, "
                        f"{ds.path} has {b}; a multi-task model reads the masks by position")
    for name in set(a) & set(b):
        if a.index(name) != b.index(name):
            raise UserError(f"datasets with segmentation groups in another order: {first.path} has {a}, "
                            f"{ds.path} has {b} ({name!r} at positions {a.index(name)} and {b.index(name)}); "
                            "a multi-task model reads the masks by position: convert them with the groups in one order")


def _observed(ds) -> str:
    return "ManiSkill3 state observations (--obs.mode state)" if ds.obs_mode == "state" else "point clouds"


def check_same_observation(first, ds, what: str) -> None:
    """``ds`` (``what``: how the user gave it) must observe as the training data ``first`` does."""
    if ds.obs_mode != first.obs_mode:
        raise UserError(f"{what} {ds.path} holds {_observed(ds)}, the training data {first.path} {_observed(first)}")


def _frame_keys(ds) -> tuple[str, ...]:
    """What a batch takes of each frame: the observation's arrays and the action."""
    return (*ds.obs_keys, "action")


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
        "group_specs": {ds.task: ds.manifest["group_spec"] for ds in datasets},  # each task's own patterns
        "group_names": first["group_names"],
        "group_names_by_task": {ds.task: ds.group_names for ds in datasets},  # one role per position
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


class TaskStreams:
    def __init__(self, datasets: list[Dataset], members: int, seed: int, bootstrap: bool, val_fraction: float,
                 member_offset: int = 0, task_sampling: str = "balanced", val_datasets: list[Dataset] | None = None):
        if task_sampling not in ("balanced", "pooled"):
            raise UserError(f"--task-sampling must be balanced or pooled, not {task_sampling!r}")
        if val_datasets and val_fraction > 0:
            raise UserError("validation from --val-data or from held-out episodes (--val-fraction), not both")
        self.datasets = datasets
        self.members = members
        self.task_sampling = task_sampling
        self.train_frames, self.val_frames, self.samplers = [], [], []
        for t, ds in enumerate(datasets):
            train, val = ds.split(val_fraction, seed=seed)
            if len(train) == 0:
                raise UserError(f"{ds.path}: no training frames left after the validation split")
            self.train_frames.append(train)
            self.val_frames.append(val)
            self.samplers.append(BootstrapSampler(train, members, seed=seed * 1000 + t, bootstrap=bootstrap,
                                                  member_offset=member_offset))
        # separate validation datasets: (task index, dataset, all its frames)
        self.val_sets = []
        tasks = [ds.task for ds in datasets]
        for vd in val_datasets or []:
            if vd.task not in tasks:
                raise UserError(f"--val-data {vd.path} is of task {vd.task}, not one trained on ({', '.join(tasks)})")
            first = datasets[tasks.index(vd.task)]
            check_same_observation(first, vd, "--val-data")
            if (vd.action_dim, vd.state_dim, vd.group_names, vd.points) != (first.action_dim, first.state_dim,
                                                                            first.group_names, first.points):
                raise UserError(f"--val-data {vd.path} does not match the training data of {vd.task} "
                                "(actions, state, groups or points differ)")
            if vd.manifest.get("content_hash") in {ds.manifest.get("content_hash") for ds in datasets}:
                from bagbc.progress import console

                console.print(f"warning: --val-data {vd.path} holds the same frames as a training dataset: its "
                              "loss is not held out (give demonstrations the run does not train on)")
            self.val_sets.append((tasks.index(vd.task), vd, np.arange(vd.num_frames)))

    @property
    def num_tasks(self) -> int:
        return len(self.datasets)

    def task_batch_sizes(self, batch_size: int) -> list[int]:
        """How many of a member's ``batch_size`` samples each task gives: as equal as can be
        (balanced), or in proportion to the tasks' training frames, largest remainders first (pooled)."""
        T = self.num_tasks
        if self.task_sampling == "balanced" or T == 1:
            return [batch_size // T + (t < batch_size % T) for t in range(T)]
        frames = np.array([len(f) for f in self.train_frames], dtype=np.float64)
        exact = batch_size * frames / frames.sum()
        sizes = np.floor(exact).astype(int)
        for t in np.argsort(-(exact - sizes), kind="stable")[: batch_size - sizes.sum()]:
            sizes[t] += 1
        return sizes.tolist()

    def step_indices(self, step: int, batch_size: int) -> list[np.ndarray]:
        """Per task: (members, that task's batch size) frame indices for this step."""
        return [s.indices(step, n) for s, n in zip(self.samplers, self.task_batch_sizes(batch_size))]

    def load(self, per_task: list[np.ndarray]) -> dict[str, np.ndarray]:
        """Read the frames; arrays shaped (members, batch, ...), plus the task index."""
        parts = []
        for t, idx in enumerate(per_task):
            if idx.size == 0:
                continue
            M, n = idx.shape
            fr = self.datasets[t].read(idx.reshape(-1))
            fr = {k: fr[k].reshape(M, n, *fr[k].shape[1:]) for k in _frame_keys(self.datasets[t])}
            fr["task"] = np.full((M, n), t, dtype=np.int64)
            parts.append(fr)
        batch = {k: np.concatenate([p[k] for p in parts], axis=1) for k in parts[0]}
        for k in ("xyz", "state", "action"):
            if k in batch and not np.isfinite(batch[k]).all():
                bad = [self.datasets[t].path for t, idx in enumerate(per_task) if idx.size]
                raise UserError(f"NaN or inf in the '{k}' of a training batch (from {', '.join(map(str, bad))}); "
                                "the dataset is corrupt: reconvert it")
        return batch

    def val_batch(self, limit: int = 512, seed: int = 0) -> dict[str, np.ndarray] | None:
        """A fixed validation set (the same frames for every member), or None without one."""
        rng = np.random.default_rng(seed)
        if self.val_sets:
            total = sum(len(f) for _, _, f in self.val_sets)
            parts = []
            for t, vd, frames in self.val_sets:
                n = min(len(frames), max(1, limit * len(frames) // total))
                idx = np.sort(rng.choice(frames, n, replace=False))
                fr = vd.read(idx)
                fr = {k: fr[k][None] for k in _frame_keys(vd)}
                fr["task"] = np.full((1, n), t, dtype=np.int64)
                parts.append(fr)
            return {k: np.concatenate([p[k] for p in parts], axis=1) for k in parts[0]}
        per_task = []
        total = sum(len(v) for v in self.val_frames)
        if total == 0:
            return None
        for v in self.val_frames:
            n = min(len(v), max(1, limit * len(v) // total)) if len(v) else 0
            sel = np.sort(rng.choice(v, n, replace=False)) if n else np.zeros(0, np.int64)
            per_task.append(sel[None])
        return self.load(per_task)


class Prefetcher:
    """Loads the batches of the coming steps in a background thread (h5py and numpy release
    the GIL while torch computes), keeping at most ``depth`` ready."""

    def __init__(self, streams: TaskStreams, batch_size: int, start: int, stop: int, depth: int = 2):
        self.q: queue.Queue = queue.Queue(maxsize=depth)
        self._stop = threading.Event()

        def work():
            try:
                for k in range(start, stop):
                    if self._stop.is_set():
                        return
                    self.q.put((k, streams.load(streams.step_indices(k, batch_size))))
            except BaseException as e:  # hand the error to the training loop
                self.q.put((None, e))

        self.thread = threading.Thread(target=work, daemon=True)
        self.thread.start()

    def get(self, step: int) -> dict[str, np.ndarray]:
        k, batch = self.q.get()
        if k is None:
            raise batch
        assert k == step, f"prefetcher out of order: {k} != {step}"
        return batch

    def close(self, timeout: float = 60.0) -> None:
        """Stop the thread and wait for it: its batch in progress is finished and dropped. A thread
        left reading would hold h5py's lock while the interpreter exits, and the exit's own h5py
        clean-up would wait for that lock for ever: an interrupted run would hang at exit."""
        self._stop.set()
        deadline = time.monotonic() + timeout
        while self.thread.is_alive() and time.monotonic() < deadline:
            try:
                while True:  # room for the batch it is putting, so that it reaches the stop check
                    self.q.get_nowait()
            except queue.Empty:
                pass
            self.thread.join(0.05)


def to_torch(batch: dict[str, np.ndarray], device) -> dict[str, torch.Tensor]:
    out = {}
    for k, v in batch.items():
        t = torch.from_numpy(np.ascontiguousarray(v))
        out[k] = t.to(device, non_blocking=True)
    return out
