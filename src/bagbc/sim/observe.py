"""From a ManiSkill3 observation to what the policy sees.

One code path for conversion (building the dataset) and evaluation (running the policy), so a
trained policy meets exactly the kind of observation it learned from. Everything here is batched
torch: on CPU for conversion and CPU evaluation, on CUDA under ManiSkill3's GPU simulation.

There are two observation modes (``ObsConfig.mode``; :data:`OBS_MODES` says which arrays a frame
of each has). ``pointcloud`` (bagbc's own) is a frame, with P the point budget and S the state
width:
  xyz (P, 3) float32 world coordinates (or relative to the tool or a mobile base:
  ``ObsConfig.frame``); rgb (P, 3) uint8; group (P,) uint8 (0..C-1 masks, C background, 255
  padding); state (S,) float32 (the agent state, :func:`state_layout`).
``state`` is ManiSkill3's own state observation (``obs_mode="state"``: the flat vector its
state-based baselines learn from, privileged: object poses and goals included), nothing else:
  state (S,) float32, in ManiSkill3's order (:func:`maniskill_state_layout` names its parts).

Downsampling follows the challenge baseline: each mask keeps up to ``per_group`` points, masked
points are topped up to ``masked_total``, background fills the rest of the budget; if the
background runs short, remaining masked points fill in, and only then is the frame zero-padded
(group 255 marks padding). Which points fill each tier is ``ObsConfig.sampling``: chosen at
random as the baseline does, or by farthest-point sampling (the same number of points in every
tier and mask, spread out in space): :func:`downsample`'s ``sampling``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from bagbc.sim.groups import DROP, PAD, GroupSpec, build_lut


#: The ways of choosing the points within each quota tier (``ObsConfig.sampling``).
SAMPLINGS = ("random", "fps")
#: The frames the points' coordinates may be given in (``ObsConfig.frame``).
FRAMES = ("world", "centred", "tool", "base")
#: The camera shadings (``ObsConfig.shading``).
SHADINGS = ("unlit", "lit")

#: The observation modes (``ObsConfig.mode``) and the arrays a frame of each holds: what a dataset
#: stores per frame besides the action, and what a model of that mode reads.
OBS_MODES: dict[str, tuple[str, ...]] = {
    "pointcloud": ("xyz", "rgb", "group", "state"),
    "state": ("state",),
}


def masked_points(masked_total: int | None, points: int) -> int:
    """Points reserved for the masks: ``masked_total``, by default two thirds of the budget."""
    return masked_total if masked_total is not None else round(points * 2 / 3)


@dataclass
class ObsConfig:
    """How observations are made: point clouds rendered and reduced, or ManiSkill3's state
    vector (saved in the dataset manifest)."""

    mode: str = "pointcloud"
    """'pointcloud' (bagbc's: segmented point clouds plus the agent state; the settings below) or
    'state' (ManiSkill3's own state observation, obs_mode="state": the flat vector of agent and
    privileged task state that ManiSkill3's state-based baselines learn from; no points, so none
    of the settings below applies). The model is chosen by it: point clouds train the
    PointNet+Transformer presets, states the state-mlp preset."""
    points: int = 1200
    """Point budget per frame (the challenge baseline's 1200)."""
    per_group: int = 50
    """Points guaranteed to each segmentation mask (when it has them)."""
    masked_total: int | None = None
    """Masked points are topped up to this many before background is added (default: two thirds
    of the budget, the baseline's 800 of 1200)."""
    sampling: str = "random"
    """Which points fill each quota: 'random' (uniform, the challenge baseline's) or 'fps'
    (farthest-point sampling: the same counts per mask and tier, spread out in space; about twice
    the random choice's CPU time per frame at 1200 points, see benchmarks/bench_sampling.py)."""
    camera: tuple[int, int] | None = None
    """Camera width and height for every sensor; None keeps the task's default (128x128 for most)."""
    rig: Literal["task", "panoramic"] = "task"
    """The cameras: 'task' (the task's own: the cabinets' fixed camera, the mobile robot's one head
    camera looking ahead) or 'panoramic' (the mobile robot's head camera and two more on its head,
    120 degrees apart, fused into one cloud: the challenge robot's view all around; chairs and
    buckets only)."""
    render: Literal["fast", "full"] = "fast"
    """'fast' decimates heavy visual meshes (~4x faster CPU rendering, robot points within ~2 mm);
    'full' renders the stock meshes."""
    decimate_keep: float = 0.1
    """Fraction of triangles kept by 'fast' rendering."""
    shading: Literal["unlit", "lit"] = "unlit"
    """'unlit': each point's colour is its surface's base colour and its position exact, rendered by
    SAPIEN's one-pass shader (no lights or shadows; no shader compilation at start-up on a CPU);
    'lit': ManiSkill3's default camera shader (lit colours, positions in whole millimetres).
    Points and masks are the same either way; the colours differ, so a policy is evaluated with
    its data's shading (data converted before this setting existed is 'lit')."""
    state_keys: tuple[str, ...] | None = None
    """Observation keys flattened into the agent state; None: agent/* and extra/* except is_grasped."""
    frame: str = "world"
    """The points' coordinates: 'world' (the challenge's), 'centred' (minus the tool centre's
    position, world axes), 'tool' (in the tool's own frame: also turned by the inverse of its
    orientation) or 'base' (a mobile robot's: minus its base's position on the floor, turned by
    the inverse of its yaw, so that what the robot sees does not move as it drives; z stays the
    height above the floor). 'centred' and 'tool' need the tool's pose in the observation
    (extra/tcp_pose, as the Panda tasks' do; another with `tool`), 'base' a robot with base joints (the chair and
    bucket tasks'; read from agent/qpos). Only the points move: the agent state stays as the
    task gives it. 'centred' is the cabinets' recipe, chosen on validation cabinets (results/cabinets/search.json)."""
    tool: str = "tcp_pose"
    """Whose pose 'centred' and 'tool' take as the tool's: the observation's extra/TOOL, a pose
    (position, quaternion w x y z). 'tcp_pose' is the Panda tasks' tool centre; the mobile
    robot has two hands, 'left_tcp_pose' (the one that grips the chair's back) and
    'right_tcp_pose'."""

    @property
    def masked(self) -> int:
        return masked_points(self.masked_total, self.points)

    def validate(self) -> None:
        from dataclasses import fields

        from bagbc.errors import UserError

        if self.mode not in OBS_MODES:
            raise UserError(f"--obs.mode must be {' or '.join(OBS_MODES)}, not {self.mode!r}")
        if self.mode == "state":
            default = ObsConfig(mode="state")
            given = [f.name for f in fields(self) if getattr(self, f.name) != getattr(default, f.name)]
            if given:
                raise UserError(f"--obs.{given[0].replace('_', '-')} is a point-cloud setting; --obs.mode state "
                                "observes ManiSkill3's state vector, without points")
            return
        if self.rig not in ("task", "panoramic"):
            raise UserError(f"--obs.rig must be task or panoramic, not {self.rig!r}")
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
        if self.shading not in SHADINGS:
            raise UserError(f"--obs.shading must be {' or '.join(SHADINGS)}, not {self.shading!r}")
        if self.sampling not in SAMPLINGS:
            raise UserError(f"--obs.sampling must be {' or '.join(SAMPLINGS)}, not {self.sampling!r}")
        if self.frame not in FRAMES:
            raise UserError(f"--obs.frame must be {' or '.join(FRAMES)}, not {self.frame!r}")
        if self.tool != ObsConfig.tool and self.frame not in ("centred", "tool"):
            raise UserError(f"--obs.tool {self.tool} says whose pose --obs.frame centred or tool takes; with --obs.frame "
                            f"{self.frame} no tool pose moves the points: leave --obs.tool out, or give --obs.frame "
                            "centred or tool")

    def record(self) -> dict:
        """What a dataset manifest (and so a model) records under "obs": every setting of a point
        cloud; of a state observation only its mode (no point setting made it)."""
        from dataclasses import asdict

        return {"mode": self.mode} if self.mode == "state" else asdict(self)


def obs_config(recorded: dict) -> ObsConfig:
    """The :class:`ObsConfig` a dataset manifest or a model records under "obs" (its JSON lists
    back to tuples). Data converted before ``sampling`` existed sampled at random, the default;
    before ``mode`` existed, it was a point cloud; before ``shading`` existed, it was lit."""
    from dataclasses import fields

    from bagbc.errors import UserError

    known = {f.name for f in fields(ObsConfig)}
    unknown = sorted(set(recorded) - known)
    if unknown:
        raise UserError(f"the data records observation settings this bagbc does not know ({', '.join(unknown)}): "
                        "update bagbc")
    if recorded.get("mode", "pointcloud") not in OBS_MODES:
        raise UserError(f"the data records the observation mode {recorded['mode']!r}, which this bagbc does not "
                        f"know ({', '.join(OBS_MODES)}): update bagbc")
    d = dict(recorded)
    if d.get("mode", "pointcloud") == "pointcloud":
        d.setdefault("shading", "lit")
    for k in ("camera", "state_keys"):
        if d.get(k) is not None:
            d[k] = tuple(d[k])
    return ObsConfig(**d)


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


def maniskill_state_layout(state_dict: dict, prefix: str = "") -> list[tuple[str, int]]:
    """The (key, width) parts of ManiSkill3's flat state observation, in its order: the batched
    dict ``env.unwrapped.get_obs(unflattened=True)`` gives under ``obs_mode="state"``, walked as
    ManiSkill3 flattens it (``mani_skill.utils.common.flatten_state_dict``: depth first, a (B,)
    value one column, empty ones none)."""
    layout = []
    for k, v in state_dict.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            layout += maniskill_state_layout(v, name + "/")
            continue
        shape = tuple(getattr(v, "shape", ()))
        width = 1 if len(shape) <= 1 else int(np.prod(shape[1:]))
        if width > 0:
            layout.append((name, width))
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
    *,
    sampling: str = "random",
    xyz: torch.Tensor | None = None,
    one_frame: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Choose ``points`` indices per row of ``code`` (B, N) by the baseline's quotas.

    ``code`` holds group codes (0..C-1 masks, C background, anything larger: not a candidate).
    Returns ``(index (B, P) long, valid (B, P) bool)``; invalid slots point at index 0.
    ``sampling="random"`` fills each tier at random, as the baseline does; ``"fps"`` fills the same
    counts by farthest-point sampling of ``xyz`` (B, N, 3) (:func:`_downsample_fps`).
    ``one_frame``: a single frame (B = 1) takes :func:`_choose_one`, ~2.5x cheaper than sorting
    every point: the same points in the same order but where two points drew the same random number
    (then by index, where the sort's order is its own); what acts takes it, conversion keeps the
    sort, so that a dataset converted again is the same dataset.
    """
    if sampling == "fps":
        if xyz is None:
            raise ValueError("downsample(sampling='fps') needs the points' xyz")
        return _downsample_fps(code, xyz, (num_groups, points, per_group, masked_total), generator)
    B, N = code.shape
    code = code.long()
    u = torch.rand(B, N, generator=generator, device=code.device)
    if one_frame and B == 1 and N > 0:
        # each point's random key, unique: its uniform draw (24 bits), ties broken by index
        key = (u[0] * (1 << 24)).long() * N + torch.arange(N, device=code.device)
        return _choose_one(code[0], key, num_groups, points, per_group, masked_total)
    return _choose_rows(code, u, num_groups, points, per_group, masked_total)


def _choose_rows(code: torch.Tensor, u: torch.Tensor, num_groups: int, points: int, per_group: int,
                 masked_total: int) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`downsample` of a batch, given each point's uniform draw ``u`` (B, N): sorted by tier and draw."""
    B, N = code.shape
    dev = code.device
    pos = torch.arange(N, device=dev).expand(B, N)
    tier = _tiers(code, u, pos, num_groups, per_group)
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


def _choose_one(code: torch.Tensor, u: torch.Tensor, num_groups: int, points: int, per_group: int,
                masked_total: int) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`_choose_rows` of one frame (N,) without sorting every point (``u``: unique random keys):
    each mask's ``per_group`` smallest keys are its quota, then the masks' further points and the
    background each take their smallest keys, every tier in key order (as the batch sort lays them)."""
    dev = code.device
    quota = [torch.nonzero(code == k).squeeze(1) for k in range(num_groups)]
    quota = torch.cat([q if len(q) <= per_group else q[u[q].topk(per_group, largest=False).indices] for q in quota])
    quota = quota[u[quota].argsort()]
    in_quota = torch.zeros(len(code), dtype=torch.bool, device=dev)
    in_quota[quota] = True
    extra = torch.nonzero((code < num_groups) & ~in_quota).squeeze(1)
    background = torch.nonzero(code == num_groups).squeeze(1)
    take_quota = min(len(quota), points)
    take_extra = min(max(masked_total - take_quota, 0), len(extra))
    take_background = min(max(points - take_quota - take_extra, 0), len(background))
    take_extra += min(max(points - take_quota - take_extra - take_background, 0), len(extra) - take_extra)

    def smallest(idx: torch.Tensor, k: int) -> torch.Tensor:
        return idx[u[idx].topk(k, largest=False, sorted=True).indices] if k else idx[:0]

    chosen = torch.cat([quota[:take_quota], smallest(extra, take_extra), smallest(background, take_background)])
    index = torch.zeros(points, dtype=torch.long, device=dev)
    index[: len(chosen)] = chosen
    valid = torch.arange(points, device=dev) < len(chosen)
    return index[None], valid[None]


def _tiers(code: torch.Tensor, u: torch.Tensor, pos: torch.Tensor, num_groups: int, per_group: int) -> torch.Tensor:
    """Each point's quota tier (B, N): a mask's first ``per_group`` points in the random order ``u``,
    its other points, background, none (not a candidate)."""
    order = (code.double() + u.double()).argsort(dim=1)  # group by group, random within each
    sorted_code = code.gather(1, order)
    counts = torch.zeros(code.shape[0], 256, dtype=torch.long, device=code.device).scatter_add_(
        1, code, torch.ones_like(code))
    starts = counts.cumsum(1) - counts
    rank = torch.empty_like(code).scatter_(1, order, pos - starts.gather(1, sorted_code))  # rank within its group
    is_mask = code < num_groups
    return torch.where(is_mask & (rank < per_group), TIER_MASK_QUOTA,
                       torch.where(is_mask, TIER_MASK_EXTRA, torch.where(code == num_groups, TIER_BACKGROUND, TIER_NONE)))


def _quota_counts(counts: list[int], n_background: int, points: int, per_group: int,
                  masked_total: int) -> tuple[list[int], int, int]:
    """How many points :func:`downsample`'s tiers take from one frame, from its group sizes:
    ``(each mask's quota points, the masks' further points, background points)``."""
    quota = [min(c, per_group) for c in counts]
    n_quota, n_extra = sum(quota), sum(counts) - sum(quota)
    take_quota = min(n_quota, points)
    if take_quota < n_quota:  # more masks than the budget holds quotas: shares in proportion
        quota = _apportion(take_quota, quota)
    take_extra = min(max(masked_total - take_quota, 0), n_extra)
    take_background = min(max(points - take_quota - take_extra, 0), n_background)
    fill = min(max(points - take_quota - take_extra - take_background, 0), n_extra - take_extra)
    return quota, take_extra + fill, take_background


def _apportion(total: int, weights: list[int]) -> list[int]:
    """``total`` split in proportion to ``weights`` (largest remainders; never above a weight)."""
    w = np.asarray(weights, dtype=np.int64)
    exact = total * w / max(int(w.sum()), 1)
    share = np.floor(exact).astype(np.int64)
    share[np.argsort(-(exact - share), kind="stable")[: total - int(share.sum())]] += 1
    return share.tolist()


def _farthest(fps, xyz: np.ndarray, k: int, start: int) -> np.ndarray:
    """``k`` farthest-point picks (positions into ``xyz``), the first at index ``start``. No point
    twice: once only points at distance 0 from the picks are left (duplicates), fpsample repeats
    one of them; those repeats are replaced by the first points not yet picked (all at distance 0
    alike)."""
    n = len(xyz)
    if k >= n:
        return np.arange(n, dtype=np.int64)
    if k <= 0:
        return np.zeros(0, dtype=np.int64)
    picks = fps.fps_sampling(xyz, k, start_idx=start).astype(np.int64)
    _, first = np.unique(picks, return_index=True)
    if len(first) < k:
        picks = picks[np.sort(first)]
        picks = np.concatenate([picks, np.setdiff1d(np.arange(n), picks)[: k - len(picks)]])
    return picks


def _downsample_fps(code: torch.Tensor, xyz: torch.Tensor, budget: tuple[int, int, int, int],
                    generator: torch.Generator | None) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`downsample`'s quotas, each filled by farthest-point sampling of ``xyz`` (B, N, 3);
    ``budget`` is its ``(num_groups, points, per_group, masked_total)``.

    Every tier takes as many points as :func:`downsample` would (the counts depend only on the
    group sizes): the masks' points beyond their quotas are shared among the masks in proportion to
    the points each has left (random sampling shares them so in expectation), and each mask's
    points, quota and share together, are one FPS started at a random point of the mask, so no
    two of a mask's points are closer than FPS allows; background is one FPS of its own.
    ``generator`` only chooses the start points. Exact FPS (``fpsample.fps_sampling``), on the CPU
    whatever ``code``'s device. Same returns as :func:`downsample`; slots are mask by mask, then
    background, each in pick order.
    """
    from bagbc.errors import UserError

    try:
        import fpsample
    except ImportError:
        raise UserError("--obs.sampling fps needs fpsample (a bagbc dependency): pip install fpsample==0.3.3") from None
    num_groups, points, per_group, masked_total = budget
    B, N = code.shape
    dev = code.device
    u = torch.rand(B, num_groups + 2, generator=generator, device=dev).cpu().numpy()
    codes = code.long().cpu().numpy()
    pts = xyz.detach().float().cpu().numpy().reshape(B, N, 3)
    index = np.zeros((B, points), dtype=np.int64)
    valid = np.zeros((B, points), dtype=bool)

    def start(row: int, which: int, n: int) -> int:
        return min(int(u[row, which] * n), n - 1)

    for b in range(B):
        members = [np.flatnonzero(codes[b] == g) for g in range(num_groups)]
        background = np.flatnonzero(codes[b] == num_groups)
        quota, extra, take_background = _quota_counts([len(m) for m in members], len(background), points,
                                                      per_group, masked_total)
        # the masks' further points, shared in proportion to what each mask has left, so that
        # each mask's points are one FPS (quota and share together) from a random start
        share = _apportion(extra, [len(m) - k for m, k in zip(members, quota)]) if extra > 0 else [0] * len(members)
        picked = [m[_farthest(fpsample, pts[b, m], k + e, start(b, g, len(m)))]
                  for g, (m, k, e) in enumerate(zip(members, quota, share)) if k + e > 0]
        bg = np.zeros(0, dtype=np.int64)
        if take_background > 0:
            bg = background[_farthest(fpsample, pts[b, background], take_background,
                                      start(b, num_groups + 1, len(background)))]
        chosen = np.concatenate([*picked, bg])
        index[b, : len(chosen)] = chosen
        valid[b, : len(chosen)] = True
    return torch.from_numpy(index).to(dev), torch.from_numpy(valid).to(dev)


class Observer:
    """Turns batched raw observations of one env into policy frames (see the module doc)."""

    def __init__(self, env, cfg: ObsConfig, spec: GroupSpec, one_frame: bool = False):
        """``one_frame``: choose a single env's points without a full sort (``downsample``'s
        ``one_frame``): for acting; conversion keeps the sort."""
        cfg.validate()
        self.env = env
        self.cfg = cfg
        self.spec = spec
        self.one_frame = one_frame
        self.layout: list[tuple[str, int]] | None = None
        self.lut: torch.Tensor | None = None
        # where the base sits in agent/qpos, looked up once; a robot without a base is refused here,
        # before anything is rendered
        self.base_index = base_index(env) if cfg.frame == "base" else None

    @staticmethod
    def _check(obs) -> None:
        if not isinstance(obs, dict) or "pointcloud" not in obs:
            from bagbc.errors import UserError

            what = "a tensor (a state observation?)" if not isinstance(obs, dict) else f"keys {', '.join(map(str, obs))}"
            raise UserError(f"a point-cloud observation was expected (obs_mode='pointcloud'), but the env gives {what}: "
                            "build the env as the model's data saw it (Policy.make_env)")

    def reset(self, obs: dict) -> None:
        """Call after every env reset: a task may choose its target entities per episode."""
        self._check(obs)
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
        self._check(obs)
        pc = obs["pointcloud"]
        code = self.codes(pc)
        xyz = torch.as_tensor(pc["xyzw"])[..., :3].float()
        index, valid = downsample(code, self.spec.num_groups, self.cfg.points, self.cfg.per_group, self.cfg.masked,
                                  generator, sampling=self.cfg.sampling, xyz=xyz, one_frame=self.one_frame)
        rgb = torch.as_tensor(pc["rgb"])
        idx3 = index.unsqueeze(-1).expand(-1, -1, 3)
        xyz = torch.where(valid.unsqueeze(-1), xyz.gather(1, idx3), torch.zeros(()))
        rgb = torch.where(valid.unsqueeze(-1), rgb.gather(1, idx3), torch.zeros((), dtype=rgb.dtype))
        group = torch.where(valid, code.gather(1, index), torch.full_like(index, PAD)).to(torch.uint8)
        if self.cfg.frame != "world":
            pose = base_pose(obs, self.base_index) if self.cfg.frame == "base" else tool_pose(obs, self.cfg.tool)
            moved = xyz - pose[:, None, :3] if self.cfg.frame == "centred" else to_tool_frame(xyz, pose)
            xyz = torch.where(valid.unsqueeze(-1), moved, torch.zeros(()))
        state = flatten_state(obs, self.layout)
        return {"xyz": xyz, "rgb": rgb.to(torch.uint8), "group": group, "state": state}


def tool_pose(obs: dict, tool: str = "tcp_pose") -> torch.Tensor:
    """The tool's pose (B, 7: position, then quaternion w x y z) an observation gives: extra/``tool``."""
    extra = obs.get("extra", {})
    pose = extra.get(tool)
    if pose is None:
        from bagbc.errors import UserError

        poses = [k for k, v in extra.items() if k.endswith("pose") and getattr(v, "shape", (0,))[-1:] == (7,)]
        raise UserError(f"--obs.frame centred and tool need the tool's pose in the observation (extra/{tool}"
                        + (", as ManiSkill3's Panda tasks give it" if tool == "tcp_pose" else "")
                        + "; with --obs.state-keys, keep it among them); this one has "
                        + (f"none, but has {', '.join(poses)}: give one as --obs.tool" if poses
                           else "no pose there: use --obs.frame world"))
    return torch.as_tensor(pose).float()


def base_index(env) -> list[int]:
    """Where a mobile robot's base x, y and yaw sit in agent/qpos (the robot's ``base_qpos_index``)."""
    index = getattr(getattr(env.unwrapped, "agent", None), "base_qpos_index", None)
    if index is None:
        from bagbc.errors import UserError

        name = env.unwrapped.spec.id if env.unwrapped.spec else "this task"
        raise UserError(f"--obs.frame base needs a mobile robot (base joints in agent/qpos, as the chair and bucket "
                        f"tasks' robot has); {name}'s robot has none: use --obs.frame world, centred or tool")
    return index


def base_pose(obs: dict, index: list[int]) -> torch.Tensor:
    """A mobile robot's base as a pose (B, 7): its x, y on the floor (z 0) and its yaw as a
    quaternion (w x y z), read from the observation's agent/qpos at ``index`` (:func:`base_index`)."""
    x, y, yaw = torch.as_tensor(obs["agent"]["qpos"]).float()[:, index].unbind(1)
    zero = torch.zeros_like(x)
    return torch.stack([x, y, zero, torch.cos(yaw / 2), zero, zero, torch.sin(yaw / 2)], 1)


def to_tool_frame(xyz: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
    """Points (B, P, 3) in the world frame to the frame of ``pose`` (B, 7): R^T (x - p)."""
    from mani_skill.utils.geometry.rotation_conversions import quaternion_to_matrix

    pose = pose.to(xyz.dtype)
    R = quaternion_to_matrix(pose[:, 3:])  # (B, 3, 3), columns: the tool's axes in the world frame
    return torch.einsum("bpi,bij->bpj", xyz - pose[:, None, :3], R)


class StateObserver:
    """:class:`Observer`'s counterpart for ``mode="state"``: the env's own (batched) state vector
    is the frame, as float32; ``layout`` names its parts (:func:`maniskill_state_layout`)."""

    def __init__(self, env):
        self.env = env
        self.layout: list[tuple[str, int]] | None = None

    @staticmethod
    def _vector(obs) -> torch.Tensor:
        if isinstance(obs, dict):
            from bagbc.errors import UserError

            raise UserError(f"a state observation was expected (obs_mode='state', a (B, S) tensor), but the env "
                            f"gives a dict of {', '.join(map(str, obs))}: build the env as the model's data saw "
                            "it (Policy.make_env)")
        return torch.as_tensor(obs)

    def reset(self, obs) -> None:
        """Call after every env reset (as :meth:`Observer.reset`)."""
        vec = self._vector(obs)
        if self.layout is None:
            self.layout = maniskill_state_layout(self.env.unwrapped.get_obs(unflattened=True))
            width = sum(w for _, w in self.layout)
            if width != vec.shape[-1]:
                raise AssertionError(f"ManiSkill3's state parts {self.layout} sum to {width}, its vector has "
                                     f"{vec.shape[-1]} entries")

    def process(self, obs, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        return {"state": self._vector(obs).float()}
