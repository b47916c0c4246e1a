"""The learner and the ensemble (issue 3)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bagbc.model import Ensemble, ModelConfig, preset
from bagbc.model.ensemble import diversity_basis

TINY = dict(state_dim=10, action_dim=4, num_groups=3, pn_hidden=32, embed_dim=32, heads=2, head_dim=8,
            mlp_dim=64, blocks=2, head_hidden=32)


def _inputs(M, B, P, S=10, C=3, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    xyz = torch.randn(M, B, P, 3, generator=g, dtype=dtype)
    rgb = torch.randint(0, 256, (M, B, P, 3), generator=g, dtype=torch.uint8)
    group = torch.randint(0, C + 1, (M, B, P), generator=g, dtype=torch.uint8)
    specials = [
        lambda: group[0, 0].fill_(0),  # one mask holds every point (the others empty)
        lambda: group[0, 1].fill_(C),  # background only
        lambda: group[:, 2, : P // 3].fill_(255),  # padding
        lambda: group[:, 3].masked_fill_(group[:, 3] == 1, 2),  # mask 1 empty
        lambda: group[-1, 4].fill_(255),  # nothing at all
    ]
    for b, special in enumerate(specials[:B]):
        special()
    state = torch.randn(M, B, S, generator=g, dtype=dtype)
    return xyz, rgb, group, state


def test_baseline_parameter_count():
    # ManiSkill-Learn's PointNet+Transformer with state 38, action 13, 3 masks
    assert Ensemble(preset("baseline", state_dim=38, action_dim=13, num_groups=3)).num_parameters() == 5_234_829


def test_presets_differ_as_documented():
    base = preset("baseline")
    assert preset("robust").head_dropout == 0.15 and preset("robust").replace(head_dropout=0.0) == base
    large = Ensemble(preset("large", state_dim=38, action_dim=13, num_groups=3)).num_parameters()
    assert 14e6 < large < 16e6  # the super-convergence paper Table 4 quotes 15.1M
    assert Ensemble(preset("small", state_dim=38, action_dim=13, num_groups=3)).num_parameters() < 500_000
    with pytest.raises(Exception, match="unknown model preset"):
        preset("huge")


def test_efficient_form_equals_masked_all_points_form():
    m = Ensemble(ModelConfig(**TINY, members=3, feature_diversity=True)).double().eval()
    inp = _inputs(3, 5, 40)
    a = m(*inp, form="efficient")
    b = m(*inp, form="masked")
    assert torch.isfinite(a).all()
    torch.testing.assert_close(a, b, atol=1e-5, rtol=0)
    ga = torch.autograd.grad(m(*inp, form="efficient").sum(), list(m.parameters()))
    gb = torch.autograd.grad(m(*inp, form="masked").sum(), list(m.parameters()))
    for x, y in zip(ga, gb):
        torch.testing.assert_close(x, y, atol=1e-5, rtol=0)


def test_float32_paper_dims_agree():
    m = Ensemble(preset("baseline", state_dim=38, action_dim=13, num_groups=3)).eval()
    xyz, rgb, group, state = _inputs(1, 3, 1200, S=38, dtype=torch.float32)
    torch.testing.assert_close(m(xyz, rgb, group, state), m(xyz, rgb, group, state, form="masked"), atol=1e-4, rtol=1e-4)


def test_stacked_forward_equals_each_member_alone():
    ens = Ensemble(ModelConfig(**TINY, members=4, feature_diversity=True, seed=3)).double().eval()
    xyz, rgb, group, state = _inputs(4, 5, 30)  # a different batch per member
    out = ens(xyz, rgb, group, state)
    for j in range(4):
        alone = ens.member(j)
        assert alone.cfg.members == 1
        torch.testing.assert_close(alone(xyz[j : j + 1], rgb[j : j + 1], group[j : j + 1], state[j : j + 1])[0], out[j],
                                   atol=1e-12, rtol=0)
    # member j is the same network whatever the ensemble size
    ens2 = Ensemble(ModelConfig(**TINY, members=2, feature_diversity=True, seed=3)).double().eval()
    torch.testing.assert_close(ens2(xyz[:2], rgb[:2], group[:2], state[:2]), out[:2], atol=1e-12, rtol=0)


def test_members_export_and_assemble():
    ens = Ensemble(ModelConfig(**TINY, members=3, feature_diversity=True)).eval()
    back = Ensemble.assemble([ens.member(2), ens.member(0), ens.member(1)])
    xyz, rgb, group, state = _inputs(1, 4, 20, dtype=torch.float32)
    torch.testing.assert_close(back(xyz[0], rgb[0], group[0], state[0])[0], ens(xyz[0], rgb[0], group[0], state[0])[2])
    with pytest.raises(ValueError):
        Ensemble.assemble([ens.member(0), Ensemble(ModelConfig(**{**TINY, "blocks": 1}))])


def test_feature_diversity_bases():
    ens = Ensemble(ModelConfig(**TINY, members=3, feature_diversity=True, seed=5))
    B = ens.basis
    eye = torch.eye(B.shape[1])
    for j in range(3):
        torch.testing.assert_close(B[j].T @ B[j], eye, atol=1e-5, rtol=0)  # orthogonal
    assert not torch.allclose(B[0], B[1], atol=1e-3)  # distinct per member
    torch.testing.assert_close(diversity_basis(32, 5, 1), B[1])  # reproducible from the seed
    assert "basis" in dict(ens.named_buffers()) and "basis" not in dict(ens.named_parameters())  # never trained
    off = Ensemble(ModelConfig(**TINY, members=2))
    assert torch.equal(off.basis[1], torch.eye(32))
    # the projection changes what the head sees
    on_out = ens.eval().features_to_action(torch.ones(3, 1, 32))
    assert not torch.allclose(on_out[0], on_out[1])


def test_act_returns_mean_members_and_spread():
    ens = Ensemble(ModelConfig(**TINY, members=5, feature_diversity=True)).eval()
    ens.set_normalization(np.zeros(10), np.ones(10), np.full(4, 0.5), np.full(4, 2.0), -np.ones(4) * 3, np.ones(4) * 3)
    xyz, rgb, group, state = _inputs(1, 2, 25, dtype=torch.float32)
    out = ens.act(xyz[0], rgb[0], group[0], state[0])  # one observation batch shared by all members
    assert out["members"].shape == (5, 2, 4) and out["action"].shape == (2, 4)
    torch.testing.assert_close(out["action"], out["members"].mean(0))
    torch.testing.assert_close(out["spread"], out["members"].std(0, unbiased=False))
    assert (out["spread"] > 0).all()
    assert (out["members"] >= -3).all() and (out["members"] <= 3).all()  # tanh scaled to the action range


def test_an_action_that_barely_varies_is_scaled_by_a_floor_of_its_range():
    from bagbc.model.base import ACTION_STD_FLOOR

    m = Ensemble(ModelConfig(**TINY, members=1))
    # an arm held still (std 1e-4, as the mobile robot's idle arm), a closed gripper (std 0), two moving joints
    m.set_normalization(np.zeros(10), np.ones(10), np.zeros(4), [1e-4, 0.0, 0.3, 0.02], -np.ones(4), np.ones(4))
    torch.testing.assert_close(m.action_std, torch.tensor([2 * ACTION_STD_FLOOR, 1.0, 0.3, 0.02]))
    # an error of 0.01 on the still arm weighs as one standard deviation, not 100 of them
    assert float(m.normalize_action(torch.tensor([0.01, 0.0, 0.0, 0.0]))[0]) == pytest.approx(1.0)
    wide = Ensemble(ModelConfig(**TINY, members=1))  # the floor follows the range
    wide.set_normalization(np.zeros(10), np.ones(10), np.zeros(4), [1e-4, 0.0, 0.3, 0.02], -np.ones(4) * 3, np.ones(4) * 3)
    assert float(wide.action_std[0]) == pytest.approx(6 * ACTION_STD_FLOOR)


def test_multitask_one_hot_changes_the_output():
    m = Ensemble(ModelConfig(**TINY, num_tasks=2)).eval()
    assert m.cfg.state_in == 12
    xyz, rgb, group, state = _inputs(1, 2, 25, dtype=torch.float32)
    a = m(xyz, rgb, group, state, task=torch.zeros(1, 2, dtype=torch.long))
    b = m(xyz, rgb, group, state, task=torch.ones(1, 2, dtype=torch.long))
    assert not torch.allclose(a, b)
    with pytest.raises(ValueError):
        m(xyz, rgb, group, state)


def test_info_cli():
    from conftest import run_cli

    r = run_cli("info", "--preset", "baseline", "--state-dim", "38", "--action-dim", "13", "--groups", "3")
    assert r.returncode == 0, r.stderr
    assert "5,234,829" in r.stdout and "FLOPs per sample" in r.stdout


def test_shared_input_path_equals_per_member_path():
    # one observation batch for all members (inference) runs the members batched per group
    m = Ensemble(ModelConfig(**TINY, members=4, feature_diversity=True)).double().eval()
    xyz, rgb, group, state = _inputs(1, 5, 30)
    shared = m(xyz[0], rgb[0], group[0], state[0])
    per_member = m(*(t.expand(4, *t.shape[1:]) for t in (xyz, rgb, group, state)))
    masked = m(xyz[0], rgb[0], group[0], state[0], form="masked")
    torch.testing.assert_close(shared, per_member, atol=1e-12, rtol=0)
    torch.testing.assert_close(shared, masked, atol=1e-10, rtol=0)


def test_dropout_spread_samples_masks_reproducibly_and_leaves_the_action_alone():
    m = Ensemble(ModelConfig(**TINY, members=1, dropout=0.2)).eval()
    m.set_normalization(np.zeros(10), np.ones(10), np.zeros(4), np.full(4, 2.0), -np.ones(4) * 3, np.ones(4) * 3)
    xyz, rgb, group, state = _inputs(1, 3, 25, dtype=torch.float32)
    before = m.act(xyz[0], rgb[0], group[0], state[0])["action"]
    a = m.dropout_spread(xyz[0], rgb[0], group[0], state[0], samples=4, step=7)
    assert a.shape == (3, 4) and (a > 0).all()
    torch.testing.assert_close(a, m.dropout_spread(xyz[0], rgb[0], group[0], state[0], samples=4, step=7))
    assert not torch.allclose(a, m.dropout_spread(xyz[0], rgb[0], group[0], state[0], samples=4, step=8))
    assert not any(x.training for x in m.modules())  # dropout is off again
    torch.testing.assert_close(m.act(xyz[0], rgb[0], group[0], state[0])["action"], before)
    with pytest.raises(ValueError, match="dropout"):
        Ensemble(ModelConfig(**{**TINY, "dropout": 0.0}, members=1)).dropout_spread(
            xyz[0], rgb[0], group[0], state[0], samples=4)
