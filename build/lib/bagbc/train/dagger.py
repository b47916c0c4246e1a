"""DAgger with the ensemble as the teacher: frames visited in the simulator, labelled by the teacher.

``bagbc distill --dagger-episodes K --dagger-rounds R`` splits the student's steps into R equal
segments. Before segment r, K episodes per task are rolled out in the simulator (training objects
only, for tasks with object splits; episode seeds ``DAGGER_SEED_BASE + r * K + i``, apart from the
demonstrations' and from evaluation's): round 0 by the teacher, round r >= 1 by the student as
trained so far, so that later rounds visit the states the student's own mistakes lead to. Every
visited frame (the policy's input at each step) joins the training frames for the rest of the run
and is labelled by the teacher (its mean action; the student's loss labels it again on the
perturbed input, as every frame). Mixing: the pool (demonstration frames plus every round's frames
so far) is sampled uniformly, each frame as likely as any other.

Each round's frames are kept in ``RUN/dagger/round_R.npz`` (written atomically), so a resumed run
trains on exactly the frames the interrupted one did.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from bagbc.errors import UserError

#: DAgger episode seeds: round r, episode i is ``DAGGER_SEED_BASE + r * K + i`` (below evaluation's 1,000,000).
DAGGER_SEED_BASE = 500_000


def _keys(obs_keys) -> tuple[str, ...]:
    """The arrays kept of a visited frame: the observation's (the model's inputs) and the label."""
    return (*obs_keys, "action")


def dagger_seeds(round_: int, episodes: int) -> list[int]:
    return [DAGGER_SEED_BASE + round_ * episodes + i for i in range(episodes)]


def check_dagger(episodes: int, rounds: int, max_steps: int | None) -> None:
    if episodes < 0 or rounds < 1:
        raise UserError("--dagger-episodes must be 0 or more and --dagger-rounds at least 1")
    if episodes * rounds >= 400_000:
        raise UserError("--dagger-episodes x --dagger-rounds must stay below 400000 (their seeds would meet evaluation's)")
    if max_steps is not None and max_steps < 1:
        raise UserError("--dagger-max-steps must be at least 1")


def round_starts(steps: int, rounds: int) -> list[int]:
    """The training step at which each round's frames join (round 0: step 0)."""
    return [r * steps // rounds for r in range(rounds)]


def _recorder(model, meta: dict, task: str, device, label):
    """A :class:`~bagbc.policy.Policy` of ``model`` for :func:`~bagbc.evaluate.rollout.run_episodes`
    that keeps every frame it acts on, with the teacher's label (``label``) of it."""
    from bagbc.policy import Policy

    class _Recorder(Policy):
        def __init__(self):
            super().__init__(model, meta, task=task, device=device)
            self.frames: list[dict] = []

        @torch.no_grad()
        def act_frames(self, frames: dict) -> dict[str, torch.Tensor]:
            out = super().act_frames(frames)
            x = {k: torch.as_tensor(frames[k]).to(self.device) for k in self.model.inputs}
            t = None
            if self.model.cfg.num_tasks > 1:
                t = torch.full((x["state"].shape[0],), self.task_index, dtype=torch.long, device=self.device)
            action = label(**self.model.select_inputs(x), task=t)
            self.frames.append({**{k: v.cpu().numpy() for k, v in x.items()}, "action": action.float().cpu().numpy()})
            return out

    return _Recorder()


def collect_round(path: Path, policy, label, meta: dict, round_: int, episodes: int, max_steps: int | None,
                  device) -> list[dict[str, np.ndarray]]:
    """Round ``round_``'s frames per task: read from ``path`` if it was collected, else rolled out
    by ``policy`` (a model: the teacher's or the student's; labelled by ``label``, the teacher
    target) and written there."""
    from bagbc.evaluate.rollout import run_episodes
    from bagbc.progress import console
    from bagbc.tasks import get_task

    tasks = meta["tasks"]
    keys = _keys(policy.inputs)
    if path.exists():
        with np.load(path) as z:
            return [{k: z[f"{t}/{k}"] for k in keys} for t in range(len(tasks))]
    was = policy.training
    out = []
    try:
        for task in tasks:
            rec = _recorder(policy, meta, task, device, label)  # puts the model in eval mode
            # never the validation or test objects
            spec = rec.env_spec(max_steps or rec.max_steps, split="train" if get_task(task).splits else None)
            eps, _ = run_episodes(rec, spec, dagger_seeds(round_, episodes), 1)
            frames = {k: np.concatenate([f[k] for f in rec.frames]) for k in keys}
            ok = sum(bool(e["success_once"]) for e in eps)
            console.print(f"dagger round {round_}: {len(eps)} episode(s) of {task} by the "
                          f"{'teacher' if round_ == 0 else 'student'} ({ok} successful), "
                          f"{len(frames['state'])} frames labelled by the teacher")
            out.append(frames)
    finally:
        policy.train(was)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.npz")
    np.savez_compressed(tmp, **{f"{t}/{k}": v for t, f in enumerate(out) for k, v in f.items()})
    os.replace(tmp, path)
    return out


class FramePool:
    """A dataset plus frames visited by DAgger, for :class:`~bagbc.train.data.TaskStreams`: the
    extra frames are training frames (indices after the dataset's), never validation ones."""

    def __init__(self, dataset, extra: list[dict[str, np.ndarray]]):
        self.dataset = dataset
        self.keys = _keys(dataset.obs_keys)
        like = dataset.read([0])
        self.extra = {k: np.concatenate([e[k] for e in extra]).astype(like[k].dtype, copy=False) for k in self.keys}
        self.base = dataset.num_frames

    def __getattr__(self, name):
        return getattr(self.dataset, name)

    @property
    def num_frames(self) -> int:
        return self.base + len(self.extra["state"])

    def split(self, val_fraction: float = 0.1, seed: int = 0):
        train, val = self.dataset.split(val_fraction, seed=seed)
        return np.concatenate([train, np.arange(self.base, self.num_frames)]), val

    def read(self, indices) -> dict[str, np.ndarray]:
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        mine = idx >= self.base
        own = self.dataset.read(idx[~mine])
        out = {}
        for k in self.keys:
            a = np.empty((len(idx), *self.extra[k].shape[1:]), dtype=self.extra[k].dtype)
            a[~mine] = own[k]
            a[mine] = self.extra[k][idx[mine] - self.base]
            out[k] = a
        return out
