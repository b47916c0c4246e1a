"""``bagbc convert --drop-idle-start``: the leading frames in which the arm does not move are
dropped, and nothing else changes (the kept frames are the untrimmed conversion's, bit for bit)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bagbc.data.dataset import Dataset
from bagbc.errors import UserError


@pytest.fixture(scope="module")
def push_raw(workdir):
    """Two PushCube-v1 motion-planner demonstrations (the expert closes its gripper before moving)."""
    from bagbc.collect.collect import CollectConfig, collect

    return collect(CollectConfig(env="PushCube-v1", episodes=2, out=workdir / "raw-push", seed=0))


def _convert(raw, out, **kw):
    from bagbc.convert.convert import ConvertConfig, convert
    from bagbc.sim.observe import ObsConfig

    return convert(ConvertConfig(raw=raw, out=out, control_mode="pd_ee_delta_pos",
                                 obs=ObsConfig(points=128, camera=(64, 64)), **kw))


def test_idle_prefix_on_constructed_actions():
    from bagbc.convert.convert import IDLE_TOL, idle_prefix

    a = np.zeros((6, 4), np.float32)
    a[:, 3] = -1.0  # a gripper command does not count as motion
    a[3, 1] = 2 * IDLE_TOL
    assert idle_prefix(a, np.arange(3)) == 3
    assert idle_prefix(a, np.arange(4)) == 0  # with the gripper counted, nothing is idle
    a[3, 1] = IDLE_TOL / 2
    assert idle_prefix(a, np.arange(3)) == 6  # never moves


def test_dropped_frames_are_the_idle_start_and_the_rest_is_unchanged(push_raw, workdir):
    from bagbc.convert.convert import IDLE_TOL, idle_prefix

    full = Dataset(_convert(push_raw, workdir / "push-full"))
    trim = Dataset(_convert(push_raw, workdir / "push-trim", drop_idle_start=True))
    assert trim.num_episodes == full.num_episodes == 2
    dropped = 0
    for e in range(full.num_episodes):
        a, n = int(full.episode_start[e]), int(full.episode_length[e])
        f = full.read(np.arange(a, a + n))
        k = idle_prefix(f["action"], np.arange(3))  # pd_ee_delta_pos: x, y, z, then the gripper
        assert k > 0, "the PushCube expert no longer starts still: this test needs another task"
        assert np.abs(f["action"][:k, :3]).max() <= IDLE_TOL < np.abs(f["action"][k, :3]).max()
        b, m = int(trim.episode_start[e]), int(trim.episode_length[e])
        assert m == n - k and trim.episode_seed[e] == full.episode_seed[e]
        t = trim.read(np.arange(b, b + m))
        for key in ("xyz", "rgb", "group", "state", "action"):
            np.testing.assert_array_equal(t[key], f[key][k:])  # point sampling included
        dropped += k
    man = json.loads((trim.path / "manifest.json").read_text())
    assert man["dropped_idle_start"]["frames"] == dropped
    assert "dropped_idle_start" not in json.loads((full.path / "manifest.json").read_text())


def test_drop_idle_start_needs_a_delta_control_mode(push_raw, workdir):
    from bagbc.convert.convert import ConvertConfig, convert

    with pytest.raises(UserError, match="delta or velocity control mode"):
        convert(ConvertConfig(raw=push_raw, out=workdir / "push-abs", control_mode="pd_joint_pos",
                              drop_idle_start=True))
    assert not (workdir / "push-abs").exists()


def test_arm_dims_leave_out_the_gripper():
    from bagbc.convert.convert import arm_action_dims
    from bagbc.envs.make import make_env

    env = make_env("PushCube-v1", control_mode="pd_ee_delta_pos")
    try:
        assert arm_action_dims(env).tolist() == [0, 1, 2]
    finally:
        env.close()
