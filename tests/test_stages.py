"""The reuse rule of finished runs (bagbc.stages): what the demo, the sweep and the studies
train again and what they keep."""

import json
from pathlib import Path

import pytest

from bagbc.errors import UserError
from bagbc.stages import settings_differ, train_unless_done, trained_with
from bagbc.train.config import ModelOverrides, TrainConfig, config_dict, train_config


def _finished_run(tmp_path: Path, saved: dict) -> Path:
    run = tmp_path / "run"
    (run / "model").mkdir(parents=True)
    (run / "model" / "model.safetensors").write_bytes(b"weights")
    (run / "run.json").write_text(json.dumps({"config": saved}))
    return run


def _saved(cfg: TrainConfig) -> dict:
    return {**config_dict(cfg), "data": [str(Path(p).resolve()) for p in cfg.data]}


def test_a_run_from_before_a_new_nested_field_is_reused(tmp_path):
    """A run.json that predates a field inside ``model`` (``model.mlp_hidden``) must not compare
    unequal and get a finished learner retrained."""
    cfg = train_config(data=[tmp_path / "d"], out=tmp_path / "run", steps=7, model=ModelOverrides(embed_dim=16))
    old = _saved(cfg)
    del old["model"]["mlp_hidden"], old["wandb"]
    run = _finished_run(tmp_path, old)
    assert settings_differ(run, cfg) == [] and trained_with(run, cfg)
    other = train_config(data=cfg.data, out=cfg.out, steps=7, model=ModelOverrides(embed_dim=32))
    assert settings_differ(run, other) == ["model"]


def test_a_study_refuses_to_replace_a_finished_run_of_other_settings(tmp_path):
    cfg = train_config(data=[tmp_path / "d"], out=tmp_path / "run", steps=7, overwrite=True)
    run = _finished_run(tmp_path, _saved(cfg))
    changed = train_config(data=cfg.data, out=cfg.out, steps=9, overwrite=True)
    ran = []
    with pytest.raises(UserError, match=r"other settings \(steps\)"):
        train_unless_done(changed, runner=lambda name, done, fn: ran.append(done), replace=False)
    assert not ran and (run / "model" / "model.safetensors").read_bytes() == b"weights"
    train_unless_done(cfg, runner=lambda name, done, fn: ran.append(done), replace=False)
    assert ran == [True]  # the same settings: reused, not retrained
    assert settings_differ(tmp_path / "nothing", cfg) is None


def test_a_run_trained_on_data_that_changed_since_is_not_reused(tmp_path):
    """A study re-collected in a later sitting must train on the same frames as its finished seeds:
    a dataset at the same path with another content hash makes the finished run stale."""
    data = tmp_path / "d"
    data.mkdir()
    (data / "manifest.json").write_text(json.dumps({"content_hash": "aaaa"}))
    cfg = train_config(data=[data], out=tmp_path / "run", steps=7, overwrite=True)
    run = _finished_run(tmp_path, _saved(cfg))
    (run / "model" / "model.json").write_text(json.dumps(
        {"datasets": [{"path": str(data.resolve()), "content_hash": "aaaa"}]}))
    assert settings_differ(run, cfg) == []
    (data / "manifest.json").write_text(json.dumps({"content_hash": "bbbb"}))
    assert settings_differ(run, cfg) == ["data (its content since)"]
    with pytest.raises(UserError, match=r"other settings \(data \(its content since\)\)"):
        train_unless_done(cfg, runner=lambda name, done, fn: None, replace=False)
    # the same frames at another path (a study folder moved or made again elsewhere): reused
    moved = tmp_path / "elsewhere"
    moved.mkdir()
    (moved / "manifest.json").write_text(json.dumps({"content_hash": "aaaa"}))
    assert settings_differ(run, train_config(data=[moved], out=run, steps=7, overwrite=True)) == []
    (moved / "manifest.json").write_text(json.dumps({"content_hash": "cccc"}))
    assert settings_differ(run, train_config(data=[moved], out=run, steps=7, overwrite=True)) == ["data"]


def test_an_unfinished_run_of_the_same_settings_is_resumed_not_restarted(pick_small, tmp_path):
    """A study stopped mid-training loses only the steps since the last checkpoint: the stage
    resumes the run (bit for bit the uninterrupted run) instead of wiping it."""
    import shutil

    import torch
    from safetensors.torch import load_file

    def cfg(out):
        return train_config(data=[pick_small], out=out, preset="cpu-small", steps=6, batch_size=4,
                           checkpoint_every=3, log_every=3, seed=5, overwrite=True,
                           model=ModelOverrides(pn_hidden=8, embed_dim=8, heads=1, head_dim=8, mlp_dim=8, blocks=1,
                                                head_hidden=8))

    ref = train_unless_done(cfg(tmp_path / "ref"))
    run = train_unless_done(cfg(tmp_path / "stopped"))
    shutil.rmtree(run / "model")  # as if stopped after the step-3 checkpoint
    shutil.rmtree(run / "checkpoints" / "step_0000006")
    (run / "checkpoints" / "latest").write_text("step_0000003")
    first = (run / "metrics.jsonl").read_text().splitlines()[0]
    ran = []
    train_unless_done(cfg(run), runner=lambda name, done, fn: (ran.append(done), fn()))
    lines = (run / "metrics.jsonl").read_text().splitlines()
    assert ran == [False] and lines[0] == first  # resumed: step 3's row is the first run's, not retrained
    assert [json.loads(line)["step"] for line in lines] == [3, 6]
    a, b = load_file(str(ref / "model" / "model.safetensors")), load_file(str(run / "model" / "model.safetensors"))
    assert all(torch.equal(a[k], b[k]) for k in a)
