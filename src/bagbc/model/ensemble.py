"""The ensemble of PointNet+Transformer learners (M members, stacked weights, one forward).

Inputs carry a leading member axis (M, B, ...): with bootstrap each member sees its own batch.
Inputs without it (B, ...) are shared by all members (inference on one observation).

Normalisation lives in the module (buffers), so a checkpoint is self-contained: states are
standardised with the dataset's statistics (or fed raw, ``state_input="raw"``), the network
predicts standardised actions (or raw ones, ``loss="raw"``) through a tanh scaled to the action
range, and :meth:`act` returns actions in the env's units.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from bagbc.model.config import ModelConfig
from bagbc.model.layers import (
    DropoutRng,
    StackedAttentionPooling,
    StackedBlock,
    StackedLinear,
    dropout,
    member_generators,
    xavier_normal,
)
from bagbc.model.pointnet import GroupedPointNets
from bagbc.streams import diversity_basis_rng


def diversity_basis(dim: int, seed: int, member: int) -> torch.Tensor:
    """The ensemble paper §2.4: eigenvectors of a symmetric matrix with U(0,1) entries, an orthogonal basis."""
    rng = diversity_basis_rng(seed, member)
    a = rng.uniform(0.0, 1.0, size=(dim, dim))
    a = np.triu(a) + np.triu(a, 1).T  # symmetric, entries U(0,1)
    _, vecs = np.linalg.eigh(a)
    return torch.from_numpy(vecs.astype(np.float32))


class Ensemble(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        M, E = cfg.members, cfg.embed_dim
        gens = member_generators(cfg.seed, M, cfg.member_offset)
        self.dropout_rng = DropoutRng(cfg.seed, list(range(cfg.member_offset, cfg.member_offset + M)))
        S = cfg.state_in
        self.pointnets = GroupedPointNets(cfg.num_groups, S, cfg.pn_hidden, E, gens)
        self.state1 = StackedLinear(S, E, gens)
        self.state2 = StackedLinear(E, E, gens)
        self.task_token = nn.Parameter(xavier_normal((1, E), E, E, gens))
        self.blocks = nn.ModuleList(
            [StackedBlock(E, cfg.heads, cfg.head_dim, cfg.mlp_dim, cfg.dropout, gens, self.dropout_rng,
                          p_attn=cfg.attn_prob_dropout, p_attn_out=cfg.attn_out_dropout)
             for _ in range(cfg.blocks)]
        )
        self.pool = StackedAttentionPooling(E, cfg.heads, cfg.head_dim, gens)
        self.head1 = StackedLinear(E, cfg.head_hidden, gens)
        self.head2 = StackedLinear(cfg.head_hidden, cfg.action_dim, gens)
        self.head_dropout = dropout(cfg.head_dropout, self.dropout_rng)
        basis = (torch.stack([diversity_basis(E, cfg.seed, cfg.member_offset + j) for j in range(M)])
                 if cfg.feature_diversity
                 else torch.eye(E).expand(M, E, E).clone())
        self.register_buffer("basis", basis)
        A, Sd = cfg.action_dim, cfg.state_dim
        self.register_buffer("state_mean", torch.zeros(Sd))
        self.register_buffer("state_std", torch.ones(Sd))
        self.register_buffer("action_mean", torch.zeros(A))
        self.register_buffer("action_std", torch.ones(A))
        self.register_buffer("action_low", -torch.ones(A))  # in standardised units
        self.register_buffer("action_high", torch.ones(A))

    def set_step(self, step: int) -> None:
        """Training step whose dropout masks the next forward passes draw (see DropoutRng)."""
        self.dropout_rng.step, self.dropout_rng.calls = int(step), 0

    # -- normalisation --------------------------------------------------------------------------
    def set_normalization(self, state_mean, state_std, action_mean, action_std, action_low, action_high,
                          min_std: float = 1e-3) -> None:
        """Install dataset statistics; the action range is the env's, in standardised units.

        A dimension that never varies in the data (std ~ 0, e.g. a gripper kept closed) is left
        unscaled (std 1): dividing by a tiny std would blow its range and its loss up.
        """
        t = lambda v: torch.as_tensor(np.asarray(v, dtype=np.float32))  # noqa: E731

        def safe(std):
            std = t(std)
            return torch.where(std < 1e-6, torch.ones_like(std), std.clamp(min=min_std))

        s_mean, s_std = t(state_mean), safe(state_std)
        a_mean, a_std = t(action_mean), safe(action_std)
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

    # -- forward --------------------------------------------------------------------------------
    def forward(self, xyz, rgb, group, state, task=None, form: str = "efficient") -> torch.Tensor:
        """Standardised actions (M, B, A).

        xyz (M,B,P,3) float metres; rgb (M,B,P,3) uint8 or float in [0,1]; group (M,B,P) uint8
        (255 = padding); state (M,B,S) raw; task (M,B) int task index for multi-task models.
        """
        dt = self.basis.dtype
        # inputs without the member axis are shared: they get a member axis of size 1, which the
        # efficient PointNets run for all members at once (the masked form expands it)
        lift = lambda x, dims: x if x.dim() == dims else x.unsqueeze(0)  # noqa: E731
        xyz = lift(xyz, 4).to(dt) * self.cfg.xyz_scale
        rgb = lift(rgb, 4)
        rgb = rgb.to(dt) / 255.0 if rgb.dtype == torch.uint8 else rgb.to(dt)
        group = lift(group, 3)
        state = (lift(state, 3).to(dt) - self.state_mean) / self.state_std
        if self.cfg.num_tasks > 1:
            if task is None:
                raise ValueError("a multi-task model needs the task index of each sample")
            onehot = nn.functional.one_hot(lift(task, 2).long(), self.cfg.num_tasks).to(state.dtype)
            state = torch.cat([state, onehot], -1)
        if form == "masked" or xyz.shape[0] != 1:
            M = self.cfg.members
            xyz, rgb, group = (t.expand(M, *t.shape[1:]) for t in (xyz, rgb, group))
        state = state.expand(self.cfg.members, *state.shape[1:])
        return self.features_to_action(self.global_feature(xyz, rgb, group, state, form))

    def global_feature(self, xyz, rgb, group, state, form: str = "efficient") -> torch.Tensor:
        """g (M, B, E): the Transformer's attention-pooled feature."""
        M, B = state.shape[:2]
        pn = self.pointnets.forward_masked if form == "masked" else self.pointnets.forward
        pn_tokens, present = pn(xyz, rgb, group, state)  # (M,B,NP,E), (M,B,NP)
        s_tok = self.state2(torch.relu(self.state1(state))).unsqueeze(2)
        task = self.task_token.view(M, 1, 1, -1).expand(M, B, 1, -1)
        x = torch.cat([task, s_tok, pn_tokens], 2)
        ones = torch.ones(M, B, 2, dtype=torch.bool, device=x.device)
        key_mask = torch.cat([ones, present], 2)
        for blk in self.blocks:
            x = blk(x, key_mask)
        return self.pool(x, key_mask)

    def features_to_action(self, g: torch.Tensor) -> torch.Tensor:
        f = torch.bmm(g, self.basis)  # f_j = g_j B_j
        h = torch.relu(self.head1(self.head_dropout(f)))
        y = self.head2(self.head_dropout(h))
        lo, hi = self.action_low, self.action_high
        return lo + (hi - lo) * (torch.tanh(y) + 1) / 2

    @torch.no_grad()
    def act(self, xyz, rgb, group, state, task=None) -> dict[str, torch.Tensor]:
        """Bagging: the members' mean action, each member's action, and their spread (env units)."""
        members = self.denormalize_action(self.forward(xyz, rgb, group, state, task))
        return {"action": members.mean(0), "members": members,
                "spread": members.std(0, unbiased=False) if self.cfg.members > 1 else torch.zeros_like(members[0])}

    # -- members --------------------------------------------------------------------------------
    def member(self, j: int) -> "Ensemble":
        """Member j as a one-member ensemble (a single learner)."""
        cfg = self.cfg.replace(members=1, member_offset=self.cfg.member_offset + j)
        out = Ensemble(cfg).to(device=self.basis.device, dtype=self.basis.dtype).train(self.training)
        sd = {}
        for k, v in self.state_dict().items():
            sd[k] = v if k in _SHARED_BUFFERS else v[j : j + 1]
        out.load_state_dict(sd)
        return out

    @staticmethod
    def assemble(learners: list["Ensemble"]) -> "Ensemble":
        """Stack several ensembles (or single learners) into one."""
        cfgs = [l.cfg.replace(members=1, seed=0, member_offset=0) for l in learners]
        if any(c != cfgs[0] for c in cfgs):
            raise ValueError("only learners with the same architecture can be assembled")
        total = sum(l.cfg.members for l in learners)
        first = learners[0]
        out = Ensemble(first.cfg.replace(members=total)).to(device=first.basis.device, dtype=first.basis.dtype)
        out.train(first.training)
        sd = {}
        for k in out.state_dict():
            if k in _SHARED_BUFFERS:
                sd[k] = learners[0].state_dict()[k]
            else:
                sd[k] = torch.cat([l.state_dict()[k] for l in learners])
        out.load_state_dict(sd)
        return out

    def num_parameters(self, per_member: bool = True) -> int:
        n = sum(p.numel() for p in self.parameters() if p.requires_grad)
        return n // self.cfg.members if per_member else n


_SHARED_BUFFERS = {"state_mean", "state_std", "action_mean", "action_std", "action_low", "action_high"}
