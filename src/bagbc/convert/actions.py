"""Changing a demonstration's control mode (e.g. the planner's pd_joint_pos to pd_ee_delta_pos).

Done at the state level, without rendering: ManiSkill3's own conversion drives a second env in
the target mode to track the original one; bagbc records the actions it takes and the env
states it passes through, and renders point clouds from those states afterwards.

Each episode is converted in a rebuilt scene (a reset with ``reconfigure``). Restoring the
recorded first state is not enough: the closed-loop tracking then depends on the episodes the
same env converted before (simulator state that ``set_state_dict`` does not clear, nor does
resetting the controllers), so ``--procs 1`` and ``--procs 2`` would convert some episodes
differently. The rebuild costs a fraction of a second an episode and makes every episode's
conversion the same whichever process converts it, after whatever
(tests/test_collect_convert.py checks it).
"""

from __future__ import annotations

import contextlib
import io

import gymnasium as gym
import numpy as np

from bagbc.errors import UserError

#: What ManiSkill3 3.0.1's converters accept, by source mode.
CONVERTIBLE = {
    "pd_joint_pos": {
        "pd_joint_delta_pos", "pd_joint_target_delta_pos", "pd_joint_vel",
        "pd_ee_delta_pos", "pd_ee_delta_pose", "pd_ee_pose",
    },
    "pd_joint_delta_pos": {"pd_joint_vel", "pd_ee_delta_pos", "pd_ee_delta_pose"},
}


def check_convertible(source: str, target: str, supported: list[str]) -> None:
    if source == target:
        return
    if target not in supported:
        raise UserError(f"control mode '{target}' is not one of this robot's: {', '.join(supported)}")
    if target not in CONVERTIBLE.get(source, set()):
        ok = sorted(CONVERTIBLE.get(source, set()))
        raise UserError(
            f"cannot convert actions from '{source}' to '{target}'"
            + (f"; from '{source}' bagbc can convert to: {', '.join(ok)}" if ok else "")
        )


class _Recorder(gym.Wrapper):
    """Keeps the actions stepped and the env state after each step."""

    def __init__(self, env):
        super().__init__(env)
        self.actions: list[np.ndarray] = []
        self.states: list[dict] = []

    def start(self):
        self.actions, self.states = [], [_numpy_state(self.env.unwrapped.get_state_dict())]

    def step(self, action):
        out = self.env.step(action)
        a = action.cpu().numpy() if hasattr(action, "cpu") else np.asarray(action)
        self.actions.append(np.asarray(a, dtype=np.float32).reshape(-1))
        self.states.append(_numpy_state(self.env.unwrapped.get_state_dict()))
        return out


def _numpy_state(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out[k] = _numpy_state(v)
        else:
            a = v.cpu().numpy() if hasattr(v, "cpu") else np.asarray(v)
            out[k] = a[0] if a.ndim > 1 and a.shape[0] == 1 else a
    return out


def stack_states(states: list[dict]) -> dict:
    out = {}
    for k, v in states[0].items():
        out[k] = stack_states([s[k] for s in states]) if isinstance(v, dict) else np.stack([s[k] for s in states])
    return out


def _succeeded(info: dict) -> bool:
    """The episode's final success flag (a tensor or a bool in ManiSkill3's info)."""
    ok = info.get("success", False)
    return bool(ok.item() if hasattr(ok, "item") else ok)


class ActionConverter:
    """Two state-only CPU envs: the original control mode and the target one."""

    def __init__(self, env_id: str, source: str, target: str, env_kwargs: dict, max_episode_steps: int | None):
        from bagbc.envs.make import make_env, recorded_env_kwargs

        kw = recorded_env_kwargs(env_kwargs)
        self.source, self.target = source, target
        self.ori = (make_env(env_id, obs_mode="none", control_mode=source, env_kwargs=kw, max_episode_steps=max_episode_steps)
                    if source != target else None)
        self.env = _Recorder(make_env(env_id, obs_mode="none", control_mode=target, env_kwargs=kw, max_episode_steps=max_episode_steps))

    def convert(self, episode) -> tuple[np.ndarray, dict, bool]:
        """Returns (actions (T', A), env_states (T'+1 each), success)."""
        from mani_skill.trajectory.utils import dict_to_list_of_dicts
        from mani_skill.trajectory.utils.actions import conversion

        kw = dict(episode.reset_kwargs)
        kw["options"] = {**(kw.get("options") or {}), "reconfigure": True}  # no history (module docstring)
        if self.ori is not None:
            self.ori.reset(**kw)
        self.env.reset(**kw)
        if episode.env_states is not None:
            first = dict_to_list_of_dicts(episode.env_states)[0]
            if self.ori is not None:
                self.ori.unwrapped.set_state_dict(first)
            self.env.unwrapped.set_state_dict(first)
        self.env.start()
        if self.source == self.target:  # no env states recorded: replay the actions to get them
            info = {}
            for a in episode.actions:
                _, _, _, _, info = self.env.step(a)
            return np.stack(self.env.actions), stack_states(self.env.states), _succeeded(info)
        fn = conversion.from_pd_joint_pos if self.source == "pd_joint_pos" else conversion.from_pd_joint_delta_pos
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                info = fn(self.target, episode.actions, self.ori, self.env)
        except NotImplementedError as e:
            raise UserError(f"cannot convert actions from '{self.source}' to '{self.target}': {e}") from None
        return np.stack(self.env.actions), stack_states(self.env.states), _succeeded(info)

    def close(self):
        if self.ori is not None:
            self.ori.close()
        self.env.close()
