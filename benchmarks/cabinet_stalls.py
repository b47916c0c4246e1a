"""How a study's point-cloud learner fails on a cabinet: each evaluation episode replayed, watched.

``bagbc eval`` records whether an episode succeeded, not where its rollout went. This replays the
recorded evaluation episodes of finished runs of an unseen-object study (``benchmarks/
unseen_study.py``'s ``--out``) through :class:`bagbc.Policy`, the path ``bagbc eval`` takes, same
seeds, split, step limit and end at success (each episode must succeed or fail as results.json
says: a replay that differs is an error, not a table), and watches the tool centre, the gripper
and the target part. Each episode gets a failure mode (``cabinet_failures.failure_mode``: partial,
far, noclose, nopull) and the tool centre's offset from the handle at its closest approach;
the table is by the target handle's height (below 0.15 m or not), the height the learners fail on
(``cabinet_failures.py``: doors 0.10 below against 0.37 above).

    python benchmarks/cabinet_stalls.py [--study cabinet-study] [--task door] [--runs single-s0]
                                        [--splits train val test] [--episodes 40]

Prints tables and writes nothing. Costs what the evaluations cost (~4 min per 40 episodes of a
single learner here: rendering dominates).
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

import numpy as np

from cabinet_failures import TASKS, target, watch
from common import run_study


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--study", type=Path, default=Path("cabinet-study"))
    ap.add_argument("--task", choices=list(TASKS), default="door")
    ap.add_argument("--learnt-with", default=None, metavar="ENTRY",
                    help="the study's task entry the runs learnt (e.g. drawer+door; default: TASK alone)")
    ap.add_argument("--runs", nargs="+", default=["single-s0"], help="run folders under STUDY/runs/ENTRY")
    ap.add_argument("--splits", nargs="+", default=["train", "val", "test"])
    ap.add_argument("--episodes", type=int, default=40, help="the first N recorded episodes of each split")
    args = ap.parse_args(argv)

    from bagbc import Policy
    from bagbc.errors import UserError

    rows = collections.defaultdict(list)  # (run, height) -> episodes
    for name in args.runs:
        run = args.study / "runs" / (args.learnt_with or args.task) / name
        if not (run / "run.json").exists():
            raise UserError(f"no run {run} (the study's runs: {sorted(p.name for p in run.parent.glob('*'))})")
        policy = Policy.load(run, task=TASKS[args.task])
        for split in args.splits:
            found = [r for r in (json.loads(f.read_text()) for f in sorted(run.glob("eval/*/results.json"))
                                 if not f.parent.name.startswith("offline-"))
                     if r["split"] == split and r["env_id"] == TASKS[args.task]]
            if not found:
                raise UserError(f"{run} has no evaluation of {TASKS[args.task]} on the {split} split")
            res = found[0]
            env = policy.make_env(max_steps=int(res["max_steps"]), split=split)
            try:
                for e in res["episodes"][:args.episodes]:
                    seed = int(e["seed"])
                    t = target(env, seed)
                    obs, _ = env.reset(seed=seed)
                    policy.reset(obs, seed=seed)  # the point sampling seeded as `bagbc eval` seeds it
                    w = watch(env, obs, policy.act, int(res["max_steps"]), bool(res["until_success"]))
                    if w["success"] != bool(e["success_once"]):
                        raise UserError(f"{name} {split} seed {e['seed']}: the replay {'succeeded' if w['success'] else 'failed'}"
                                        f", results.json says it {'succeeded' if e['success_once'] else 'failed'}")
                    rows[name, t["height"]].append({**w, **t, "split": split, "seed": int(e["seed"])})
                    print(f"{name} {split} seed {e['seed']} {t['object']} {t['handle']} {t['height']}: {w['mode']}, "
                          f"nearest {w['nearest'] * 100:.1f} cm, opened {w['opened']:.2f}", flush=True)
            finally:
                env.close()

    print(f"\n{TASKS[args.task]}: how the replayed episodes ended, by the target handle's height")
    print("| run | target | episodes | ok | partial (of them without a grasp) | far | noclose | nopull | closest "
          "approach of the far ones: distance; tool minus handle x, y, z (cm, median) |\n|---|---|---|---|---|---|---|---|---|")
    report = {}
    for (name, height), eps in sorted(rows.items()):
        c = collections.Counter(e["mode"] for e in eps)
        far = [e for e in eps if e["mode"] == "far"]
        where = "-"
        if far:
            off = np.median(np.array([e["offset"] for e in far]), axis=0) * 100
            where = f"{np.median([e['nearest'] for e in far]) * 100:.1f}; {off[0]:+.1f}, {off[1]:+.1f}, {off[2]:+.1f}"
        pushed = sum(e["mode"] == "partial" and not e["closed"] for e in eps)
        print(f"| {name} | {height} | {len(eps)} | {c['ok']} | {c['partial']} ({pushed}) | "
              + " | ".join(str(c[m]) for m in ("far", "noclose", "nopull")) + f" | {where} |")
        report[f"{name} {height}"] = {"episodes": len(eps), "modes": dict(c), "partial_without_grasp": pushed,
                                      "far_offset_cm": None if not far else off.tolist()}
    return report


if __name__ == "__main__":
    run_study(main, "cabinet_stalls")
