"""bagbc's procedural cabinet tasks and their expert (issue 6)."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import TINY_MODEL, run_cli

from bagbc.envs.cabinets import SPLIT_IDS, TEST_IDS, TRAIN_IDS, VAL_IDS, generate
from bagbc.envs.make import make_env
from bagbc.sim.quiet import quiet_maniskill

quiet_maniskill()
import bagbc.envs  # noqa: E402,F401


def test_generation_is_deterministic_and_varied():
    for kind in ("drawer", "door"):
        assert generate(7, kind) == generate(7, kind)
        specs = [generate(i, kind) for i in TRAIN_IDS]
        assert len({(s.width, s.height, s.depth) for s in specs}) == len(specs)
        assert len({p.handle.kind for s in specs for p in s.parts}) >= 2
        assert len({len(s.parts) for s in specs}) >= 2
    assert generate(3, "drawer") != generate(3, "door")
    assert {p.hinge for i in TRAIN_IDS for p in generate(i, "door").parts} == {"left", "right"}


def test_splits_are_fixed_and_disjoint():
    assert set(TRAIN_IDS).isdisjoint(TEST_IDS)
    assert set(VAL_IDS).isdisjoint(TRAIN_IDS) and set(VAL_IDS).isdisjoint(TEST_IDS) and len(VAL_IDS) == 50
    assert len(TEST_IDS) == 50 and len(TRAIN_IDS) >= 30
    # the ten test and validation cabinets of earlier studies stay a subset, for comparison
    assert SPLIT_IDS["test"][:10] == tuple(range(1000, 1010)) and SPLIT_IDS["val"][:10] == tuple(range(2000, 2010))


@pytest.mark.parametrize("env_id,kind", [("BagbcOpenDrawer-v1", "drawer"), ("BagbcOpenDoor-v1", "door")])
def test_every_cabinet_loads_and_its_joints_move(env_id, kind):
    env = make_env(env_id, obs_mode="none")
    u = env.unwrapped
    for cid in TRAIN_IDS + VAL_IDS + TEST_IDS:
        u.object_ids = (cid,)
        env.reset(seed=cid)
        assert u.bagbc_object_id == [f"{kind}-{cid}"]
        spec = u.specs[0]
        handle0 = u.handle_position().clone()
        q = torch.zeros_like(u.cabinet.qpos)
        q[0, u.target_index[0]] = spec.joint_range * 0.5
        u.cabinet.set_qpos(q)
        u.cabinet.set_qvel(torch.zeros_like(q))
        assert abs(float(u.open_fraction()[0]) - 0.5) < 1e-4, cid  # the target joint moved
        moved = float(torch.linalg.norm(u.handle_position() - handle0))
        if kind == "drawer":  # the handle travels with the drawer, straight out
            assert abs(moved - 0.5 * spec.joint_range) < 1e-3, cid
        else:
            assert moved > 0.05, cid
        for _ in range(3):  # and the physics stays sound
            u.scene.step()
        # the solver lets a joint sit a hair past its limit (e.g. door 2011: -3e-5 of the range)
        assert torch.isfinite(u.cabinet.qpos).all() and -1e-3 <= float(u.open_fraction()[0]) <= 1 + 1e-3, cid
    env.close()


def test_making_an_env_collects_garbage_first_and_freezes_only_survivors():
    import gc
    import weakref

    class Node:
        pass

    garbage = Node()
    garbage.self = garbage  # a cycle: only a collection frees it
    dead = weakref.ref(garbage)
    del garbage
    gc.unfreeze()
    env = make_env("BagbcOpenDrawer-v1", obs_mode="none")
    assert dead() is None  # collected, not frozen for good
    assert gc.get_freeze_count() > 0  # what lived before is out of every collection
    u = env.unwrapped
    first_scene = weakref.ref(u.scene)
    for cid in TRAIN_IDS[1:3]:  # a new cabinet each: ManiSkill3 collects before it drops the old scene,
        u.object_ids = (cid,)  # so the second reset's collection frees the first: it was not frozen
        env.reset(seed=cid)
    assert first_scene() is None
    env.close()


def test_success_fires_at_90_percent_not_80():
    env = gym.make("BagbcOpenDrawer-v1", obs_mode="none", sim_backend="cpu")
    u = env.unwrapped
    env.reset(seed=0)
    for frac, expected in ((0.91, True), (0.8, False), (0.3, False)):
        q = torch.zeros_like(u.cabinet.qpos)
        q[0, u.target_index[0]] = u.specs[0].joint_range * frac
        u.cabinet.set_qpos(q)
        u.cabinet.set_qvel(torch.zeros_like(q))
        assert bool(u.evaluate()["success"][0]) is expected, frac
    # open enough but moving fast: not a success
    q[0, u.target_index[0]] = u.specs[0].joint_range * 0.95
    u.cabinet.set_qpos(q)
    qv = torch.zeros_like(q)
    qv[0, u.target_index[0]] = 1.0
    u.cabinet.set_qvel(qv)
    assert not bool(u.evaluate()["success"][0])
    env.close()


def test_splits_draw_their_own_cabinets():
    seen = {}
    for split in ("train", "test"):
        env = gym.make("BagbcOpenDoor-v1", obs_mode="none", sim_backend="cpu", split=split)
        ids = set()
        for s in range(6):
            env.reset(seed=s)
            ids.add(env.unwrapped.specs[0].cabinet_id)
        seen[split] = ids
        env.close()
    assert seen["train"] <= set(TRAIN_IDS) and seen["test"] <= set(TEST_IDS)


def test_balanced_episodes_name_their_object_and_keep_the_seeds_start():
    """Episode i of a balanced split runs object i mod K; the rest of its start (target part, pose
    jitter) is the episode seed's, exactly as when the object is drawn."""
    from bagbc.envs.objects import OBJECT_OPTION
    from bagbc.evaluate.episodes import balanced_objects

    env = gym.make("BagbcOpenDrawer-v1", obs_mode="none", sim_backend="cpu", split="val")
    u = env.unwrapped
    k = len(VAL_IDS)
    for i in [0, 1, k - 1, k, k + 3]:
        env.reset(seed=100 + i, options={OBJECT_OPTION: balanced_objects(k + 4)[i]})
        assert u.specs[0].cabinet_id == VAL_IDS[i % k]
    env.reset(seed=7)
    drawn, state = u.specs[0].cabinet_id, u.get_state_dict()
    env.reset(seed=7, options={OBJECT_OPTION: VAL_IDS.index(drawn)})
    again = u.get_state_dict()
    for key in ("actors", "articulations"):
        for name, v in state[key].items():
            assert torch.equal(v, again[key][name]), name
    env.close()


@pytest.mark.parametrize("env_id", ["BagbcOpenDrawer-v1", "BagbcOpenDoor-v1"])
def test_expert_solves_train_and_test_cabinets(env_id, tmp_path):
    for split in ("train", "test"):
        out = tmp_path / split
        r = run_cli("collect", "--env", env_id, "--episodes", "2", "--out", str(out), "--seed", "0",
                    "--max-attempts", "3", "--split", split)
        assert r.returncode == 0, r.stderr
        meta = json.loads((out / f"{env_id}.json").read_text())
        assert len(meta["episodes"]) == 2 and all(e["success"] for e in meta["episodes"])
        assert meta["env_info"]["env_kwargs"]["split"] == split


def test_expert_opens_right_hinged_doors():
    """Training seeds 1, 3 and 6 are right-hinged doors on which the expert's first grasp ran the
    wrist into its joint limits (door 54-68% open, never 90%); the half-turned grasp opens them."""
    from bagbc.envs.make import make_env
    from bagbc.tasks import get_task

    task = get_task("BagbcOpenDoor-v1")
    env = make_env(task.env_id, obs_mode="none", control_mode=task.expert_control_mode, env_kwargs={"split": "train"})
    try:
        for seed in (1, 3, 6):
            res = task.expert(env, seed=seed)
            u = env.unwrapped
            assert u.specs[0].parts[u.target_index[0]].hinge == "right"
            assert bool(res[-1]["success"].item()), f"seed {seed}"
    finally:
        env.close()


def test_cabinet_dataset_has_the_challenge_masks(tmp_path):
    from bagbc.convert.convert import ConvertConfig, convert
    from bagbc.collect.collect import CollectConfig, collect
    from bagbc.data import Dataset
    from bagbc.sim.observe import ObsConfig

    raw = collect(CollectConfig(env="BagbcOpenDrawer-v1", episodes=1, out=tmp_path / "raw"))
    ds = Dataset(convert(ConvertConfig(raw=raw, out=tmp_path / "ds", obs=ObsConfig(points=256))))
    assert ds.group_names == ["handle", "target", "robot"]
    assert ds.manifest["control_mode"] == "pd_ee_delta_pose"  # the expert's own, no replay needed
    g = ds.read(np.arange(ds.num_frames))["group"]
    assert (g == 0).any(1).mean() > 0.9  # the target handle is seen in nearly every frame
    assert (g == 1).any(1).all() and (g == 3).any(1).all()  # target link; body as background
    assert ds.manifest["objects"][0].startswith("drawer-")


def test_action_noise_records_the_expert_and_executes_the_perturbed(tmp_path):
    import h5py

    from bagbc.collect.collect import CollectConfig, collect

    clean = collect(CollectConfig(env="BagbcOpenDrawer-v1", episodes=1, out=tmp_path / "clean", max_attempts=2))
    noisy = collect(CollectConfig(env="BagbcOpenDrawer-v1", episodes=1, out=tmp_path / "noisy", max_attempts=2,
                                  action_noise=0.1))
    assert json.loads(noisy.with_suffix(".json").read_text())["bagbc_collect"]["action_noise"] == 0.1
    with h5py.File(clean) as a, h5py.File(noisy) as b:
        ka, kb = sorted(a)[0], sorted(b)[0]
        # same seed, same first state: the expert's first action is the same; the executed one was not,
        # so the next recorded state differs
        np.testing.assert_allclose(a[ka]["actions"][0], b[kb]["actions"][0], atol=1e-6)
        qa, qb = a[ka]["env_states"]["articulations"], b[kb]["env_states"]["articulations"]
        robot = [k for k in qa if "panda" in k][0]
        assert np.abs(qa[robot][3] - qb[robot][3]).max() > 1e-4
    r = run_cli("convert", str(noisy), "--out", str(tmp_path / "ds"), "--control-mode", "pd_joint_delta_pos")
    assert r.returncode == 2 and "action noise" in r.stderr and not (tmp_path / "ds").exists()


def test_to_tool_frame_on_a_constructed_pose():
    from bagbc.sim.observe import to_tool_frame

    # the tool at (1, 2, 3), turned a quarter turn about z: its x axis is the world's y
    pose = torch.tensor([[1.0, 2.0, 3.0, np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]])
    pts = torch.tensor([[[1.0, 2.0, 3.0], [1.0, 3.0, 3.0], [0.0, 2.0, 3.5]]])
    got = to_tool_frame(pts, pose)[0]
    assert torch.allclose(got, torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.5]]), atol=1e-6)


def test_points_relative_to_the_tool_are_the_world_points_moved(tmp_path):
    from bagbc.collect.collect import CollectConfig, collect
    from bagbc.convert.convert import ConvertConfig, convert
    from bagbc.data import Dataset
    from bagbc.sim.observe import ObsConfig, to_tool_frame

    raw = collect(CollectConfig(env="BagbcOpenDrawer-v1", episodes=1, out=tmp_path / "raw"))
    world = Dataset(convert(ConvertConfig(raw=raw, out=tmp_path / "world", obs=ObsConfig(points=256))))
    tool = Dataset(convert(ConvertConfig(raw=raw, out=tmp_path / "tool", obs=ObsConfig(points=256, frame="tool"))))
    centred = Dataset(convert(ConvertConfig(raw=raw, out=tmp_path / "centred",
                                            obs=ObsConfig(points=256, frame="centred"))))
    assert tool.manifest["obs"]["frame"] == "tool" and world.obs.frame == "world"
    rows = np.arange(world.num_frames)
    w, t = world.read(rows), tool.read(rows)
    assert (w["group"] == t["group"]).all()  # the same points, only their coordinates differ
    start = 0
    for key, width in world.manifest["state_layout"]:  # the tool pose as the state records it
        if key == "extra/tcp_pose":
            break
        start += width
    pose = torch.as_tensor(w["state"][:, start:start + 7])
    expect = to_tool_frame(torch.as_tensor(w["xyz"]), pose).numpy()
    valid = w["group"] != 255
    assert np.abs(t["xyz"][valid] - expect[valid]).max() < 1e-4
    shifted = w["xyz"] - w["state"][:, None, start:start + 3]
    assert np.abs(centred.read(rows)["xyz"][valid] - shifted[valid]).max() < 1e-4
    handle = t["group"][-1] == 0  # the episode ends holding the open drawer's handle: at the tool centre
    nearest = lambda xyz: np.linalg.norm(xyz[-1][handle], axis=1).min()  # noqa: E731
    assert nearest(t["xyz"]) < 0.03 and nearest(w["xyz"]) > 0.1
    r = run_cli("train", "--data", str(tmp_path / "world"), "--data", str(tmp_path / "tool"), "--out", str(tmp_path / "run"))
    assert r.returncode == 2 and "different frames" in r.stderr and "Traceback" not in r.stderr
    run = tmp_path / "tool-run"  # a model of tool-frame points, asked for its error on world-frame data
    assert run_cli("train", "--data", str(tmp_path / "tool"), "--out", str(run), "--preset", "cpu-small",
                   "--steps", "2", "--batch-size", "4", *TINY_MODEL).returncode == 0
    r = run_cli("eval", str(run), "--offline", str(tmp_path / "world"))
    assert r.returncode == 2 and "--obs.frame tool" in r.stderr and "Traceback" not in r.stderr
