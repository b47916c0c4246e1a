"""bagbc.stats on constructed outcomes with known answers, and against scipy and rliable where they
compute the same thing."""

from __future__ import annotations

import numpy as np
import pytest

from bagbc import stats


def _objects(k: int, per: int) -> list[str]:
    return [f"o{i % k}" for i in range(k * per)]  # balanced: episode i runs object i mod k


def test_wilson_matches_scipy():
    from scipy.stats import binomtest

    for k, n in [(0, 10), (3, 10), (10, 10), (17, 40), (1, 200)]:
        ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        lo, hi = stats.wilson_interval(k, n)
        assert lo == pytest.approx(ci.low, abs=1e-6) and hi == pytest.approx(ci.high, abs=1e-6)
    assert stats.binomial_se(5, 20) == pytest.approx(np.sqrt(0.25 * 0.75 / 20))


def test_object_mean_weighs_every_object_the_same():
    # object a: 1 episode, a success; object b: 9 episodes, none: episodes say 0.1, objects 0.5
    objects = ["a"] + ["b"] * 9
    est = stats.object_mean([[1] + [0] * 9], objects, resamples=2000)
    assert est.value == pytest.approx(0.5)
    assert est.low <= 0.5 <= est.high and est.low == 0.0 and est.high == 1.0  # two objects: 0, 0.5 or 1


def test_paired_difference_of_identical_arms_is_centred_on_zero():
    rng = np.random.default_rng(1)
    objects = _objects(50, 4)
    p = rng.uniform(0, 1, 50)[np.arange(200) % 50]
    a = (rng.uniform(size=(5, 200)) < p).astype(float)
    est = stats.paired_difference(a, a.copy(), objects, resamples=4000, paired_seeds=False)
    assert est.value == 0.0
    assert est.low < 0 < est.high and abs(est.low + est.high) < 0.02  # symmetric about 0
    assert est.high - est.low < 0.16
    same = stats.paired_difference(a, a.copy(), objects, resamples=4000)  # seeds paired: one run each
    assert (same.value, same.low, same.high) == (0.0, 0.0, 0.0)


def test_paired_difference_covers_a_known_shift_and_is_narrower_than_unpaired():
    rng = np.random.default_rng(2)
    k, per, seeds = 50, 4, 5
    objects = _objects(k, per)
    obj = np.arange(k * per) % k
    p = rng.uniform(0.1, 0.7, k)[obj]
    u = rng.uniform(size=(seeds, k * per))  # the same episodes (same draws) for both arms ...
    b = (u < p).astype(float)
    a = (u < p + 0.2).astype(float)  # ... and arm a succeeds 0.2 more often on each of them
    shift = a.mean() - b.mean()
    assert 0.15 < shift < 0.25
    paired = stats.paired_difference(a, b, objects, resamples=4000)
    assert paired.value == pytest.approx(shift)
    assert paired.low <= shift <= paired.high and paired.low > 0
    unpaired = stats.unpaired_difference(a, objects, b, objects, resamples=4000)
    assert unpaired.value == pytest.approx(shift)
    assert (paired.high - paired.low) < 0.8 * (unpaired.high - unpaired.low)  # the objects' spread cancels
    assert "paired" in paired.method and "objects" in paired.method


def test_paired_seeds_are_resampled_once_for_both_arms():
    """Seed s of two arms shares its initialisation and batch order (one training run, for two arms
    of one pool): identical outcomes give exactly 0, and where the seeds' runs differ a lot but the
    arms' difference does not, the interval that resamples the seeds once for both is much narrower
    than the one that resamples them apart; it still covers a known shift."""
    rng = np.random.default_rng(5)
    k, per, seeds = 50, 2, 5
    objects = _objects(k, per)
    obj = np.arange(k * per) % k
    run_skill = np.array([0.1, 0.3, 0.5, 0.7, 0.9])[:, None]  # the training runs differ a lot
    u = rng.uniform(size=(seeds, k * per))
    b = (u < run_skill * rng.uniform(0.5, 1.0, k)[obj]).astype(float)
    same = stats.paired_difference(b, b.copy(), objects)
    assert (same.value, same.low, same.high) == (0.0, 0.0, 0.0)
    a = np.maximum(b, (u < 0.1 + run_skill * rng.uniform(0.5, 1.0, k)[obj]).astype(float))
    shift = a.mean() - b.mean()
    joint = stats.paired_difference(a, b, objects)
    apart = stats.paired_difference(a, b, objects, paired_seeds=False)
    assert joint.value == apart.value == pytest.approx(shift) and joint.low <= shift <= joint.high
    assert joint.high - joint.low < 0.5 * (apart.high - apart.low) and "once for both" in joint.method
    with pytest.raises(ValueError, match="one row per training seed"):
        stats.paired_difference(a[:3], b, objects)


def test_paired_counts_and_mcnemar_against_scipy():
    from scipy.stats import binomtest

    a = np.array([[1, 1, 0, 0, 1, 1, 1, 0]])
    b = np.array([[1, 0, 0, 1, 0, 0, 1, 0]])
    c = stats.paired_counts(a, b)
    assert (c["only_a"], c["only_b"], c["both"], c["neither"], c["pairs"]) == (3, 1, 2, 2, 8)
    assert c["mcnemar_exact_p"] == pytest.approx(binomtest(3, 4, 0.5).pvalue)


def test_probability_of_improvement_matches_rliable():
    rlm = pytest.importorskip("rliable.metrics", reason="the bagbc[stats] extra is not installed (make test installs it)")
    rng = np.random.default_rng(3)
    ra, rb = rng.uniform(size=(5, 20)).round(1), rng.uniform(size=(4, 20)).round(1)  # ties included
    assert stats._poi(ra, rb) == pytest.approx(rlm.probability_of_improvement(ra, rb))
    # through per-object rates from outcomes: a always succeeds, b never -> P = 1
    objects = _objects(10, 2)
    est = stats.probability_of_improvement(np.ones((3, 20)), np.zeros((3, 20)), objects, resamples=200)
    assert est.value == pytest.approx(1.0) and est.low == pytest.approx(1.0)
    same = stats.probability_of_improvement(np.ones((3, 20)), np.ones((3, 20)), objects, resamples=200)
    assert same.value == pytest.approx(0.5)


def test_probability_of_improvement_resamples_objects():
    """Every seed alike, a better than b on half the objects and tied on the rest: P = 0.75, and
    only the objects' resampling can give the interval a width (seeds alone would not move it)."""
    objects = _objects(20, 1)
    a = np.tile((np.arange(20) < 10).astype(float), (4, 1))
    est = stats.probability_of_improvement(a, np.zeros((4, 20)), objects, resamples=500)
    assert est.value == pytest.approx(0.75)
    assert est.low < 0.70 and est.high > 0.80 and est.low <= 0.75 <= est.high


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="one object per episode"):
        stats.object_mean([[1, 0, 1]], ["a", "b"])


def test_mean_of_rates_matches_resampling_the_episodes_themselves():
    """The score's interval (each rate's seeds, then its episodes, resampled) equals resampling the
    constructed 0/1 episodes directly, and is the mean of the parts' means."""
    rng = np.random.default_rng(3)
    outcomes = [(rng.random((3, 40)) < p).astype(float) for p in ((0.7, 0.6, 0.8), (0.3, 0.2, 0.25))
                for p in [np.array(p)[:, None]]]
    parts = [(x.mean(axis=1), 40) for x in outcomes]
    est = stats.mean_of_rates(parts, resamples=20_000, seed=1)
    assert est.value == pytest.approx(np.mean([x.mean() for x in outcomes]))
    direct = np.zeros(20_000)
    for x in outcomes:  # seeds drawn, then each drawn seed's episodes drawn
        seeds = rng.integers(0, 3, size=(20_000, 3))
        eps = rng.integers(0, 40, size=(20_000, 3, 40))
        direct += x[seeds[:, :, None], eps].mean(axis=(1, 2))
    lo, hi = np.percentile(direct / len(outcomes), [2.5, 97.5])
    assert est.low == pytest.approx(lo, abs=0.01) and est.high == pytest.approx(hi, abs=0.01)
    assert stats.mean_of_rates([([1.0, 1.0], 40), ([0.0], 10)]).as_dict()["ci95"] == [0.5, 0.5]
    with pytest.raises(ValueError, match="one rate in"):
        stats.mean_of_rates([([1.2], 40)])
    with pytest.raises(ValueError, match="one per seed"):
        stats.mean_of_rates([([0.5, 0.5], [40, 40, 40])])


def test_mean_of_rates_resamples_each_seed_over_its_own_episodes():
    """Seeds evaluated on different episode counts (runs of a report): each drawn seed's rate is
    resampled over its own episodes, as resampling its constructed 0/1 episodes directly; one count
    given per seed, all equal, is the scalar count's computation."""
    rng = np.random.default_rng(4)
    counts = [12, 40, 200]
    seeds = [(rng.random(n) < p).astype(float) for n, p in zip(counts, (0.3, 0.6, 0.5))]
    est = stats.mean_of_rates([([x.mean() for x in seeds], counts)], resamples=20_000, seed=2)
    boot = np.stack([x[rng.integers(0, len(x), size=(20_000, 3, len(x)))].mean(axis=2) for x in seeds])
    pick = rng.integers(0, 3, size=(20_000, 3))
    direct = boot[pick, np.arange(20_000)[:, None], np.arange(3)[None, :]].mean(axis=1)
    lo, hi = np.percentile(direct, [2.5, 97.5])
    assert est.low == pytest.approx(lo, abs=0.01) and est.high == pytest.approx(hi, abs=0.01)
    same = [([0.7, 0.6, 0.8], 40), ([0.3, 0.2], 25)]
    assert stats.mean_of_rates(same, seed=5).as_dict() == stats.mean_of_rates(
        [(r, [n] * len(r)) for r, n in same], seed=5).as_dict()


def test_auroc_over_objects_is_the_auroc_of_the_drawn_objects_episodes():
    """Each resample's AUROC is the plain AUROC of the drawn objects' episodes (an object drawn twice
    counted twice), as a loop over the same draws computes it; a difference of a warning with itself
    is exactly 0; a real signal's interval stays above 0.5."""
    rng = np.random.default_rng(6)
    objects = np.repeat([f"o{k}" for k in range(12)], 5)
    failed = rng.random(60) < 0.4
    scores = np.round(rng.random(60) + 0.6 * failed, 1)  # ties on purpose
    est = stats.auroc_over_objects([(scores, failed, objects)], resamples=300, seed=3)
    assert est.value == stats.auroc(scores, failed)
    draws = np.random.default_rng(3).integers(0, 12, size=(300, 12))  # into the objects' sorted names
    names, loop = sorted(set(objects)), []
    for d in draws:
        idx = np.concatenate([np.flatnonzero(objects == names[k]) for k in d])
        a = stats.auroc(scores[idx], failed[idx])
        if a is not None:
            loop.append(a)
    lo, hi = np.percentile(loop, [2.5, 97.5])
    assert est.low == pytest.approx(lo) and est.high == pytest.approx(hi) and 0.5 < est.low
    same = stats.auroc_over_objects([(scores, failed, objects), (scores, failed, objects)], resamples=300)
    assert (same.value, same.low, same.high) == (0.0, 0.0, 0.0) and "difference" in same.method
    assert stats.auroc_over_objects([(scores, np.zeros(60, bool), objects)]) is None  # no failure: undefined


def test_auroc_within_objects_ignores_a_score_that_only_ranks_objects():
    """A score that is each object's difficulty (hard objects fail more and score higher) looks
    like a warning when pooled but scores exactly 0.5 within objects; a score that ranks each
    object's own failures first scores 1 within objects; per object the pairs are counted as the
    plain AUROC of that object's episodes counts them."""
    rng = np.random.default_rng(7)
    objects = np.repeat([f"o{k}" for k in range(20)], 6)
    hard = np.repeat(np.linspace(0.1, 0.9, 20), 6)
    failed = rng.random(120) < hard
    pooled = stats.auroc(hard, failed)
    within = stats.auroc_within_objects(hard, failed, objects, resamples=300)
    assert pooled > 0.65 and within.value == 0.5 and (within.low, within.high) == (0.5, 0.5)
    sharp = stats.auroc_within_objects(failed + 0.1 * hard, failed, objects, resamples=300)
    assert sharp.value == 1.0 and "within-object" in sharp.method
    noisy = rng.random(120)
    both = [k for k in range(20) if 0 < failed[objects == f"o{k}"].sum() < 6]
    pairs = [failed[objects == f"o{k}"].sum() * (6 - failed[objects == f"o{k}"].sum()) for k in both]
    per = [stats.auroc(noisy[objects == f"o{k}"], failed[objects == f"o{k}"]) for k in both]
    assert stats.auroc_within_objects(noisy, failed, objects).value == pytest.approx(np.dot(per, pairs) / sum(pairs))
    assert stats.auroc_within_objects(noisy, np.zeros(120, bool), objects) is None
