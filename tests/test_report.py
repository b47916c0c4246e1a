"""``bagbc report`` on hand-made run folders (no training): which evaluation each figure comes
from, standard errors beside every rate, and seeds pooled into one row (issues 11 and 12)."""

from __future__ import annotations

import json
import os

from conftest import run_cli

from bagbc.evaluate.results import eval_name
from bagbc.evaluate.summary import summarize
from bagbc.stats import binomial_se, wilson_interval


def _run(path, seed, evals, members=1, env="PickCube-v1"):
    """A run folder with run.json and one results.json per (episodes, seeds, successes, split, mtime)."""
    path.mkdir(parents=True)
    cfg = {"data": ["/d"], "preset": "cpu-small", "steps": 10, "members": members, "seed": seed, "out": str(path)}
    (path / "run.json").write_text(json.dumps({
        "config": cfg, "resolved": {"batch_size": 16, "members": members, "feature_diversity": members > 1,
                                    "bootstrap": members > 1, "optimizer": "adamw", "schedule": "onecycle",
                                    "steps": 10, "model_preset": "small", "augment": {"rgb_permute": False}},
        "model_config": {"head_dropout": 0.0}, "datasets": [{"task": env}],
        "parameters_per_member": 1000, "device": "cpu"}))
    for i, (episodes, rounds, successes, split, mtime, old) in enumerate(evals):
        eps = [dict(split=split, round=rounds[0], object=env, success_once=j < successes,
                    success_at_end=False, length=5, disagreement=0.0, **{"return": 1.0})
               for j in range(episodes * len(rounds))]
        summary = summarize(eps)
        if old:  # a results.json from before success_se / success_ci95 existed
            for s in [summary["splits"][split], *summary["splits"][split]["objects"].values()]:
                for k in ("successes", "success_se", "success_ci95"):
                    s.pop(k)
        folder = path / "eval" / eval_name(env, split, episodes, rounds, 12, True)
        folder.mkdir(parents=True)
        res = {"env_id": env, "split": split, "rounds": rounds, "episodes_per_round": episodes,
               "max_steps": 12, "until_success": True, "members": members, "summary": summary,
               "timing": {"steps_per_s": 1.0}, "episodes": eps, "config": {"max_steps": 12}}
        (folder / "results.json").write_text(json.dumps(res))
        os.utime(folder / "results.json", (mtime, mtime))
    return path


def test_report_names_the_evaluation_of_every_figure(tmp_path):
    # 50 episodes (old, without s.e. fields) and a newer 2-episode one: the 50 win, and say so
    run = _run(tmp_path / "a", 0, [(50, [0], 20, "all", 1000, True), (2, [0], 2, "all", 2000, False)])
    r = run_cli("report", str(run), "--out", str(tmp_path / "rep"))
    assert r.returncode == 0, r.stderr
    md = (tmp_path / "rep" / "report.md").read_text()
    lo, hi = wilson_interval(20, 50)
    assert f"0.400 ± {binomial_se(20, 50):.3f} [{lo:.2f}, {hi:.2f}] (50 ep.)" in md
    assert "eval/PickCube-v1-all-50ep-seeds0-12-steps-once` (50 episodes" in md
    assert "most episodes" in md and "2-episode" not in md and "1.000" not in md.split("## Per object")[0]
    # asking for the other one by its settings
    r = run_cli("report", str(run), "--out", str(tmp_path / "rep2"), "--eval", "*-2ep-*")
    assert r.returncode == 0, r.stderr
    assert "1.000 ± 0.000" in (tmp_path / "rep2" / "report.md").read_text()
    r = run_cli("report", str(run), "--out", str(tmp_path / "rep3"), "--eval", "*-7ep-*")
    assert r.returncode == 2 and "no evaluation folder matches" in r.stderr


def test_runs_differing_only_by_seed_share_a_row(tmp_path):
    import numpy as np

    runs = [_run(tmp_path / f"s{seed}", seed, [(10, [0], k, "all", 1000, False)]) for seed, k in ((0, 2), (1, 4), (2, 9))]
    other = _run(tmp_path / "ens", 0, [(10, [0], 5, "all", 1000, False)], members=2)
    r = run_cli("report", *map(str, runs), str(other), "--out", str(tmp_path / "rep"))
    assert r.returncode == 0, r.stderr
    table = (tmp_path / "rep" / "report.md").read_text().split("## Per object")[0]
    rates = np.array([0.2, 0.4, 0.9])
    row = [l for l in table.splitlines() if "s0 + s1 + s2" in l]
    assert len(row) == 1 and f"{rates.mean():.3f} ± {rates.std(ddof=1) / 3 ** 0.5:.3f} (3 seeds)" in row[0]
    assert sum(1 for l in table.splitlines() if l.startswith("| ") and "ens" in l) == 1
    assert "0.500 ± 0.158" in table  # the ensemble: binomial s.e. of 5/10


def test_a_selection_that_chose_the_reference_shows_no_difference_to_itself():
    """A tuned arm whose winner is the reference's own runs is not set against them (a bootstrap of
    one set of runs against itself would print an interval about 0 that means nothing); another arm
    keeps its paired difference."""
    from bagbc.report.page import _task_tables

    cell = {"seeds": [0, 1], "success": {"value": 0.5, "ci95": [0.3, 0.7]}, "outcomes": {"0": "10", "1": "01"},
            "per_object": {"o0": 0.5, "o1": 0.5}}
    diff = {"paired": {"value": 0.0, "ci95": [-0.2, 0.2]}, "p_improvement": {"value": 0.5, "ci95": [0.4, 0.6]},
            "counts": {"only_a": 0, "only_b": 0, "mcnemar_exact_p": 1.0}}
    t = {"arms": {"single": {"val": cell}, "tuned": {"val": cell}, "bag": {"val": cell}},
         "vs_reference": {"tuned": {"val": diff}, "bag": {"val": diff}},
         "selections": {"tuned": {"chosen": "single", "split": "val", "candidates": {"single": 0.5, "long": 0.4}}}}
    rows = {line.split(" | ")[0]: line for line in _task_tables(
        {"evaluation": {"splits": ["val"]}}, "drawer", t, {}, "single") if line.startswith("| ")}
    assert "the same runs as single" in rows["| tuned (= single)"] and "[-0.200" not in rows["| tuned (= single)"]
    assert "+0.000 [-0.200, +0.200]" in rows["| bag"] and "0 / 0, 1.00" in rows["| bag"]


def test_the_score_of_runs_evaluated_on_challenge_tasks_is_the_mean_of_their_rates(tmp_path):
    """Two tasks' runs (two seeds each, train and test): the score is the mean of the four rates'
    seed means, with the interval of mean_of_rates over those runs; a second recipe on one task
    leaves the score out and says why."""
    from bagbc.stats import mean_of_rates

    k = {("BagbcOpenDrawer-v1", 0): (12, 8), ("BagbcOpenDrawer-v1", 1): (14, 6),
         ("BagbcOpenDoor-v1", 0): (5, 3), ("BagbcOpenDoor-v1", 1): (7, 1)}
    runs = [_run(tmp_path / env / f"s{seed}", seed, [(20, [0], tr, "train", 1000, False),
                                                    (20, [0], te, "test", 1000, False)], env=env)
            for (env, seed), (tr, te) in k.items()]
    offline = runs[0] / "eval" / "offline-drawers-0123abcd"  # bagbc eval --offline's: no rollouts, not a figure
    offline.mkdir()
    (offline / "results.json").write_text('{"offline": true, "env_id": "BagbcOpenDrawer-v1", "action_mse": 0.1}')
    r = run_cli("report", *map(str, runs), "--out", str(tmp_path / "rep"))
    assert r.returncode == 0, r.stderr
    value = sum(a + b for a, b in k.values()) / 20 / (2 * len(k))
    parts = [([k[(env, 0)][i] / 20, k[(env, 1)][i] / 20], [20, 20])
             for env in ("BagbcOpenDrawer-v1", "BagbcOpenDoor-v1") for i in (0, 1)]
    e = mean_of_rates(parts)
    line = f"**{value:.3f}** [{e.low:.3f}, {e.high:.3f}]"
    assert line in (tmp_path / "rep" / "report.md").read_text() and line in r.stdout
    assert "over 2 of the challenge's 4 tasks" in r.stdout and "BagbcOpenDoor-v1 (2 runs)" in r.stdout
    ens = _run(tmp_path / "ens", 0, [(20, [0], 9, "train", 1000, False), (20, [0], 9, "test", 1000, False)],
               members=3, env="BagbcOpenDrawer-v1")
    r = run_cli("report", *map(str, runs), str(ens), "--out", str(tmp_path / "rep2"))
    assert r.returncode == 0, r.stderr
    assert "No score: more than one recipe was evaluated on BagbcOpenDrawer-v1" in r.stdout and "**" not in r.stdout


def test_an_assembly_is_reported_as_a_run_of_its_members(tmp_path):
    """An assembled ensemble (assembly.json, no run.json) reads its recipe from its source's run and
    its member count from the assembly; one whose source run is gone is refused in one line."""
    import json as _json

    src = _run(tmp_path / "pool", 0, [(10, [0], 3, "all", 1000, False)], members=5)
    asm = tmp_path / "bag3"
    (asm / "eval").mkdir(parents=True)
    (asm / "assembly.json").write_text(_json.dumps({"members": 3, "sources": [
        {"path": str(src / "model"), "members": 5, "taken": [0, 1, 2], "seed": 0, "step": 10}]}))
    ev = next((src / "eval").iterdir())
    (asm / "eval" / ev.name).mkdir()
    (asm / "eval" / ev.name / "results.json").write_text((ev / "results.json").read_text())
    r = run_cli("report", str(src), str(asm), "--out", str(tmp_path / "rep"))
    assert r.returncode == 0, r.stderr
    rows = {l.split(" | ")[1]: l.split(" | ")[2] for l in r.stdout.splitlines() if l.startswith("| ") and "#" not in l
            and not l.startswith("|--")}
    assert rows == {"pool": "5", "bag3": "3"}  # the M column: the pool's 5, the assembly's 3
    (asm / "assembly.json").write_text(_json.dumps({"members": 1, "sources": [
        {"path": str(tmp_path / "gone" / "model"), "members": 1, "seed": 0}]}))
    r = run_cli("report", str(asm), "--out", str(tmp_path / "rep2"))
    assert r.returncode == 2 and "has no run.json beside it" in r.stderr and "Traceback" not in r.stderr
