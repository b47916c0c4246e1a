"""The state MLP: M learners of ManiSkill3's state vector, held as stacked weights.

The privileged-state baseline ManiSkill3's users know (examples/baselines/bc/bc.py, its Actor):
the flat state observation (``obs_mode="state"``) -> 256 -> 256 -> action, ReLU between, a
linear output, ``torch.nn.Linear``'s default initialisation (``ModelConfig.mlp_hidden`` sets the
widths). As bagbc's every model it is an ensemble of M such learners (one batched forward,
member j's weights a function of (seed, j) alone, bootstrap in the training data), with the
normalisation and bagging of :class:`~bagbc.model.base.StackedModel`: with ``state_input="raw"``
and ``loss="raw"`` (the state-mlp training preset) the network sees the state and predicts the
action as recorded, as ManiSkill3's does. Unlike the PointNet+Transformer's tanh head, the output
is not bounded to the action range (ManiSkill3's controllers clip).

``feature_diversity`` (the ensemble paper §2.4) projects each member's last hidden layer by its
own fixed orthogonal basis, as the PointNet+Transformer projects its global feature.
"""

from __future__ import annotations

import torch

from bagbc.model.base import StackedModel
from bagbc.model.config import ModelConfig
from bagbc.model.ensemble import diversity_basis
from bagbc.model.layers import StackedLinear, member_generators


class StateMLP(StackedModel):
    """The mlp family (``ModelConfig.family`` "mlp"): ManiSkill3 state vectors."""

    obs_mode = "state"

    def __init__(self, cfg: ModelConfig):
        super().__init__(cfg)
        M = cfg.members
        gens = member_generators(cfg.seed, M, cfg.member_offset)
        widths = [cfg.state_in, *cfg.mlp_hidden]
        self.hidden = torch.nn.ModuleList(
            [StackedLinear(a, b, gens, init="torch") for a, b in zip(widths[:-1], widths[1:])])
        self.out = StackedLinear(widths[-1], cfg.action_dim, gens, init="torch")
        H = widths[-1]
        basis = (torch.stack([diversity_basis(H, cfg.seed, cfg.member_offset + j) for j in range(M)])
                 if cfg.feature_diversity else torch.eye(H).expand(M, H, H).clone())
        self.register_buffer("basis", basis)

    def forward(self, state, task=None) -> torch.Tensor:
        """Actions (M, B, A) in the model's units (raw or standardised, ``cfg.loss``).

        state (M,B,S) raw (or (B,S), shared by all members); task (M,B) or (B,) int task index
        for multi-task models."""
        lift = lambda x, dims: x if x.dim() == dims else x.unsqueeze(0)  # noqa: E731
        h = self.standardise_state(lift(state, 3), None if task is None else lift(task, 2), self.basis.dtype)
        h = h.expand(self.cfg.members, *h.shape[1:])
        for layer in self.hidden:
            h = torch.relu(layer(h))
        if self.cfg.feature_diversity:
            h = torch.bmm(h, self.basis)
        return self.out(h)
