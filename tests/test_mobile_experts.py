"""The mobile tasks' scripted experts: they solve layouts measured as solved, and their
demonstrations go through the whole flow (collect -> convert -> train -> eval), each stage as the
command line runs it.

The experts' success per split is in docs/tasks.md. A closed-loop expert's episode is not the same on every
CPU (PhysX repeats exactly on one machine, not across machines): MoveBucket's test seed 0, solved
where it was measured and on CI, failed on an AMD EPYC machine (pushed 0.45 m short, never lifted),
so each split's check takes three seeds and asks for two solved.
"""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from bagbc.sim.quiet import quiet_maniskill

quiet_maniskill()
import bagbc.envs  # noqa: E402,F401
from bagbc.envs import bucket_expert, chair_expert  # noqa: E402
from bagbc.tasks import expert_env_ids, get_task  # noqa: E402

from conftest import TINY_MODEL, run_cli  # noqa: E402

CHAIR, BUCKET = "BagbcPushChair-v1", "BagbcMoveBucket-v1"
EXPERTS = {CHAIR: chair_expert.solve_push_chair, BUCKET: bucket_expert.solve_move_bucket}
#: split -> three seeds of the split; the expert must solve two (see the module doc). Measured
#: on the AMD EPYC machine: chair train 3-5 and test 5-7 all solved; bucket train and test 1-3 all
#: solved (seeds 0 and 4 failed there on both splits).
SEEDS = {CHAIR: {"train": [3, 4, 5], "test": [5, 6, 7]}, BUCKET: {"train": [1, 2, 3], "test": [1, 2, 3]}}
GRIPPERS = [7, 15]


@pytest.mark.parametrize("env_id", [CHAIR, BUCKET])
def test_the_mobile_tasks_declare_their_experts(env_id):
    task = get_task(env_id)
    assert task.expert is EXPERTS[env_id] and task.expert_control_mode == "pd_joint_delta_pos"
    assert env_id in expert_env_ids()


@pytest.mark.parametrize("env_id,split", [(e, sp) for e, splits in SEEDS.items() for sp in splits])
def test_the_expert_solves_measured_layouts(env_id, split):
    env = gym.make(env_id, obs_mode="none", sim_backend="cpu", control_mode="pd_joint_delta_pos", split=split)
    try:
        actions: list = []
        step = env.step

        def logged(a):
            actions.append(np.asarray(a, dtype=np.float32).reshape(-1))
            return step(a)

        env.step = logged
        solved = 0
        for seed in SEEDS[env_id][split]:
            actions.clear()
            res = EXPERTS[env_id](env, seed=seed)
            if not bool(res[-1]["success"][0]):
                continue
            solved += 1
            assert len(actions) < 200
            acts = np.stack(actions)
            assert np.abs(acts).max() <= 1.0 + 1e-6
            assert (np.abs(np.delete(acts, GRIPPERS, axis=1)).max(1) < 0.01).mean() < 0.05  # few still steps
        assert solved >= 2, f"{env_id} {split}: {solved} of seeds {SEEDS[env_id][split]} solved"
    finally:
        env.close()


@pytest.mark.parametrize("env_id", [CHAIR, BUCKET])
def test_a_demonstration_goes_through_the_whole_flow(tmp_path, env_id):
    split, seed = "train", SEEDS[env_id]["train"][0]
    raw = tmp_path / "raw"  # up to 3 seeds tried: one may fail on another CPU (module doc)
    r = run_cli("collect", "--env", env_id, "--episodes", "1", "--seed", str(seed), "--max-attempts", "3",
                "--split", split, "--out", str(raw))
    assert r.returncode == 0, r.stdout + r.stderr
    index = json.loads((raw / f"{env_id}.json").read_text())
    assert len(index["episodes"]) == 1 and index["bagbc_collect"]["expert_control_mode"] == "pd_joint_delta_pos"
    # the expert gets the task's own 200 steps, not the 500 a task without a declared limit gets
    assert index["env_info"]["max_episode_steps"] == get_task(env_id).step_limit == 200
    ds = tmp_path / "ds"
    rig = "panoramic" if env_id == BUCKET else "task"  # each rig through the whole flow, one per task
    r = run_cli("convert", str(raw / f"{env_id}.h5"), "--out", str(ds), "--obs.points", "128", "--obs.camera", "32",
                "32", "--obs.rig", rig)
    assert r.returncode == 0, r.stdout + r.stderr
    manifest = json.loads((ds / "manifest.json").read_text())
    assert manifest["group_names"] == list(get_task(env_id).groups.names)
    assert manifest["obs"]["rig"] == rig and len(manifest["cameras"]) == (3 if rig == "panoramic" else 1)
    run = tmp_path / "run"
    r = run_cli("train", "--data", str(ds), "--out", str(run), "--batch-size", "8", "--steps", "4", *TINY_MODEL)
    assert r.returncode == 0, r.stdout + r.stderr
    r = run_cli("eval", str(run), "--episodes", "1", "--max-steps", "5")
    assert r.returncode == 0, r.stdout + r.stderr
    from bagbc import Policy

    env = Policy.load(run).make_env()  # the policy observes through its data's rig
    assert sorted(env.unwrapped._sensors) == sorted(manifest["cameras"])
    env.close()
    if rig == "panoramic":  # demonstrations seen by another rig: refused, in one line
        other = tmp_path / "ds-task"
        r = run_cli("convert", str(raw / f"{env_id}.h5"), "--out", str(other), "--obs.points", "128",
                    "--obs.camera", "32", "32")
        assert r.returncode == 0, r.stderr
        r = run_cli("eval", str(run), "--offline", str(other))
        assert r.returncode == 2 and "--obs.rig panoramic" in r.stderr and "Traceback" not in r.stderr, r.stderr
    if env_id == CHAIR:  # the chair gauge measures a trained point-cloud run as it does its state learner
        gauge = tmp_path / "gauge"
        r = run_cli("gauge", "chair", "--policy", str(run), "--out", str(gauge), "--episodes", "1",
                    "--max-steps", "5", "--splits", "train", "--expert-drives", "none", "approach")
        assert r.returncode == 0, r.stdout + r.stderr
        evals = json.loads((gauge / "gauge.json").read_text())["evaluations"]
        assert [(g["part"], g["episodes"], g["run"]) for g in evals] == [("none", 1, str(run)), ("approach", 1, str(run))]
        assert not (gauge / "data").exists()  # nothing collected, converted or trained
        r = run_cli("gauge", "chair", "--policy", str(tmp_path / "nowhere"), "--out", str(gauge))
        assert r.returncode != 0 and "Traceback" not in r.stderr and "nowhere" in r.stderr, r.stderr
