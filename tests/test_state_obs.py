"""The privileged-state learner (issue 11): ManiSkill3's state observation, the state-mlp preset,
and evaluation observing as it trained; never mixed with point clouds."""

from __future__ import annotations

import json
import shutil

import h5py
import numpy as np
import pytest
import torch
from conftest import run_cli

from bagbc.errors import UserError


@pytest.fixture(scope="module")
def state_ds(pick_raw, tmp_path_factory):
    """The three PickCube demonstrations as ManiSkill3 state vectors."""
    out = tmp_path_factory.mktemp("state") / "ds-state"
    r = run_cli("convert", str(pick_raw), "--out", str(out), "--obs.mode", "state")
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="module")
def state_run(state_ds, tmp_path_factory):
    """Two bagged state MLPs, a few steps of the state-mlp preset at a small batch."""
    run = tmp_path_factory.mktemp("state-run") / "run"
    r = run_cli("train", "--data", str(state_ds), "--out", str(run), "--preset", "state-mlp", "--steps", "60",
                "--batch-size", "64", "--members", "2", "--log-every", "10")
    assert r.returncode == 0, r.stderr
    return run


def _one_error_line(r, needle: str) -> str:
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [l for l in r.stderr.strip().splitlines() if l.strip()]
    assert lines[-1].startswith("bagbc: error:") and needle in lines[-1], r.stderr
    assert "Traceback" not in r.stderr
    return lines[-1]


def test_state_frames_are_maniskill3s_state_observation(pick_raw, state_ds, tmp_path):
    """The frames are what ManiSkill3's own replay tool records with ``-o state`` (its state BC
    baseline's data), on the recorded states, contact-made entries (is_grasped) included."""
    import gymnasium as gym
    from mani_skill.trajectory.replay_trajectory import Args, main
    from mani_skill.trajectory.utils import dict_to_list_of_dicts

    from bagbc.convert.raw import RawTrajectory
    from bagbc.data import Dataset
    from bagbc.envs.make import recorded_env_kwargs

    ds = Dataset(state_ds)
    m = ds.manifest
    assert ds.obs_mode == "state" and m["obs"] == {"mode": "state"} and ds.points == 0
    assert m["state_dim"] == ds.state_dim == 42 and m["cameras"] is None and m["group_names"] == []
    names = [k for k, _ in m["state_layout"]]
    assert names[:3] == ["agent/qpos", "agent/qvel", "extra/is_grasped"] and "extra/goal_pos" in names
    with h5py.File(state_ds / "data.h5") as f:
        assert "xyz" not in f["frames"] and "group" not in f["frames"]  # no points, not empty ones
        source = f["episodes"]["source_id"][()]
    assert "xyz" not in ds.read([0, 1]) and ds.read([0, 1])["state"].shape == (2, 42)

    # ManiSkill3's replay of the demonstrations (-o state --use-first-env-state), on a copy
    raw = tmp_path / "raw.h5"
    shutil.copy(pick_raw, raw)
    shutil.copy(pick_raw.with_suffix(".json"), raw.with_suffix(".json"))
    main(Args(traj_path=str(raw), obs_mode="state", save_traj=True, use_first_env_state=True))
    (ref_path,) = tmp_path.glob("raw.state.*.h5")
    col = {}
    at = 0
    for k, w in m["state_layout"]:
        col[k] = slice(at, at + w)
        at += w
    with h5py.File(ref_path) as f:
        for e, sid in enumerate(source):
            ref = f[f"traj_{sid}"]["obs"][:-1]  # the last observation has no action
            ours = ds.frames("state")[ds.episode_frames([e])]
            assert ours.shape == ref.shape
            for k, c in col.items():  # positions exact; velocities to solver precision
                if k == "extra/is_grasped":
                    continue  # below
                np.testing.assert_allclose(ours[:, c], ref[:, c], atol=1e-3 if k == "agent/qvel" else 1e-5, err_msg=k)
            grasp, ref_grasp = ours[:, col["extra/is_grasped"]], ref[:, col["extra/is_grasped"]]
            # a contact query, right once physics has stepped; at reset ManiSkill3's replay reports
            # the contacts its env's previous episode ended with, bagbc those of a step (none)
            assert grasp.sum() > 0 and np.array_equal(grasp[1:], ref_grasp[1:]) and grasp[0] == 0

    # and they are on the recorded states: ManiSkill3's observation after restoring each
    trajectory = RawTrajectory(pick_raw)
    ep = trajectory.load(trajectory.successful()[0])
    env = gym.make("PickCube-v1", obs_mode="state", control_mode=ep.control_mode,
                   **recorded_env_kwargs(trajectory.env_kwargs))
    env.reset(**ep.reset_kwargs)
    ours = ds.frames("state")[ds.episode_frames([0])]
    for t, state in enumerate(dict_to_list_of_dicts(ep.env_states)[: len(ours)]):
        env.unwrapped.set_state_dict(state)
        obs = env.unwrapped.get_obs()[0].numpy()
        keep = np.ones(42, bool)
        keep[col["extra/is_grasped"]] = False  # a contact query: restoring a state does not redo it
        np.testing.assert_array_equal(ours[t, keep], obs[keep])
    env.close()
    trajectory.close()

    # the same dataset whichever process converts which episode (an env's history never leaks in)
    par = tmp_path / "ds-procs"
    assert run_cli("convert", str(pick_raw), "--out", str(par), "--obs.mode", "state", "--procs", "2").returncode == 0
    assert Dataset(par).manifest["content_hash"] == m["content_hash"]

    r = run_cli("inspect", str(state_ds), "--frame", "3")
    assert r.returncode == 0, r.stderr
    assert "ManiSkill3's state vector" in r.stdout and "extra/is_grasped" in r.stdout


def test_state_mlp_preset_trains_and_evaluates(state_run):
    from bagbc.model import StateMLP
    from bagbc.policy import Policy
    from bagbc.train.config import TRAIN_PRESETS

    # ManiSkill3's recipe
    p = TRAIN_PRESETS["state-mlp"]
    assert (p["optimizer"], p["lr"], p["weight_decay"], p["batch_size"], p["loss"], p["state_input"]) == (
        "adam", 3e-4, 0.0, 1024, "raw", "raw")
    saved = json.loads((state_run / "model" / "model.json").read_text())
    cfg = saved["model_config"]
    assert cfg["family"] == "mlp" and cfg["mlp_hidden"] == [256, 256] and "pn_hidden" not in cfg
    assert saved["obs"] == {"mode": "state"} and saved["group_spec"] is None
    rows = [json.loads(l) for l in (state_run / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["step"] == 60 and rows[-1]["loss"] < rows[0]["loss"]
    resolved = json.loads((state_run / "run.json").read_text())["resolved"]
    assert resolved["model_preset"] == "state-mlp" and resolved["bootstrap"] and resolved["feature_diversity"]

    policy = Policy.load(state_run, device="cpu")
    assert isinstance(policy.model, StateMLP) and policy.model.cfg.members == 2
    env = policy.make_env()
    obs, _ = env.reset(seed=1_000_000)
    assert isinstance(obs, torch.Tensor) and obs.shape == (1, 42)  # ManiSkill3's state observation
    policy.reset(obs, seed=1_000_000)
    action, members, spread = policy.act(obs, return_members=True)
    assert action.shape == (1, 8) and members.shape == (2, 1, 8) and spread.abs().sum() > 0
    torch.testing.assert_close(policy.model.member(1).act(state=obs)["action"], members[1])  # stacked = alone
    env.step(action)
    env.close()

    r = run_cli("eval", str(state_run), "--episodes", "2", "--max-steps", "8")
    assert r.returncode == 0, r.stderr
    res = json.loads((state_run / "eval" / "PickCube-v1-all-2ep-seeds0-8-steps-once" / "results.json").read_text())
    assert res["members"] == 2 and [e["length"] for e in res["episodes"]] == [8, 8]
    assert res["timing"]["env_steps"] == 16 and all(e["disagreement"] > 0 for e in res["episodes"])
    r = run_cli("train", "--resume", str(state_run))  # its checkpoint reads back as the model it trained
    assert r.returncode == 0, r.stderr


def test_state_and_point_clouds_never_mix(pick_raw, state_ds, state_run, pick_small, tmp_path):
    from bagbc.data import Dataset
    from bagbc.policy import Policy

    _one_error_line(run_cli("train", "--data", str(state_ds), "--data", str(pick_small), "--out",
                            str(tmp_path / "mixed"), "--preset", "state-mlp"), "state observations")
    assert not (tmp_path / "mixed").exists()
    _one_error_line(run_cli("train", "--data", str(state_ds), "--out", str(tmp_path / "a"), "--preset", "cpu-small"),
                    "--preset state-mlp")
    _one_error_line(run_cli("train", "--data", str(pick_small), "--out", str(tmp_path / "b"), "--preset",
                            "state-mlp"), "point clouds")
    _one_error_line(run_cli("train", "--data", str(state_ds), "--out", str(tmp_path / "c"), "--preset", "state-mlp",
                            "--model.embed-dim", "64"), "--model.embed-dim")
    _one_error_line(run_cli("train", "--data", str(state_ds), "--out", str(tmp_path / "d"), "--preset", "state-mlp",
                            "--augment", "True"), "augmentation")
    _one_error_line(run_cli("convert", str(pick_raw), "--out", str(tmp_path / "e"), "--obs.mode", "rgbd"),
                    "--obs.mode must be pointcloud or state, not 'rgbd'")
    _one_error_line(run_cli("convert", str(pick_raw), "--out", str(tmp_path / "f"), "--obs.mode", "state",
                            "--obs.points", "64"), "--obs.points")
    assert not (tmp_path / "e").exists() and not (tmp_path / "f").exists()

    # a policy trained on states is given point clouds: offline evaluation, and frames directly
    _one_error_line(run_cli("eval", str(state_run), "--offline", str(pick_small)), "--obs.mode state")
    policy = Policy.load(state_run, device="cpu")
    with pytest.raises(UserError, match="trained on ManiSkill3 state"):
        policy.act_frames(Dataset(pick_small).read([0, 1]))
    ok = run_cli("eval", str(state_run), "--offline", str(state_ds))  # its own kind of data is fine
    assert ok.returncode == 0, ok.stderr
