"""A trained bagbc policy in a researcher's own code: load, build the env, observe, act.

    from bagbc import Policy

    policy = Policy.load("runs/pick5")          # a run, checkpoint or model folder
    env = policy.make_env()                     # the ManiSkill3 env as the training data saw it
    obs, _ = env.reset(seed=1_000_000)
    policy.reset(obs, seed=1_000_000)           # after EVERY env.reset (see Policy.reset)
    obs, reward, terminated, truncated, info = env.step(policy.act(obs))

Everything that turns a raw ManiSkill3 observation into the model's input lives here, and ``bagbc
eval`` goes through it too (one path, not two). A model trained on point clouds observes point
clouds; one trained on ManiSkill3's state vector (``bagbc convert --obs.mode state``, the
state-mlp preset) gets an ``obs_mode="state"`` env from :meth:`Policy.make_env` and acts on its
observation, the (B, S) tensor, as it is. In both: its worker processes make frames with this
module's :class:`PolicyObserver` where their env lives (rendering dominates a step, and a frame is
~10x smaller than the raw cloud to send back), and the main process acts on the batch of frames
with :meth:`Policy.act_frames`, the same call :meth:`Policy.act` makes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from bagbc.errors import UserError
from bagbc.streams import evaluation_sampling_seed


@dataclass
class EnvSpec:
    """Everything needed to build the env the way the model's data was made."""

    env_id: str
    control_mode: str
    obs: dict
    group_spec: dict | None  # None: a state observation, no masks
    max_steps: int
    env_kwargs: dict = field(default_factory=dict)
    video_size: int = 256


def open_env(spec: EnvSpec, num_envs: int = 1, sim_backend: str = "cpu", render: bool = False,
             render_mode: str | None = None):
    """``(env, PolicyObserver)`` for ``spec``: observation mode, cameras, lighter rendering, control
    mode and groups as the data had them. ``render``: also an ``rgb_array`` camera of
    ``spec.video_size`` for videos."""
    from bagbc.sim.groups import GroupSpec
    from bagbc.sim.observe import obs_config
    from bagbc.sim.quiet import quiet_maniskill
    from bagbc.envs.scene import make_observed_env

    quiet_maniskill()
    obs = obs_config(spec.obs)  # point clouds or states; the point budget, quotas, sampling, camera, ...
    kw = dict(spec.env_kwargs)
    if render:
        kw["human_render_camera_configs"] = dict(width=spec.video_size, height=spec.video_size)
        render_mode = render_mode or "rgb_array"
    groups = GroupSpec.from_dict(spec.group_spec) if spec.group_spec is not None else None
    env, observer = make_observed_env(
        spec.env_id, obs, groups, control_mode=spec.control_mode,
        num_envs=num_envs, sim_backend=sim_backend, max_episode_steps=spec.max_steps, env_kwargs=kw,
        render_mode=render_mode, acting=True,
    )
    return env, PolicyObserver(observer)


def obs_device(obs) -> torch.device:
    """Where a raw observation lives: a state tensor's device, or a point cloud's."""
    if isinstance(obs, dict):
        return torch.as_tensor(obs["pointcloud"]["xyzw"]).device
    return torch.as_tensor(obs).device


class PolicyObserver:
    """A raw (batched) ManiSkill3 observation -> the model's frame; for point clouds, with the
    point sampling's random stream seeded per episode as ``bagbc eval`` seeds it."""

    def __init__(self, observer):
        self.observer = observer
        self.gen: torch.Generator | None = None

    @property
    def layout(self):
        return self.observer.layout

    def check_source(self, obs) -> None:
        """The observation must be of this observer's env (the one ``Policy.make_env`` built): its
        robot's joint positions are that env's now. Another env's observation, even of a task whose
        shapes fit, would be masked with this env's segmentation table."""
        agent = obs.get("agent") if isinstance(obs, dict) else None
        qpos = agent.get("qpos") if isinstance(agent, dict) else None
        if qpos is None:  # a state vector: its layout is checked instead
            return
        here = self.observer.env.unwrapped.agent.robot.get_qpos()
        there = torch.as_tensor(qpos).to(device=here.device, dtype=here.dtype)
        if there.shape != here.shape or not torch.allclose(there, here, atol=1e-5, equal_nan=True):
            raise UserError("this observation is not of the env policy.make_env() built (its robot's joint "
                            "positions are not that env's): the policy observes through that env, so step and "
                            "reset that one")

    def reset(self, obs: dict, seed: int | None = None) -> None:
        self.check_source(obs)
        self.observer.reset(obs)
        dev = obs_device(obs)
        if self.gen is None or self.gen.device != dev:
            self.gen = torch.Generator(device=dev)
        self.gen.manual_seed(evaluation_sampling_seed(0 if seed is None else seed))

    def __call__(self, obs: dict) -> dict[str, torch.Tensor]:
        if self.gen is None:
            raise UserError("Policy.act before Policy.reset: call policy.reset(obs) after every env.reset(), "
                            "with the observation that reset returned")
        self.check_source(obs)
        return self.observer.process(obs, self.gen)


def default_max_steps(meta: dict, task: str) -> int:
    """The default step limit: 1.2 x the task's longest demonstration, rounded up to 10 (100 if
    unknown), and never more than the task's own limit (``TaskSpec.step_limit``: the chairs' 193-step
    demonstration gives 240, the challenge allows 200)."""
    from bagbc.tasks import get_task

    fitted, limit = fitted_max_steps(meta, task), get_task(task).step_limit
    return fitted if limit is None else min(fitted, limit)


def fitted_max_steps(meta: dict, task: str) -> int:
    """1.2 x the task's longest demonstration, rounded up to 10 (100 if unknown), whatever the task allows."""
    demo = (meta.get("demo_length") or {}).get(task, {}).get("max")
    return int(math.ceil(1.2 * demo / 10.0) * 10) if demo else 100


def check_layout(layout, meta: dict, env_id: str) -> None:
    got = [list(x) for x in layout]
    want = [list(x) for x in meta["state_layout"]]
    if got != want:
        raise UserError(f"{env_id}'s observation layout {got} differs from the model's {want}: "
                        "the checkpoint was trained for another env or observation set-up")


class Policy:
    """A trained bagbc ensemble (of either family) and how its data observed the env.

    ``act`` returns the members' mean action (bagging); ``act(obs, return_members=True)`` also
    each member's action (M, B, A) and their spread (std over members, (B, A)), the ensemble's
    disagreement. Actions are in the env's units, on the observation's device, for ``env.step``.
    """

    def __init__(self, model, meta: dict, task: str | None = None, device: str | torch.device | None = None,
                 source=None):
        self.model = model.eval()
        self.meta = meta
        #: The :class:`bagbc.model.io.ModelFolder` it was loaded from (its folder and weights' hash);
        #: None for a policy built in memory.
        self.source = source
        self.device = torch.device(device) if device is not None else model.device
        self.observer: PolicyObserver | None = None
        self._task = None
        self.set_task(task)

    @classmethod
    def load(cls, path: str | Path, device: str | torch.device = "auto", task: str | None = None) -> "Policy":
        """From a run folder (its final model, else its latest checkpoint), a checkpoint or a model
        folder. ``device``: "auto" (CUDA when present, else the CPU), "cpu", "cuda" or a torch
        device. ``task``: the env id a multi-task model acts for (default: its first task)."""
        from bagbc.device import select_device
        from bagbc.model.io import load_model_folder

        dev = select_device(device) if isinstance(device, str) and device in ("auto", "cpu", "cuda") else torch.device(device)
        model, found = load_model_folder(Path(path), dev)
        return cls(model, found.meta, task=task, device=dev, source=found)

    # -- the task ---------------------------------------------------------------------------------
    @property
    def tasks(self) -> list[str]:
        return list(self.meta["tasks"])

    @property
    def task(self) -> str:
        """The env id the policy acts for (a multi-task model's one-hot task input)."""
        return self._task

    @property
    def task_index(self) -> int:
        return self.tasks.index(self._task)

    def trained_task(self) -> str:
        """The one task the model was trained on (a multi-task model needs the task named)."""
        if len(self.tasks) != 1:
            raise UserError(f"a multi-task model: choose --env from {', '.join(map(str, self.tasks))}")
        return self.tasks[0]

    def set_task(self, task: str | None) -> None:
        if task is None:
            task = self.tasks[0]
        if task not in self.tasks:
            raise UserError(f"the model was trained on {', '.join(self.tasks)}, not {task}")
        if task != self._task:
            self._task = task
            self.observer = None  # an env of another task needs its own make_env

    @property
    def max_steps(self) -> int:
        """``bagbc eval``'s default step limit for this task (1.2 x the longest demonstration, at most the
        task's own limit)."""
        return default_max_steps(self.meta, self._task)

    # -- the env ----------------------------------------------------------------------------------
    @property
    def group_spec(self) -> dict:
        """The mask groups this task's data was converted with (its patterns: built-in or the user's)."""
        return (self.meta.get("group_specs") or {}).get(self._task, self.meta["group_spec"])

    def env_spec(self, max_steps: int | None = None, split: str | None = None, **env_kwargs) -> EnvSpec:
        """The :class:`EnvSpec` of this task's env as the data saw it; ``split`` picks the object
        split of a task that has them, ``env_kwargs`` go to ``gym.make`` on top of the data's."""
        from bagbc.tasks import get_task

        kw = dict((self.meta.get("env_kwargs") or {}).get(self._task, {}))
        if split is not None:
            splits = get_task(self._task).splits
            if split not in splits:
                raise UserError(f"{self._task} has no object split '{split}'"
                                + (f" (it has {', '.join(splits)})" if splits else " (it has none)"))
            kw["split"] = split
        kw.update(env_kwargs)
        return EnvSpec(env_id=self._task, control_mode=self.meta["control_mode"], obs=self.meta["obs"],
                       group_spec=self.group_spec, max_steps=max_steps or self.max_steps, env_kwargs=kw)

    def make_env(self, num_envs: int = 1, sim_backend: str = "cpu", max_steps: int | None = None,
                 split: str | None = None, render_mode: str | None = None, **env_kwargs):
        """The ManiSkill3 env exactly as the training data saw it (point clouds, camera size, lighter
        rendering, control mode, the task's env kwargs), truncating at :attr:`max_steps` unless
        ``max_steps`` is given. The policy observes through it from now on (see :meth:`reset`)."""
        env, self.observer = open_env(self.env_spec(max_steps, split, **env_kwargs), num_envs=num_envs,
                                      sim_backend=sim_backend, render_mode=render_mode)
        return env

    def check(self, action_dim: int, layout, control_mode: str | None = None) -> None:
        """The env must act and observe as the model's training data did."""
        if action_dim != self.model.cfg.action_dim:
            raise UserError(f"{self._task} in control mode {control_mode or self.meta['control_mode']} takes "
                            f"{action_dim} actions, the model gives {self.model.cfg.action_dim}: the checkpoint "
                            "was trained for another control mode")
        check_layout(layout, self.meta, self._task)

    # -- acting -----------------------------------------------------------------------------------
    def reset(self, obs: dict, seed: int | None = None) -> None:
        """Call after EVERY ``env.reset()``, with the observation it returned: the segmentation-id
        -> mask table depends on the episode's target entities (a cabinet's handle, a chosen cube),
        so frames of a new episode made with the last episode's table would mask the wrong parts.
        ``seed``: the episode's env seed; it seeds the point sampling as ``bagbc eval`` does, so the
        same seed gives the same episode as ``bagbc eval`` (None: seed 0's stream)."""
        if self.observer is None:
            raise UserError("Policy.reset before Policy.make_env: build the env with policy.make_env() "
                            "(the policy observes through it)")
        self.observer.reset(obs, seed)
        base = self.observer.observer.env.unwrapped
        self.check(int(np.prod(base.single_action_space.shape)), self.observer.layout, base.control_mode)

    def observe(self, obs) -> dict[str, torch.Tensor]:
        """The model's input frame (batched) of a raw observation: xyz, rgb, group and state of a
        point cloud, or the state of a ManiSkill3 state observation."""
        if self.observer is None:
            raise UserError("Policy.act before Policy.make_env and Policy.reset: build the env with "
                            "policy.make_env() and call policy.reset(obs) after every env.reset()")
        return self.observer(obs)

    def check_frames(self, frames: dict) -> None:
        """The frames must be of the kind the model was trained on (point clouds or ManiSkill3
        states) and of its state width."""
        cfg = self.model.cfg
        trained = "ManiSkill3 state observations (--obs.mode state)" if self.model.obs_mode == "state" else "point clouds"
        points = "xyz" in frames
        if points != ("xyz" in self.model.inputs):
            given = "point clouds" if points else "no point clouds (ManiSkill3 states?)"
            raise UserError(f"the policy was trained on {trained}; these frames hold {given}")
        width = int(np.shape(frames["state"])[-1]) if "state" in frames else None
        if width != cfg.state_dim:
            raise UserError(f"the policy was trained on {trained} with a state of {cfg.state_dim} entries; these "
                            f"frames' state has {width}: observe as the model's data did (Policy.make_env)")
        for key in ("state", "xyz"):
            v = frames.get(key)
            if v is not None and torch.is_floating_point(torch.as_tensor(v)) and \
                    not bool(torch.isfinite(torch.as_tensor(v)).all()):
                raise UserError(f"the observation's {key} holds NaN or infinite values: the policy acts only on "
                                "finite observations (is the env's state valid?)")

    def act_frames(self, frames: dict, dropout_samples: int = 0, step: int = 0) -> dict[str, torch.Tensor]:
        """Act on a batch of frames: ``{"action" (B,A), "members" (M,B,A), "spread" (B,A)}``, on
        the policy's device (the one step every caller shares, ``bagbc eval`` included). The frames
        hold the arrays the model reads (``model.inputs``; others are ignored). With
        ``dropout_samples`` K >= 2 also ``"dropout_spread"`` (B,A): the action's std over K passes
        with dropout on (masks from ``step``), the action itself unchanged."""
        self.check_frames(frames)
        x = {k: torch.as_tensor(frames[k]).to(self.device) for k in self.model.inputs}
        task = None
        if self.model.cfg.num_tasks > 1:
            task = torch.full((x["state"].shape[0],), self.task_index, dtype=torch.long, device=self.device)
        out = self.model.act(**x, task=task)
        if dropout_samples:
            out["dropout_spread"] = self.model.dropout_spread(**x, task=task, samples=dropout_samples, step=step)
        return out

    def act(self, obs, return_members: bool = False):
        """The action for ``env.step`` of a raw, batched observation (B envs -> (B, A)); with
        ``return_members``: ``(action, members (M, B, A), spread (B, A))``."""
        out = self.act_frames(self.observe(obs))
        dev = obs_device(obs)
        action = out["action"].float().to(dev)
        if return_members:
            return action, out["members"].float().to(dev), out["spread"].float().to(dev)
        return action
