"""Issue 6's benchmark: generalisation to unseen procedural cabinets, at CPU scale.

For each task (BagbcOpenDrawer-v1, BagbcOpenDoor-v1): expert demonstrations on the training
cabinets, converted to point clouds; then a baseline-style learner (Adam, constant lr, no head dropout),
a robust learner (seed 000 §2.3: larger batch + head dropout), a bagged ensemble of robust learners
(bootstrap + feature diversity), a robust learner trained 5x longer with AdamW + OneCycle (seed 001
§2) and one multi-task learner on both tasks (seed 001 §3: one-hot task
id + augmentation); each evaluated on training cabinets and on the 10 unseen test cabinets over
several evaluation seeds. Stages whose output exists are reused, so a killed run continues.

    python benchmarks/cabinet_study.py [--out cabinet-study] [--demos 80] [--steps 2000] ...
(or `make cabinets`). Writes OUT/report/report.md and OUT/table.md.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

TASKS = ["BagbcOpenDrawer-v1", "BagbcOpenDoor-v1"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("cabinet-study"))
    ap.add_argument("--demos", type=int, default=80)
    ap.add_argument("--points", type=int, default=512)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--long-steps", type=int, default=10000,
                    help="steps of the longer AdamW + OneCycle learner per task (0: leave it out)")
    ap.add_argument("--members", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=10, help="per split and evaluation seed")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    args = ap.parse_args()
    os.environ.setdefault("BAGBC_PROGRESS", "0")

    from bagbc.collect.collect import CollectConfig, collect
    from bagbc.convert.convert import ConvertConfig, convert
    from bagbc.evaluate.evaluate import EvalConfig
    from bagbc.report.report import ReportConfig, report
    from bagbc.sim.observe import ObsConfig
    from bagbc.stages import evaluate_unless_done, train_unless_done
    from bagbc.train.config import ModelOverrides, TrainConfig

    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    log = out / "timings.jsonl"

    def timed(name, fn):
        t0 = time.time()
        fn()
        with open(log, "a") as f:
            f.write(json.dumps({"stage": name, "seconds": time.time() - t0}) + "\n")

    def runner(name, done, fn):
        if not done:
            timed(name, fn)

    data = {}
    for task in TASKS:
        raw = out / "demos" / task / f"{task}.h5"
        if not raw.exists():
            timed(f"collect {task}", lambda: collect(CollectConfig(env=task, episodes=args.demos, out=raw.parent,
                                                                   split="train")))
        ds = out / "data" / task
        if not (ds / "manifest.json").exists():
            timed(f"convert {task}", lambda: convert(ConvertConfig(raw=raw, out=ds, control_mode="pd_joint_delta_pos",
                                                                   obs=ObsConfig(points=args.points), overwrite=True)))
        data[task] = ds

    base = dict(preset="cpu-small", steps=args.steps, log_every=100, checkpoint_every=args.steps, overwrite=True)
    recipes = {
        "baseline": dict(optimizer="adam", schedule="constant", lr=3e-4, weight_decay=5e-6, batch_size=64,
                         model=ModelOverrides(head_dropout=0.0)),
        "robust": dict(optimizer="adam", schedule="constant", lr=3e-4, weight_decay=5e-6, batch_size=128,
                       model=ModelOverrides(head_dropout=0.15)),
        f"ensemble{args.members}": dict(optimizer="adam", schedule="constant", lr=3e-4, weight_decay=5e-6,
                                        batch_size=128, members=args.members, model=ModelOverrides(head_dropout=0.15)),
    }
    runs = []
    for task in TASKS:
        short = "drawer" if "Drawer" in task else "door"
        for name, kw in recipes.items():
            runs.append((out / "runs" / f"{short}-{name}", [data[task]], kw, [task]))
        if args.long_steps:  # seed 001 §2's schedule, run longer: cpu-small's AdamW + OneCycle at max_lr 2e-3
            runs.append((out / "runs" / f"{short}-onecycle-{args.long_steps // 1000}k", [data[task]],
                         dict(steps=args.long_steps, batch_size=128, log_every=50, checkpoint_every=500,
                              model=ModelOverrides(head_dropout=0.15)), [task]))
    runs.append((out / "runs" / "multitask", [data[t] for t in TASKS],
                 dict(optimizer="adam", schedule="constant", lr=3e-4, weight_decay=5e-6, batch_size=128,
                      augment=True, model=ModelOverrides(head_dropout=0.15)), TASKS))
    for run, ds, kw, tasks in runs:
        train_unless_done(TrainConfig(data=ds, out=run, **{**base, **kw}), f"train {run.name}", runner)
        for task in tasks:
            evaluate_unless_done(EvalConfig(model=run, env=task, split="all", episodes=args.episodes, seeds=args.seeds),
                                 f"eval {run.name} {task}", runner)
    report(ReportConfig(runs=[r for r, *_ in runs], out=out / "report", title="bagbc: unseen procedural cabinets"))
    rows = ["| learner | task | success, train cabinets | success, unseen cabinets | score | mean return, train / unseen |",
            "|---|---|---|---|---|---|"]
    for run, _, _, tasks in runs:
        for task in tasks:
            s = json.loads((run / "eval" / f"{task}-all" / "results.json").read_text())["summary"]
            tr, te = s["splits"]["train"], s["splits"]["test"]
            rows.append(f"| {run.name} | {task} | {tr['success_mean']:.2f} ± {tr['success_std']:.2f} | "
                        f"{te['success_mean']:.2f} ± {te['success_std']:.2f} | {s['challenge_score']:.2f} | "
                        f"{tr['return']:.0f} / {te['return']:.0f} |")
    (out / "table.md").write_text("\n".join(rows) + "\n")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
