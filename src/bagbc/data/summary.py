"""``bagbc inspect``: what is in a dataset, and a picture of one frame coloured by group; or, with
``--env``, an env's masks: each group's patterns and what it matches in the scene."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from bagbc.errors import UserError
from bagbc.sim.groups import PAD, GroupSpec
from bagbc.sim.observe import masked_points
from bagbc.sim.usergroups import groups_table


@dataclass
class InspectConfig:
    """Summarise a dataset and render one frame to a PNG coloured by group; or, with --env, show an
    env's masks: each group's patterns and the actors/links it matches."""

    dataset: Annotated[Path | None, tyro.conf.Positional] = None
    """The dataset folder (or --env instead)."""
    env: str | None = None
    """Instead of a dataset: an env id; prints its mask groups (built-in, or --groups / --groups-file),
    the actors and links each matches in the scene of episode seed --seed, the background and the dropped."""
    groups: tuple[str, ...] = ()
    """With --env: masks to try, as `bagbc convert --groups` takes them: NAME=PATTERN[,PATTERN...] per
    mask, a PATTERN a glob over actor/link names, @robot or @attr:NAME."""
    groups_file: Path | None = None
    """With --env: masks to try from a YAML file, as `bagbc convert --groups-file` takes it."""
    seed: int = 0
    """With --env: the episode seed whose scene is shown."""
    frame: int = 0
    """Which frame to render."""
    png: Path | None = None
    """Where to write the picture (default: DATASET/frame_<frame>.png)."""
    verify: bool = False
    """Check the content hash now, even if this version of the file was verified before (that
    check runs anyway the first time a dataset is opened, and is remembered in ~/.cache/bagbc)."""


GROUP_COLOURS = ["#e41a1c", "#377eb8", "#4daf4a", "#984ea3", "#ff7f00", "#a65628", "#f781bf"]


def render_frame(ds, i: int, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fr = ds[i]  # a read error is the dataset's (a UserError that says so), not the picture's
    path = Path(path)
    xyz, group = fr["xyz"], fr["group"].astype(int)
    names = ds.group_names + ["background"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    for ax, (a, b, la, lb) in zip(axes, [(0, 1, "x (m)", "y (m)"), (0, 2, "x (m)", "z (m)")]):
        for c, name in enumerate(names):
            sel = group == c
            if not sel.any():
                continue
            colour = "#999999" if c == len(names) - 1 else GROUP_COLOURS[c % len(GROUP_COLOURS)]
            ax.scatter(xyz[sel, a], xyz[sel, b], s=4, c=colour, label=f"{name} ({sel.sum()})")
        ax.set_xlabel(la)
        ax.set_ylabel(lb)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0].set_title("top view")
    axes[1].set_title("side view")
    axes[1].legend(loc="best", fontsize=8, markerscale=3)
    ep, t = int(fr["episode"]), int(fr["t"])
    fig.suptitle(f"{ds.env_id}: frame {i} (episode {ep}, step {t}), {int((group != PAD).sum())}/{len(group)} points")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def summary(ds) -> str:
    m, s = ds.manifest, ds.stats
    size = sum(p.stat().st_size for p in ds.path.iterdir() if p.is_file())
    lines = [
        f"dataset      {ds.path}",
        f"env / task   {m['env_id']} / {ds.task}   control mode {m['control_mode']}",
        f"episodes     {ds.num_episodes}   frames {ds.num_frames}   (mean length {ds.num_frames / max(ds.num_episodes, 1):.1f})",
        f"objects      {', '.join(m.get('objects', []))}",
        f"on disk      {size / 1e6:.2f} MB   {size / max(ds.num_frames, 1) / 1e3:.2f} KB per frame",
    ]
    if ds.obs_mode == "state":
        lines += [
            "observation  ManiSkill3's state vector (obs_mode state), no points",
            f"state        {ds.state_dim} = " + " + ".join(f"{k}[{w}]" for k, w in m["state_layout"]),
            f"content hash {m['content_hash'][:16]}",
        ]
    else:
        lines += [
            f"points       budget {ds.points} (per group {m['obs']['per_group']}, "
            f"masked to {masked_points(m['obs']['masked_total'], ds.points)}, {ds.obs.sampling} sampling)   "
            f"cameras {m.get('cameras')}   render {m['obs']['render']}"
            + ("   (the source's stored observations)" if (m.get("obs_source") or {}).get("stored") else ""),
            f"state        {ds.state_dim} = " + " + ".join(f"{k}[{w}]" for k, w in m["state_layout"]),
            f"content hash {m['content_hash'][:16]}",
            f"groups       {m.get('group_source', 'as converted')}: patterns and the actors/links matched",
            *groups_table(GroupSpec.from_dict(m["group_spec"]), m.get("group_matches")),
            "points per frame by group (mean [min, max], share of frames where empty):",
        ]
        for name, g in s["group_points"].items():
            lines.append(f"  {name:<12} {g['mean']:8.1f} [{g['min']}, {g['max']}]  empty in {g['frames_empty']:.0%}")
    a = s["action"]
    lines.append(f"actions      {ds.action_dim} dims (env range {m['action_low'][0]:g}..{m['action_high'][0]:g})")
    for d in range(ds.action_dim):
        lines.append(f"  a[{d}] mean {a['mean'][d]:+.3f} std {a['std'][d]:.3f} range [{a['min'][d]:+.3f}, {a['max'][d]:+.3f}]")
    return "\n".join(lines)


def inspect_env(cfg: InspectConfig) -> None:
    """``bagbc inspect --env ENV``: the masks and what they match in the env's scene."""
    from bagbc.registry import user_groups
    from bagbc.envs.make import make_env
    from bagbc.sim.quiet import quiet_maniskill
    from bagbc.sim.usergroups import check_nonempty, group_matches, user_group_spec
    from bagbc.tasks import get_task

    quiet_maniskill()
    user, source = user_group_spec(cfg.groups, cfg.groups_file, get_task(cfg.env).groups, cfg.env)
    with user_groups(cfg.env, user):
        spec = get_task(cfg.env).groups
    env = make_env(cfg.env)
    try:
        env.reset(seed=cfg.seed)
        matches = group_matches(env, spec)
    finally:
        env.close()
    print(f"env          {cfg.env} (the scene of seed {cfg.seed})")
    print(f"groups       {source}: patterns and the actors/links matched")
    print("\n".join(groups_table(spec, matches, limit=None)))
    if user is not None:
        check_nonempty(matches, spec, cfg.env)


def inspect(cfg: InspectConfig) -> None:
    from bagbc.data.dataset import Dataset

    if cfg.env is not None:
        if cfg.dataset is not None:
            raise UserError("give a DATASET or --env ENV_ID, not both")
        return inspect_env(cfg)
    if cfg.dataset is None:
        raise UserError("give a DATASET folder, or --env ENV_ID to see an env's masks")
    if cfg.groups or cfg.groups_file is not None:
        raise UserError("--groups and --groups-file go with --env: a dataset's masks are fixed when it is converted")
    ds = Dataset(cfg.dataset, verify=not cfg.verify)
    if cfg.verify:
        mb = (ds.path / "data.h5").stat().st_size / 1e6
        dt = ds.verify(force=True, quiet=True)
        print(f"content hash verified: {mb:.1f} MB in {dt:.2f} s ({mb / max(dt, 1e-9):.0f} MB/s)")
    if not 0 <= cfg.frame < ds.num_frames:
        raise UserError(f"--frame must be in [0, {ds.num_frames})")
    print(summary(ds))
    warning = ds.action_bounds_warning()
    if warning:
        import sys

        print(f"bagbc: warning: {warning}", file=sys.stderr)
    if ds.obs_mode == "state":  # no points to draw: the frame's state, part by part
        if cfg.png is not None:
            raise UserError(f"{ds.path} holds ManiSkill3 state vectors, no point cloud to draw: leave out --png")
        state, at = ds[cfg.frame]["state"], 0
        print(f"frame {cfg.frame}:")
        for name, w in ds.manifest["state_layout"]:
            print(f"  {name:<24} " + " ".join(f"{v:+.4f}" for v in state[at:at + w]))
            at += w
        return
    path = Path(cfg.png or ds.path / f"frame_{cfg.frame}.png")
    ds[cfg.frame]  # read before drawing: a corrupt frame is reported as such
    try:
        render_frame(ds, cfg.frame, path)
    except OSError as e:
        raise UserError(f"cannot write {path}: {e.strerror or e} (the summary above stands; give --png PATH to "
                        "draw the frame elsewhere, e.g. for a read-only dataset)") from None
    print(f"frame {cfg.frame} rendered to {path}")
