"""``bagbc convert --use-stored-obs`` (issue 14): point clouds ManiSkill3's replay tool already
rendered (-o pointcloud --save-traj), taken as they are, on a file made by that tool."""

from __future__ import annotations

import json
import shutil

import h5py
import numpy as np
import pytest
from conftest import TINY_MODEL, run_cli

#: ManiSkill3's replay tool as benchmarks/bench_data.py runs it (here in this process, same arguments).
REPLAY = ["-o", "pointcloud", "--save-traj", "--use-env-states", "-b", "physx_cpu", "--num-envs", "1"]


def _replay(raw, folder, *extra: str):
    """A copy of ``raw`` in ``folder``, replayed by ManiSkill3's tool; its output .h5."""
    from mani_skill.trajectory.replay_trajectory import main, parse_args

    folder.mkdir(parents=True)
    shutil.copy(raw, folder / raw.name)
    shutil.copy(raw.with_suffix(".json"), folder / raw.with_suffix(".json").name)
    main(parse_args(["--traj-path", str(folder / raw.name), *extra]))
    (out,) = [p for p in folder.glob("*.h5") if p.name != raw.name]
    return out


@pytest.fixture(scope="module")
def stored_file(pick_raw, tmp_path_factory):
    """Two of the PickCube demonstrations replayed by ManiSkill3's tool into point clouds, with a
    64x64 camera: the tool makes its env from the .json's env_kwargs, so sensor_configs set there."""
    folder = tmp_path_factory.mktemp("stored") / "ms"
    folder.mkdir()
    raw = folder / "src" / pick_raw.name
    raw.parent.mkdir()
    shutil.copy(pick_raw, raw)
    meta = json.loads(pick_raw.with_suffix(".json").read_text())
    meta["env_info"]["env_kwargs"]["sensor_configs"] = {"width": 64, "height": 64}
    raw.with_suffix(".json").write_text(json.dumps(meta))
    return _replay(raw, folder / "replayed", *REPLAY, "--count", "2")


@pytest.fixture(scope="module")
def stored_ds(stored_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("stored-ds") / "ds"
    r = run_cli("convert", str(stored_file), "--out", str(out), "--use-stored-obs")
    assert r.returncode == 0, r.stderr
    return out


def _one_error_line(r, needle: str) -> None:
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [l for l in r.stderr.strip().splitlines() if l.strip()]
    assert lines[-1].startswith("bagbc: error:") and needle in lines[-1], r.stderr
    assert "Traceback" not in r.stderr


def test_stored_frames_are_those_rendered_in_full_from_the_same_states(pick_raw, stored_file, stored_ds, tmp_path):
    """The frames equal bagbc's own conversion with --obs.render full of the states the tool's
    clouds were rendered from, up to a few edge pixels (below)."""
    from bagbc.data import Dataset

    ds = Dataset(stored_ds)
    m = ds.manifest
    assert m["obs"]["render"] == "full" and m["obs"]["shading"] == "lit" and m["obs"]["camera"] == [64, 64] and m["cameras"] == {"base_camera": [64, 64]}
    assert m["obs_source"]["stored"] is True and "replay_trajectory" in m["obs_source"]["tool"]
    assert m["obs_source"]["obs_mode"] == "pointcloud" and ds.num_episodes == 2 and ds.points == 1200

    # The reference: the tool's own file converted by rendering, from its env states: those its
    # clouds were taken in (the tool steps from each recorded state and records the observation and
    # state it reaches). Its first state alone is not: ManiSkill3 3.0.1 saves the second recorded
    # state there, while its first cloud is of the first one, restored; so that one is put back.
    ref_file = tmp_path / "ref" / stored_file.name
    ref_file.parent.mkdir()
    shutil.copy(stored_file, ref_file)
    shutil.copy(stored_file.with_suffix(".json"), ref_file.with_suffix(".json"))
    episodes = json.loads(stored_file.with_suffix(".json").read_text())["episodes"]
    recorded_eps = json.loads(pick_raw.with_suffix(".json").read_text())["episodes"]
    by_seed = {e["episode_seed"]: e["episode_id"] for e in recorded_eps}
    with h5py.File(ref_file, "r+") as f, h5py.File(pick_raw) as src:
        for e in episodes:
            recorded = src[f"traj_{by_seed[e['episode_seed']]}"]["env_states"]
            states = f[f"traj_{e['episode_id']}"]["env_states"]

            def first(g, r):
                for k in g:
                    if isinstance(g[k], h5py.Group):
                        first(g[k], r[k])
                    else:
                        assert np.array_equal(g[k][0], r[k][1])  # the tool's off-by-one, as described
                        g[k][0] = r[k][0]

            first(states, recorded)
    ref_out = tmp_path / "ref-ds"
    r = run_cli("convert", str(ref_file), "--out", str(ref_out), "--obs.render", "full", "--obs.shading", "lit",
                "--obs.camera", "64", "64")
    assert r.returncode == 0, r.stderr
    ref = Dataset(ref_out)
    assert ref.num_frames == ds.num_frames and list(ref.episode_seed) == list(ds.episode_seed)
    for e in range(ds.num_episodes):
        a, b = ds.read(ds.episode_frames([e])), ref.read(ref.episode_frames([e]))
        # the same masks, points chosen alike (the same random stream), the same actions
        np.testing.assert_array_equal(a["group"], b["group"])
        np.testing.assert_array_equal(a["action"], b["action"])
        # The agent state to float32 rounding (measured: 1.2e-7, in tcp_pose only): the tool's
        # comes from the link poses a physics step left, bagbc's from restoring that step's state.
        np.testing.assert_allclose(a["state"], b["state"], rtol=0, atol=1e-6)
        # Positions and colours: bit-equal but for a few points (< 0.1%; measured: 2 of 177,600
        # points moved by 0.8 mm, 1 colour by 2/255), presumably edge pixels that such rounding of
        # the robot's link poses moves onto another surface.
        dx = np.abs(a["xyz"] - b["xyz"]).max(-1)
        drgb = np.abs(a["rgb"].astype(int) - b["rgb"]).max(-1)
        assert (dx > 0).mean() < 1e-3 and dx.max() < 0.01 and (drgb > 0).mean() < 1e-3, (dx.max(), drgb.max())

    r = run_cli("inspect", str(stored_ds), "--frame", "3")
    assert r.returncode == 0, r.stderr
    assert "render full" in r.stdout and "stored observations" in r.stdout


def test_a_model_of_stored_obs_evaluates_with_full_rendering(stored_ds, tmp_path, monkeypatch):
    import bagbc.envs.scene as scene

    run = tmp_path / "run"
    r = run_cli("train", "--data", str(stored_ds), "--out", str(run), "--preset", "cpu-small", "--batch-size", "16",
                "--steps", "10", *TINY_MODEL)
    assert r.returncode == 0, r.stderr
    assert json.loads((run / "model" / "model.json").read_text())["obs"]["render"] == "full"

    def lighten(*a, **k):  # the lighter geometry of --obs.render fast
        raise AssertionError("evaluation lightened the scene")

    monkeypatch.setattr(scene, "lighten_scene", lighten)
    r = run_cli("eval", str(run), "--episodes", "1", "--max-steps", "4")
    assert r.returncode == 0, r.stderr
    res = json.loads((run / "eval" / "PickCube-v1-all-1ep-seeds0-4-steps-once" / "results.json").read_text())
    assert res["render"] == "full, lit" and res["timing"]["env_steps"] == 4
    assert "(full, lit rendering)" in r.stdout + r.stderr


def test_what_stored_obs_cannot_be_used_for(pick_raw, stored_file, tmp_path):
    def refused(src, needle, *args):
        out = tmp_path / f"out{len(list(tmp_path.iterdir()))}"
        _one_error_line(run_cli("convert", str(src), "--out", str(out), "--use-stored-obs", *args), needle)
        assert not out.exists()

    refused(pick_raw, "holds no stored observations")  # bagbc's own demonstrations: states only
    state_file = _replay(pick_raw, tmp_path / "state-replay", "-o", "state", "--save-traj", "--use-env-states",
                         "--count", "1")
    refused(state_file, "stores observations in obs_mode 'state', not point clouds")
    refused(stored_file, "--obs.camera 128x128: the stored observations were rendered at 64x64",
            "--obs.camera", "128", "128")
    refused(stored_file, "converting them to pd_ee_delta_pos replays new states", "--control-mode", "pd_ee_delta_pos")
    refused(stored_file, "--obs.mode state is made from the recorded states", "--obs.mode", "state")
    # the tool's file beside an edited .json: camera settings beyond one width and height (the tool
    # takes them from the .json's env_kwargs), a GPU replay
    odd = tmp_path / "odd" / stored_file.name
    odd.parent.mkdir()
    odd.symlink_to(stored_file)
    for edit, needle in ((("sensor_configs", {"width": 64, "height": 64, "fov": 1.2}),
                          "reproduces one width and height for every camera only"),
                         (("sim_backend", "physx_cuda"), "was replayed on physx_cuda")):
        meta = json.loads(stored_file.with_suffix(".json").read_text())
        meta["env_info"]["env_kwargs"][edit[0]] = edit[1]
        odd.with_suffix(".json").write_text(json.dumps(meta))
        refused(odd, needle)
    # the help says what it does and costs
    r = run_cli("convert", "--help")
    text = " ".join(r.stdout.replace("│", " ").split())
    assert "--use-stored-obs" in text and "records --obs.render full" in text and "--obs.shading lit" in text
