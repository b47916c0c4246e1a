"""The baseline's seg-aware downsampling quotas, on synthetic clouds whose answer is known."""

import pytest
import torch

from bagbc.sim.groups import DROP
from bagbc.sim.observe import downsample


def _cloud(counts: dict[int, int]) -> torch.Tensor:
    code = torch.cat([torch.full((n,), c, dtype=torch.long) for c, n in counts.items()])
    return code[torch.randperm(len(code), generator=torch.Generator().manual_seed(0))].unsqueeze(0)


def _kept(code, idx, valid):
    chosen = code[0][idx[0][valid[0]]]
    return {int(c): int((chosen == c).sum()) for c in chosen.unique()}, int(valid.sum())


def test_small_groups_kept_whole_and_masked_topped_up():
    # 3 masks: 20 points, 3000 points, 0 points; background 5000; dropped 4000
    code = _cloud({0: 20, 1: 3000, 3: 5000, DROP: 4000})
    idx, valid = downsample(code, 3, 1200, 50, 800, torch.Generator().manual_seed(1))
    kept, n = _kept(code, idx, valid)
    assert n == 1200
    assert kept[0] == 20  # a small mask keeps all its points
    assert kept[0] + kept[1] == 800  # masked points topped up to 800
    assert kept[3] == 400  # background fills the rest
    assert DROP not in kept
    assert len(set(idx[0][valid[0]].tolist())) == 1200  # no point twice


def test_quota_guarantees_every_mask_its_share():
    code = _cloud({0: 10000, 1: 60, 2: 10000, 3: 10000})
    idx, valid = downsample(code, 3, 1200, 50, 800, torch.Generator().manual_seed(2))
    kept, _ = _kept(code, idx, valid)
    assert kept[1] >= 50
    assert kept[0] + kept[1] + kept[2] == 800


def test_short_background_is_filled_with_masked_then_padded():
    code = _cloud({0: 700, 1: 200, 3: 100})
    idx, valid = downsample(code, 3, 1200, 50, 800, torch.Generator().manual_seed(3))
    kept, n = _kept(code, idx, valid)
    assert kept == {0: 700, 1: 200, 3: 100}  # everything there is, then padding
    assert n == 1000
    assert not valid[0, 1000:].any()


def test_fewer_points_than_budget():
    code = _cloud({0: 5, 1: 7})
    idx, valid = downsample(code, 1, 64, 50, 40)
    assert idx.shape == (1, 64) and int(valid.sum()) == 12


def test_batched_rows_are_independent_and_seeded():
    code = torch.cat([_cloud({0: 300, 1: 3000}), _cloud({0: 3290, 1: 10})])
    a = downsample(code, 1, 256, 50, 170, torch.Generator().manual_seed(5))
    b = downsample(code, 1, 256, 50, 170, torch.Generator().manual_seed(5))
    assert torch.equal(a[0], b[0])
    chosen1 = code[1][a[0][1][a[1][1]]]
    assert int((chosen1 == 1).sum()) == 10 and int(a[1][1].sum()) == 256


@pytest.mark.parametrize("counts, args", [
    ({0: 20, 1: 3000, 3: 5000, DROP: 4000}, (3, 1200, 50, 800)),  # masks topped up, background fills
    ({0: 700, 1: 200, 3: 100}, (3, 1200, 50, 800)),  # short background: masked fill in, then padding
    ({0: 100, 1: 100, 2: 100, 3: 500}, (3, 64, 50, 40)),  # quotas beyond the budget
    ({0: 5, 1: 7}, (1, 64, 50, 40)),  # fewer points than the budget
    ({0: 90, 1: 10}, (1, 80, 50, 60)),  # 70 of the mask's 90 points, only 46 positions among them
])
def test_fps_takes_the_random_choices_counts(counts, args):
    """Issue 14: FPS fills the tiers with as many points as the random choice, every mask its
    quota, never a point twice, even where half the cloud sits at one position."""
    code = _cloud(counts)
    xyz = torch.rand(1, code.shape[1], 3, generator=torch.Generator().manual_seed(4))
    xyz[0, ::2] = xyz[0, 0]
    masks, points, per_group, _ = args
    r_idx, r_valid = downsample(code, *args, torch.Generator().manual_seed(1))
    f_idx, f_valid = downsample(code, *args, torch.Generator().manual_seed(1), sampling="fps", xyz=xyz)
    (kept_r, n_r), (kept_f, n_f) = _kept(code, r_idx, r_valid), _kept(code, f_idx, f_valid)
    assert n_f == n_r and len(set(f_idx[0][f_valid[0]].tolist())) == n_f
    assert sum(kept_f.get(c, 0) for c in range(masks)) == sum(kept_r.get(c, 0) for c in range(masks))
    assert kept_f.get(masks, 0) == kept_r.get(masks, 0)  # background
    if sum(min(n, per_group) for c, n in counts.items() if c < masks) <= points:
        for c, n in counts.items():
            if c < masks:
                assert kept_f.get(c, 0) >= min(n, per_group)


def test_one_frame_takes_the_same_points_in_the_same_order_as_the_batch_sort():
    """downsample's one-frame path (no full sort, what a policy acts through) against the batch sort
    (what conversion takes), on draws without ties: the same points in the same order."""
    from bagbc.sim.observe import _choose_one, _choose_rows, downsample

    for t in range(200):
        g = torch.Generator().manual_seed(t)
        n = int(torch.randint(1, 4000, (1,), generator=g))
        groups = int(torch.randint(1, 5, (1,), generator=g))
        code = torch.randint(0, groups + 2, (1, n), generator=g)
        points = int(torch.randint(1, 1300, (1,), generator=g))
        per_group = int(torch.randint(0, 120, (1,), generator=g))
        masked = int(torch.randint(0, points + 1, (1,), generator=g))
        u = (torch.randperm(n, generator=g).float() / (1 << 24))[None]  # distinct draws, as rand's 24 bits
        key = (u[0] * (1 << 24)).long() * n + torch.arange(n)
        rows = _choose_rows(code, u, groups, points, per_group, masked)
        one = _choose_one(code[0], key, groups, points, per_group, masked)
        assert torch.equal(rows[0], one[0]) and torch.equal(rows[1], one[1]), t
    # through downsample: the same generator gives the same choice either way, ties aside
    code = torch.randint(0, 5, (1, 3000), generator=torch.Generator().manual_seed(0))
    a = downsample(code, 3, 512, 50, 341, torch.Generator().manual_seed(1))
    b = downsample(code, 3, 512, 50, 341, torch.Generator().manual_seed(1), one_frame=True)
    assert torch.equal(a[1], b[1]) and set(a[0][a[1]].tolist()) == set(b[0][b[1]].tolist())
