"""Noise injection during collection (DART, Laskey et al. 2017): the expert's action is recorded,
a perturbed one is executed.

Behaviour cloning fails by compounding error: a cloned policy drifts a little off the expert's
states and has never seen how to come back. With a state-feedback expert (one whose action is a
function of the current state, as bagbc's cabinet expert), perturbing the executed actions puts
the recorded states slightly off the expert's path while every recorded action is still the
expert's own answer for that state, so the data shows the way back.

The wrapper sits inside ManiSkill3's ``RecordEpisode``: the recorder stores the action the expert
gave, the simulator receives it plus Gaussian noise. The trajectory's recorded env states are the
ones that really happened, so a conversion that restores states (bagbc convert in the same control
mode) renders exactly what the learner would have seen; replaying the recorded actions does not
reproduce the states, and ``bagbc convert`` refuses to convert such a trajectory to another
control mode.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from bagbc.streams import action_noise_rng


def gripper_dims(env) -> list[int]:
    """The action dimensions of the robot's grippers: every sub-controller whose name says gripper
    (the Panda's last dimension; the mobile robot's 7 and 15 of 20). A controller without named
    parts: its last dimension, as ManiSkill3's single arms put the gripper there."""
    controller = env.unwrapped.agent.controller
    mapping = getattr(controller, "action_mapping", None)
    n = int(np.prod(env.unwrapped.single_action_space.shape))
    if not mapping:
        return [n - 1]
    return [i for name, (start, end) in mapping.items() if "gripper" in name for i in range(start, end)]


class ActionNoise(gym.Wrapper):
    """Adds N(0, std) to every action dimension but the grippers' (:func:`gripper_dims`: a gripper's
    command is open or closed, noise would only blur it), clipped to the action space; the noise of
    an episode is a function of its reset seed."""

    def __init__(self, env, std: float):
        super().__init__(env)
        self.std = float(std)
        self.rng = action_noise_rng(0)
        space = env.unwrapped.single_action_space
        self.low, self.high = np.asarray(space.low, np.float32), np.asarray(space.high, np.float32)
        self.noisy = np.setdiff1d(np.arange(self.low.size), gripper_dims(env))

    def reset(self, **kwargs):
        self.rng = action_noise_rng(kwargs.get("seed") or 0)
        return self.env.reset(**kwargs)

    def step(self, action):
        import torch

        a = torch.as_tensor(action).clone()
        noise = self.rng.normal(0.0, self.std, size=self.noisy.size).astype(np.float32)
        a[..., torch.as_tensor(self.noisy)] += torch.as_tensor(noise, dtype=a.dtype)
        a = torch.clamp(a, torch.as_tensor(self.low, dtype=a.dtype), torch.as_tensor(self.high, dtype=a.dtype))
        return self.env.step(a)
