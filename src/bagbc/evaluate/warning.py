"""Disagreement as a warning: how well the members' spread predicts that an episode fails.

The rollout keeps, for every step, the spread of the members' actions (the norm over action
dimensions of their standard deviation, env units; ``spread`` in results.json's episodes). Per
episode its maximum and its mean are scores; the failures (no success in the episode) are the
positives; the AUROC is the probability that a failed episode scores higher than a successful
one, ties counting one half (the Mann-Whitney U statistic over n_failed x n_successful). 1: the
spread ranks every failure above every success; 0.5: no signal; 0: inverted.
"""

from __future__ import annotations

import numpy as np

from bagbc.stats import auroc


#: The fixed horizon of the length-free warning: the spread over every episode's first K steps.
HORIZON = 20


def spread_summary(spread: list[float], horizon: int = HORIZON) -> dict:
    """What :func:`failure_warning` reads of one episode's per-step spread: its max, mean, length
    and the mean over the first ``horizon`` steps (None when it ended sooner). A study record keeps
    this instead of every step."""
    return {"max": float(max(spread)), "mean": float(np.mean(spread)), "steps": len(spread), "horizon": horizon,
            "first": float(np.mean(spread[:horizon])) if len(spread) >= horizon else None}


def failure_warning(episodes: list[dict], horizon: int = HORIZON, key: str = "spread") -> dict:
    """Per-episode max and mean spread vs failure, as AUROCs, over the episodes that carry a
    per-step ``spread`` or its :func:`spread_summary` (results from before it was kept carry none
    and are left out).

    Whole-episode scores are confounded by length: failures run to the step limit, successes stop
    early, so the episode's length alone separates them (``auroc_length``, its AUROC). The
    length-free score is the mean spread over the first ``horizon`` steps, on the episodes that
    lasted that long (``episodes_at_horizon``; one that succeeded sooner is left out). ``key``:
    the per-step score read (``dropout_spread``: a learner's own spread over dropout masks)."""
    eps = []
    for e in episodes:
        sp = e.get(key)
        if isinstance(sp, list) and sp:
            eps.append((spread_summary(sp, horizon), not bool(e["success_once"])))
        elif isinstance(sp, dict) and sp.get("horizon") == horizon:
            eps.append((sp, not bool(e["success_once"])))
    failed = [f for _, f in eps]
    long = [(s, f) for s, f in eps if s["first"] is not None]
    return {
        "episodes": len(eps),
        "failures": int(sum(failed)),
        "auroc_max_spread": auroc([s["max"] for s, _ in eps], failed) if eps else None,
        "auroc_mean_spread": auroc([s["mean"] for s, _ in eps], failed) if eps else None,
        "auroc_length": auroc([s["steps"] for s, _ in eps], failed) if eps else None,
        "horizon": horizon,
        "episodes_at_horizon": len(long),
        "auroc_first_steps_spread": auroc([s["first"] for s, _ in long], [f for _, f in long]) if long else None,
    }


def warning_line(w: dict | None) -> str:
    """One line for the console: the two AUROCs and what they are computed on."""
    if not w or not w.get("episodes"):
        return "disagreement as a warning: no per-step spread in these results"
    fmt = lambda v: "n/a" if v is None else f"{v:.3f}"  # noqa: E731
    note = "" if w["auroc_max_spread"] is not None else " (undefined: needs both failed and successful episodes)"
    fixed = (f"; length-free, the mean spread over the first {w['horizon']} steps "
             f"({w['episodes_at_horizon']} episodes lasted that long): {fmt(w['auroc_first_steps_spread'])}, "
             f"against the episode length's own {fmt(w['auroc_length'])}") if "horizon" in w else ""
    return (f"disagreement as a warning ({w['failures']} failed of {w['episodes']} episodes): AUROC of the "
            f"episode's max spread for failure {fmt(w['auroc_max_spread'])}, of its mean spread "
            f"{fmt(w['auroc_mean_spread'])}{note}{fixed}")
