"""Issue 14: farthest-point sampling within the baseline's quotas (``--obs.sampling fps``), on real
PickCube demonstrations: the same states converted both ways, a policy trained on the fps data."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import TINY_MODEL, run_cli


@pytest.fixture(scope="module")
def pick_fps(workdir, pick_raw):
    """pick_small's demonstrations and settings (256 points, 64x64 camera), sampled by FPS."""
    from bagbc.convert.convert import ConvertConfig, convert
    from bagbc.sim.observe import ObsConfig

    return convert(ConvertConfig(raw=pick_raw, out=workdir / "ds-fps", control_mode="pd_ee_delta_pos",
                                 obs=ObsConfig(points=256, camera=(64, 64), sampling="fps")))


@pytest.fixture(scope="module")
def fps_run(pick_fps, tmp_path_factory):
    """A tiny policy trained on the fps data (10 steps: it is how it observes that counts)."""
    run = tmp_path_factory.mktemp("fpsrun") / "run"
    r = run_cli("train", "--data", str(pick_fps), "--out", str(run), "--preset", "cpu-small", "--batch-size", "16",
                "--steps", "10", *TINY_MODEL)
    assert r.returncode == 0, r.stderr
    return run


def _min_distance(xyz: np.ndarray) -> float:
    d = np.sqrt(((xyz[:, None] - xyz[None]) ** 2).sum(-1))
    np.fill_diagonal(d, np.inf)
    return float(d.min())


def test_fps_keeps_the_quotas_and_spreads_the_points(pick_small, pick_fps):
    from bagbc.data import Dataset

    rnd, fps = Dataset(pick_small), Dataset(pick_fps)
    assert rnd.num_frames == fps.num_frames  # the same recorded states, frame by frame
    a, b = rnd.read(np.arange(rnd.num_frames)), fps.read(np.arange(fps.num_frames))
    spread = 0
    for i in range(rnd.num_frames):
        counts = np.bincount(a["group"][i], minlength=256)
        assert np.array_equal(counts, np.bincount(b["group"][i], minlength=256)), i  # same points per group
        for g in range(rnd.num_groups + 1):  # masks and background
            ra, fb = a["xyz"][i][a["group"][i] == g], b["xyz"][i][b["group"][i] == g]
            if len(ra) >= 20:
                assert _min_distance(fb) > _min_distance(ra), (i, g)  # no two FPS picks as close as random's
                spread += 1
    assert spread >= rnd.num_frames  # the robot mask (~250 of ~430 points) in every frame at least


def test_manifest_and_inspect_record_the_sampling(pick_small, pick_fps):
    from bagbc.data import Dataset
    from bagbc.data.summary import summary
    from bagbc.errors import UserError
    from bagbc.sim.observe import Observer, obs_config

    fps, rnd = Dataset(pick_fps), Dataset(pick_small)
    assert fps.manifest["obs"]["sampling"] == "fps" and fps.obs.sampling == "fps"
    assert rnd.manifest["obs"]["sampling"] == "random"
    assert fps.manifest["package_versions"]["fpsample"] == "0.3.3"  # the picks depend on its version
    assert "fps sampling" in summary(fps) and "random sampling" in summary(rnd)
    older = {k: v for k, v in rnd.manifest["obs"].items() if k != "sampling"}  # before the option existed
    assert obs_config(older).sampling == "random" and obs_config(older).camera == (64, 64)
    with pytest.raises(UserError, match="sampling must be random or fps, not 'grid'"):
        Observer(None, obs_config(dict(older, sampling="grid")), None)


def test_a_policy_trained_on_fps_data_observes_with_fps(fps_run, tmp_path):
    import torch

    from bagbc.policy import Policy
    from bagbc.sim.observe import downsample
    from bagbc.streams import evaluation_sampling_seed

    run = fps_run
    policy = Policy.load(run, device="cpu")
    assert policy.meta["obs"]["sampling"] == "fps"
    env = policy.make_env(max_steps=3)
    try:
        seed = 1_000_000
        obs, _ = env.reset(seed=seed)
        policy.reset(obs, seed=seed)
        frame = policy.observe(obs)
        observer = policy.observer.observer
        code = observer.codes(obs["pointcloud"])
        xyz = torch.as_tensor(obs["pointcloud"]["xyzw"])[..., :3].float()
        args = (observer.spec.num_groups, observer.cfg.points, observer.cfg.per_group, observer.cfg.masked)
        gen = lambda: torch.Generator().manual_seed(evaluation_sampling_seed(seed))  # noqa: E731
        index, valid = downsample(code, *args, gen(), sampling="fps", xyz=xyz)
        assert torch.equal(frame["xyz"][valid], xyz[0][index[valid]])  # exactly eval's FPS picks
        r_index, r_valid = downsample(code, *args, gen())
        robot = (frame["group"][0] == 2).numpy()
        r_picks = r_index[0][r_valid[0]]
        r_robot = (code[0][r_picks] == 2).numpy()
        assert _min_distance(frame["xyz"][0].numpy()[robot]) > _min_distance(xyz[0][r_picks].numpy()[r_robot])
        env.step(policy.act(obs))
    finally:
        env.close()
    r = run_cli("eval", str(run), "--episodes", "1", "--max-steps", "3", "--out", str(tmp_path / "eval"))
    assert r.returncode == 0, r.stderr


def test_bad_sampling_is_one_line_and_writes_nothing(pick_raw, tmp_path):
    out = tmp_path / "ds"
    r = run_cli("convert", str(pick_raw), "--out", str(out), "--obs.sampling", "farthest")
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [l for l in r.stderr.strip().splitlines() if l.strip()]
    assert lines == ["bagbc: error: --obs.sampling must be random or fps, not 'farthest'"], r.stderr
    assert not out.exists()


def test_training_refuses_datasets_sampled_differently(pick_small, pick_fps):
    from bagbc.errors import UserError
    from bagbc.train.data import open_datasets

    with pytest.raises(UserError, match=r"different point sampling: .* \(random\) and .* \(fps\)"):
        open_datasets([pick_small, pick_fps])


def test_a_teacher_is_checked_for_the_sampling_of_the_students_data(fps_run, pick_small, pick_fps, tmp_path):
    from bagbc.data import Dataset
    from bagbc.errors import UserError
    from bagbc.model.io import load_model, save_model
    from bagbc.train.data import model_meta
    from bagbc.train.teacher import load_teacher

    on_fps, on_random = model_meta([Dataset(pick_fps)]), model_meta([Dataset(pick_small)])
    load_teacher(fps_run, on_fps, "cpu")
    with pytest.raises(UserError, match="another obs"):
        load_teacher(fps_run, on_random, "cpu")
    # a teacher from before the option existed (no "sampling" in its obs) sampled at random
    model, meta = load_model(fps_run)
    old_obs = {k: v for k, v in on_random["obs"].items() if k != "sampling"}
    old = save_model(model, tmp_path / "old-teacher", {**meta, **{k: on_random[k] for k in on_random}, "obs": old_obs})
    load_teacher(old, on_random, "cpu")
    with pytest.raises(UserError, match="another obs"):
        load_teacher(old, on_fps, "cpu")
