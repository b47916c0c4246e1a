"""What every bagbc model family shares: M members held as stacked weights, and the normalisation
and acting around them.

A family (:class:`~bagbc.model.ensemble.Ensemble`, the PointNet+Transformer of point clouds;
:class:`~bagbc.model.mlp.StateMLP`, the MLP of ManiSkill3 states) subclasses
:class:`StackedModel`, says which observation mode it reads (``obs_mode``; its frame arrays,
``inputs``, come from :data:`bagbc.sim.observe.OBS_MODES`), and defines ``forward(**inputs,
task=None)``: the members' actions (M, B, A) in the model's units. Everything else is here:

- normalisation in the module (buffers), so a checkpoint is self-contained: states standardised
  with the dataset's statistics (or fed raw, ``state_input="raw"``), actions predicted
  standardised (or raw, ``loss="raw"``), :meth:`StackedModel.act` returning them in env units;
- bagging: ``act`` gives the members' mean action, each member's, and their spread;
- members: ``member(j)`` is member j alone, ``assemble`` stacks learners trained apart.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

#: The least std an action dimension is scaled by, as a fraction of its range (high - low): 0.01
#: for the [-1, 1] actions of every bagbc task (see ``set_normalization``).
ACTION_STD_FLOOR = 0.005

#: Buffers every member shares (the data's statistics and the env's action range).
SHARED_BUFFERS = {"state_mean", "state_std", "action_mean", "action_std", "action_low", "action_high"}


class StackedModel(nn.Module):
    #: The observation mode the family reads (a key of :data:`bagbc.sim.observe.OBS_MODES`).
    obs_mode: str = "pointcloud"

    def __init__(self, cfg):
        super().__init__()
        self.cfg = cfg
        A, Sd = cfg.action_dim, cfg.state_dim
        self.register_buffer("state_mean", torch.zeros(Sd))
        self.register_buffer("state_std", torch.ones(Sd))
        self.register_buffer("action_mean", torch.zeros(A))
        self.register_buffer("action_std", torch.ones(A))
        self.register_buffer("action_low", -torch.ones(A))  # in the model's units
        self.register_buffer("action_high", torch.ones(A))

    @property
    def inputs(self) -> tuple[str, ...]:
        """The frame arrays ``forward`` and ``act`` take (as keyword arguments)."""
        from bagbc.sim.observe import OBS_MODES

        return OBS_MODES[self.obs_mode]

    def select_inputs(self, frames: dict) -> dict:
        """The arrays of ``frames`` (torch tensors) this model reads, rgb as floats in [0, 1]."""
        x = {k: frames[k] for k in self.inputs}
        if "rgb" in x and x["rgb"].dtype == torch.uint8:
            x["rgb"] = x["rgb"].float() / 255.0
        return x

    @property
    def device(self) -> torch.device:
        return self.action_mean.device

    def set_step(self, step: int) -> None:
        """Training step whose dropout masks the next forward passes draw (see DropoutRng)."""
        rng = getattr(self, "dropout_rng", None)
        if rng is not None:
            rng.step, rng.calls = int(step), 0

    # -- normalisation --------------------------------------------------------------------------
    def set_normalization(self, state_mean, state_std, action_mean, action_std, action_low, action_high,
                          min_std: float = 1e-3) -> None:
        """Install dataset statistics; the action range is the env's, in the model's units.

        A dimension that never varies in the data (std ~ 0, e.g. a gripper kept closed) is left
        unscaled (std 1): dividing by a tiny std would blow its range and its loss up. An action
        dimension that barely varies is scaled by at least :data:`ACTION_STD_FLOOR` of its range:
        the mobile robot's idle right arm (chairs, buckets) holds still with corrections of std
        0.0001-0.0013 on three joints (range 2), which at the old floor of 0.001 weighed an error
        of 0.01 there as 10 standard deviations, 100 in the loss: the chairs' point-cloud
        learner ended its training at a loss of 0.35 against 0.08 on demonstrations under DART
        noise (where the arm corrects the noise, std 0.05), and erred 0.059 against 0.0072 on the
        same held-out validation demonstrations, 0.34 against 0.03 on the gripper alone.
        """
        t = lambda v: torch.as_tensor(np.asarray(v, dtype=np.float32))  # noqa: E731

        def safe(std, floor):
            std = t(std)
            return torch.where(std < 1e-6, torch.ones_like(std), torch.maximum(std, floor))

        span = (t(action_high) - t(action_low)).abs()
        s_mean, s_std = t(state_mean), safe(state_std, torch.tensor(min_std))
        a_mean, a_std = t(action_mean), safe(action_std, (ACTION_STD_FLOOR * span).clamp(min=min_std))
        for name, value in (("state_input", self.cfg.state_input), ("loss", self.cfg.loss)):
            if value not in ("raw", "standardised"):
                raise ValueError(f"{name} must be 'raw' or 'standardised', not {value!r}")
        if self.cfg.state_input == "raw":
            s_mean, s_std = torch.zeros_like(s_mean), torch.ones_like(s_std)
        if self.cfg.loss == "raw":
            a_mean, a_std = torch.zeros_like(a_mean), torch.ones_like(a_std)
        self.state_mean.copy_(s_mean)
        self.state_std.copy_(s_std)
        self.action_mean.copy_(a_mean)
        self.action_std.copy_(a_std)
        self.action_low.copy_((t(action_low) - a_mean) / a_std)
        self.action_high.copy_((t(action_high) - a_mean) / a_std)

    def normalize_action(self, a: torch.Tensor) -> torch.Tensor:
        return (a - self.action_mean) / self.action_std

    def denormalize_action(self, a: torch.Tensor) -> torch.Tensor:
        return a * self.action_std + self.action_mean

    def standardise_state(self, state: torch.Tensor, task, dtype) -> torch.Tensor:
        """The state as the network sees it: standardised (or raw), plus the task one-hot of a
        multi-task model."""
        state = (state.to(dtype) - self.state_mean) / self.state_std
        if self.cfg.num_tasks > 1:
            if task is None:
                raise ValueError("a multi-task model needs the task index of each sample")
            onehot = nn.functional.one_hot(task.long(), self.cfg.num_tasks).to(state.dtype)
            state = torch.cat([state, onehot], -1)
        return state

    # -- acting ---------------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, *args, **kwargs) -> dict[str, torch.Tensor]:
        """Bagging: the members' mean action, each member's action, and their spread (env units).
        Takes what ``forward`` takes."""
        members = self.denormalize_action(self.forward(*args, **kwargs))
        return {"action": members.mean(0), "members": members,
                "spread": members.std(0, unbiased=False) if self.cfg.members > 1 else torch.zeros_like(members[0])}

    @torch.no_grad()
    def dropout_spread(self, *args, samples: int, step: int = 0, **kwargs) -> torch.Tensor:
        """(B, A): the std (env units) of the action over ``samples`` forward passes with dropout on
        and everything else as at inference (each member's, averaged over members): a learner's own
        uncertainty, beside the members' disagreement. ``step`` picks the masks (see DropoutRng), so
        the same call gives the same spread; the actions ``act`` gives are untouched."""
        from bagbc.model.layers import StackedDropout

        drops = [m for m in self.modules() if isinstance(m, StackedDropout)]
        if samples < 2 or not drops:
            raise ValueError("dropout_spread needs samples >= 2 and a model with dropout")
        rep = lambda t: t.repeat(samples, *([1] * (t.dim() - 1))) if torch.is_tensor(t) else t  # noqa: E731
        was = [m.training for m in drops]
        self.set_step(step)
        try:
            for m in drops:
                m.train(True)
            out = self.forward(*[rep(a) for a in args], **{k: rep(v) for k, v in kwargs.items()})
        finally:
            for m, w in zip(drops, was):
                m.train(w)
        a = self.denormalize_action(out)  # (M, K * B, A), sample k's batch at [k * B: (k + 1) * B]
        a = a.view(a.shape[0], samples, -1, a.shape[-1])
        return a.std(1, unbiased=False).mean(0)

    # -- members --------------------------------------------------------------------------------
    def member(self, j: int) -> "StackedModel":
        """Member j as a one-member model (a single learner)."""
        cfg = self.cfg.replace(members=1, member_offset=self.cfg.member_offset + j)
        out = type(self)(cfg).to(device=self.action_mean.device, dtype=self.action_mean.dtype).train(self.training)
        sd = {}
        for k, v in self.state_dict().items():
            sd[k] = v if k in SHARED_BUFFERS else v[j : j + 1]
        out.load_state_dict(sd)
        return out

    @classmethod
    def assemble(cls, learners: list["StackedModel"]) -> "StackedModel":
        """Stack several models (or single learners) of one architecture into one."""
        cfgs = [l.cfg.replace(members=1, seed=0, member_offset=0) for l in learners]
        if any(c != cfgs[0] for c in cfgs) or any(type(l) is not type(learners[0]) for l in learners):
            raise ValueError("only learners with the same architecture can be assembled")
        total = sum(l.cfg.members for l in learners)
        first = learners[0]
        out = type(first)(first.cfg.replace(members=total)).to(device=first.action_mean.device,
                                                              dtype=first.action_mean.dtype)
        out.train(first.training)
        sd = {}
        for k in out.state_dict():
            if k in SHARED_BUFFERS:
                sd[k] = learners[0].state_dict()[k]
            else:
                sd[k] = torch.cat([l.state_dict()[k] for l in learners])
        out.load_state_dict(sd)
        return out

    def num_parameters(self, per_member: bool = True) -> int:
        n = sum(p.numel() for p in self.parameters() if p.requires_grad)
        return n // self.cfg.members if per_member else n
