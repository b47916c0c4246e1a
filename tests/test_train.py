"""Training on real tiny datasets (issue 4)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from conftest import TINY_MODEL, run_cli, wandb_offline_runs

from bagbc.train.augment import AugmentConfig, augment


def _train_args(data, out, *extra):
    args = ["train", *sum((["--data", str(d)] for d in data), []), "--out", str(out), "--preset", "cpu-small",
            "--batch-size", "16", *TINY_MODEL, *extra]
    return args


def _metrics(run: Path) -> list[dict]:
    return [json.loads(l) for l in (run / "metrics.jsonl").read_text().splitlines()]


def test_loss_falls_and_onecycle_shape(pick_small, tmp_path):
    run = tmp_path / "run"
    r = run_cli(*_train_args([pick_small], run, "--steps", "300", "--log-every", "10", "--lr", "3e-3"))
    assert r.returncode == 0, r.stderr
    rows = _metrics(run)
    assert rows[-1]["step"] == 300
    assert np.mean([x["loss"] for x in rows[-3:]]) < 0.4 * rows[0]["loss"]  # loss falls clearly
    lrs = np.array([x["lr"] for x in rows])
    peak = int(lrs.argmax())
    assert 0 < peak < len(lrs) - 1  # rises, then falls
    assert abs(lrs.max() - 3e-3) / 3e-3 < 0.05  # peaks at max_lr near 30% of the run
    assert 0.2 < rows[peak]["step"] / 300 < 0.4
    assert lrs[-1] < 3e-3 / 25 / 1e4 * 50  # ends near max_lr / div_factor / final_div_factor
    assert list((run / "tb").iterdir())  # TensorBoard scalars
    saved = json.loads((run / "model" / "model.json").read_text())
    assert saved["obs"]["points"] == 256 and saved["control_mode"] == "pd_ee_delta_pos"
    assert saved["train_seeds"] == {"PickCube-v1": [0, 1, 2]}


def test_multitask_one_hot_and_balanced_sampling(pick_small, pull_small, tmp_path):
    from bagbc.model.io import load_model
    from bagbc.train.data import TaskStreams
    from bagbc.data import Dataset

    run = tmp_path / "mt"
    r = run_cli(*_train_args([pick_small, pull_small], run, "--steps", "20", "--augment", "True"))
    assert r.returncode == 0, r.stderr
    model, meta = load_model(run)
    assert model.cfg.num_tasks == 2 and model.cfg.state_in == model.cfg.state_dim + 2
    assert meta["tasks"] == ["PickCube-v1", "PullCube-v1"]
    from bagbc.policy import Policy

    pull = Policy.load(run, device="cpu", task="PullCube-v1")  # observed with its own masks, not PickCube's
    assert pull.env_spec().group_spec["patterns"][1] == ["goal_region"] and meta["group_spec"]["patterns"][1] == ["goal_site"]
    streams = TaskStreams([Dataset(pick_small), Dataset(pull_small)], members=2, seed=0, bootstrap=True, val_fraction=0)
    batch = streams.load(streams.step_indices(0, 16))
    assert batch["xyz"].shape == (2, 16, 256, 3)
    assert (batch["task"] == 0).sum(1).tolist() == [8, 8]  # balanced across tasks, per member


def test_tasks_with_other_mask_names_share_them_by_position(pick_small, pull_small, tmp_path):
    """As the chair's (chair, target, robot) and the bucket's (bucket, platform, robot): one role
    per position, each task's names kept for its own evaluation."""
    from bagbc.data import Dataset
    from bagbc.evaluate.offline import offline_error
    from bagbc.policy import Policy

    other = tmp_path / "renamed"
    shutil.copytree(pull_small, other)
    m = json.loads((other / "manifest.json").read_text())
    m["group_names"] = ["puck", "goal_zone", "robot"]
    (other / "manifest.json").write_text(json.dumps(m))
    run = tmp_path / "mt"
    r = run_cli(*_train_args([pick_small, other], run, "--steps", "5"))
    assert r.returncode == 0, r.stderr
    from bagbc.model.io import load_model

    _, meta = load_model(run)
    assert meta["group_names_by_task"] == {"PickCube-v1": ["cube", "goal", "robot"],
                                           "PullCube-v1": ["puck", "goal_zone", "robot"]}
    policy = Policy.load(run, device="cpu", task="PullCube-v1")
    assert offline_error(policy, Dataset(other))["frames"] == Dataset(other).num_frames  # its own names pass
    with pytest.raises(Exception, match="differ from the model's"):
        offline_error(policy, Dataset(pull_small))  # PullCube's data under names the model did not learn for it


def test_bootstrap_members_see_different_frames(pick_small):
    from bagbc.data import Dataset
    from bagbc.train.data import TaskStreams

    on = TaskStreams([Dataset(pick_small)], members=3, seed=0, bootstrap=True, val_fraction=0)
    idx = on.step_indices(0, 32)[0]
    assert not np.array_equal(idx[0], idx[1])
    off = TaskStreams([Dataset(pick_small)], members=3, seed=0, bootstrap=False, val_fraction=0)
    assert off.samplers[0].unique_fraction(1) == 1.0


def test_a_closed_prefetcher_has_no_thread_left_reading(pick_small):
    """A thread still inside an h5py read when the process exits holds h5py's lock, and the exit's
    own h5py clean-up waits for it for ever: close() must leave no thread behind."""
    from bagbc.data import Dataset
    from bagbc.train.data import Prefetcher, TaskStreams

    streams = TaskStreams([Dataset(pick_small)], members=3, seed=0, bootstrap=True, val_fraction=0)
    for got in (0, 1, 3):  # closed at once (mid-read), after a batch, with the queue full behind it
        p = Prefetcher(streams, 64, 0, 1000, depth=2)
        for k in range(got):
            assert p.get(k)["xyz"].shape[:2] == (3, 64)
        p.close()
        assert not p.thread.is_alive()


def test_augmentation_bounds_and_targets_untouched():
    g = torch.Generator().manual_seed(0)
    xyz = torch.rand(4, 2, 500, 3)
    rgb = torch.rand(4, 2, 500, 3) * 0.9 + 0.05
    group = torch.randint(0, 4, (4, 2, 500), dtype=torch.uint8)
    group[..., :20] = 255
    xyz[..., :20, :] = 0
    rgb[..., :20, :] = 0
    cfg = AugmentConfig(rgb_permute=False, color_jitter=0.025, xyz_jitter=0.001)
    x2, r2 = augment(xyz, rgb, group, cfg, g)
    d = x2 - xyz
    assert d.abs().max() <= 0.001 + 1e-7 and d.abs().max() > 0.0009  # per point, within 1 mm
    assert d[..., 20:, :].std(dim=-2).min() > 0.0003  # independent per point
    c = r2 - rgb
    assert c.abs().max() <= 0.025 + 1e-6
    assert torch.allclose(c[..., 20:, :], c[..., 20:21, :].expand_as(c[..., 20:, :]), atol=1e-6)  # whole cloud
    assert torch.equal(x2[..., :20, :], xyz[..., :20, :]) and torch.equal(r2[..., :20, :], rgb[..., :20, :])  # padding
    perm = AugmentConfig(rgb_permute=True)
    _, r3 = augment(xyz, rgb, group, perm, torch.Generator().manual_seed(1))
    assert torch.allclose(r3.sort(-1).values, rgb.sort(-1).values)  # channels permuted, values kept
    assert not torch.equal(r3, rgb)
    # the training loss never augments its targets
    from bagbc.model import Ensemble, ModelConfig
    from bagbc.train.learner import batch_loss

    m = Ensemble(ModelConfig(state_dim=5, action_dim=3, num_groups=3, pn_hidden=16, embed_dim=16, heads=1,
                             head_dim=8, mlp_dim=16, blocks=1, head_hidden=16, members=4))
    batch = {"xyz": xyz, "rgb": (rgb * 255).to(torch.uint8), "group": group, "state": torch.randn(4, 2, 5),
             "action": torch.randn(4, 2, 3), "task": torch.zeros(4, 2, dtype=torch.long)}
    before = batch["action"].clone()
    batch_loss(m, batch, AugmentConfig(True, 0.025, 0.001), 0, 0, False)
    assert torch.equal(batch["action"], before)


def _popen_train(args):
    env = dict(os.environ, BAGBC_PROGRESS="0")
    return subprocess.Popen([sys.executable, "-m", "bagbc.cli", *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_resume_after_kill_is_bit_exact(pick_small, tmp_path):
    from safetensors.torch import load_file

    common = ["--steps", "240", "--checkpoint-every", "60", "--log-every", "60", "--members", "2",
              "--augment", "True", "--seed", "3"]
    ref = tmp_path / "ref"
    r = run_cli(*_train_args([pick_small], ref, *common))
    assert r.returncode == 0, r.stderr

    run = tmp_path / "killed"
    p = _popen_train(_train_args([pick_small], run, *common))
    latest = run / "checkpoints" / "latest"
    t0 = time.time()
    while not latest.exists() and p.poll() is None and time.time() - t0 < 300:
        time.sleep(0.02)
    p.send_signal(signal.SIGKILL)  # really killed, mid-run
    p.wait()
    assert p.returncode == -signal.SIGKILL
    assert not (run / "model").exists(), "the run finished before it could be killed"
    killed_at = latest.read_text().strip()
    assert killed_at != "step_0000240"

    r = run_cli("train", "--resume", str(run))
    assert r.returncode == 0, r.stderr
    assert "resuming" in r.stderr
    a = load_file(str(ref / "model" / "model.safetensors"))
    b = load_file(str(run / "model" / "model.safetensors"))
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k  # bit for bit


def test_bad_training_input(pick_small, pull_small, pick_dataset, tmp_path):
    # different action spaces in one multi-task run
    r = run_cli(*_train_args([pick_small, pick_dataset], tmp_path / "a", "--steps", "5"))
    assert r.returncode == 2 and "different action spaces" in r.stderr and "Traceback" not in r.stderr

    # a resume folder from another config
    run = tmp_path / "b"
    assert run_cli(*_train_args([pick_small], run, "--steps", "10", "--checkpoint-every", "5")).returncode == 0
    r = run_cli("train", "--resume", str(run), "--lr", "0.5")
    assert r.returncode == 2 and "another config" in r.stderr

    # NaN in a batch
    bad = tmp_path / "nan"
    shutil.copytree(pick_small, bad)
    with h5py.File(bad / "data.h5", "r+") as f:
        f["frames/state"][:, 0] = np.nan
    from bagbc.data.format import content_hash

    from bagbc.data.format import array_stats

    m = json.loads((bad / "manifest.json").read_text())
    m["content_hash"] = content_hash(bad)  # as if converted so: the NaN check, not the hash, must catch it
    (bad / "manifest.json").write_text(json.dumps(m))
    stats = json.loads((bad / "stats.json").read_text())
    with h5py.File(bad / "data.h5", "r") as f:
        stats["state"] = array_stats(f["frames/state"][()])  # the statistics of those arrays, NaN and all
    (bad / "stats.json").write_text(json.dumps(stats))
    r = run_cli(*_train_args([bad], tmp_path / "c", "--steps", "5"))
    assert r.returncode == 2 and "NaN" in r.stderr

    # a dataset with fewer groups than the others', or the same groups in another order
    other = tmp_path / "groups"
    shutil.copytree(pull_small, other)
    m = json.loads((other / "manifest.json").read_text())
    for names, says in ((["peg", "robot"], "different numbers of segmentation groups"),
                        (["robot", "goal", "cube"], "segmentation groups in another order")):
        m["group_names"] = names
        (other / "manifest.json").write_text(json.dumps(m))
        r = run_cli(*_train_args([pick_small, other], tmp_path / "d", "--steps", "5"))
        assert r.returncode == 2 and says in r.stderr and r.stderr.count("\n") == 1, r.stderr

    # an existing run folder
    r = run_cli(*_train_args([pick_small], run, "--steps", "5"))
    assert r.returncode == 2 and "exists" in r.stderr


def test_best_checkpoint_keep_and_progress_lines_in_a_log(pick_small, pull_small, tmp_path):
    """Issue 14: periodic evaluation of every task keeps RUN/best/ by the mean success over tasks;
    --keep N checkpoints; with stderr a pipe (a log file), progress is a plain line every ~10%."""
    import os
    import subprocess
    import sys

    from bagbc.evaluate.periodic import periodic_split

    assert periodic_split("BagbcOpenDrawer-v1") == "val" and periodic_split("PickCube-v1") == "all"
    run = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "bagbc.cli", "train", "--data", str(pick_small), "--data", str(pull_small),
                        "--out", str(run), "--preset", "cpu-small", "--batch-size", "8", "--steps", "20",
                        "--log-every", "2", "--eval-every", "10", "--eval-episodes", "1", "--checkpoint-every", "5",
                        "--keep", "3", *TINY_MODEL],
                       capture_output=True, text=True, timeout=900, env=dict(os.environ, BAGBC_PROGRESS="1"))
    assert r.returncode == 0, r.stderr
    lines = [l for l in r.stderr.splitlines() if l.startswith("train run: ")]
    assert [l.split()[2] for l in lines] == [f"{s}/20" for s in range(2, 21, 2)], r.stderr
    assert all(" eta " in l and " loss " in l and "samples/s" in l for l in lines)
    assert any(l.startswith("periodic eval PullCube-v1: 1/1 (100%)") and ("success 0/1" in l or "success 1/1" in l)
               for l in r.stderr.splitlines()), r.stderr
    assert "━" not in r.stderr  # no collapsed bar
    assert sorted(p.name for p in (run / "checkpoints").iterdir() if p.name.startswith("step_")) == [
        "step_0000010", "step_0000015", "step_0000020"]
    rows = [json.loads(l) for l in (run / "metrics.jsonl").read_text().splitlines()]
    evals = [row for row in rows if "eval_success" in row]
    assert [row["step"] for row in evals] == [10, 20]
    for row in evals:
        per_task = [row["eval_success/PickCube-v1"], row["eval_success/PullCube-v1"]]
        assert row["eval_success"] == pytest.approx(sum(per_task) / 2)
    best = json.loads((run / "best" / "model.json").read_text())["best"]
    top = max(row["eval_success"] for row in evals)
    assert best["step"] == next(row["step"] for row in evals if row["eval_success"] == top)
    assert best["eval_success"] == top and (run / "best" / "model.safetensors").exists()


def test_train_from_a_saved_config_reruns_and_overrides(pick_small, tmp_path):
    """Issue 14: ``bagbc train --config RUN/run.json`` reruns a saved run (the same losses) and
    takes options on top of it."""
    a = tmp_path / "a"
    r = run_cli("train", "--data", str(pick_small), "--out", str(a), "--preset", "cpu-small", "--batch-size", "8",
                "--steps", "4", "--log-every", "2", "--seed", "3", *TINY_MODEL)
    assert r.returncode == 0, r.stderr
    r = run_cli("train", "--config", str(a / "run.json"), "--out", str(tmp_path / "b"))
    assert r.returncode == 0, r.stderr
    losses = lambda run: [row["loss"] for row in map(json.loads, (run / "metrics.jsonl").read_text().splitlines())]  # noqa: E731
    assert losses(tmp_path / "b") == losses(a)
    r = run_cli("train", "--config", str(a), "--out", str(tmp_path / "c"), "--steps", "2", "--model.mlp-dim", "32")
    assert r.returncode == 0, r.stderr
    saved, c = (json.loads((p / "run.json").read_text())["config"] for p in (a, tmp_path / "c"))
    assert c["steps"] == 2 and c["model"]["mlp_dim"] == 32 and c["seed"] == 3 and c["batch_size"] == 8
    assert c["model"]["embed_dim"] == saved["model"]["embed_dim"] == 32 and c["data"] == saved["data"]
    r = run_cli("train", "--config", str(a / "run.json"))  # its own --out: the saved run, not replaced
    assert r.returncode == 2 and "input" in r.stderr and (a / "model").exists()
    r = run_cli("train", "--config", str(tmp_path / "nowhere"))
    assert r.returncode == 2 and "no run.json" in r.stderr


def test_wandb_logs_config_and_metrics_and_resume_continues_the_run(pick_small, tmp_path, wandb_offline):
    """Issue 14: --wandb logs the run's config and the rows of metrics.jsonl at their steps to a
    W&B run (offline here) whose id, kept in the run folder, a --resume continues."""
    run = tmp_path / "run"
    r = run_cli(*_train_args([pick_small], run, "--steps", "20", "--log-every", "5", "--checkpoint-every", "10",
                             "--wandb", "bagbc-test", "--wandb-name", "tiny"))
    assert r.returncode == 0, r.stderr
    run_id = json.loads((run / "wandb-run.json").read_text())["id"]
    rows = _metrics(run)
    [first] = wandb_offline_runs(wandb_offline, run_id)
    assert first["name"] == "tiny"
    saved = json.loads((run / "run.json").read_text())
    for k, v in saved["config"].items():  # the saved TrainConfig, as run.json has it
        assert first["config"][k] == v, k
    assert first["config"]["resolved"] == saved["resolved"] and first["config"]["wandb"] == "bagbc-test"
    assert [h["_step"] for h in first["history"]] == [row["step"] for row in rows] == [5, 10, 15, 20]
    for h, row in zip(first["history"], rows):  # the scalars of TensorBoard and metrics.jsonl
        assert {k for k in h if not k.startswith("_")} == set(row) - {"step", "time"}
        assert all(h[k] == pytest.approx(row[k]) for k in row if k not in ("step", "time"))
    assert {"loss", "lr", "samples_per_s"} <= set(rows[0])

    # as if killed after step 20's rows but before the step-20 checkpoint: back to step 10
    shutil.rmtree(run / "model")
    shutil.rmtree(run / "checkpoints" / "step_0000020")
    (run / "checkpoints" / "latest").write_text("step_0000010")
    r = run_cli("train", "--resume", str(run))
    assert r.returncode == 0, r.stderr
    assert json.loads((run / "wandb-run.json").read_text())["id"] == run_id
    runs = wandb_offline_runs(wandb_offline, run_id)
    assert len(runs) == 2  # offline, W&B keeps a resumption as a second local run of the same id
    again = runs[1]
    assert [h["_step"] for h in again["history"]] == [15, 20]
    assert [h["loss"] for h in again["history"]] == pytest.approx([row["loss"] for row in rows[2:]])
    assert again["config"]["steps"] == 20 and again["config"]["wandb"] == "bagbc-test"


def test_wandb_mistakes_are_one_line(pick_small, tmp_path, monkeypatch, capsys):
    """--wandb without the package (or its options without --wandb) is a one-line error before
    anything is written; an online W&B that cannot start is one line too, and leaves no run."""
    import importlib.util

    from bagbc.cli import main

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "wandb" else real(name, *a))
    out = tmp_path / "a"
    assert main(_train_args([pick_small], out, "--steps", "2", "--wandb", "p")) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("bagbc: error: --wandb needs the wandb package") and "bagbc[wandb]" in err
    assert "\n" not in err and not out.exists()
    monkeypatch.setattr(importlib.util, "find_spec", real)
    assert main(_train_args([pick_small], out, "--steps", "2", "--wandb-name", "x")) == 2
    assert "without --wandb PROJECT" in capsys.readouterr().err and not out.exists()


def test_wandb_that_cannot_start_is_one_line(pick_small, tmp_path, wandb_offline, monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "online")
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.netrc: no API key anywhere
    out = tmp_path / "run"
    r = run_cli(*_train_args([pick_small], out, "--steps", "2", "--wandb", "p"))
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "bagbc: error: W&B did not start" in r.stderr and "--wandb-mode offline" in r.stderr
    assert not out.exists()  # a fresh run that failed before its first checkpoint leaves nothing
