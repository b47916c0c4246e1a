"""Every interval bagbc reports: binomial, Wilson, and bootstraps over objects and training seeds.

The unit of generalisation is the object, so a split's success is the mean over its objects of
each object's success rate, and intervals resample objects. A comparison of two policies uses the
same episodes for both (balanced evaluation: episode i of a split runs object i mod K, its start
from the episode seed), so the difference is taken per object and the objects are resampled once
for both arms (*paired*); training seed s of every arm draws the same initialisation, batch order
and augmentation (:mod:`bagbc.streams`), so its two runs are paired too and are resampled once for
both. Outcome arrays are (seeds, episodes) of 0/1, with one object label per episode.

References: Wilson (1927), "Probable inference, the law of succession, and statistical
inference"; Efron & Tibshirani (1993), *An Introduction to the Bootstrap*, ch. 13 (percentile
intervals); McNemar (1947) for paired counts; Agarwal et al. (2021), "Deep Reinforcement Learning
at the Edge of the Statistical Precipice" (probability of improvement; the
definition of their library, rliable, which the tests check this module against).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Bootstrap resamples: the percentile interval's ends move by < 0.005 between runs at 10,000.
BOOTSTRAP_RESAMPLES = 10_000


def binomial_se(successes: int, n: int) -> float:
    """Standard error of a success rate over n independent episodes: sqrt(p (1 - p) / n)."""
    if n == 0:
        return float("nan")
    p = successes / n
    return math.sqrt(p * (1 - p) / n)


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval (95% by default) of a success rate: unlike p +- 1.96 s.e. it stays
    inside [0, 1] and is not empty at 0 or n successes."""
    if n == 0:
        return float("nan"), float("nan")
    p = successes / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


def _check(outcomes, objects) -> tuple[np.ndarray, np.ndarray, list]:
    x = np.asarray(outcomes, dtype=float)
    if x.ndim == 1:
        x = x[None]
    if x.ndim != 2 or x.shape[1] != len(objects):
        raise ValueError(f"outcomes must be (seeds, episodes) with one object per episode; got {x.shape} "
                         f"for {len(objects)} objects")
    names = sorted(set(objects))
    index = {o: i for i, o in enumerate(names)}
    return x, np.array([index[o] for o in objects]), names


def per_object(outcomes, objects) -> tuple[np.ndarray, list]:
    """(seeds, objects) success rates, and the object names in column order."""
    x, obj, names = _check(outcomes, objects)
    rates = np.stack([x[:, obj == k].mean(axis=1) for k in range(len(names))], axis=1)
    return rates, names


@dataclass(frozen=True)
class Estimate:
    """A figure with its 95% interval and how it was computed."""

    value: float
    low: float
    high: float
    method: str

    def text(self, digits: int = 2) -> str:
        return f"{self.value:+.{digits}f} [{self.low:+.{digits}f}, {self.high:+.{digits}f}]"

    def as_dict(self) -> dict:
        return {"value": self.value, "ci95": [self.low, self.high], "method": self.method}


def _percentile(boot: np.ndarray, value: float, method: str) -> Estimate:
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return Estimate(float(value), float(lo), float(hi), method)


def _counts(rng, n: int, resamples: int) -> np.ndarray:
    """(resamples, n): how often each of n units is drawn in each resample of n with replacement."""
    draws = rng.integers(0, n, size=(resamples, n))
    out = np.zeros((resamples, n))
    np.add.at(out, (np.arange(resamples)[:, None], draws), 1.0)
    return out


def _resampled_means(rates: np.ndarray, seed_w: np.ndarray, object_w: np.ndarray) -> np.ndarray:
    """Each resample's mean of ``rates`` (seeds, objects) over its drawn seeds and objects."""
    s, k = rates.shape
    return np.einsum("rs,sk,rk->r", seed_w, rates, object_w) / (s * k)


def object_mean(outcomes, objects, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = 0) -> Estimate:
    """A split's success: the mean over objects (and training seeds) of each object's success rate,
    with a bootstrap that resamples objects, then seeds."""
    rates, _ = per_object(outcomes, objects)
    rng = np.random.default_rng(seed)
    ow = _counts(rng, rates.shape[1], resamples)
    sw = _counts(rng, rates.shape[0], resamples)
    return _percentile(_resampled_means(rates, sw, ow), rates.mean(),
                       "bootstrap over objects, then training seeds (percentile, 95%)")


def _auroc_parts(scores, labels) -> tuple[np.ndarray, np.ndarray]:
    """(episodes, distinct scores) one-hot matrices of the positives and the negatives."""
    s = np.asarray(scores, dtype=np.float64)
    y = np.asarray(labels).astype(bool)
    if s.shape != y.shape or s.ndim != 1:
        raise ValueError("scores and labels must be 1-D and of one length")
    _, which = np.unique(s, return_inverse=True)
    onehot = np.zeros((len(s), int(which.max()) + 1 if len(s) else 0))
    onehot[np.arange(len(s)), which] = 1.0
    return onehot * y[:, None], onehot * ~y[:, None]


def _weighted_auroc(w: np.ndarray, pos: np.ndarray, neg: np.ndarray) -> np.ndarray:
    """Per row of episode weights ``w`` (rows, episodes): the AUROC with each episode counted its
    weight's times, ties one half (NaN where a class has no weight)."""
    p, n = w @ pos, w @ neg
    below = np.cumsum(n, axis=1) - n
    den = p.sum(axis=1) * n.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, (p * (below + 0.5 * n)).sum(axis=1) / np.where(den > 0, den, 1), np.nan)


def auroc(scores, labels) -> float | None:
    """AUROC of ``scores`` for the binary ``labels`` (1/True: positive): the probability that a
    positive scores higher than a negative, ties one half (the Mann-Whitney U statistic over
    n_positive x n_negative). None when one class is absent (undefined)."""
    pos, neg = _auroc_parts(scores, labels)
    if not pos.any() or not neg.any():
        return None
    return float(_weighted_auroc(np.ones((1, len(pos))), pos, neg)[0])


def auroc_over_objects(parts, resamples: int = 2000, seed: int = 0) -> Estimate | None:
    """The AUROC of ``parts`` = [(scores, labels, objects)], one part, or the difference of two
    parts' AUROCs (the first minus the second; e.g. two warnings on the same episodes), each episode
    with its object's label, with a bootstrap that draws the objects with replacement, once for
    both parts, each drawn object bringing all its episodes (percentile, 95%). None when a part's
    AUROC is undefined."""
    if len(parts) not in (1, 2):
        raise ValueError("auroc_over_objects: one part, or two to compare")
    names = sorted({str(o) for _, _, objects in parts for o in objects})
    where = {o: i for i, o in enumerate(names)}
    values = [auroc(s, y) for s, y, _ in parts]
    if None in values:
        return None
    counts = _counts(np.random.default_rng(seed), len(names), resamples)
    boot = []
    for s, y, objects in parts:
        if len(objects) != len(s):
            raise ValueError("auroc_over_objects: one object label per episode")
        pos, neg = _auroc_parts(s, y)
        boot.append(_weighted_auroc(counts[:, [where[str(o)] for o in objects]], pos, neg))
    diff = boot[0] - boot[1] if len(boot) == 2 else boot[0]
    value = values[0] - values[1] if len(values) == 2 else values[0]
    what = "difference of AUROCs, " if len(parts) == 2 else ""
    return _percentile(diff[~np.isnan(diff)], value,
                       f"{what}bootstrap over objects, each with all its episodes (percentile, 95%)")


def auroc_within_objects(scores, labels, objects, resamples: int = 2000, seed: int = 0) -> Estimate | None:
    """The AUROC over pairs of episodes of one object only (a positive and a negative of the same
    object, ties one half), pooled over objects by their pair counts: a score that only tells hard
    objects from easy ones gets 0.5 here, while the pooled :func:`auroc` rewards it. Bootstrap over
    objects, each with all its pairs (percentile, 95%); None where no object has both classes."""
    s, y, o = np.asarray(scores, dtype=np.float64), np.asarray(labels).astype(bool), np.asarray(objects, dtype=str)
    if not (s.shape == y.shape == o.shape) or s.ndim != 1:
        raise ValueError("auroc_within_objects: one score, label and object per episode")
    u, n = [], []
    for name in np.unique(o):
        sp, sn = s[(o == name) & y], s[(o == name) & ~y]
        if len(sp) and len(sn):
            d = sp[:, None] - sn[None, :]
            u.append((d > 0).sum() + 0.5 * (d == 0).sum())
            n.append(d.size)
    if not n:
        return None
    u, n = np.array(u, dtype=np.float64), np.array(n, dtype=np.float64)
    counts = _counts(np.random.default_rng(seed), len(n), resamples)
    return _percentile((counts @ u) / (counts @ n), float(u.sum() / n.sum()),
                       f"within-object AUROC over {len(n)} objects with both outcomes, bootstrap over them (percentile, 95%)")


def paired_difference(a, b, objects, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = 0,
                      paired_seeds: bool = True) -> Estimate:
    """mean over objects of (success of a - success of b) on the same episodes: objects resampled
    once for both arms (the pairing), and row i of both arms, one training seed, resampled once for
    both as well (``paired_seeds``): a seed's runs share their initialisation, batch order and
    augmentation whatever the pool (:mod:`bagbc.streams`), so its two runs are not independent draws;
    ``paired_seeds=False`` resamples each arm's seeds apart (for arms whose seeds do not correspond)."""
    ra, _ = per_object(a, objects)
    rb, _ = per_object(b, objects)
    if paired_seeds and ra.shape[0] != rb.shape[0]:
        raise ValueError("paired_difference: paired seeds need one row per training seed in both arms")
    rng = np.random.default_rng(seed)
    ow = _counts(rng, ra.shape[1], resamples)
    sa = _counts(rng, ra.shape[0], resamples)
    sb = sa if paired_seeds else _counts(rng, rb.shape[0], resamples)
    boot = _resampled_means(ra, sa, ow) - _resampled_means(rb, sb, ow)
    return _percentile(boot, ra.mean() - rb.mean(),
                       "paired bootstrap: objects and training seeds resampled once for both arms (percentile, 95%)"
                       if paired_seeds else "paired bootstrap: objects resampled for both arms, then each arm's "
                       "training seeds apart (percentile, 95%)")


def unpaired_difference(a, objects_a, b, objects_b, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = 0) -> Estimate:
    """The difference of two object means resampled independently (for arms that did not see the
    same episodes; wider than :func:`paired_difference` when the arms' outcomes correlate)."""
    ra, _ = per_object(a, objects_a)
    rb, _ = per_object(b, objects_b)
    rng = np.random.default_rng(seed)

    def boot(r):
        return _resampled_means(r, _counts(rng, r.shape[0], resamples), _counts(rng, r.shape[1], resamples))

    return _percentile(boot(ra) - boot(rb), ra.mean() - rb.mean(),
                       "unpaired bootstrap: objects and seeds resampled apart for each arm (percentile, 95%)")


def paired_counts(a, b) -> dict:
    """McNemar's paired counts over (seed, episode) pairs, seeds paired in the order given: episodes
    only a succeeded on, only b, and the exact two-sided binomial p-value of the discordant ones."""
    from scipy.stats import binomtest

    xa, xb = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    if xa.ndim == 1:
        xa, xb = xa[None], xb[None]
    n = min(len(xa), len(xb))
    xa, xb = xa[:n], xb[:n]
    only_a, only_b = int((xa & ~xb).sum()), int((~xa & xb).sum())
    d = only_a + only_b
    p = float(binomtest(only_a, d, 0.5).pvalue) if d else 1.0
    return {"pairs": int(xa.size), "only_a": only_a, "only_b": only_b, "both": int((xa & xb).sum()),
            "neither": int((~xa & ~xb).sum()), "mcnemar_exact_p": p}


def probability_of_improvement(a, b, objects, resamples: int = 2_000, seed: int = 0) -> Estimate:
    """P(a > b): for each object, the chance that a random training seed of a beats one of b on it
    (ties count half: the Mann-Whitney U statistic over seeds), averaged over objects: the
    definition of rliable's ``probability_of_improvement`` (Agarwal et al., 2021; tests/test_stats.py
    checks the two agree). Its interval resamples the objects (once for both arms) and each arm's
    training seeds as whole runs: the statistic compares a random seed of one arm with a random
    seed of the other, so two identical arms still get an interval around 0.5, not a point."""
    ra, _ = per_object(a, objects)
    rb, _ = per_object(b, objects)
    value = _poi(ra, rb)
    rng = np.random.default_rng(seed)
    boot = np.empty(resamples)
    for i in range(resamples):
        cols = rng.integers(0, ra.shape[1], size=ra.shape[1])
        ia, ib = rng.integers(0, ra.shape[0], size=ra.shape[0]), rng.integers(0, rb.shape[0], size=rb.shape[0])
        boot[i] = _poi(ra[np.ix_(ia, cols)], rb[np.ix_(ib, cols)])
    return _percentile(boot, value, "probability of improvement, bootstrap over objects, then each arm's seeds")


def _poi(ra: np.ndarray, rb: np.ndarray) -> float:
    """Mean over objects of P(a_seed > b_seed) + 0.5 P(tie)."""
    gt = (ra[:, None, :] > rb[None, :, :]).mean(axis=(0, 1))
    eq = (ra[:, None, :] == rb[None, :, :]).mean(axis=(0, 1))
    return float((gt + 0.5 * eq).mean())


def mean_of_rates(parts, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = 0) -> Estimate:
    """The mean of several independent success rates (the challenge's score: train and test success
    of each task), each given as its training seeds' rates and the episodes behind each rate:
    ``parts`` = [(per-seed rates, episodes per seed), ...], the episodes one count for every seed
    or one count per seed. Each part is resampled on its own, its seeds and then its episodes (an
    episode resample of a seed's rate p over n episodes is a Binomial(n, p) / n draw), and each
    resample's figure is the mean of the parts' means."""
    rng = np.random.default_rng(seed)
    if not parts:
        raise ValueError("mean_of_rates: no rates")
    boot, value = np.zeros(resamples), 0.0
    for rates, episodes in parts:
        r = np.asarray(rates, dtype=float)
        n = np.broadcast_to(np.asarray(episodes, dtype=int), r.shape) if r.ndim == 1 and \
            np.ndim(episodes) in (0, 1) and np.size(episodes) in (1, len(r)) else None
        if n is None or len(r) == 0 or (n < 1).any() or ((r < 0) | (r > 1)).any():
            raise ValueError("mean_of_rates: each part needs one rate in [0, 1] per seed and >= 1 episode "
                             "(one count, or one per seed)")
        pick = rng.integers(0, len(r), size=(resamples, len(r)))
        boot += (rng.binomial(n[pick], r[pick]) / n[pick]).mean(axis=1)
        value += r.mean()
    return _percentile(boot / len(parts), value / len(parts),
                       "bootstrap of each rate over its seeds, then its episodes (percentile, 95%)")


def interval_half_width(p: float, objects: int, episodes_per_object: int, seeds: int,
                        object_sd: float) -> float:
    """The planned half-width (95%) of an object-mean success: between-object spread
    ``object_sd`` over ``objects``, plus binomial noise over every episode and seed. For sizing a
    study before it runs, not for reporting."""
    n = objects * episodes_per_object * seeds
    var = object_sd ** 2 / objects + p * (1 - p) / max(n, 1)
    return 1.96 * math.sqrt(var)
