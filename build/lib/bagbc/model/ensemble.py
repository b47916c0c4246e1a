"""The ensemble of PointNet+Transformer learners (M members, stacked weights, one forward).

Inputs carry a leading member axis (M, B, ...): with bootstrap each member sees its own batch.
Inputs without it (B, ...) are shared by all members (inference on one observation).

Normalisation lives in the module (buffers), so a checkpoint is self-contained: states are
standardised with the dataset's statistics (or fed raw, ``state_input="raw"``), the network
predicts standardised actions (or raw ones, ``loss="raw"``) through a tanh scaled to the action
range, and :meth:`act` returns actions in the env's units. That, bagging (``act``) and the
members (``member``, ``assemble``) are every family's: :class:`bagbc.model.base.StackedModel`.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from bagbc.model.base import SHARED_BUFFERS, StackedModel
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


class Ensemble(StackedModel):
    """The PointNet+Transformer family (``ModelConfig.family`` "pointnet-transformer"): point clouds."""

    obs_mode = "pointcloud"

    def __init__(self, cfg: ModelConfig):
        super().__init__(cfg)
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
        state = self.standardise_state(lift(state, 3), None if task is None else lift(task, 2), dt)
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


#: (the name before every family shared them)
_SHARED_BUFFERS = SHARED_BUFFERS
