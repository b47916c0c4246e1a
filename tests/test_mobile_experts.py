"""The mobile tasks' scripted experts: they solve layouts measured as solved, and their
demonstrations go through the whole flow (collect -> convert -> train -> eval), each stage as the
command line runs it.

PushChair: the expert solved every one of seeds 0..59 of the training and the test split
(benchmarks/mobile_expert_check.py); the tests take training seed 4 (chair-5) and test seed 6
(chair-1009).
"""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from bagbc.sim.quiet import quiet_maniskill

quiet_maniskill()
import bagbc.envs  # noqa: E402,F401
from bagbc.envs.chair_expert import CONTROL_MODE, solve_push_chair  # noqa: E402
from bagbc.tasks import expert_env_ids, get_task  # noqa: E402

from conftest import TINY_MODEL, run_cli  # noqa: E402

CHAIR = "BagbcPushChair-v1"


def test_push_chair_declares_its_expert():
    task = get_task(CHAIR)
    assert task.expert is solve_push_chair and task.expert_control_mode == CONTROL_MODE == "pd_joint_delta_pos"
    assert CHAIR in expert_env_ids()


@pytest.mark.parametrize("split,seed", [("train", 4), ("test", 6)])
def test_the_chair_expert_solves_a_measured_layout(split, seed):
    env = gym.make(CHAIR, obs_mode="none", sim_backend="cpu", control_mode=CONTROL_MODE, split=split)
    try:
        actions = []
        step = env.step

        def logged(a):
            actions.append(np.asarray(a, dtype=np.float32).reshape(-1))
            return step(a)

        env.step = logged
        res = solve_push_chair(env, seed=seed)
        info = res[-1]
        assert bool(info["success"][0]) and bool(info["upright"][0])
        assert len(actions) < 200
        acts = np.stack(actions)
        assert np.abs(acts).max() <= 1.0 + 1e-6
        assert (np.abs(np.delete(acts, [7, 15], axis=1)).max(1) < 0.01).mean() < 0.05  # few still steps
    finally:
        env.close()


def test_a_push_chair_demonstration_goes_through_the_whole_flow(tmp_path):
    raw = tmp_path / "raw"
    r = run_cli("collect", "--env", CHAIR, "--episodes", "1", "--seed", "4", "--max-attempts", "1", "--out", str(raw))
    assert r.returncode == 0, r.stdout + r.stderr
    index = json.loads((raw / f"{CHAIR}.json").read_text())
    assert len(index["episodes"]) == 1 and index["bagbc_collect"]["expert_control_mode"] == CONTROL_MODE
    ds = tmp_path / "ds"
    r = run_cli("convert", str(raw / f"{CHAIR}.h5"), "--out", str(ds), "--obs.points", "128", "--obs.camera", "32",
                "32")
    assert r.returncode == 0, r.stdout + r.stderr
    manifest = json.loads((ds / "manifest.json").read_text())
    assert manifest["group_names"] == ["chair", "target", "robot"]
    run = tmp_path / "run"
    r = run_cli("train", "--data", str(ds), "--out", str(run), "--batch-size", "8", "--steps", "4", *TINY_MODEL)
    assert r.returncode == 0, r.stdout + r.stderr
    r = run_cli("eval", str(run), "--episodes", "1", "--max-steps", "5")
    assert r.returncode == 0, r.stdout + r.stderr
