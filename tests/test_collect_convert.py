"""Collect real demonstrations, convert them, read them back (issue 2)."""

from __future__ import annotations

import json

import h5py
import numpy as np

from bagbc.data import BootstrapSampler, Dataset


def test_collected_files_are_maniskill_trajectories(pick_raw):
    meta = json.loads(pick_raw.with_suffix(".json").read_text())
    assert meta["env_info"]["env_id"] == "PickCube-v1"
    eps = meta["episodes"]
    assert len(eps) == 3 and all(e["success"] for e in eps)
    assert [e["reset_kwargs"]["seed"] for e in eps] == [0, 1, 2]  # seeds recorded
    with h5py.File(pick_raw) as f:
        for e in eps:
            g = f[f"traj_{e['episode_id']}"]
            assert g["actions"].shape == (e["elapsed_steps"], 8)
            assert g["env_states"]["articulations"]["panda"].shape[0] == e["elapsed_steps"] + 1
    # ManiSkill3's own reader accepts them
    from mani_skill.utils.io_utils import load_json

    assert load_json(str(pick_raw.with_suffix(".json")))["episodes"][0]["control_mode"] == "pd_joint_pos"


def test_dataset_shapes_and_budget(pick_dataset, pick_raw):
    ds = Dataset(pick_dataset)
    meta = json.loads(pick_raw.with_suffix(".json").read_text())
    assert ds.num_episodes == 3
    assert ds.num_frames == sum(e["elapsed_steps"] for e in meta["episodes"])
    assert ds.group_names == ["cube", "goal", "robot"]
    fr = ds.read(np.arange(ds.num_frames))
    N = ds.num_frames
    assert fr["xyz"].shape == (N, 1200, 3) and fr["xyz"].dtype == np.float32
    assert fr["rgb"].shape == (N, 1200, 3) and fr["rgb"].dtype == np.uint8
    assert fr["group"].shape == (N, 1200)
    assert fr["state"].shape == (N, 28)  # qpos 9 + qvel 9 + tcp pose 7 + goal 3
    assert fr["action"].shape == (N, 8)
    g = fr["group"]
    assert set(np.unique(g)) <= {0, 1, 2, 3, 255}
    # the cube is small in the camera: the quota keeps all its visible points (<= 50 here)
    cube = (g == 0).sum(1)
    assert cube.min() > 0 and cube.max() <= 60
    # padded slots are zero and marked
    assert np.all(fr["xyz"][g == 255] == 0)
    # the ground is gone: no background point lies at or below 1 mm
    assert not np.any((g == 3) & (fr["xyz"][..., 2] <= 1e-3))
    # actions are the recorded ones
    with h5py.File(pick_raw) as f:
        a0 = f[f"traj_{meta['episodes'][0]['episode_id']}"]["actions"][()]
    np.testing.assert_array_equal(fr["action"][: len(a0)], a0)
    # frames know their episode and step
    assert fr["episode"][0] == 0 and fr["t"][len(a0)] == 0 and fr["episode"][len(a0)] == 1


def test_stats_match_the_data(pick_dataset):
    ds = Dataset(pick_dataset)
    a = ds.frames("action")
    np.testing.assert_allclose(ds.stats["action"]["mean"], a.mean(0), atol=1e-5)
    np.testing.assert_allclose(ds.stats["action"]["std"], a.std(0), atol=1e-4)
    np.testing.assert_allclose(ds.stats["state"]["max"], ds.frames("state").max(0), atol=1e-6)


def test_random_access_in_memory_and_from_disk_agree(pick_dataset, monkeypatch):
    from bagbc.data import dataset as module

    held, disk = Dataset(pick_dataset), Dataset(pick_dataset, in_memory=False)
    assert isinstance(held.frames("state"), np.memmap)  # per-frame arrays are mapped, not read
    idx = np.array([17, 3, 17, held.num_frames - 1])
    got, got_disk = held.read(idx), disk.read(idx)
    assert held._points is not None and disk._points is None  # small: decompressed once, held
    for k in got:
        np.testing.assert_array_equal(got[k], got_disk[k])
    for j, i in enumerate(idx):
        one = disk[int(i)]
        np.testing.assert_array_equal(got["xyz"][j], one["xyz"])
        np.testing.assert_array_equal(got["state"][j], one["state"])
    monkeypatch.setattr(module, "IN_MEMORY_BYTES", held.points_bytes - 1)  # past the budget: on disk
    over = Dataset(pick_dataset)
    np.testing.assert_array_equal(over.read(idx)["rgb"], got["rgb"])
    assert over._points is None
    with h5py.File(pick_dataset / "data.h5") as f:
        assert f["frames/xyz"].chunks == (1, 1200, 3) and f["frames/xyz"].compression == "gzip"


def test_manifest_records_provenance(pick_dataset, pick_raw):
    m = Dataset(pick_dataset).manifest
    assert m["env_id"] == "PickCube-v1" and m["control_mode"] == "pd_joint_pos"
    assert m["sources"][0]["path"].endswith("PickCube-v1.h5") and len(m["sources"][0]["sha256"]) == 64
    assert m["obs"]["points"] == 1200 and m["cameras"] == {"base_camera": [128, 128]}
    assert m["group_spec"]["names"] == ["cube", "goal", "robot"]
    assert {"mani-skill", "torch", "numpy"} <= set(m["package_versions"])
    assert len(m["content_hash"]) == 64


def test_episode_split_is_by_episode(pick_dataset):
    ds = Dataset(pick_dataset)
    train, val = ds.split(val_fraction=0.34, seed=0)
    ep = ds.frames("episode")
    assert len(train) + len(val) == ds.num_frames
    assert set(ep[train]).isdisjoint(set(ep[val])) and len(set(ep[val])) == 1
    t2, v2 = ds.split(val_fraction=0.34, seed=0)
    np.testing.assert_array_equal(val, v2)


def test_bootstrap_sampler_statistics():
    frames = np.arange(20000)
    s = BootstrapSampler(frames, members=4, seed=7)
    fracs = [s.unique_fraction(m) for m in range(4)]
    assert all(abs(f - (1 - np.exp(-1))) < 0.01 for f in fracs)  # ~63.2% unique
    assert not np.array_equal(s.resamples[0], s.resamples[1])  # members differ
    b = s.indices(step=3, batch_size=256)
    assert b.shape == (4, 256)
    again = BootstrapSampler(frames, members=4, seed=7).indices(step=3, batch_size=256)
    np.testing.assert_array_equal(b, again)  # a pure function of (seed, step)
    # an epoch of member 0 visits exactly its resample
    small = BootstrapSampler(np.arange(100), members=2, seed=1)
    epoch = np.concatenate([small.member_indices(0, k, 20) for k in range(5)])
    assert sorted(epoch.tolist()) == sorted(small.resamples[0].tolist())
    off = BootstrapSampler(np.arange(100), members=2, seed=1, bootstrap=False)
    assert off.unique_fraction(0) == 1.0


def test_sampler_on_real_dataset(pick_dataset):
    ds = Dataset(pick_dataset)
    train, _ = ds.split(0.0)
    s = BootstrapSampler(train, members=3, seed=0)
    assert set(s.indices(0, 64).ravel()) <= set(train.tolist())
    assert 0.55 < s.unique_fraction(0) < 0.72


def test_conversion_is_deterministic(pick_raw, pick_dataset, workdir):
    from bagbc.convert.convert import ConvertConfig, convert

    again = convert(ConvertConfig(raw=pick_raw, out=workdir / "ds-again", seed=0))
    other = convert(ConvertConfig(raw=pick_raw, out=workdir / "ds-seed1", seed=1, max_episodes=1))
    h = Dataset(pick_dataset).manifest["content_hash"]
    assert Dataset(again).manifest["content_hash"] == h
    assert Dataset(other).manifest["content_hash"] != h


def test_convert_to_another_control_mode_small_budget(pick_small):
    ds = Dataset(pick_small)
    assert ds.manifest["control_mode"] == "pd_ee_delta_pos" and ds.action_dim == 4
    fr = ds.read(np.arange(ds.num_frames))
    assert fr["xyz"].shape[1] == 256
    assert np.abs(fr["action"]).max() <= 1.0 + 1e-6  # normalised delta-position actions
    assert ds.manifest["cameras"] == {"base_camera": [64, 64]}
    assert ds.num_episodes == 3  # every conversion succeeded


def test_inspect_prints_summary_and_renders_png(pick_dataset, workdir):
    from conftest import run_cli

    png = workdir / "frame.png"
    r = run_cli("inspect", str(pick_dataset), "--frame", "5", "--png", str(png))
    assert r.returncode == 0, r.stderr
    assert "frames" in r.stdout and "cube" in r.stdout and "KB per frame" in r.stdout
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_action_conversion_has_no_history(workdir):
    """An episode's converted actions are the same whatever the converter converted before: without
    the per-episode scene rebuild, ManiSkill3's PushCube expert's third and fourth episodes (seed 0)
    came out differently after the first ones (max abs 0.005, 0.039) than converted alone, so
    ``convert --procs 2`` did not reproduce ``--procs 1``."""
    from bagbc.collect.collect import CollectConfig, collect
    from bagbc.convert.actions import ActionConverter
    from bagbc.convert.raw import RawTrajectory

    h5 = collect(CollectConfig(env="PushCube-v1", episodes=4, out=workdir / "raw-push4", seed=0))
    raw = RawTrajectory(h5)
    eps = [raw.load(e) for e in raw.successful()]
    assert len(eps) >= 4

    def converted(episodes):
        c = ActionConverter(raw.env_id, eps[0].control_mode, "pd_ee_delta_pos", raw.env_kwargs, raw.max_episode_steps)
        try:
            return [c.convert(e)[0] for e in episodes]
        finally:
            c.close()

    in_order = converted(eps[:4])
    for i in (2, 3):
        np.testing.assert_array_equal(in_order[i], converted([eps[i]])[0])
    raw.close()

    # and so the dataset does not depend on how many processes convert it
    from bagbc.convert.convert import ConvertConfig, convert
    from bagbc.sim.observe import ObsConfig

    hashes = [Dataset(convert(ConvertConfig(raw=h5, out=workdir / f"ds-push4-{n}",
                                            control_mode="pd_ee_delta_pos", procs=n,
                                            obs=ObsConfig(points=64, camera=(64, 64))))).manifest["content_hash"]
              for n in (1, 2)]
    assert hashes[0] == hashes[1]
