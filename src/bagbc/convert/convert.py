"""``bagbc convert``: replay raw trajectories in the simulator and write a dataset.

For each successful episode: reset with its seed, restore each recorded env state (no physics
is stepped: the states are exact), render the cameras, map segmentation to groups, downsample to
the point budget, and store the frame with its agent state and action. When another control
mode is asked for, the actions are first converted at the state level (see
:mod:`bagbc.convert.actions`) and the clouds rendered from the converted run's states.

With ``--obs.mode state`` the frame is ManiSkill3's own state observation (``obs_mode="state"``)
of each recorded state instead, no points. Part of that vector comes from contacts (PickCube's
``is_grasped``), which restoring a state does not recompute: so before frame t the env steps
once, from recorded state t-1 with action t-1 (the physics that led to state t), and then state
t is restored exactly. The frames are then the observations a rollout of the demonstration
gives (what ManiSkill3's own replay tool records with ``-o state``), on the recorded states.
The first frame, which no step led to, takes the contacts of the step from it (with action 0):
else it would keep whatever contacts the env's last episode ended with (what an env reused for
another episode reports at reset, ManiSkill3's replay tool included), and a dataset would
depend on which episodes a worker converted before.

With ``--use-stored-obs`` nothing is rendered: the frames come from the point clouds the file
already stores (ManiSkill3's replay tool with ``-o pointcloud --save-traj``), through the same
masks and downsampling; see :mod:`bagbc.convert.stored`.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import numpy as np
import tyro

from bagbc.errors import UserError
from bagbc.sim.observe import ObsConfig
from bagbc.streams import conversion_sampling_generator


@dataclass
class ConvertConfig:
    """Replay a ManiSkill3 trajectory (.h5 + .json) and write a dataset of point clouds (or, with
    --obs.mode state, of ManiSkill3's state vector)."""

    raw: Annotated[Path, tyro.conf.Positional]
    """The raw trajectory .h5 (its .json must sit beside it)."""
    out: Path = Path("dataset")
    """Output dataset folder (must not exist unless --overwrite)."""
    control_mode: str | None = None
    """Control mode of the stored actions; default: the recorded one (e.g. pd_ee_delta_pos)."""
    groups: tuple[str, ...] = ()
    """The point cloud's masks instead of the task's built-in ones (which `bagbc inspect --env ENV`
    shows): NAME=PATTERN[,PATTERN...] per mask, in mask order, e.g. cube=cube robot=@robot,camera_link.
    A PATTERN is a glob over actor/link names ('link_*handle*'), @robot (the agent's links) or
    @attr:NAME (the actor(s)/link(s) in env.unwrapped.NAME); an entity stays in the first mask that
    names it, '*' takes every non-robot entity no other mask took, the rest is background. The task's
    dropped entities (ground, table) stay dropped. Every mask must match something in the scene."""
    groups_file: Path | None = None
    """The masks from a YAML file instead: 'groups: {NAME: PATTERN or [PATTERN, ...]}' (in mask order),
    optionally 'drop: [PATTERN, ...]' (removed from the cloud), 'ground_z: METRES' and 'env: ENV_ID'."""
    obs: ObsConfig = field(default_factory=ObsConfig)
    """What a frame observes (--obs.mode: point clouds or ManiSkill3's state vector), and how point
    clouds are rendered and reduced."""
    max_episodes: int | None = None
    """Convert only the first N successful episodes."""
    procs: int = 1
    """Parallel worker processes. The dataset is the same whatever N: each episode's actions are
    converted in a rebuilt scene, so no worker's earlier episodes leak in (before that fix, PushCube's
    pd_joint_pos -> pd_ee_delta_pos conversion differed between --procs 1 and 2 in 67 of 149
    episodes; bagbc.convert.actions)."""
    seed: int = 0
    """Seed of the random downsampling (the dataset is deterministic given it)."""
    overwrite: bool = False
    """Replace an existing output folder."""
    use_stored_obs: bool = False
    """Take the point clouds RAW already stores instead of rendering them: a file that ManiSkill3's
    replay tool wrote with -o pointcloud --save-traj (python -m mani_skill.trajectory.replay_trajectory
    --traj-path F -o pointcloud --save-traj --use-env-states -b physx_cpu). Masks come from its stored
    segmentation (the same groups), points from the same --obs quotas and sampling. That tool renders
    the stock meshes, lit, so the dataset records --obs.render full and --obs.shading lit and `bagbc eval`
    renders so too (slower on a CPU). The camera is the file's (--obs.camera must match it or be
    left out); --obs.render, --obs.shading and --obs.decimate-keep do not apply. Only the recorded control mode (another would replay new states, which the file holds
    no observations of), only CPU replays, not with --obs.mode state."""
    drop_idle_start: bool = False
    """Drop each episode's leading frames in which the arm does not move (every non-gripper action
    component within 1e-3 of zero; delta or velocity control modes only). ManiSkill3's PushCube
    motion-planning expert holds the arm still for the first 7 steps of every episode (149 of 149
    demonstrations in pd_ee_delta_pos, actions exactly 0) while the gripper closes: frames that
    label the start pose 'do nothing', which learners cloned with them repeat in closed loop. The
    kept frames are the untrimmed conversion's, point sampling included; the
    manifest records how many were dropped."""


class EpisodeRenderer:
    """Owns the simulator(s) of one process and turns raw episodes into frames."""

    def __init__(self, raw_path: str, target_mode: str, obs_cfg: ObsConfig, spec_dict: dict | None, seed: int,
                 stored: bool = False, drop_idle_start: bool = False):
        from bagbc.convert.actions import ActionConverter
        from bagbc.convert.raw import RawTrajectory
        from bagbc.sim.groups import GroupSpec
        from bagbc.envs.make import recorded_env_kwargs
        from bagbc.sim.quiet import quiet_maniskill
        from bagbc.envs.scene import make_observed_env
        from bagbc.tasks import get_task

        quiet_maniskill()
        self.raw = RawTrajectory(Path(raw_path))
        self.target = target_mode
        self.seed = seed
        self.mode = obs_cfg.mode
        self.stored = stored  # frames from the file's stored point clouds (obs_cfg: their settings)
        kw = recorded_env_kwargs(self.raw.env_kwargs)
        self.env_kwargs = kw
        self.spec = GroupSpec.from_dict(spec_dict) if spec_dict is not None else None  # None: states
        self.task = get_task(self.raw.env_id)
        self.env, self.observer = make_observed_env(
            self.raw.env_id, obs_cfg, self.spec, control_mode=target_mode,
            max_episode_steps=self.raw.max_episode_steps, env_kwargs=kw,
        )
        self.converters: dict[str, ActionConverter] = {}
        self.drop_idle_start = drop_idle_start
        self.arm_dims = arm_action_dims(self.env) if drop_idle_start else None  # the layout never changes

    def converter(self, source: str):
        from bagbc.convert.actions import ActionConverter

        if source not in self.converters:
            self.converters[source] = ActionConverter(
                self.raw.env_id, source, self.target, self.env_kwargs, self.raw.max_episode_steps
            )
        return self.converters[source]

    def matches(self, ep_meta: dict) -> dict:
        """What each mask takes in the scene of episode ``ep_meta`` (see bagbc.sim.usergroups.group_matches)."""
        from bagbc.sim.usergroups import group_matches

        self.env.reset(**self.raw.load(ep_meta).reset_kwargs)
        return group_matches(self.env, self.spec)

    def episode(self, ep_meta: dict) -> dict:
        """The frames of one raw episode (or ``{"skip": why}``), its idle start dropped if asked."""
        out = self._episode(ep_meta)
        if not self.drop_idle_start or "skip" in out:
            return out
        k = idle_prefix(out["action"], self.arm_dims)
        if k == len(out["action"]):
            return {"skip": f"episode {out['source_id']}: the arm never moves"}
        n = len(out["action"])
        for key, v in out.items():
            if isinstance(v, np.ndarray) and len(v) == n:
                out[key] = v[k:]
        out["dropped_idle"] = k
        return out

    def _episode(self, ep_meta: dict) -> dict:
        from mani_skill.trajectory.utils import dict_to_list_of_dicts

        from bagbc.sim.observe import OBS_MODES
        from bagbc.sim.usergroups import group_matches

        ep = self.raw.load(ep_meta)
        if self.stored:
            return self.stored_episode(ep)
        actions, states = ep.actions, ep.env_states
        if ep.control_mode != self.target or states is None:
            actions, states, ok = self.converter(ep.control_mode).convert(ep)
            if not ok:
                return {"skip": f"episode {ep.episode_id}: conversion to {self.target} did not succeed"}
        state_list = dict_to_list_of_dicts(states)
        base = self.env.unwrapped
        gen = conversion_sampling_generator(self.seed, ep.episode_id)
        self.env.reset(**ep.reset_kwargs)
        frames = {k: [] for k in OBS_MODES[self.mode]}
        matches = None
        for t in range(len(actions)):
            if self.mode == "state":  # the contacts of arriving at state t (module docstring)
                before = max(t - 1, 0)
                base.set_state_dict(state_list[before])
                base.step(np.asarray(actions[before], dtype=np.float32).reshape(1, -1))
            base.set_state_dict(state_list[t])
            obs = base.get_obs()
            if t == 0:
                self.observer.reset(obs)
                if self.spec is not None:
                    matches = group_matches(self.env, self.spec)
            f = self.observer.process(obs, gen)
            for k in frames:
                frames[k].append(f[k][0].numpy())
        out = {k: np.stack(v) for k, v in frames.items()}
        out["action"] = np.asarray(actions, dtype=np.float32).reshape(len(actions), -1)
        out["seed"] = ep.seed
        out["source_id"] = ep.episode_id
        out["object"] = self.task.episode_object(self.env)
        out["matches"] = matches
        return out

    def stored_episode(self, ep) -> dict:
        """:meth:`episode` from the point clouds the file stores: the env is only reset at the
        episode's seed (its scene's segmentation ids, the task's per-episode entities, the state
        layout), nothing is rendered after that."""
        from bagbc.convert.stored import check_scene, frame_obs, read_episode
        from bagbc.sim.usergroups import group_matches

        obs, _ = self.env.reset(**ep.reset_kwargs)
        self.observer.reset(obs)
        stored = read_episode(self.raw, ep.episode_id, len(ep.actions), self.observer.layout)
        check_scene(stored, obs, self.env.unwrapped.segmentation_id_map, ep.episode_id, ep.seed, self.raw.path)
        gen = conversion_sampling_generator(self.seed, ep.episode_id)
        frames = {k: [] for k in ("xyz", "rgb", "group", "state")}
        for t in range(len(ep.actions)):
            f = self.observer.process(frame_obs(stored, t), gen)
            for k in frames:
                frames[k].append(f[k][0].numpy())
        out = {k: np.stack(v) for k, v in frames.items()}
        out["action"] = np.asarray(ep.actions, dtype=np.float32).reshape(len(ep.actions), -1)
        out["seed"] = ep.seed
        out["source_id"] = ep.episode_id
        out["object"] = self.task.episode_object(self.env)
        out["matches"] = group_matches(self.env, self.spec)
        return out

    def cameras(self) -> dict[str, list[int]] | None:
        """Each camera's width and height (None for a state observation, which renders nothing)."""
        base = self.env.unwrapped
        return ({uid: [int(c.width), int(c.height)] for uid, c in getattr(base, "_sensor_configs", {}).items()}
                if self.mode == "pointcloud" else None)

    def describe(self) -> dict:
        base = self.env.unwrapped
        space = base.single_action_space
        cams = self.cameras()
        return {
            "state_layout": self.observer.layout,
            "state_dim": int(sum(w for _, w in self.observer.layout)),
            "action_dim": int(np.prod(space.shape)),
            "action_low": np.asarray(space.low, dtype=float).reshape(-1).tolist(),
            "action_high": np.asarray(space.high, dtype=float).reshape(-1).tolist(),
            "cameras": cams,
        }


_WORKER: EpisodeRenderer | None = None


#: An arm action component within this of zero counts as still (--drop-idle-start). The PushCube
#: expert's still frames are exactly 0; its first moving frame is 0.0048 (normalised units).
IDLE_TOL = 1e-3


def arm_action_dims(env) -> np.ndarray:
    """The action components that move the robot (all but its grippers'), from the agent's
    controller layout; every component when the controller has no named parts."""
    ctrl = env.unwrapped.agent.controller
    dim = int(np.prod(ctrl.single_action_space.shape))
    mapping = getattr(ctrl, "action_mapping", None)
    if not mapping:
        return np.arange(dim)
    keep = [np.arange(a, b) for uid, (a, b) in mapping.items() if "gripper" not in uid]
    return np.concatenate(keep) if keep else np.arange(dim)


def idle_prefix(actions: np.ndarray, dims: np.ndarray, tol: float = IDLE_TOL) -> int:
    """How many leading frames of ``actions`` (T, A) keep every component ``dims`` within ``tol`` of 0."""
    moving = np.abs(np.asarray(actions)[:, dims]).max(axis=1) > tol
    return int(np.argmax(moving)) if moving.any() else len(moving)


def _init_worker(args) -> None:
    global _WORKER
    _WORKER = EpisodeRenderer(*args)


def _run_episode(ep_meta: dict) -> dict:
    assert _WORKER is not None
    return _WORKER.episode(ep_meta)


@dataclass
class _Plan:
    """What a conversion will do, every setting checked against the raw file before any work."""

    raw: object
    episodes: list
    target: str
    spec: object
    group_source: str | None
    user: object
    obs_cfg: object
    obs_source: dict | None
    noise: float


def _plan(cfg: ConvertConfig) -> _Plan:
    from bagbc.convert.raw import RawTrajectory
    from bagbc.envs.make import check_env_id
    from bagbc.registry import user_groups
    from bagbc.sim.usergroups import user_group_spec
    from bagbc.tasks import get_task

    cfg.obs.validate()
    states = cfg.obs.mode == "state"
    if states and (cfg.groups or cfg.groups_file is not None):
        raise UserError("--groups and --groups-file choose a point cloud's masks; --obs.mode state observes "
                        "ManiSkill3's state vector, without points")
    if cfg.procs < 1:
        raise UserError("--procs must be at least 1")
    check_output(Path(cfg.out), Path(cfg.raw), cfg.overwrite)  # before any work
    raw = RawTrajectory(cfg.raw)
    check_env_id(raw.env_id)
    episodes = raw.successful()
    if not episodes:
        raise UserError(f"{cfg.raw} holds no successful episodes ({len(raw.episodes)} in all); nothing to convert")
    if cfg.max_episodes is not None:
        if cfg.max_episodes < 1:
            raise UserError("--max-episodes must be at least 1")
        episodes = episodes[: cfg.max_episodes]
    modes = raw.control_modes()
    target = cfg.control_mode or (modes.pop() if len(modes) == 1 else None)
    if target is None:
        raise UserError(f"the episodes use several control modes ({', '.join(sorted(modes))}); pass --control-mode")
    user, group_source, spec = None, None, None  # a state observation has no masks
    if not states:
        user, group_source = user_group_spec(cfg.groups, cfg.groups_file, get_task(raw.env_id).groups, raw.env_id)
        with user_groups(raw.env_id, user):
            spec = get_task(raw.env_id).groups
    obs_cfg, obs_source = cfg.obs, None
    if cfg.use_stored_obs:
        from bagbc.convert.stored import stored_obs_config

        obs_cfg, obs_source = stored_obs_config(raw, episodes, cfg.obs, target, raw.control_modes())
    noise = float((raw.meta.get("bagbc_collect") or {}).get("action_noise", 0.0))
    if noise > 0 and any(m != target for m in raw.control_modes()):
        raise UserError(f"{cfg.raw} was collected with action noise {noise} (recorded actions are the expert's, not "
                        f"the executed ones), so it cannot be replayed into {target}: convert it in its own control mode")
    if cfg.drop_idle_start and not any(w in target for w in ("delta", "vel")):
        raise UserError(f"--drop-idle-start finds still frames by a zero action, which needs a delta or velocity "
                        f"control mode; {target} gives absolute targets: add --control-mode pd_ee_delta_pos "
                        "(or another delta mode)")
    return _Plan(raw, episodes, target, spec, group_source, user, obs_cfg, obs_source, noise)


def convert(cfg: ConvertConfig) -> Path:
    """Replay the raw file's successful episodes into a bagbc dataset at ``cfg.out`` (see the module doc)."""
    from bagbc.convert.actions import check_convertible
    from bagbc.data.format import file_sha256
    from bagbc.envs.make import supported_control_modes
    from bagbc.progress import console
    from bagbc.sim.quiet import quiet_maniskill
    from bagbc.sim.usergroups import check_nonempty

    quiet_maniskill()
    plan = _plan(cfg)
    raw, episodes, spec = plan.raw, plan.episodes, plan.spec
    t0 = time.time()
    spec_dict = spec.to_dict() if spec is not None else None
    worker_args = (str(cfg.raw), plan.target, plan.obs_cfg, spec_dict, cfg.seed, cfg.use_stored_obs, cfg.drop_idle_start)
    main = EpisodeRenderer(*worker_args)
    if cfg.use_stored_obs:
        from bagbc.convert.stored import check_cameras

        check_cameras(main.cameras(), cfg.obs, plan.obs_cfg.camera)
    for source in raw.control_modes():
        check_convertible(source, plan.target, supported_control_modes(main.env))
    if plan.user is not None:
        check_nonempty(main.matches(episodes[0]), spec, raw.env_id)
    raw_sha = file_sha256(cfg.raw)
    procs = min(cfg.procs, len(episodes))
    pool, got = None, None
    try:
        if procs > 1:
            ctx = mp.get_context("spawn")
            pool = ctx.Pool(procs - 1, initializer=_init_worker, initargs=(worker_args,))
            # the main process's replayer takes every procs-th episode; the pool the rest
            results = _interleave(main, pool, episodes, procs)
        else:
            results = (main.episode(e) for e in episodes)
        got = _Written(Path(cfg.out), plan, cfg.obs.mode)
        got.write_all(results, raw.env_id, len(episodes), t0)
        if got.writer is None:
            raise UserError(f"no episode of {cfg.raw} could be converted to {plan.target}: " + "; ".join(got.skipped[:3]))
        manifest = _manifest(cfg, plan, main, got, spec_dict, raw_sha)
        path = got.writer.finish(manifest, manifest["group_names"])
    except BaseException:
        if got is not None and got.writer is not None:
            got.writer.abort()
        raise
    finally:
        if pool is not None:
            pool.terminate()
        raw.close()
    dt = time.time() - t0
    console.print(
        f"converted {len(episodes) - len(got.skipped)} episodes, {got.frames} frames in {dt:.1f} s "
        f"({got.frames / dt:.1f} frames/s) -> {path}"
        + (f"; skipped {len(got.skipped)}" if got.skipped else "")
        + (f"; dropped {got.dropped} idle leading frames" if cfg.drop_idle_start else "")
    )
    return path


class _Written:
    """The episodes written so far: the dataset writer (made at the first episode), the objects in
    order of first appearance, the skipped episodes, the frames, the dropped idle frames, the masks' matches."""

    def __init__(self, out: Path, plan: _Plan, mode: str):
        self.out, self.plan, self.mode = out, plan, mode
        self.writer, self.objects, self.skipped = None, [], []
        self.frames = self.dropped = 0
        self.matches = None

    def write_all(self, results, env_id: str, total: int, t0: float) -> None:
        from bagbc.data.format import DatasetWriter
        from bagbc.progress import progress
        from bagbc.sim.usergroups import merge_matches

        states, spec = self.mode == "state", self.plan.spec
        with progress() as bar:
            task = bar.add_task(f"convert {env_id}", total=total, info="")
            for res in results:
                bar.advance(task)
                if "skip" in res:
                    self.skipped.append(res["skip"])
                    continue
                if self.writer is None:
                    self.writer = DatasetWriter(self.out, 0 if states else self.plan.obs_cfg.points,
                                                res["state"].shape[1], res["action"].shape[1],
                                                0 if states else spec.num_groups, self.mode)
                if res["matches"] is not None:
                    self.matches = merge_matches(self.matches, res["matches"])
                if res["object"] not in self.objects:
                    self.objects.append(res["object"])
                self.writer.add_episode(res, res["seed"], res["source_id"], self.objects.index(res["object"]))
                self.dropped += res.get("dropped_idle", 0)
                self.frames += len(res["action"])
                bar.update(task, info=f"{self.frames} frames, {self.frames / (time.time() - t0):.1f} frames/s")


def _manifest(cfg: ConvertConfig, plan: _Plan, main, got: _Written, spec_dict, raw_sha: str) -> dict:
    """The dataset's manifest.json: where its frames came from and how they were observed."""
    raw, spec = plan.raw, plan.spec
    manifest = {
        "env_id": raw.env_id,
        "task": raw.env_id,
        "control_mode": plan.target,
        "source_control_modes": sorted(raw.control_modes()),
        "collection_action_noise": plan.noise,
        "sources": [{"path": str(Path(cfg.raw).resolve()), "sha256": raw_sha, "episodes": len(plan.episodes)}],
        "env_kwargs": main.env_kwargs,
        "max_episode_steps": raw.max_episode_steps,
        "obs": plan.obs_cfg.record(),
        "group_spec": spec_dict,
        "group_names": list(spec.names) if spec is not None else [],
        "group_source": plan.group_source,
        "group_matches": got.matches,
        "objects": got.objects,
        "seed": cfg.seed,
        "skipped": got.skipped,
        **main.describe(),
    }
    if cfg.drop_idle_start:  # only then: the manifests of untrimmed conversions stay as they were
        manifest["dropped_idle_start"] = {"frames": got.dropped, "tolerance": IDLE_TOL}
    if plan.obs_source is not None:  # the frames are the file's stored observations, not bagbc's rendering
        manifest["obs_source"] = plan.obs_source
    return manifest


def check_output(out: Path, raw: Path, overwrite: bool) -> None:
    """Refuse an output that would destroy an input or something that is not a dataset, or that
    cannot be written, before the conversion runs; remove what killed conversions to ``out`` left."""
    from bagbc.safety import refuse_overlap, remove_stale

    refuse_overlap(out, [raw, raw.with_suffix(".json")])
    if out.exists():
        if not out.is_dir():
            raise UserError(f"--out {out} is a file, not a dataset folder; choose another --out")
        if not overwrite:
            raise UserError(f"{out} exists; choose another --out or pass --overwrite")
        if any(out.iterdir()) and not (out / "manifest.json").exists():
            raise UserError(f"--out {out} is not a bagbc dataset; --overwrite replaces only datasets: "
                            "choose another --out")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot create {out.parent}: {e.strerror}") from None
    if not os.access(out.parent, os.W_OK):
        raise UserError(f"cannot write to {out.parent}")
    remove_stale(out.parent, out.name + ".partial-")


def _interleave(main: EpisodeRenderer, pool, episodes: list[dict], procs: int):
    """Yield results in episode order; the main process converts every procs-th episode itself."""
    mine = set(range(0, len(episodes), procs))
    others = [e for i, e in enumerate(episodes) if i not in mine]
    it = pool.imap(_run_episode, others)
    for i, e in enumerate(episodes):
        yield main.episode(e) if i in mine else next(it)
