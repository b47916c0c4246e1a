"""``bagbc demo`` (what ``make demo`` runs): the whole flow on one embedded default task.

collect expert demonstrations -> convert to point clouds -> train a single learner and a small
bagged ensemble -> evaluate both on episode seeds the training never saw -> print the table and
write the report. Stages whose output already exists are reused (``--fresh`` redoes them).
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from bagbc.errors import UserError


@dataclass
class DemoConfig:
    """Run the whole flow end to end on the default task (PushCube: collect, convert, train a single
    learner and a 3-member ensemble, evaluate both), sized for a 2-core CPU: about 15 minutes."""

    env: str = "PushCube-v1"
    """Task (an env id with an expert)."""
    demos: int = 150
    """Expert demonstrations to collect."""
    control_mode: str = "pd_ee_delta_pos"
    """Control mode the policy acts in."""
    points: int = 512
    """Point budget per frame."""
    steps: int = 2000
    """Training steps for each policy."""
    members: int = 3
    """Members of the bagged ensemble (the single learner is the other policy)."""
    episodes: int = 50
    """Evaluation episodes per policy, on unseen seeds."""
    max_steps: int = 100
    """Episode step limit at evaluation (the demonstrations take 50-99 steps)."""
    out: Path = Path("demo-out")
    """Where everything is written."""
    fresh: bool = False
    """Redo every stage even if its output exists."""
    seed: int = 0
    """Seed of collection, conversion and training."""
    drop_idle_start: bool = False
    """Convert with --drop-idle-start: drop each demonstration's leading frames in which the arm
    does not move (ManiSkill3's PushCube expert's first 7, which teach a stall at the start pose).
    Off by default: the demo's figures are the untrimmed data's."""


def conversion(cfg: DemoConfig, out: Path, drop_idle_start: bool):
    """The ``ConvertConfig`` of the demo's demonstrations into ``out``: its control mode, points and
    seed, leading idle frames dropped or not as ``drop_idle_start`` asks."""
    from bagbc.convert.convert import ConvertConfig
    from bagbc.sim.observe import ObsConfig

    return ConvertConfig(raw=Path(cfg.out) / "demos" / f"{cfg.env}.h5", out=out, control_mode=cfg.control_mode,
                         obs=ObsConfig(points=cfg.points), seed=cfg.seed, overwrite=True,
                         drop_idle_start=drop_idle_start)


def demo(cfg: DemoConfig) -> dict:
    from bagbc.collect.collect import CollectConfig, collect
    from bagbc.convert.convert import convert
    from bagbc.evaluate.evaluate import EvalConfig
    from bagbc.progress import console
    from bagbc.report.report import ReportConfig, report
    from bagbc.stages import evaluate_unless_done, train_unless_done
    from bagbc.train.config import train_config

    out = Path(cfg.out)
    if cfg.fresh and out.exists():
        shutil.rmtree(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot create {out}: {e.strerror}") from None
    times: dict[str, float] = {}

    def stage(name: str, done: bool, fn):
        if done:
            console.print(f"[dim]{name}: reusing the existing output (pass --fresh to redo)[/dim]")
            return
        console.rule(name)
        t0 = time.time()
        fn()
        times[name] = time.time() - t0

    data = out / "dataset"
    if (data / "manifest.json").exists():
        trimmed = "dropped_idle_start" in json.loads((data / "manifest.json").read_text())
        if trimmed != cfg.drop_idle_start:
            raise UserError(f"{data} was converted {'with' if trimmed else 'without'} --drop-idle-start, this "
                            f"demo asks {'with' if cfg.drop_idle_start else 'without'}: use another --out or --fresh")
    raw = out / "demos" / f"{cfg.env}.h5"
    stage("1/5 collect", raw.exists(),
          lambda: collect(CollectConfig(env=cfg.env, episodes=cfg.demos, out=raw.parent, seed=cfg.seed)))
    stage("2/5 convert", (data / "manifest.json").exists(),
          lambda: convert(conversion(cfg, data, cfg.drop_idle_start)))
    runs = {"single": 1, f"ensemble{cfg.members}": cfg.members}
    for name, members in runs.items():
        train_unless_done(train_config(data=[data], out=out / "runs" / name, preset="cpu-small", steps=cfg.steps,
                                       members=members, seed=cfg.seed, overwrite=True, log_every=100,
                                       checkpoint_every=cfg.steps), name=f"3/5 train {name}", runner=stage)
    results = {}
    for name in runs:
        results[name] = evaluate_unless_done(EvalConfig(model=out / "runs" / name, env=cfg.env, episodes=cfg.episodes,
                                                        max_steps=cfg.max_steps),
                                             name=f"4/5 evaluate {name}", runner=stage)
    stage("5/5 report", False, lambda: report(ReportConfig(runs=[out / "runs" / n for n in runs], out=out / "report",
                                                            title=f"bagbc demo: {cfg.env}")))
    console.rule("result")
    for name, res in results.items():
        s = res["summary"]["splits"]["all"]
        console.print(f"{name:>12}: success {s['success_once']:.2f} on {s['episodes']} unseen episodes "
                      f"(seeds {res['episodes'][0]['seed']}..{res['episodes'][-1]['seed']})")
    summary = {"env": cfg.env, "results": {n: r["summary"]["splits"]["all"]["success_once"] for n, r in results.items()},
               "stage_seconds": times}
    (out / "demo.json").write_text(json.dumps(summary, indent=1))
    console.print(f"report: {out / 'report' / 'report.md'}")
    return summary


COMMANDS = {"demo": (DemoConfig, demo)}
