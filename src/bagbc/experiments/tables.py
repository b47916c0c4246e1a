"""A study's tables from its per-episode outcomes, every interval through :mod:`bagbc.stats`.

Per task, arm and split: the mean over objects of each object's success (training seeds pooled),
its bootstrap interval, and each object's own rate. Per arm against the primary endpoint's
reference arm, on the same episodes: the paired difference (objects and training seeds resampled
once for both arms), the unpaired one beside it (what an analysis ignoring the pairing would
say), McNemar's paired counts and the probability of improvement. Only training seeds finished
for both arms of a comparison enter it. A selection's row is its winner's, chosen on the
selection's split by :func:`choose`.
"""

from __future__ import annotations

import numpy as np

from bagbc import stats


def _matrix(by_seed: dict, seeds: list) -> tuple[np.ndarray, list[str]]:
    """(seeds, episodes) outcomes of the given seeds, and the episodes' objects (the same for every
    seed and arm: the episodes are fixed by the evaluation design)."""
    rows = [by_seed[s] for s in seeds]
    objects = [e["object"] for e in rows[0]]
    for r in rows[1:]:
        if [e["object"] for e in r] != objects:
            raise ValueError("the seeds' evaluations ran other episodes (objects differ): not comparable")
    return np.array([[e["success"] for e in r] for r in rows], dtype=float), objects


def _cell(by_seed: dict) -> dict:
    seeds = sorted(by_seed)
    x, objects = _matrix(by_seed, seeds)
    est = stats.object_mean(x, objects)
    rates, names = stats.per_object(x, objects)
    return {"seeds": seeds, "episodes_per_seed": int(x.shape[1]), "objects": len(names),
            "success": est.as_dict(), "success_episodes": float(x.mean()),
            "per_object": {n: float(v) for n, v in zip(names, rates.mean(axis=0))},
            "outcomes": {str(s): "".join("1" if e["success"] else "0" for e in by_seed[s]) for s in seeds},
            "mean_length": float(np.mean([e["length"] for s in seeds for e in by_seed[s]])),
            "warning": _warning([e for s in seeds for e in by_seed[s]]),
            **({"warning_dropout": w} if (w := _warning([e for s in seeds for e in by_seed[s]], "dropout")) else {})}


def _warning(episodes: list[dict], key: str = "spread") -> dict | None:
    """The members' spread (``key`` "dropout": a learner's own spread over dropout masks) as a
    warning of failure (bagbc.evaluate.warning), episodes pooled over seeds, the length-free AUROC
    with its interval over objects; None when there is none (a single learner's members' spread is 0)."""
    from bagbc.evaluate.warning import failure_warning

    eps = [{"spread": _summary(e[key]), "success_once": e["success"]} for e in episodes if e.get(key)]
    if not eps or max(e["spread"]["max"] for e in eps) == 0:
        return None
    w = failure_warning(eps)
    first = _first_steps(episodes, key)
    ci = stats.auroc_over_objects([first]) if w["auroc_first_steps_spread"] is not None else None
    within = stats.auroc_within_objects(*first) if first[0] else None
    return {**w, "auroc_first_steps_ci95": None if ci is None else [ci.low, ci.high],
            "auroc_first_steps_within_objects": None if within is None else within.as_dict()}


def _summary(spread):
    from bagbc.evaluate.warning import spread_summary

    return spread if isinstance(spread, dict) else spread_summary(spread)


def _first_steps(episodes: list[dict], key: str) -> tuple[list, list, list]:
    """(mean spread over the first steps, failed, object) of the episodes that lasted that long."""
    long = [(_summary(e[key])["first"], not e["success"], e["object"]) for e in episodes
            if e.get(key) and _summary(e[key])["first"] is not None]
    return tuple(map(list, zip(*long))) if long else ([], [], [])


def _warnings_against_baseline(arms: dict, cells: dict) -> dict:
    """Per split, each arm's members' length-free warning minus the dropout baseline's (the first
    arm that recorded one), on the same objects: the difference of AUROCs, objects resampled once."""
    out: dict = {}
    for split in sorted({sp for c in cells.values() for sp in c}):
        base = next((a for a, c in cells.items() if c.get(split, {}).get("warning_dropout")), None)
        if base is None:
            continue
        b = _first_steps([e for by in [arms[base][split]] for s in sorted(by) for e in by[s]], "dropout")
        for arm, c in cells.items():
            if not (c.get(split, {}).get("warning") or {}).get("auroc_first_steps_spread"):
                continue
            a = _first_steps([e for s in sorted(arms[arm][split]) for e in arms[arm][split][s]], "spread")
            d = stats.auroc_over_objects([a, b])
            if d is not None:
                out.setdefault(split, {})[arm] = {"baseline": base, **d.as_dict()}
    return out


def _compare(a: dict, b: dict) -> dict | None:
    """arm a against arm b on the same episodes, over the training seeds both have (a study still
    running may have evaluated one arm of a seed and not yet the other), seed paired with seed."""
    common = sorted(set(a) & set(b))
    if not common:
        return None
    xa, objects = _matrix(a, common)
    xb, objects_b = _matrix(b, common)
    if objects != objects_b:
        raise ValueError("two arms ran other episodes: not a paired comparison")
    return {"paired": stats.paired_difference(xa, xb, objects).as_dict(),
            "unpaired": stats.unpaired_difference(xa, objects, xb, objects).as_dict(),
            "counts": stats.paired_counts(xa, xb),
            "p_improvement": stats.probability_of_improvement(xa, xb, objects).as_dict(),
            "seeds": [common, common]}


def _success(by_seed: dict) -> float:
    x, objects = _matrix(by_seed, sorted(by_seed))
    return stats.object_mean(x, objects).value


def choose(cfg, arms: dict) -> dict:
    """Per selection of ``cfg``, the candidate with the highest mean over objects of success on the
    selection's split (its seeds pooled; a tie goes to the first listed), once every candidate has
    each of them there; None before. ``arms``: one task's arm -> split -> seed -> episodes."""
    out = {}
    for sel in cfg.selections:
        scores = [_chosen_on(arms, c, sel, cfg) for c in sel.candidates]
        out[sel.name] = None if None in scores else \
            sel.candidates[max(range(len(scores)), key=lambda i: (scores[i], -i))]
    return out


def _chosen_on(arms: dict, arm: str, sel, cfg) -> float | None:
    """A candidate's success on the seeds and split its selection chooses on (None: not all in)."""
    want = {str(s) for s in (cfg.seeds if sel.seeds is None else sel.seeds)}
    by = arms.get(arm, {}).get(sel.split, {})
    if not want <= {str(k) for k in by}:
        return None
    return _success({k: v for k, v in by.items() if str(k) in want})


def _endpoint(tasks: dict, ep) -> dict | None:
    got = tasks.get(ep.task, {}).get("vs_reference", {}).get(ep.arm, {}).get(ep.split)
    if got is None or ep.reference != tasks[ep.task]["reference"]:
        return None
    return {"task": ep.task, "arm": ep.arm, "reference": ep.reference, "split": ep.split, **got["paired"],
            "seeds": got["seeds"]}


def _task(cfg, arms: dict, ref: str) -> dict:
    """One task's cells and comparisons against ``ref``; a selection's row is its winner's."""
    win = choose(cfg, arms)
    chosen = {s.name: {"split": s.split, "chosen": win[s.name],
                       "seeds": cfg.seeds if s.seeds is None else s.seeds,
                       "candidates": {c: _chosen_on(arms, c, s, cfg) for c in s.candidates}} for s in cfg.selections}
    arms = {**arms, **{name: arms[w] for name, w in win.items() if w is not None}}
    cells = {arm: {split: _cell(by_seed) for split, by_seed in splits.items()} for arm, splits in arms.items()}
    diffs = {}
    for arm in arms:
        if arm == ref or ref not in arms:
            continue
        diffs[arm] = {split: _compare(arms[arm][split], arms[ref][split]) for split in arms[arm]
                      if split in arms[ref]}
    members = {arm: {"of": one, "splits": {split: d for split in arms[arm] if split in arms[one]
                                             and (d := _compare(arms[arm][split], arms[one][split]))}}
               for arm, one in one_member_arms(cfg).items() if arm in arms and one in arms}
    warned = _warnings_against_baseline(arms, cells)
    return {"arms": cells, "vs_reference": diffs, "reference": ref, "selections": chosen,
            **({"vs_one_member": members} if members else {}),
            **({"warning_vs_baseline": warned} if warned else {})}


def one_member_arms(cfg) -> dict[str, str]:
    """Each arm of several members -> the arm of its own pool's first member alone, where the study
    declares one (bagF5 -> bagF1): the pair that tells what averaging more members adds, on the
    same members' data and recipe."""
    ones = {}
    for a in cfg.arms:
        if a.members == 1 and not a.dropout_samples:
            ones.setdefault(a.pool, a.name)
    return {a.name: ones[a.pool] for a in cfg.arms if a.members > 1 and a.pool in ones}


def tabulate(cfg, outcomes: dict, timings: dict) -> dict:
    """study.json: the config, every cell, every comparison with the reference, the primary endpoint
    and the secondary ones (each against its own reference)."""
    tasks = {task: _task(cfg, arms, cfg.primary.reference) for task, arms in outcomes.items()}
    secondary = []
    for ep in cfg.secondary:
        t = {ep.task: _task(cfg, outcomes[ep.task], ep.reference)} if ep.task in outcomes else {}
        secondary.append(_endpoint(t, ep) or {"task": ep.task, "arm": ep.arm, "reference": ep.reference,
                                              "split": ep.split, "value": None})
    return {"name": cfg.name, "question": cfg.question, "config": cfg.to_dict(),
            "primary": _endpoint(tasks, cfg.primary), "secondary": secondary, "timings_seconds": timings,
            "tasks": tasks}


def retabulate(cfg, study: dict) -> dict:
    """A record's study.json with its tables (every cell, comparison and endpoint) computed again
    from the episodes it keeps, by this version's statistics; the rest as it was."""
    if not isinstance(study.get("episodes"), dict):
        raise ValueError("the record keeps no episodes")
    outcomes = {label: {arm: {split: {int(s): e for s, e in by.items()} for split, by in splits.items()}
                        for arm, splits in arms.items()} for label, arms in study["episodes"].items()}
    new = tabulate(cfg, outcomes, study.get("timings_seconds", {}))
    return {**study, **{k: new[k] for k in ("tasks", "primary", "secondary")}}
