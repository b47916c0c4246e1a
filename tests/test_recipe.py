"""The papers' recipe exactly (issue 13): one test per deviation that a line-by-line read found."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from bagbc.model import Ensemble, ModelConfig, preset

TINY = dict(state_dim=10, action_dim=4, num_groups=3, pn_hidden=32, embed_dim=32, heads=2, head_dim=8,
            mlp_dim=64, blocks=2, head_hidden=32)
PAPER_PRESETS = ["baseline", "robust", "ensemble", "onecycle", "multitask", "multitask-large"]


def _block_out(**drop):
    from bagbc.model.layers import DropoutRng, StackedBlock, member_generators

    torch.manual_seed(0)
    gens = member_generators(0, 2)
    blk = StackedBlock(16, 2, 8, 32, gens=gens, rng=DropoutRng(0, [0, 1]), **drop).double()
    x = torch.randn(2, 3, 5, 16, dtype=torch.float64)
    mask = torch.ones(2, 3, 5, dtype=torch.bool)
    train = blk.train()(x, mask)
    return train, blk.eval()(x, mask)


def test_attention_output_has_its_own_dropout_site():
    # the attention probabilities' and the MLP's dropout off: only the attention output's is left
    train, evaluation = _block_out(p_drop=0.0, p_attn=0.0, p_attn_out=0.5)
    assert not torch.allclose(train, evaluation)
    train, evaluation = _block_out(p_drop=0.0, p_attn=0.0, p_attn_out=0.0)
    torch.testing.assert_close(train, evaluation)
    # the baseline's one dropout value reaches all three sites (ManiSkill-Learn's attention.py)
    m = Ensemble(preset("baseline", state_dim=38, action_dim=13, num_groups=3))
    attn = m.blocks[0].attn
    assert attn.dropout.p == attn.out_dropout.p == m.blocks[0].dropout.p == 0.1
    assert m.num_parameters() == 5_234_829


def test_paper_presets_use_raw_loss_and_state_and_all_the_data():
    from bagbc.train.config import effective_settings, train_config

    for name in PAPER_PRESETS:
        s = effective_settings(train_config(preset=name))
        assert (s.loss, s.state_input, s.val_fraction, s.task_sampling) == ("raw", "raw", 0.0, "pooled"), name
    s = effective_settings(train_config(preset="cpu-small"))
    assert (s.loss, s.state_input, s.val_fraction, s.task_sampling) == ("standardised", "standardised", 0.1, "balanced")
    assert effective_settings(train_config(preset="cpu-small", val_data=[Path("v")])).val_fraction == 0.0


def test_validation_never_both_from_training_and_apart():
    from bagbc.errors import UserError
    from bagbc.train.config import effective_settings, train_config

    with pytest.raises(UserError, match="--val-data or --val-fraction"):
        effective_settings(train_config(preset="cpu-small", val_data=[Path("v")], val_fraction=0.1))


def test_raw_loss_and_state_leave_the_units_alone_and_survive_saving(tmp_path):
    from bagbc.model.io import load_model, save_model

    m = Ensemble(ModelConfig(**TINY, loss="raw", state_input="raw"))
    m.set_normalization(np.full(10, 3.0), np.full(10, 2.0), np.full(4, 0.5), np.full(4, 0.1), -np.ones(4), np.ones(4))
    assert torch.equal(m.state_mean, torch.zeros(10)) and torch.equal(m.state_std, torch.ones(10))
    assert torch.equal(m.action_mean, torch.zeros(4)) and torch.equal(m.action_std, torch.ones(4))
    assert torch.equal(m.action_low, -torch.ones(4))  # tanh scaled to the env's raw range
    save_model(m, tmp_path / "model", {})
    back, _ = load_model(tmp_path / "model")
    assert (back.cfg.loss, back.cfg.state_input) == ("raw", "raw")
    s = Ensemble(ModelConfig(**TINY))
    s.set_normalization(np.full(10, 3.0), np.full(10, 2.0), np.full(4, 0.5), np.full(4, 0.1), -np.ones(4), np.ones(4))
    assert torch.allclose(s.state_mean, torch.full((10,), 3.0)) and torch.allclose(s.action_std, torch.full((4,), 0.1))


def test_ready_made_grids_are_the_papers_rows_at_the_papers_counts():
    from bagbc.scale.sweep import cells, load_grid

    t3 = load_grid("ensemble-table3")
    rows = [c for _, c in cells(t3)]
    assert [(c["members"], c["bootstrap"], c["feature_diversity"]) for c in rows] == [
        (1, False, False), (3, True, False), (3, True, True), (5, True, False), (5, True, True),
        (10, True, True), (15, True, True), (20, True, True)]
    t2 = load_grid("ensemble-table2")
    rows2 = [c for _, c in cells(t2)]
    assert len(rows2) == 8 and {(c["batch_size"], c["model"]["head_dropout"]) for c in rows2} == {
        (b, d) for b in (128, 256, 512, 1024) for d in (0.0, 0.15)}
    sc = load_grid("superconvergence-table1")
    assert [c["steps"] for _, c in cells(sc)] == [150_000, 25_000, 50_000, 75_000]
    for g in (t2, t3):
        assert g["eval"]["episodes"] == 200 and g["eval"]["split"] == "train" and len(g["eval"]["seeds"]) == 1
    assert sc["eval"]["episodes_per_object"] == 10
    for g in (t2, t3, sc):
        from bagbc.train.config import config_from_dict, effective_settings

        for _, c in cells(g):
            assert effective_settings(config_from_dict(c)).val_fraction == 0.0


def test_grid_exclusions():
    from bagbc.scale.sweep import cells

    grid = {"grid": {"members": [1, 3], "feature_diversity": [False, True]},
            "exclude": [{"members": 1, "feature_diversity": True}]}
    assert [(c["members"], c["feature_diversity"]) for _, c in cells(grid)] == [(1, False), (3, False), (3, True)]


def test_large_has_no_head_dropout_and_info_counts_the_papers_way(capsys):
    from bagbc.model.info import InfoConfig, info, paper_count

    assert preset("large").head_dropout == 0.0
    base = preset("baseline", state_dim=38, action_dim=13, num_groups=3)
    assert paper_count(5_234_829, base)["paper_way"] == 5_234_855
    mt = base.replace(num_tasks=2)
    n = Ensemble(mt).num_parameters()
    assert n == 5_234_829 + 3_072 and paper_count(n, mt)["onehot_in_head"] == 5_238_439  # Table 4
    info(InfoConfig(preset="baseline", tasks=2, points=64))
    out = capsys.readouterr().out
    assert "5,237,901" in out and "5,237,927" in out and "5,238,439" in out and "gap +0" in out


def test_multitask_batches_balanced_or_pooled():
    from bagbc.train.data import TaskStreams

    s = object.__new__(TaskStreams)
    s.datasets, s.train_frames = [None, None], [np.arange(300), np.arange(100)]
    s.task_sampling = "balanced"
    assert s.task_batch_sizes(16) == [8, 8]
    s.task_sampling = "pooled"
    assert s.task_batch_sizes(16) == [12, 4] and s.task_batch_sizes(7) == [5, 2]
    src = Path(__import__("bagbc.train.data", fromlist=["x"]).__file__).read_text()
    assert "balanced sampling, the super-convergence paper" not in src


def test_docs_do_not_credit_the_super_convergence_paper_with_unsourced_numbers():
    guide = (Path(__file__).resolve().parents[1] / "docs" / "training.md").read_text()
    assert "max lr 2e-3, weight decay 0.01: the super-convergence paper's" not in guide
    assert "## Where each setting comes from" in guide and "S names none" in guide


def test_train_with_raw_loss_pooled_tasks_and_separate_validation(pick_small, pull_small, tmp_path):
    import json

    from conftest import TINY_MODEL, run_cli

    run = tmp_path / "run"
    r = run_cli("train", "--data", str(pick_small), "--data", str(pull_small), "--val-data", str(pull_small),
                "--out", str(run), "--preset", "cpu-small", "--batch-size", "8", "--steps", "4", "--log-every", "2",
                "--loss", "raw", "--state-input", "raw", "--task-sampling", "pooled", *TINY_MODEL)
    assert r.returncode == 0, r.stderr
    saved = json.loads((run / "model" / "model.json").read_text())
    assert (saved["model_config"]["loss"], saved["model_config"]["state_input"]) == ("raw", "raw")
    resolved = json.loads((run / "run.json").read_text())["resolved"]
    assert resolved["val_fraction"] == 0.0 and resolved["task_sampling"] == "pooled"
    rows = [json.loads(l) for l in (run / "metrics.jsonl").read_text().splitlines()]
    assert "val_loss" in rows[-1]


def test_train_options_keep_their_names_in_groups_by_concern_and_save_flat():
    import tyro

    from bagbc.given import option_fields
    from bagbc.train.config import TrainConfig, config_dict, config_from_dict

    argv = ["--lr", "0.01", "--members", "3", "--log-every", "7", "--val-data", "v", "--aug.xyz-jitter", "0.1",
            "--seed", "2"]
    cfg = tyro.cli(TrainConfig, args=argv)
    assert (cfg.optim.lr, cfg.ensemble.members, cfg.log.log_every, cfg.inputs.val_data, cfg.aug.xyz_jitter,
            cfg.seed) == (0.01, 3, 7, [Path("v")], 0.1, 2)
    flat = config_dict(cfg)  # run.json's form, which resumption, reuse and sweeps compare
    assert (flat["lr"], flat["members"], flat["log_every"], flat["val_data"], flat["aug"]["xyz_jitter"]) == \
        (0.01, 3, 7, ["v"], 0.1)
    assert not {"optim", "ensemble", "inputs", "log", "distill"} & set(flat)
    assert config_from_dict(flat) == cfg
    assert option_fields(TrainConfig, argv) == {"lr", "members", "log_every", "val_data", "aug.xyz_jitter", "seed"}
