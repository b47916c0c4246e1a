"""Making ManiSkill3 envs the way every bagbc stage needs them."""

from __future__ import annotations

import difflib
from typing import Any

from bagbc.errors import UserError
from bagbc.sim.quiet import quiet_maniskill


#: Recorded env kwargs that bagbc sets itself when it rebuilds an env (replay, conversion, evaluation).
SET_BY_BAGBC = ("obs_mode", "control_mode", "sim_backend", "render_mode", "num_envs", "sensor_configs")


def recorded_env_kwargs(env_kwargs: dict) -> dict:
    """A recording's env kwargs less the ones bagbc sets itself."""
    return {k: v for k, v in env_kwargs.items() if k not in SET_BY_BAGBC}


def registered_env_ids() -> list[str]:
    quiet_maniskill()
    import gymnasium as gym
    import mani_skill.envs  # noqa: F401  (registers the ManiSkill3 tasks; bagbc's are registered by this package)

    return sorted(k for k in gym.registry.keys())


def check_env_id(env_id: str) -> None:
    ids = registered_env_ids()
    if env_id not in ids:
        close = difflib.get_close_matches(env_id, ids, n=3)
        hint = f" Did you mean {', '.join(close)}?" if close else ""
        raise UserError(f"unknown env id '{env_id}'.{hint}")


#: The render system of the newest env bagbc made. While one render system exists, SAPIEN keeps its
#: renderer (the device and its compiled shaders); when the last one goes, the next env starts the
#: renderer again (lavapipe compiles its shaders): holding it makes the next env in a fraction of
#: a second instead of seconds (``python benchmarks/bench_eval.py env_restart``). Every
#: evaluation, conversion and test makes envs.
_LIVE_RENDER_SYSTEM = None


def _keep_renderer(env) -> None:
    global _LIVE_RENDER_SYSTEM
    for sub in getattr(getattr(env.unwrapped, "scene", None), "sub_scenes", None) or []:
        system = getattr(sub, "render_system", None)
        if system is not None:
            _LIVE_RENDER_SYSTEM = system
            return


def _freeze_survivors() -> None:
    """Move every object alive now to the garbage collector's permanent generation.

    ManiSkill3 runs a full ``gc.collect()`` on every reconfigure (a bagbc cabinet or mobile env
    reconfigures every episode), and a full collection walks every object the process holds:
    torch, the model, the dataset. Those survive anyway; frozen, a collection walks only what was
    made since (the env's own scenes), and a reset takes a fifth of the time
    (``python benchmarks/bench_eval.py reset``). Collected first, so no garbage is frozen; thawed
    again at exit, so that the interpreter's last collection tears SAPIEN's objects down in the
    order it always did (frozen, an env left open by an interrupt could crash the exit).
    """
    import atexit
    import gc

    global _THAW_AT_EXIT
    gc.collect()
    gc.freeze()
    if not _THAW_AT_EXIT:
        atexit.register(gc.unfreeze)
        _THAW_AT_EXIT = True


_THAW_AT_EXIT = False


def make_env(
    env_id: str,
    *,
    obs_mode: str = "none",
    control_mode: str | None = None,
    num_envs: int = 1,
    sim_backend: str = "cpu",
    max_episode_steps: int | None = None,
    camera: tuple[int, int] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    render_mode: str | None = None,
    shading: str | None = None,
    rig: str | None = None,
):
    """gym.make with bagbc's conventions; raises UserError for an unknown id or control mode.
    ``shading``: the cameras' (``ObsConfig.shading``); None keeps ManiSkill3's default shader.
    ``rig``: the cameras (``ObsConfig.rig``); "panoramic" asks the mobile robot's three."""
    check_env_id(env_id)
    import gymnasium as gym

    kwargs: dict[str, Any] = dict(env_kwargs or {})
    kwargs.update(obs_mode=obs_mode, num_envs=num_envs, sim_backend=sim_backend)
    if control_mode is not None:
        kwargs["control_mode"] = control_mode
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = max_episode_steps
    if render_mode is not None:
        kwargs["render_mode"] = render_mode
    if rig == "panoramic":
        kwargs["camera_rig"] = "panoramic"
    sensors: dict[str, Any] = {}
    if camera is not None:
        sensors.update(width=int(camera[0]), height=int(camera[1]))
    if shading == "unlit":
        from bagbc.sim.fastrender import unlit_shader

        sensors["shader_config"] = unlit_shader()
    if sensors:
        kwargs["sensor_configs"] = sensors
    _freeze_survivors()
    try:
        env = gym.make(env_id, **kwargs)
    except TypeError as e:
        if "camera_rig" in str(e):
            raise UserError(f"--obs.rig panoramic is the mobile robot's (chairs, buckets); {env_id} has its own "
                            "cameras") from None
        raise
    except AssertionError as e:  # ManiSkill3 asserts on a control mode the robot lacks
        msg = str(e)
        if "control_mode" in msg.lower() or "control mode" in msg.lower() or (control_mode and control_mode in msg):
            raise UserError(f"{env_id} does not support control mode '{control_mode}': {msg}") from None
        raise
    _keep_renderer(env)
    return env


def supported_control_modes(env) -> list[str]:
    return list(env.unwrapped.agent.supported_control_modes)
