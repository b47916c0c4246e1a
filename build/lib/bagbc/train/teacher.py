"""The teacher of a distillation as the target function of a :class:`~bagbc.train.learner.Learner`
(see :mod:`bagbc.train.distill`)."""

from __future__ import annotations

from pathlib import Path

import torch

from bagbc.errors import UserError

#: The model meta that must agree between the teacher and the student's data.
_SAME_OBSERVATION = ("tasks", "control_mode", "obs", "group_spec", "group_names", "state_layout")


class TeacherTarget:
    """The target function of a distilling learner: the teacher ensemble's mean action (env units)
    on the inputs as the student sees them. Deterministic: the teacher is in eval mode (no dropout)."""

    def __init__(self, teacher, info: dict, chunk: int = 256):
        self.teacher = teacher.eval()
        self.info = info
        self.chunk = chunk

    @torch.no_grad()
    def __call__(self, task=None, **inputs) -> torch.Tensor:
        """The teacher's mean action on one member's inputs (the frame arrays it reads, by name)."""
        t = self.teacher
        task = task if t.cfg.num_tasks > 1 else None
        n = len(inputs["state"])
        parts = []
        for a in range(0, n, self.chunk):  # bounded memory for big teachers and val sets
            s = slice(a, a + self.chunk)
            parts.append(t.act(**{k: inputs[k][s] for k in t.inputs},
                               task=None if task is None else task[s])["action"].float())
        return torch.cat(parts)


def load_teacher(path: Path, student_meta: dict, device) -> TeacherTarget:
    """The teacher model at ``path`` as a target function, checked against the student's data."""
    from dataclasses import asdict

    from bagbc.model.io import find_model_folder, load_model
    from bagbc.sim.observe import obs_config

    folder = find_model_folder(path)
    teacher, meta = load_model(folder, device)
    for k in _SAME_OBSERVATION:
        if k == "obs":  # as ObsConfigs: a model from before a setting existed had its default
            same = asdict(obs_config(meta[k])) == asdict(obs_config(student_meta[k]))
        else:
            same = meta.get(k) == student_meta.get(k)
        if not same:
            raise UserError(f"the teacher {folder} was trained with another {k} ({meta.get(k)!r}) than the "
                            f"student's data ({student_meta.get(k)!r}); distil it on its own datasets or --data observed as they were")
    have = {str(Path(d["path"]).resolve()): d["content_hash"] for d in meta.get("datasets", [])}
    for d in student_meta["datasets"]:  # the teacher's own data, re-made since: its labels are not the data's
        if have.get(str(Path(d["path"]).resolve()), d["content_hash"]) != d["content_hash"]:
            raise UserError(f"{d['path']} changed since the teacher {folder} trained on it (content hash differs)")
    info = {"path": str(folder.resolve()), "members": teacher.cfg.members, "step": meta.get("step")}
    return TeacherTarget(teacher, info)
