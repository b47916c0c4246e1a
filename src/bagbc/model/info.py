"""``bagbc info``: parameter count and FLOPs per sample of a preset at given dimensions."""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class InfoConfig:
    """Print a model preset's parameter count and FLOPs per sample."""

    preset: str = "baseline"
    """Model preset: baseline, robust, large or small."""
    state_dim: int = 38
    """Agent-state width."""
    action_dim: int = 13
    """Action width."""
    groups: int = 3
    """Segmentation masks C."""
    points: int = 1200
    """Points per frame."""
    tasks: int = 0
    """Tasks of a multi-task model (adds a one-hot to the state when >= 2)."""
    members: int = 1
    """Ensemble members."""


def flops_per_sample(model, points: int, form: str = "efficient") -> int:
    """Counted by torch's FLOP counter on one sample with every point valid."""
    from torch.utils.flop_counter import FlopCounterMode

    cfg = model.cfg
    M = cfg.members
    g = torch.Generator().manual_seed(0)
    xyz = torch.randn(M, 1, points, 3, generator=g)
    rgb = torch.randint(0, 255, (M, 1, points, 3), dtype=torch.uint8, generator=g)
    group = torch.randint(0, cfg.num_groups + 1, (M, 1, points), dtype=torch.uint8, generator=g)
    state = torch.randn(M, 1, cfg.state_dim, generator=g)
    task = torch.zeros(M, 1, dtype=torch.long) if cfg.num_tasks > 1 else None
    model.eval()
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        model(xyz, rgb, group, state, task, form=form)
    return counter.get_total_flops() // M


def info(cfg: InfoConfig) -> None:
    from bagbc.errors import UserError
    from bagbc.model import Ensemble, preset

    if min(cfg.state_dim, cfg.action_dim, cfg.groups, cfg.points, cfg.members) < 1:
        raise UserError("state-dim, action-dim, groups, points and members must be >= 1")
    mcfg = preset(cfg.preset, state_dim=cfg.state_dim, action_dim=cfg.action_dim, num_groups=cfg.groups,
                  num_tasks=cfg.tasks, members=cfg.members)
    model = Ensemble(mcfg)
    n = model.num_parameters()
    eff = flops_per_sample(model, cfg.points, "efficient")
    masked = flops_per_sample(model, cfg.points, "masked")
    print(f"preset {cfg.preset}: state {cfg.state_dim}, action {cfg.action_dim}, groups {cfg.groups}, "
          f"points {cfg.points}" + (f", tasks {cfg.tasks}" if cfg.tasks else ""))
    print(f"  parameters per learner  {n:,}" + (f"  (x{cfg.members} members = {n * cfg.members:,})" if cfg.members > 1 else ""))
    print(f"  FLOPs per sample        {eff / 1e9:.3f} G (efficient form; the masked all-points form: "
          f"{masked / 1e9:.3f} G, {masked / eff:.2f}x)")
    arch = ", ".join(f"{k}={v}" for k, v in mcfg.to_dict().items() if k not in ("state_dim", "action_dim", "num_groups", "num_tasks", "members", "seed"))
    print(f"  {arch}")


COMMANDS = {"info": (InfoConfig, info)}
