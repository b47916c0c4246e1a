"""On-the-fly point-cloud augmentation (the super-convergence paper, A.4).

- RGB channel permutation: one random permutation per sample, applied to the whole cloud.
- Colour jitter: U(-0.025, 0.025) per sample per channel (whole cloud), on the [0, 1] scale.
- XYZ jitter: U(-1 mm, 1 mm) per point and axis.

Randomness comes from a generator seeded by (run seed, step): a resumed run augments exactly as an
uninterrupted one would. Padding points stay zero. Actions and states are never touched.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from bagbc.sim.groups import PAD



@dataclass
class AugmentConfig:
    """Which augmentations run (the super-convergence paper A.4)."""

    rgb_permute: bool = False
    """Swap RGB channels: one random permutation per sample (whole cloud)."""
    color_jitter: float = 0.0
    """Half-width of the per-sample, per-channel colour offset (the super-convergence paper: 0.025)."""
    xyz_jitter: float = 0.0
    """Half-width in metres of the per-point offset (the super-convergence paper: 0.001)."""

    @property
    def any(self) -> bool:
        return self.rgb_permute or self.color_jitter > 0 or self.xyz_jitter > 0


def augment(xyz: torch.Tensor, rgb: torch.Tensor, group: torch.Tensor, cfg: AugmentConfig, gen: torch.Generator):
    """xyz (..., P, 3) float, rgb (..., P, 3) float in [0, 1], group (..., P). Returns new tensors."""
    if not cfg.any:
        return xyz, rgb
    lead = rgb.shape[:-2]
    dev = xyz.device
    valid = (group != PAD).unsqueeze(-1)
    if cfg.rgb_permute:
        perm = torch.argsort(torch.rand(*lead, 3, generator=gen, device="cpu"), dim=-1).to(dev)
        rgb = rgb.gather(-1, perm.unsqueeze(-2).expand_as(rgb))
    if cfg.color_jitter > 0:
        off = (torch.rand(*lead, 1, 3, generator=gen, device="cpu").to(dev) * 2 - 1) * cfg.color_jitter
        rgb = torch.where(valid, (rgb + off).clamp(0.0, 1.0), rgb)
    if cfg.xyz_jitter > 0:
        off = (torch.rand(xyz.shape, generator=gen, device="cpu").to(dev) * 2 - 1) * cfg.xyz_jitter
        xyz = torch.where(valid, xyz + off, xyz)
    return xyz, rgb
