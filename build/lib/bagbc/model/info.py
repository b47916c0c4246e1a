"""``bagbc info``: parameter count and FLOPs per sample of a preset at given dimensions."""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class InfoConfig:
    """Print a model preset's parameter count and FLOPs per sample."""

    preset: str = "baseline"
    """Model preset: baseline, robust, large or small (point clouds), or state-mlp (ManiSkill3 states:
    --groups and --points do not apply)."""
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
    """Counted by torch's FLOP counter on one sample with every point valid (a state model: on
    one state; ``points`` and ``form`` do not apply)."""
    from torch.utils.flop_counter import FlopCounterMode

    cfg = model.cfg
    M = cfg.members
    g = torch.Generator().manual_seed(0)
    if model.obs_mode == "state":
        state = torch.randn(M, 1, cfg.state_dim, generator=g)
        task = torch.zeros(M, 1, dtype=torch.long) if cfg.num_tasks > 1 else None
        model.eval()
        with torch.no_grad(), FlopCounterMode(display=False) as counter:
            model(state, task)
        return counter.get_total_flops() // M
    xyz = torch.randn(M, 1, points, 3, generator=g)
    rgb = torch.randint(0, 255, (M, 1, points, 3), dtype=torch.uint8, generator=g)
    group = torch.randint(0, cfg.num_groups + 1, (M, 1, points), dtype=torch.uint8, generator=g)
    state = torch.randn(M, 1, cfg.state_dim, generator=g)
    task = torch.zeros(M, 1, dtype=torch.long) if cfg.num_tasks > 1 else None
    model.eval()
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        model(xyz, rgb, group, state, task, form=form)
    return counter.get_total_flops() // M


#: The super-convergence paper's Table 4 (state 38, action 13, C = 3): parameter counts as
#: ManiSkill-Learn counts them (every nn.Parameter, the frozen ones too).
PAPER_TABLE4 = {"baseline": 5_234_855, "multitask": 5_238_439, "multitask++": 15_115_303}


def paper_count(n: int, cfg) -> dict:
    """``n`` (bagbc's trainable parameters of ``cfg``) counted as ManiSkill-Learn counts, and the
    reading of the one-hot that gives the paper's multi-task delta.

    ManiSkill-Learn's DeterministicHead keeps the action scale and offset as ``nn.Parameter``s with
    requires_grad=False (mani_skill_learn/networks/dense_heads/deterministic.py), and the paper's
    counts include them: 2 x action_dim more (baseline: 5,234,829 + 26 = 5,234,855).

    The one-hot appended to the agent state (the super-convergence paper §3.1) reaches every layer
    the state reaches: the first layer of each of the C + 2 PointNets (the state is concatenated to
    every point) and of the state MLP, T x (C + 3) x width inputs more (T = 2: +3,072). Table 4's
    +3,584 is T x 256 more: one more 256-wide layer sees the one-hot. The reading that gives it
    exactly: the one-hot also enters the action head's first layer (the global feature and the
    one-hot concatenated), T x head_hidden more.
    """
    frozen = 2 * cfg.action_dim
    out = {"frozen": frozen, "paper_way": n + frozen}
    if cfg.num_tasks > 1:
        out["onehot_in_head"] = n + frozen + cfg.num_tasks * cfg.head_hidden
    return out


def info(cfg: InfoConfig) -> None:
    from bagbc.errors import UserError
    from bagbc.model import make_model, preset

    if min(cfg.state_dim, cfg.action_dim, cfg.groups, cfg.points, cfg.members) < 1:
        raise UserError("state-dim, action-dim, groups, points and members must be >= 1")
    mcfg = preset(cfg.preset, state_dim=cfg.state_dim, action_dim=cfg.action_dim, num_groups=cfg.groups,
                  num_tasks=cfg.tasks, members=cfg.members)
    model = make_model(mcfg)
    n = model.num_parameters()
    if mcfg.family == "mlp":
        widths = " -> ".join(map(str, (mcfg.state_in, *mcfg.mlp_hidden, cfg.action_dim)))
        print(f"preset {cfg.preset}: an MLP of ManiSkill3's state vector, {widths}"
              + (f" (state {cfg.state_dim} + a {cfg.tasks}-task one-hot)" if cfg.tasks > 1 else ""))
        print(f"  parameters per learner  {n:,}" + (f"  (x{cfg.members} members = {n * cfg.members:,})" if cfg.members > 1 else ""))
        print(f"  FLOPs per sample        {flops_per_sample(model, 0) / 1e6:.3f} M")
        return
    eff = flops_per_sample(model, cfg.points, "efficient")
    masked = flops_per_sample(model, cfg.points, "masked")
    print(f"preset {cfg.preset}: state {cfg.state_dim}, action {cfg.action_dim}, groups {cfg.groups}, "
          f"points {cfg.points}" + (f", tasks {cfg.tasks}" if cfg.tasks else ""))
    print(f"  parameters per learner  {n:,}" + (f"  (x{cfg.members} members = {n * cfg.members:,})" if cfg.members > 1 else ""))
    print(f"  FLOPs per sample        {eff / 1e9:.3f} G (efficient form; the masked all-points form: "
          f"{masked / 1e9:.3f} G, {masked / eff:.2f}x)")
    pc = paper_count(n, mcfg)
    print(f"  the papers' way         {pc['paper_way']:,}  (ManiSkill-Learn also counts the {pc['frozen']} frozen action "
          f"scale/offset values of its DeterministicHead)")
    if "onehot_in_head" in pc:
        print(f"    with the task one-hot also into the head's first layer: {pc['onehot_in_head']:,}  (the reading "
              f"that gives the super-convergence paper's multi-task delta, +{mcfg.num_tasks} x {mcfg.head_hidden})")
    if (cfg.state_dim, cfg.action_dim, cfg.groups) == (38, 13, 3) and cfg.preset in ("baseline", "large"):
        key = "multitask++" if cfg.preset == "large" else ("multitask" if cfg.tasks > 1 else "baseline")
        ref = PAPER_TABLE4[key]
        ours = pc.get("onehot_in_head", pc["paper_way"])
        note = ("" if cfg.preset != "large" or cfg.tasks > 1 else
                "; Multi-task++ is a 2-task model: add --tasks 2")
        print(f"  the super-convergence paper Table 4 ({key}): {ref:,}; gap {ours - ref:+,}{note}")
    arch = ", ".join(f"{k}={v}" for k, v in mcfg.to_dict().items() if k not in ("state_dim", "action_dim", "num_groups", "num_tasks", "members", "seed", "state_input", "loss"))
    print(f"  {arch}")


COMMANDS = {"info": (InfoConfig, info)}
