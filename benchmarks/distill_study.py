"""The distillation study: is one student as good as the ensemble it learnt from, and better than a
single learner trained on the expert's data alone, at a single learner's cost?

One command, on the demo's task: ``make demo``'s flow (PushCube-v1, single learner and 3-member
bagged ensemble, made or reused in ``--demo``) with the demonstrations converted with
``--drop-idle-start``: their 7 still leading frames teach a stall at the start pose that a student
falls into more than its teacher (README, distillation: student - teacher -0.26 untrimmed, -0.05
trimmed, over 3 seeds of single-learner teachers). ``--keep-idle-start`` measures on the
untrimmed data (``--demo demo-out --keep-idle-start`` reuses ``make demo``'s output).

1. distil the ensemble into one learner of the single learner's architecture, in each variant of
   ``VARIANTS`` (augmented frames only; augmented frames + DAgger with the teacher; no augmented
   frames; with ``--keep-idle-start``, the teacher's labels on the trimmed demonstrations);
2. choose the variant on validation episodes (seed round 1: 2000000.., never the test seeds), by
   success, the better mean return breaking a tie;
3. evaluate the single learner, the ensemble and the chosen student on the same test episodes
   (round 0: 1000000.., ``--episodes``, default 200; none in the training data);
4. print success with Wilson 95% intervals, the student-minus-ensemble and student-minus-single
   differences with 95% intervals from a paired bootstrap over episodes (the three policies meet
   the same episode seeds), and each policy's ``Policy.act`` latency for one observation.

Finished stages are reused on a re-run (the demo's, the students', every evaluation).

    python benchmarks/distill_study.py [--demo distill-study/demo] [--out distill-study] [--episodes 200]

Writes OUT/study.json and OUT/table.md.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from common import Stages, best_mean_seconds, run_study

#: Student variants: DistillConfig fields on top of the defaults (the teacher's preset, steps and
#: optimisation, 1 member, half of each batch augmented). ``student-clean`` labels only the frames
#: the teacher trained on (no perturbed ones): the demo's teacher never saw augmented inputs.
#: ``student-trimmed`` (with ``--keep-idle-start`` only; on trimmed data it is ``student``) learns
#: from the demo's demonstrations converted with ``--drop-idle-start``, labelled by the teacher that
#: trained on them untrimmed: the student never sees the still start a student falls into.
VARIANTS = {
    "student": {},
    "student-dagger": {"dagger_episodes": 20, "dagger_rounds": 2},
    "student-clean": {"augment": False},
    "student-trimmed": {},
}
TRIMMED = "student-trimmed"


def paired_difference(a: np.ndarray, b: np.ndarray, n: int = 10000, seed: int = 0) -> tuple[float, float, float]:
    """mean(a - b) over paired episodes and a 95% percentile interval from resampling the pairs."""
    rng = np.random.default_rng(seed)
    d = np.asarray(a, float) - np.asarray(b, float)
    draws = d[rng.integers(0, len(d), size=(n, len(d)))].mean(1)
    lo, hi = np.percentile(draws, [2.5, 97.5])
    return float(d.mean()), float(lo), float(hi)


def _latency_ms(run: Path) -> float:
    """``Policy.act`` on one raw observation of the policy's own env: the best of 3 means of 20 calls."""
    from bagbc.policy import Policy

    policy = Policy.load(run, device="cpu")
    env = policy.make_env(max_steps=10)
    try:
        obs, _ = env.reset(seed=0)
        policy.reset(obs, seed=0)
        return 1e3 * best_mean_seconds(lambda: policy.act(obs), repeats=20)
    finally:
        env.close()


def _trimmed_data(dcfg, out: Path, timed) -> Path:
    """The demo's demonstrations converted as its dataset was, without their idle leading frames."""
    from bagbc.convert.convert import convert
    from bagbc.demo import conversion

    data = out / "data-trimmed"
    timed("convert the demonstrations with --drop-idle-start", (data / "manifest.json").exists(),
          lambda: convert(conversion(dcfg, data, drop_idle_start=True)))
    return data


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demo", type=Path, default=Path("distill-study") / "demo",
                    help="the demo's folder (made if missing)")
    ap.add_argument("--keep-idle-start", action="store_true",
                    help="convert without --drop-idle-start (the demo's own data)")
    ap.add_argument("--out", type=Path, default=Path("distill-study"))
    ap.add_argument("--episodes", type=int, default=200, help="test episodes per policy")
    ap.add_argument("--val-episodes", type=int, default=50, help="validation episodes per student variant")
    ap.add_argument("--steps", type=int, default=None, help="students' steps (default: the teacher's)")
    ap.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS),
                    help="the student variants to train and choose from (default: all)")
    ap.add_argument("--tiny", action="store_true", help="a tiny demo (for the test suite)")
    args = ap.parse_args(argv)
    os.environ.setdefault("BAGBC_PROGRESS", "0")

    from bagbc.demo import DemoConfig, demo
    from bagbc.evaluate.evaluate import EvalConfig
    from bagbc.stats import wilson_interval
    from bagbc.stages import evaluate_unless_done, train_unless_done
    from bagbc.train.distill import DistillConfig, student_config

    trim = not args.keep_idle_start
    dcfg = DemoConfig(out=args.demo, drop_idle_start=trim)
    if args.tiny:
        dcfg = replace(dcfg, demos=4, points=64, steps=6, episodes=2, members=2, max_steps=5)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)

    timed = Stages("distill-study", out / "timings.jsonl")

    t0 = time.time()
    demo(dcfg)
    print(f"[distill-study] the demo (made or reused): {(time.time() - t0) / 60:.1f} min", flush=True)
    single, teacher = args.demo / "runs" / "single", args.demo / "runs" / f"ensemble{dcfg.members}"

    def evaluation(run: Path, rounds: list[int], episodes: int) -> dict:
        cfg = EvalConfig(model=run, env=dcfg.env, episodes=episodes, seeds=rounds, max_steps=dcfg.max_steps)
        return evaluate_unless_done(cfg, runner=lambda name, done, fn: timed(
            f"eval {run.name} on {episodes} episodes, seed round {rounds[0]}", done, fn))

    students, val = {}, {}
    for name in args.variants:
        run = out / name
        fields = dict(VARIANTS[name])
        if name == TRIMMED:
            if trim:
                print(f"[distill-study] {name}: the data are trimmed already (it is `student`); skipped", flush=True)
                continue
            fields["data"] = [_trimmed_data(dcfg, out, timed)]
        if args.tiny and fields.get("dagger_episodes"):
            fields.update(dagger_episodes=1, dagger_max_steps=5)
        cfg = student_config(DistillConfig(teacher=teacher, out=run, steps=args.steps or (6 if args.tiny else None),
                                           overwrite=True, log_every=100, **fields))
        train_unless_done(cfg, runner=lambda _n, done, fn, n=name: timed(f"distill {n}", done, fn), replace=False)
        students[name] = run
        s = evaluation(run, [1], args.val_episodes)["summary"]["splits"]["all"]
        val[name] = {"success": s["success_once"], "return": s["return"], "episodes": s["episodes"]}
    chosen = max(val, key=lambda n: (val[n]["success"], val[n]["return"]))
    print(f"[distill-study] chosen on validation seeds: {chosen} ({val})", flush=True)
    context = {}  # the teacher and the single learner on the same validation episodes (not for choosing)
    for name, run in (("single", single), (f"ensemble{dcfg.members}", teacher)):
        s = evaluation(run, [1], args.val_episodes)["summary"]["splits"]["all"]
        context[name] = {"success": s["success_once"], "return": s["return"], "episodes": s["episodes"]}

    policies = {"single": single, f"ensemble{dcfg.members}": teacher, chosen: students[chosen]}
    success, rows = {}, []
    for name, run in policies.items():
        res = evaluation(run, [0], args.episodes)
        success[name] = np.array([e["success_once"] for e in res["episodes"]], dtype=float)
        seeds = [e["seed"] for e in res["episodes"]]
        k, n = int(success[name].sum()), len(success[name])
        lo, hi = wilson_interval(k, n)
        ms = _latency_ms(run)
        rows.append({"policy": name, "successes": k, "episodes": n, "success": k / n, "ci95": [lo, hi],
                     "latency_ms": ms, "seeds": [seeds[0], seeds[-1]]})
    ens = f"ensemble{dcfg.members}"
    diffs = {f"{chosen} - {other}": paired_difference(success[chosen], success[other]) for other in (ens, "single")}
    lines = ["| policy | success on test seeds | Wilson 95% | Policy.act latency, one observation |",
             "|---|---|---|---|"]
    lines += [f"| {r['policy']} | {r['success']:.3f} ({r['successes']}/{r['episodes']}) | "
              f"[{r['ci95'][0]:.2f}, {r['ci95'][1]:.2f}] | {r['latency_ms']:.1f} ms |" for r in rows]
    lines += ["", "| difference | mean | paired-bootstrap 95% |", "|---|---|---|"]
    lines += [f"| {k} | {m:+.3f} | [{lo:+.3f}, {hi:+.3f}] |" for k, (m, lo, hi) in diffs.items()]
    lines += ["", f"Validation (seed round 1, {args.val_episodes} episodes each): "
              + ", ".join(f"{n} {v['success']:.2f} (return {v['return']:.1f})" for n, v in val.items())
              + f"; chosen: {chosen}. On the same validation episodes, for context: "
              + ", ".join(f"{n} {v['success']:.2f}" for n, v in context.items())
              + f". Test episodes: seeds {rows[0]['seeds'][0]}..{rows[0]['seeds'][1]}, "
              f"limit {dcfg.max_steps} steps, episodes end at success. Data: "
              + ("the idle leading frames dropped (--drop-idle-start)." if trim else "as converted (idle start kept).")]
    study = {"env": dcfg.env, "drop_idle_start": trim, "validation": val, "validation_context": context,
             "chosen": chosen, "test": rows,
             "differences": {k: {"mean": m, "ci95": [lo, hi]} for k, (m, lo, hi) in diffs.items()}}
    (out / "table.md").write_text("\n".join(lines) + "\n")
    (out / "study.json").write_text(json.dumps(study, indent=1))
    print("\n".join(lines), flush=True)
    return study


if __name__ == "__main__":
    run_study(main, "distill_study")
