"""Results that know what made them: an evaluation tied to its model's weights, a run tied to its
data, results never inside what is rotated, one writer per folder."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time

import pytest
from conftest import TINY_MODEL, run_cli

EVAL = ["--episodes", "1", "--max-steps", "3"]
NAME = "PickCube-v1-all-1ep-seeds0-3-steps-once"


def _train(data, out, *extra):
    r = run_cli("train", "--data", str(data), "--out", str(out), "--preset", "cpu-small", "--batch-size", "8",
                "--steps", "20", "--checkpoint-every", "10", "--keep", "2", "--val-fraction", "0", *TINY_MODEL,
                *extra)
    assert r.returncode == 0, r.stderr
    return out


def _as_if_killed_at_step_10(run):
    """What a run killed between its checkpoints at steps 10 and 20 leaves: no final model, the
    checkpoint of step 10 its latest."""
    ck = run / "checkpoints"
    shutil.rmtree(run / "model")
    shutil.rmtree(ck / "step_0000020")
    (ck / "latest").write_text("step_0000010")


@pytest.fixture(scope="module")
def stopped(pick_small, tmp_path_factory):
    """A run trained to step 20 that keeps its checkpoints of steps 10 and 20; the tests make copies
    of it stopped at step 10."""
    base = tmp_path_factory.mktemp("identity")
    return _train(pick_small, base / "run")


def _stopped_copy(stopped, dest):
    shutil.copytree(stopped, dest)
    _as_if_killed_at_step_10(dest)
    return dest


def test_an_evaluation_is_never_reused_for_another_state_of_its_model(stopped, tmp_path):
    run = _stopped_copy(stopped, tmp_path / "run")
    assert run_cli("eval", str(run), *EVAL).returncode == 0
    early = run / "eval" / "step_0000010" / NAME / "results.json"
    res10 = json.loads(early.read_text())
    assert res10["model_step"] == 10 and len(res10["model_sha256"]) == 64
    r = run_cli("train", "--resume", str(run), "--keep", "1")
    assert r.returncode == 0, r.stderr
    assert not (run / "checkpoints" / "step_0000010").exists()  # rotated away by --keep 1 ...
    assert json.loads(early.read_text()) == res10  # ... and its evaluation kept
    r = run_cli("eval", str(run), *EVAL)
    assert r.returncode == 0 and "reusing" not in r.stdout + r.stderr
    final = json.loads((run / "eval" / NAME / "results.json").read_text())
    assert final["model_step"] == 20 and final["model_sha256"] != res10["model_sha256"]
    # results in the model's own folder recorded for other weights are measured again
    path = run / "eval" / NAME / "results.json"
    path.write_text(json.dumps({**final, "model_sha256": "0" * 64}))
    r = run_cli("eval", str(run), *EVAL)
    assert r.returncode == 0 and "evaluating again" in r.stdout + r.stderr
    assert json.loads(path.read_text())["model_sha256"] == final["model_sha256"]


def test_a_shared_out_folder_refuses_another_models_results(stopped, tmp_path):
    a = stopped
    b = _stopped_copy(stopped, tmp_path / "b")  # its latest checkpoint: other weights than a's final model
    shared = tmp_path / "shared"
    assert run_cli("eval", str(a), *EVAL, "--out", str(shared)).returncode == 0
    before = (shared / "results.json").read_text()
    r = run_cli("eval", str(b), *EVAL, "--out", str(shared))
    assert r.returncode == 2 and "another model" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert (shared / "results.json").read_text() == before
    assert run_cli("eval", str(a), *EVAL, "--out", str(shared)).returncode == 0  # the same model: reused
    r = run_cli("eval", str(b), *EVAL, "--out", str(shared), "--overwrite")
    assert r.returncode == 0, r.stderr
    assert json.loads((shared / "results.json").read_text())["model_step"] == 10


def test_resume_refuses_other_data_at_the_same_path(stopped, pick_raw, pick_small, tmp_path):
    from bagbc.convert.convert import ConvertConfig, convert
    from bagbc.sim.observe import ObsConfig

    data = tmp_path / "data"
    shutil.copytree(pick_small, data)
    run = _train(data, tmp_path / "run")
    _as_if_killed_at_step_10(run)
    shutil.rmtree(data)  # another conversion (fewer episodes) where the data was
    convert(ConvertConfig(raw=pick_raw, out=data, control_mode="pd_ee_delta_pos", max_episodes=2,
                          obs=ObsConfig(points=256, camera=(64, 64))))
    r = run_cli("train", "--resume", str(run))
    assert r.returncode == 2 and "trained on other data" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (run / "model").exists()
    hashes = [d["content_hash"] for d in json.loads((run / "run.json").read_text())["datasets"]]
    # a moved copy of the data it was trained on resumes
    moved = tmp_path / "moved"
    shutil.copytree(pick_small, moved)
    r = run_cli("train", "--resume", str(run), "--data", str(moved))
    assert r.returncode == 0, r.stderr
    assert [d["content_hash"] for d in json.loads((run / "run.json").read_text())["datasets"]] == hashes


HOLD = """
import sys, time
from pathlib import Path
from bagbc.lock import folder_lock
with folder_lock(Path(sys.argv[1]), "a test holder"):
    print("held", flush=True)
    time.sleep(120)
"""


def _holder(folder):
    p = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "held"
    return p


def test_a_second_writer_of_a_folder_is_refused_with_the_first_ones_pid(stopped, pick_small, tmp_path):
    out = tmp_path / "cc"
    holder = _holder(out)
    try:
        r = run_cli("train", "--data", str(pick_small), "--out", str(out), "--steps", "2", *TINY_MODEL)
        assert r.returncode == 2 and f"pid {holder.pid}" in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert not out.exists()
        shared = tmp_path / "shared"
        h2 = _holder(shared)
        try:
            r = run_cli("eval", str(stopped), *EVAL, "--out", str(shared))
            assert r.returncode == 2 and f"pid {h2.pid}" in r.stderr, r.stderr
            assert not (shared / "results.json").exists()
        finally:
            h2.kill()
    finally:
        holder.send_signal(signal.SIGKILL)  # the kernel releases the lock of a killed process
        holder.wait()
    time.sleep(0.1)
    r = run_cli("train", "--data", str(pick_small), "--out", str(out), "--steps", "2", "--batch-size", "8",
                *TINY_MODEL)
    assert r.returncode == 0, r.stderr
    assert not (tmp_path / ".cc.lock").exists()  # a lock released on exit leaves no file behind


def test_overwrite_never_deletes_the_run_a_config_comes_from(stopped, tmp_path):
    run = tmp_path / "r"
    shutil.copytree(stopped, run)
    r = run_cli("train", "--config", str(run / "run.json"), "--out", str(run), "--overwrite")
    assert r.returncode == 2 and "input" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert (run / "model" / "model.safetensors").exists()


def test_a_sweep_label_cannot_reach_outside_its_folder(pick_small, tmp_path):
    victim = tmp_path / "victim"
    (victim / "keep").mkdir(parents=True)
    grid = tmp_path / "grid.yaml"
    grid.write_text("name: g\nbase: {steps: 2}\ncells:\n  - {label: '..', seed: 1}\n")
    r = run_cli("sweep", str(grid), "--data", str(pick_small), "--out", str(victim / "sw"), "--dry-run")
    assert r.returncode == 2 and "cannot name a folder" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert (victim / "keep").exists()


def test_collect_keeps_no_demonstration_longer_than_the_limit(tmp_path):
    r = run_cli("collect", "--env", "PushCube-v1", "--episodes", "1", "--max-episode-steps", "5",
                "--max-attempts", "2", "--out", str(tmp_path / "d"))
    assert r.returncode == 2 and "no successful demonstrations" in r.stderr, r.stderr
    assert not list(tmp_path.glob("d/*.h5"))


def test_a_changed_stats_json_is_refused(pick_small, tmp_path):
    data = tmp_path / "data"
    shutil.copytree(pick_small, data)
    stats = json.loads((data / "stats.json").read_text())
    stats["action"]["mean"] = [m + 100 for m in stats["action"]["mean"]]
    (data / "stats.json").write_text(json.dumps(stats))
    r = run_cli("train", "--data", str(data), "--out", str(tmp_path / "run"), "--steps", "2", *TINY_MODEL)
    assert r.returncode == 2 and "stats.json does not match" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_a_run_stopped_before_its_first_checkpoint_restarts_with_the_same_command(pick_small, tmp_path):
    run = tmp_path / "run"
    args = ["train", "--data", str(pick_small), "--out", str(run), "--steps", "2", "--batch-size", "8",
            "--val-fraction", "0", *TINY_MODEL]
    assert run_cli(*args).returncode == 0
    # what kill -9 before the first checkpoint leaves: run.json and metrics, nothing else
    shutil.rmtree(run / "model")
    shutil.rmtree(run / "checkpoints")
    r = run_cli(*args)
    assert r.returncode == 0 and "starting it again" in r.stdout + r.stderr, r.stderr
    shutil.rmtree(run / "model")
    shutil.rmtree(run / "checkpoints")
    r = run_cli("train", "--resume", str(run))
    assert r.returncode == 0 and "from step 0" in r.stdout + r.stderr, r.stderr
    assert (run / "model" / "model.safetensors").exists()


def test_resume_falls_back_to_the_newest_complete_checkpoint(stopped, tmp_path):
    run = _stopped_copy(stopped, tmp_path / "run")
    (run / "checkpoints" / "latest").unlink()
    r = run_cli("train", "--resume", str(run))
    assert r.returncode == 0 and "newest complete one, step_0000010" in " ".join((r.stdout + r.stderr).split()), r.stderr


def test_sigterm_ends_a_training_like_ctrl_c(pick_small, tmp_path):
    run = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "bagbc.cli", "train", "--data", str(pick_small), "--out", str(run),
                          "--steps", "100000", "--batch-size", "8", *TINY_MODEL], stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (run / "metrics.jsonl").exists() and time.time() < deadline:
        time.sleep(0.5)
    p.send_signal(signal.SIGTERM)
    err = p.communicate(timeout=60)[1]
    assert p.returncode == 130 and "interrupted" in err and "Traceback" not in err, err
    r = run_cli("train", "--data", str(pick_small), "--out", str(run), "--steps", "2", "--batch-size", "8",
                *TINY_MODEL)
    assert r.returncode == 0, r.stderr  # nothing left that blocks the retry


def test_sigterm_ends_an_evaluation_and_leaves_no_results_folder(stopped, tmp_path):
    out = tmp_path / "ev" / "here"
    p = subprocess.Popen([sys.executable, "-m", "bagbc.cli", "eval", str(stopped), "--episodes", "200", "--out", str(out)],
                         stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not out.exists() and time.time() < deadline:
        time.sleep(0.2)
    time.sleep(3)  # into the episodes
    p.send_signal(signal.SIGTERM)
    err = p.communicate(timeout=60)[1]
    assert p.returncode == 130 and "Traceback" not in err, err
    assert not (tmp_path / "ev").exists()  # nothing complete-looking, not even the folder


def test_sigterm_ends_a_collection_like_ctrl_c_and_leaves_nothing(tmp_path):
    """The in-thread worker ends its attempt and closes its env: no simulator thread is left to abort
    the process at exit (which would end it by SIGABRT, not with Ctrl-C's 130)."""
    out = tmp_path / "demos"
    p = subprocess.Popen([sys.executable, "-m", "bagbc.cli", "collect", "--env", "BagbcOpenDrawer-v1", "--episodes",
                          "200", "--out", str(out)], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    deadline = time.time() + 120
    while not (out.exists() and any(out.iterdir())) and time.time() < deadline:
        time.sleep(0.2)
    time.sleep(3)  # into the episodes
    p.send_signal(signal.SIGTERM)
    err = p.communicate(timeout=120)[1]
    assert p.returncode == 130 and "interrupted" in err, err
    assert "terminate called" not in err and "Traceback" not in err, err
    assert not out.exists()  # no half-collected trajectory left behind


def test_report_refuses_one_run_twice(stopped):
    r = run_cli("report", str(stopped), str(stopped) + "/", "--out", str(stopped.parent / "rep"))
    assert r.returncode == 2 and "given twice" in r.stderr, r.stderr


def test_policy_refuses_non_finite_observations(stopped, pick_small):
    import torch

    from bagbc.data.dataset import Dataset
    from bagbc.errors import UserError
    from bagbc.policy import Policy

    policy = Policy.load(stopped)
    frames = {k: torch.from_numpy(v) for k, v in Dataset(pick_small).read([0, 1]).items()}
    assert torch.isfinite(policy.act_frames(frames)["action"]).all()
    frames["state"] = frames["state"].clone()
    frames["state"][0, 0] = float("nan")
    with pytest.raises(UserError, match="NaN"):
        policy.act_frames(frames)


def test_policy_refuses_an_observation_of_another_env(stopped):
    from bagbc.errors import UserError
    from bagbc.policy import Policy, open_env

    policy = Policy.load(stopped)
    env = policy.make_env(max_steps=5)
    other, _ = open_env(policy.env_spec(5))  # the same task and shapes: only the env differs
    try:
        obs, _ = env.reset(seed=1_000_000)
        obs_other, _ = other.reset(seed=1_000_001)
        with pytest.raises(UserError, match="not of the env policy.make_env"):
            policy.reset(obs_other, seed=1_000_001)
        policy.reset(obs, seed=1_000_000)
        obs, *_ = env.step(policy.act(obs))
        with pytest.raises(UserError, match="not of the env policy.make_env"):
            policy.act(obs_other)
        assert policy.act(obs).shape == (1, 4)
    finally:
        env.close()
        other.close()


def test_resume_elsewhere_is_refused_and_training_data_as_validation_is_named(stopped, pick_small, tmp_path):
    r = run_cli("train", "--resume", str(stopped), "--out", str(tmp_path / "other"))
    assert r.returncode == 2 and "leave --out out" in r.stderr and not (tmp_path / "other").exists(), r.stderr
    r = run_cli("eval", str(stopped), "--offline", str(pick_small), "--out", str(tmp_path / "offline"))
    said = " ".join((r.stdout + r.stderr).split())
    assert r.returncode == 0 and "the model was trained on: its action error is not held out" in said, said
    r = run_cli("train", "--data", str(pick_small), "--val-data", str(pick_small), "--out", str(tmp_path / "v2"),
                "--preset", "cpu-small", "--batch-size", "8", "--steps", "2", *TINY_MODEL)
    said = " ".join((r.stdout + r.stderr).split())
    assert r.returncode == 0 and "holds the same frames as a training dataset: its loss is not held out" in said, said


def test_a_policy_names_the_weights_it_loaded_even_once_its_folder_is_saved_again(tmp_path):
    import torch

    from bagbc import Policy
    from bagbc.model import Ensemble, ModelConfig
    from bagbc.model.io import save_model, weights_hash

    model = Ensemble(ModelConfig(state_dim=10, action_dim=4, num_groups=3, pn_hidden=32, embed_dim=32, heads=2,
                                 head_dim=8, mlp_dim=64, blocks=2, head_hidden=32))
    save_model(model, tmp_path / "model", {"tasks": ["PickCube-v1"]})
    loaded = weights_hash(tmp_path / "model")
    policy = Policy.load(tmp_path, device="cpu")  # a run folder: its model/
    with torch.no_grad():
        next(model.parameters()).add_(1.0)
    save_model(model, tmp_path / "model", {"tasks": ["PickCube-v1"]})  # trained on since
    assert policy.source.sha256 == loaded != weights_hash(tmp_path / "model")
    assert (policy.source.path, policy.source.eval_home) == (tmp_path / "model", tmp_path / "eval")


def test_a_stop_inside_interrupts_held_lets_the_block_finish_then_interrupts():
    import os

    from bagbc.files import interrupts_held

    before = signal.getsignal(signal.SIGTERM)
    finished = []
    with pytest.raises(KeyboardInterrupt):
        with interrupts_held():
            os.kill(os.getpid(), signal.SIGTERM)  # unheld, the default action would end pytest itself
            time.sleep(0.05)
            finished.append(True)
    assert finished == [True]
    assert signal.getsignal(signal.SIGTERM) is before  # the handler is given back
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)  # a background job's inherited SIG_IGN
    try:
        with interrupts_held():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN  # ignored before, ignored still
    finally:
        signal.signal(signal.SIGINT, old)
