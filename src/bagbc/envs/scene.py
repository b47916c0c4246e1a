"""The env every stage observes through: point clouds (cameras, lighter geometry, the Observer) or
ManiSkill3's state vector (the StateObserver), as ``ObsConfig.mode`` says."""

from __future__ import annotations

import gymnasium as gym

from bagbc.sim.fastrender import lighten_scene
from bagbc.sim.groups import GroupSpec
from bagbc.envs.make import make_env
from bagbc.sim.observe import ObsConfig, Observer, StateObserver


class LightRender(gym.Wrapper):
    """Re-applies :func:`lighten_scene` after every reset (a reset may rebuild the scene)."""

    def __init__(self, env, keep: float):
        super().__init__(env)
        self.keep = keep
        self.stats = lighten_scene(env, keep=keep)

    def reset(self, **kwargs):
        out = self.env.reset(**kwargs)
        before = self.stats
        self.stats = lighten_scene(self.env, keep=self.keep)
        if self.stats["triangles_before"] == 0:
            self.stats = before
        else:  # the scene was rebuilt: render the new geometry before the first observation
            out = (self.env.unwrapped.get_obs(), out[1])
        return out


def make_observed_env(
    env_id: str,
    obs_cfg: ObsConfig,
    spec: GroupSpec | None,
    *,
    control_mode: str | None,
    num_envs: int = 1,
    sim_backend: str = "cpu",
    max_episode_steps: int | None = None,
    env_kwargs: dict | None = None,
    render_mode: str | None = None,
    acting: bool = False,
):
    """``(env, observer)`` observing as ``obs_cfg.mode`` says: ManiSkill3 point clouds (``spec``:
    their masks; bagbc's lighter rendering on the CPU unless ``obs_cfg.render`` is "full") and an
    :class:`Observer`, or an ``obs_mode="state"`` env and its :class:`StateObserver` (``spec``
    unused). Conversion and evaluation both build their env here; ``acting``: the observer is a
    policy's (its one-frame point choice, see :func:`bagbc.sim.observe.downsample`)."""
    state = obs_cfg.mode == "state"
    env = make_env(
        env_id,
        obs_mode="state" if state else "pointcloud",
        control_mode=control_mode,
        num_envs=num_envs,
        sim_backend=sim_backend,
        max_episode_steps=max_episode_steps,
        camera=None if state else obs_cfg.camera,
        env_kwargs=env_kwargs,
        render_mode=render_mode,
        shading=None if state else obs_cfg.shading,
        rig=None if state else obs_cfg.rig,
    )
    if state:
        return env, StateObserver(env)
    if obs_cfg.render == "fast" and sim_backend in ("cpu", "physx_cpu"):
        env = LightRender(env, obs_cfg.decimate_keep)
    return env, Observer(env, obs_cfg, spec, one_frame=acting)
