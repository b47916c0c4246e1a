"""Stacked layers: each parameter has a leading member axis M, so one call runs all members.

Initialisation follows the challenge baseline (Xavier-normal weights, zero biases), drawn per
member from a generator seeded by (seed, member): member j is the same network whatever M is.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from bagbc.streams import dropout_seed, init_generators


def member_generators(seed: int, members: int, offset: int = 0) -> list[torch.Generator]:
    return init_generators(seed, members, offset)


class DropoutRng:
    """Where stacked dropout draws its masks: member j's masks at training step k come from a
    generator seeded by (seed, j, k, call), so they do not depend on which other members share the
    forward pass (or the machine). ``Ensemble.set_step(k)`` moves it to step k."""

    def __init__(self, seed: int, members: list[int]):
        self.seed, self.members = int(seed), list(members)
        self.step, self.calls = 0, 0

    def masks(self, shape: torch.Size, p: float, device) -> torch.Tensor:
        """(M, *shape) keep-masks scaled by 1 / (1 - p)."""
        self.calls += 1
        out = []
        for j in self.members:
            g = torch.Generator(device=device)
            g.manual_seed(dropout_seed(self.seed, j, self.step, self.calls))
            out.append(torch.rand(shape, generator=g, device=device) >= p)
        return torch.stack(out).to(torch.get_default_dtype()) / (1.0 - p)


class StackedDropout(nn.Module):
    """Dropout whose masks are drawn per member from a :class:`DropoutRng`."""

    def __init__(self, p: float, rng: DropoutRng):
        super().__init__()
        self.p = float(p)
        self._rng = [rng]  # a list: keep the shared object out of the module tree

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.p == 0.0:
            return x
        return x * self._rng[0].masks(x.shape[1:], self.p, x.device).to(x.dtype)


def dropout(p: float, rng: DropoutRng) -> nn.Module:
    return StackedDropout(p, rng) if p else nn.Identity()


def xavier_normal(shape: tuple[int, ...], fan_in: int, fan_out: int, gens: list[torch.Generator]) -> torch.Tensor:
    std = math.sqrt(2.0 / (fan_in + fan_out))
    return torch.stack([torch.randn(shape, generator=g) * std for g in gens])


class StackedLinear(nn.Module):
    """``y[m] = x[m] @ W[m] + b[m]`` for every member m; optional extra axes ``groups`` (e.g. one
    weight per PointNet) sit between the member axis and the matrix. ``init``: "xavier" (the
    challenge baseline's, the module docstring) or "torch" (``torch.nn.Linear``'s default)."""

    def __init__(self, fan_in: int, fan_out: int, gens: list[torch.Generator], groups: tuple[int, ...] = (),
                 init: str = "xavier"):
        super().__init__()
        shape = (*groups, fan_in, fan_out)
        if init == "torch":  # torch.nn.Linear's own: weight and bias U(-1/sqrt(fan_in), 1/sqrt(fan_in))
            bound = 1.0 / math.sqrt(fan_in)
            self.weight = nn.Parameter(torch.stack([(torch.rand(shape, generator=g) * 2 - 1) * bound for g in gens]))
            self.bias = nn.Parameter(torch.stack([(torch.rand((*groups, fan_out), generator=g) * 2 - 1) * bound
                                                  for g in gens]))
            return
        self.weight = nn.Parameter(xavier_normal(shape, fan_in, fan_out, gens))
        self.bias = nn.Parameter(torch.zeros(len(gens), *groups, fan_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (M, ..., fan_in) for a layer without groups."""
        M = x.shape[0]
        y = torch.bmm(x.reshape(M, -1, x.shape[-1]), self.weight)
        return y.reshape(*x.shape[:-1], -1) + self.bias.view(M, *([1] * (x.dim() - 2)), -1)

    def grouped(self, x: torch.Tensor) -> torch.Tensor:
        """x: (M, B, G, fan_in) with one weight per group g (groups=(G,))."""
        return torch.einsum("mbgi,mgio->mbgo", x, self.weight) + self.bias.unsqueeze(1)


class StackedLayerNorm(nn.Module):
    def __init__(self, dim: int, members: int):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(members, dim))
        self.bias = nn.Parameter(torch.zeros(members, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = nn.functional.layer_norm(x, x.shape[-1:])
        shape = (x.shape[0], *([1] * (x.dim() - 2)), -1)
        return y * self.weight.view(shape) + self.bias.view(shape)


def _attend(q, k, v, key_mask, dropout: nn.Module):
    """q (M,B,H,Q,L), k/v (M,B,H,T,L), key_mask (M,B,T) True where the key exists."""
    score = torch.einsum("mbhql,mbhtl->mbhqt", q, k) / math.sqrt(q.shape[-1])
    score = score.masked_fill(~key_mask[:, :, None, None, :], float("-inf"))
    return torch.einsum("mbhqt,mbhtl->mbhql", dropout(score.softmax(-1)), v)


class StackedSelfAttention(nn.Module):
    """Multi-head self-attention without biases (per head: E -> L for q, k, v; L -> E out).

    Two dropout sites, as ManiSkill-Learn's ``MultiHeadSelfAttention``
    (mani_skill_learn/networks/modules/attention.py): on the attention probabilities and on the
    attention's output (after the output projection). ``p_out`` defaults to ``p_drop``."""

    def __init__(self, embed_dim: int, heads: int, head_dim: int, p_drop: float, gens, rng: DropoutRng,
                 p_out: float | None = None):
        super().__init__()
        fi, fo = embed_dim * head_dim, heads * head_dim  # torch's fans for an (H, E, L) tensor
        self.w_q = nn.Parameter(xavier_normal((heads, embed_dim, head_dim), fi, fo, gens))
        self.w_k = nn.Parameter(xavier_normal((heads, embed_dim, head_dim), fi, fo, gens))
        self.w_v = nn.Parameter(xavier_normal((heads, embed_dim, head_dim), fi, fo, gens))
        self.w_o = nn.Parameter(xavier_normal((heads, head_dim, embed_dim), head_dim * embed_dim, heads * embed_dim, gens))
        self.dropout = dropout(p_drop, rng)  # attention probabilities
        self.out_dropout = dropout(p_drop if p_out is None else p_out, rng)  # attention output

    def forward(self, x: torch.Tensor, key_mask: torch.Tensor) -> torch.Tensor:
        q = torch.einsum("mbte,mhel->mbhtl", x, self.w_q)
        k = torch.einsum("mbte,mhel->mbhtl", x, self.w_k)
        v = torch.einsum("mbte,mhel->mbhtl", x, self.w_v)
        out = _attend(q, k, v, key_mask, self.dropout)
        return self.out_dropout(torch.einsum("mbhtl,mhle->mbte", out, self.w_o))


class StackedAttentionPooling(nn.Module):
    """Attention with one learned query per head: (M, B, T, E) -> (M, B, E)."""

    def __init__(self, embed_dim: int, heads: int, head_dim: int, gens):
        super().__init__()
        fi, fo = embed_dim * head_dim, heads * head_dim
        self.q = nn.Parameter(xavier_normal((heads, 1, head_dim), head_dim, heads * head_dim, gens))
        self.w_k = nn.Parameter(xavier_normal((heads, embed_dim, head_dim), fi, fo, gens))
        self.w_v = nn.Parameter(xavier_normal((heads, embed_dim, head_dim), fi, fo, gens))
        self.w_o = nn.Parameter(xavier_normal((heads, head_dim, embed_dim), head_dim * embed_dim, heads * embed_dim, gens))

    def forward(self, x: torch.Tensor, key_mask: torch.Tensor) -> torch.Tensor:
        M, B = x.shape[:2]
        k = torch.einsum("mbte,mhel->mbhtl", x, self.w_k)
        v = torch.einsum("mbte,mhel->mbhtl", x, self.w_v)
        q = self.q.unsqueeze(1).expand(M, B, *self.q.shape[1:])
        out = _attend(q, k, v, key_mask, nn.Identity())
        return torch.einsum("mbhql,mhle->mbqe", out, self.w_o)[:, :, 0]


class StackedBlock(nn.Module):
    """Post-norm block as in the baseline: one LayerNorm after the attention and after the MLP."""

    def __init__(self, embed_dim: int, heads: int, head_dim: int, mlp_dim: int, p_drop: float, gens,
                 rng: DropoutRng, p_attn: float | None = None, p_attn_out: float | None = None):
        super().__init__()
        p_attn = p_drop if p_attn is None else p_attn
        self.attn = StackedSelfAttention(embed_dim, heads, head_dim, p_attn, gens, rng,
                                         p_attn if p_attn_out is None else p_attn_out)
        self.fc1 = StackedLinear(embed_dim, mlp_dim, gens)
        self.fc2 = StackedLinear(mlp_dim, embed_dim, gens)
        self.ln = StackedLayerNorm(embed_dim, len(gens))
        self.dropout = dropout(p_drop, rng)  # after the MLP

    def forward(self, x: torch.Tensor, key_mask: torch.Tensor) -> torch.Tensor:
        x = self.ln(x + self.attn(x, key_mask))
        return self.ln(x + self.dropout(self.fc2(torch.relu(self.fc1(x)))))
