"""From a ManiSkill3 point-cloud observation to what the policy sees.

One code path for conversion (building the dataset) and evaluation (running the policy), so a
trained policy meets exactly the kind of cloud it learned from. Everything here is batched torch:
on CPU for conversion and CPU evaluation, on CUDA under ManiSkill3's GPU simulation.

A frame is, with P the point budget and S the state width:
  xyz (P, 3) float32 world coordinates; rgb (P, 3) uint8; group (P,) uint8 (0..C-1 masks,
  C background, 255 padding); state (S,) float32.

Downsampling follows the challenge baseline: each mask keeps up to ``per_group`` points, masked
points are topped up to ``masked_total``, background fills the rest of the budget; if the
background runs short, remaining masked points fill in, and only then is the frame zero-padded
(group 255 marks padding).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from bagbc.sim.groups import DROP, PAD, GroupSpec, build_lut


def masked_points(masked_total: int | None, points: int) -> int:
    """Points reserved for the masks: ``masked_total``, by default two thirds of the budget."""
    return masked_total if masked_total is not None else round(points * 2 / 3)


@dataclass
class ObsConfig:
    """How observations are rendered and reduced (saved in the dataset manifest)."""

    points: int = 1200
    """Point budget per frame (the challenge baseline's 1200)."""
    per_group: int = 50
    """Points guaranteed to each segmentation mask (when it has them)."""
    masked_total: int | None = None
    """Masked points are topped up to this many before background is added (default: two thirds
    of the budget, the baseline's 800 of 1200)."""
    camera: tuple[int, int] | None = None
    """Camera width and height for every sensor; None keeps the task's default (128x128 for most)."""
    render: Literal["fast", "full"] = "fast"
    """'fast' decimates heavy visual meshes (~4x faster CPU rendering, robot points within ~2 mm);
    'full' renders the stock meshes."""
    decimate_keep: float = 0.1
    """Fraction of triangles kept by 'fast' rendering."""
    state_keys: tuple[str, ...] | None = None
    """Observation keys flattened into the agent state; None: agent/* and extra/* except is_grasped."""

    @property
    def masked(self) -> int:
        return masked_points(self.masked_total, self.points)

    def validate(self) -> None:
        from bagbc.errors import UserError

        if self.points < 1:
            raise UserError("points must be at least 1")
        if self.per_group < 0 or self.masked < 0:
            raise UserError("per_group and masked_total must be >= 0")
        if self.masked > self.points:
            raise UserError(f"masked_total ({self.masked}) cannot exceed points ({self.points})")
        if self.camera is not None and min(self.camera) < 8:
            raise UserError("camera width and height must be at least 8 pixels")
        if not 0.0 < self.decimate_keep <= 1.0:
            raise UserError("decimate_keep must be in (0, 1]")


#: Keys never used as state: ``is_grasped`` is a contact query (stale after reset on a reused env).
EXCLUDED_STATE_KEYS = ("extra/is_grasped",)


def state_layout(obs: dict, keys: tuple[str, ...] | None = None) -> list[tuple[str, int]]:
    """The (key, width) list flattened into the state vector, in order."""
    if keys is None:
        keys = []
        for top in ("agent", "extra"):
            for k in obs.get(top, {}):
                name = f"{top}/{k}"
                if name not in EXCLUDED_STATE_KEYS:
                    keys.append(name)
    layout = []
    for name in keys:
        top, k = name.split("/", 1)
        v = obs[top][k]
        layout.append((name, int(np.prod(v.shape[1:])) if v.ndim > 1 else 1))
    return layout


def flatten_state(obs: dict, layout: list[tuple[str, int]]) -> torch.Tensor:
    parts = []
    for name, width in layout:
        top, k = name.split("/", 1)
        v = torch.as_tensor(obs[top][k])
        parts.append(v.reshape(v.shape[0], -1).float())
    return torch.cat(parts, dim=1)


#: Quota tiers of :func:`downsample`, filled in this order: a mask's first ``per_group`` points,
#: the masks' other points (up to ``masked_total`` in all), background, then nothing.
TIER_MASK_QUOTA, TIER_MASK_EXTRA, TIER_BACKGROUND, TIER_NONE = 0, 1, 2, 3


def downsample(
    code: torch.Tensor,
    num_groups: int,
    points: int,
    per_group: int,
    masked_total: int,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Choose ``points`` indices per row of ``code`` (B, N) by the baseline's quotas.

    ``code`` holds group codes (0..C-1 masks, C background, anything larger: not a candidate).
    Returns ``(index (B, P) long, valid (B, P) bool)``; invalid slots point at index 0.
    """
    B, N = code.shape
    dev = code.device
    code = code.long()
    u = torch.rand(B, N, generator=generator, device=dev)
    # rank of each point within its group, in random order
    order = (code.double() + u.double()).argsort(dim=1)
    sorted_code = code.gather(1, order)
    counts = torch.zeros(B, 256, dtype=torch.long, device=dev).scatter_add_(1, code, torch.ones_like(code))
    starts = counts.cumsum(1) - counts
    pos = torch.arange(N, device=dev).expand(B, N)
    rank = torch.empty_like(code).scatter_(1, order, pos - starts.gather(1, sorted_code))
    is_mask = code < num_groups
    is_bg = code == num_groups
    # each point's quota tier: a mask's first per_group points, its others, background, none
    tier = torch.where(
        is_mask & (rank < per_group),
        TIER_MASK_QUOTA,
        torch.where(is_mask, TIER_MASK_EXTRA, torch.where(is_bg, TIER_BACKGROUND, TIER_NONE)),
    )
    by_tier = (tier.double() + u.double()).argsort(dim=1)  # tier by tier, random within each
    n_quota = (tier == TIER_MASK_QUOTA).sum(1, keepdim=True)
    n_extra = (tier == TIER_MASK_EXTRA).sum(1, keepdim=True)
    n_background = (tier == TIER_BACKGROUND).sum(1, keepdim=True)
    take_quota = n_quota.clamp(max=points)
    take_extra = (masked_total - take_quota).clamp(min=0).minimum(n_extra)
    take_background = (points - take_quota - take_extra).clamp(min=0).minimum(n_background)
    # mask points beyond the masked quota fill what the background leaves of the budget
    take_extra_fill = (points - take_quota - take_extra - take_background).clamp(min=0).minimum(n_extra - take_extra)
    sel = ((pos < take_quota)
           | ((pos >= n_quota) & (pos < n_quota + take_extra + take_extra_fill))
           | ((pos >= n_quota + n_extra) & (pos < n_quota + n_extra + take_background)))
    # stable: selected slots first, in sorted order
    take = (~sel).to(torch.uint8).argsort(dim=1, stable=True)
    if N < points:
        take = torch.cat([take, torch.zeros(B, points - N, dtype=torch.long, device=dev)], 1)
    take = take[:, :points]
    valid = torch.arange(points, device=dev).expand(B, points) < sel.sum(1, keepdim=True)
    if N == 0:
        return torch.zeros(B, points, dtype=torch.long, device=dev), valid
    index = torch.where(valid, by_tier.gather(1, take), torch.zeros_like(take))
    return index, valid


class Observer:
    """Turns batched raw observations of one env into policy frames (see the module doc)."""

    def __init__(self, env, cfg: ObsConfig, spec: GroupSpec):
        self.env = env
        self.cfg = cfg
        self.spec = spec
        self.layout: list[tuple[str, int]] | None = None
        self.lut: torch.Tensor | None = None

    def reset(self, obs: dict) -> None:
        """Call after every env reset: a task may choose its target entities per episode."""
        self.lut = torch.as_tensor(build_lut(self.env, self.spec).astype(np.int64))
        if self.layout is None:
            self.layout = state_layout(obs, self.cfg.state_keys)

    def codes(self, pc: dict) -> torch.Tensor:
        seg = torch.as_tensor(pc["segmentation"])[..., 0].long()
        xyzw = torch.as_tensor(pc["xyzw"])
        lut = self.lut.to(seg.device)
        seg = seg.clamp(min=0, max=lut.shape[0] - 1)
        code = lut[seg]
        ground = (code == self.spec.background) & (xyzw[..., 2] <= self.spec.ground_z)
        code = torch.where(ground | (xyzw[..., 3] <= 0), torch.full_like(code, DROP), code)
        return code

    def process(self, obs: dict, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        assert self.lut is not None, "Observer.reset(obs) must be called after env.reset()"
        pc = obs["pointcloud"]
        code = self.codes(pc)
        index, valid = downsample(
            code, self.spec.num_groups, self.cfg.points, self.cfg.per_group, self.cfg.masked, generator
        )
        xyz = torch.as_tensor(pc["xyzw"])[..., :3].float()
        rgb = torch.as_tensor(pc["rgb"])
        idx3 = index.unsqueeze(-1).expand(-1, -1, 3)
        xyz = torch.where(valid.unsqueeze(-1), xyz.gather(1, idx3), torch.zeros(()))
        rgb = torch.where(valid.unsqueeze(-1), rgb.gather(1, idx3), torch.zeros((), dtype=rgb.dtype))
        group = torch.where(valid, code.gather(1, index), torch.full_like(index, PAD)).to(torch.uint8)
        state = flatten_state(obs, self.layout)
        return {"xyz": xyz, "rgb": rgb.to(torch.uint8), "group": group, "state": state}
