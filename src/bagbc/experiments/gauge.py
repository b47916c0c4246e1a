"""The gauge: which part of a task a learner falls short at, the task's expert driving the rest.

A learner (by default a privileged-state learner: ManiSkill3's state BC recipe, ``bagbc train
--preset state-mlp``, on the task's privileged state, so that what it cannot clone is the
demonstrations' fault, not the points'; or any trained run, ``--policy``) is rolled out on the same
episodes once per part: ``none`` (the learner alone), a part of the action the expert computes
instead (the gripper, the arm, the base, ...), or a phase (``approach``: the expert until the
task's switch, the tool at the handle or the hand holding the object, the learner after; and the
reverse). Where the learner alone fails and one part of the expert makes it succeed, that part is
what it lacks.

    bagbc gauge chair --out gauges/chair --expert-drives none gripper approach carry
    bagbc gauge chair --policy results/mobile/runs/chair/single-s0 --out gauges/chair-points

Stages (collect, convert, train) are reused by their settings; each evaluation is appended to
OUT/gauge.json and reused when asked again with the same model, split, part and episodes.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Callable

import numpy as np
import tyro

from bagbc.errors import UserError
from bagbc.experiments.config import TASKS
from bagbc.experiments.runner import provenance

#: Gauge episodes' seeds start here: none of them is a demonstration's (those use 0, 1, ...).
EPISODE_SEED0 = 1_000_000


@dataclass(frozen=True)
class Coach:
    """What a task's expert can take over in a gauge."""

    control_mode: str
    reader: Callable
    """env -> a function of no argument that reads the state the expert acts on (env 0)."""
    act: Callable
    """The expert's action (A,) from a state read."""
    parts: dict
    """Part name -> the action's indices the expert computes for it."""
    switch: Callable
    """Whether a state has reached the task's phase switch (latched for the rest of the episode)."""
    phases: tuple
    """The names of the two phase parts: the expert before the switch, the expert after it."""
    closest: Callable
    """A state's distance (m) from the tool to where it must grasp (the gauge reports its minimum)."""


def coach(env_id: str) -> Coach:
    """The coach of one of bagbc's tasks (drawer, door, chair, bucket)."""
    if env_id in (TASKS["drawer"], TASKS["door"]):
        from bagbc.envs import cabinet_expert as ex

        near = 0.03  # m: the tool centre within this of the handle has reached it
        return Coach(ex.CONTROL_MODE, lambda env: ex.CabinetScene(env).read, ex.expert_action,
                     {"translation": [0, 1, 2], "rotation": [3, 4, 5], "gripper": [6]},
                     lambda s: float(np.linalg.norm(s["tcp_p"] - s["handle"])) < near, ("approach", "grasp"),
                     lambda s: float(np.linalg.norm(s["tcp_p"] - s["handle"])))
    from bagbc.envs import chair_expert as chair

    arm = list(range(chair.ARMS[chair.GRIP_ARM].start, chair.ARMS[chair.GRIP_ARM].stop))
    parts = {"gripper": [chair.GRIPPER[chair.GRIP_ARM]], "arm": arm,
             "base": list(range(chair.BASE.start, chair.BASE.stop))}
    if env_id == TASKS["chair"]:
        return Coach(chair.CONTROL_MODE, lambda env: (lambda: chair.read_state(env)), chair.expert_action, parts,
                     chair.is_holding, ("approach", "carry"), lambda s: float(np.linalg.norm(chair.grasp_error(s))))
    if env_id == TASKS["bucket"]:
        from bagbc.envs import bucket_expert as bucket

        # holding the bar: fingers closed on something (the expert's own test) with the tool at the bar
        # (fingers that close on nothing pass through the same opening on their way shut)
        return Coach(bucket.CONTROL_MODE, lambda env: (lambda: bucket.read_state(env)), bucket.expert_action, parts,
                     lambda s: bucket.EMPTY_Q < s["finger"] < bucket.CLOSED_Q and _to_bar(s) < HOLD_NEAR,
                     ("approach", "carry"), _to_bar)
    raise UserError(f"no gauge for {env_id}: gauges know {', '.join(TASKS)}")


#: A bucket's bar is held with the tool within this of its grip point (m; the chair's test uses the same).
HOLD_NEAR = 0.04


def _to_bar(s: dict) -> float:
    """The tool's distance from where the bucket expert grips the bar (its grip point, GRASP_DEPTH below)."""
    from bagbc.envs.bucket_expert import GRASP_DEPTH

    return float(np.linalg.norm(s["grip"] - np.array([0.0, 0.0, GRASP_DEPTH]) - s["tcp_p"]))


def part_names(c: Coach) -> list[str]:
    """``none`` (the learner alone), the action's parts, the two phases, ``expert`` (the expert alone:
    the gauge's ceiling on the same episodes)."""
    return ["none", *c.parts, *c.phases, "expert"]


def mixed_action(learner: np.ndarray, expert: Callable[[], np.ndarray], part: str, switched: bool,
                 c: Coach) -> np.ndarray:
    """One step's action: the learner's, with the expert's (``expert()``, computed only when used)
    on ``part``: its indices, or the whole action in its phase (the first before the switch, the
    second after it), or the whole action (``expert``); ``switched``: whether the episode has
    reached the switch."""
    if part == "expert":
        return np.asarray(expert(), dtype=np.float32)
    if part in c.phases:
        expert_now = (part == c.phases[0]) != switched
        return np.asarray(expert(), dtype=np.float32) if expert_now else learner
    idx = c.parts.get(part, [])
    if not idx:
        return learner
    a = learner.copy()
    a[idx] = np.asarray(expert())[idx]
    return a


def rollout(policy, env, c: Coach, seed: int, part: str, max_steps: int) -> dict:
    """One episode of the learner with the expert driving ``part``: success, whether it reached the
    switch, the tool's closest approach to where it must grasp, the steps."""
    import torch

    obs, _ = env.reset(seed=seed)
    policy.reset(obs, seed=seed)
    read = c.reader(env)
    switched, closest, success, steps = False, float("inf"), False, 0
    for steps in range(1, max_steps + 1):
        s = read()
        switched |= bool(c.switch(s))
        closest = min(closest, c.closest(s))
        a = mixed_action(policy.act(obs)[0].cpu().numpy(), lambda: c.act(s), part, switched, c)
        obs, _, _, _, info = env.step(torch.as_tensor(np.asarray(a, dtype=np.float32)[None]))
        if bool(info["success"].item()):
            success = True
            break
    return {"seed": seed, "object": str(env.unwrapped.bagbc_object_id[0]), "success": success,
            "switched": switched, "closest": closest, "steps": steps}


@dataclass
class GaugeConfig:
    """Which part of a task a learner falls short at: the same episodes once per part, the task's
    expert computing that part of every action."""

    task: Annotated[str, tyro.conf.Positional]
    """drawer, door, chair or bucket."""
    out: Path | None = None
    """The gauge's folder (default: gauges/<task>): demonstrations, the state learner, gauge.json."""
    policy: Path | None = None
    """Gauge this trained run (e.g. a point-cloud learner of a study) instead of training the
    privileged-state learner: its failures are then told apart from the state learner's."""
    expert_drives: list[str] = field(default_factory=lambda: ["none"])
    """Parts, one evaluation each: none, the task's action parts (cabinets: translation, rotation,
    gripper; chair and bucket: gripper, arm, base) and its phases (cabinets: approach, grasp;
    chair and bucket: approach, carry), expert (the expert alone: the ceiling)."""
    splits: list[str] = field(default_factory=lambda: ["train", "val"])
    """Object splits evaluated (test objects are for final tables, not for gauges)."""
    episodes: int = 20
    """Episodes per split and part (seeds 1000000.., the same for every part)."""
    max_steps: int | None = None
    """Step limit (default: the task's own)."""
    demos: int = 100
    """State learner: expert demonstrations on training objects."""
    action_noise: float = 0.0
    """State learner: std of the noise on the executed actions while collecting (DART)."""
    steps: int = 10_000
    """State learner: gradient steps (ManiSkill3's state BC recipe: 10k at batch 1024)."""
    seed: int = 0
    """State learner: training seed."""
    procs: int = 1
    """State learner: worker processes of the collection and the conversion."""
    page: Path | None = None
    """Also write the results page of every evaluation gauge.json holds (e.g. docs/results/gauge-bucket.md)."""


def gauge(cfg: GaugeConfig) -> Path:
    """Train (or take) the learner, then evaluate every split x part, reusing what gauge.json holds."""
    from bagbc import Policy
    from bagbc.files import read_object, write_json_atomic
    from bagbc.lock import folder_lock
    from bagbc.progress import console
    from bagbc.tasks import get_task

    env_id = TASKS.get(cfg.task, cfg.task)
    c = coach(env_id)
    bad = [p for p in cfg.expert_drives if p not in part_names(c)]
    if bad:
        raise UserError(f"--expert-drives {' '.join(bad)}: {cfg.task}'s parts are {', '.join(part_names(c))}")
    if any(s not in ("train", "val", "test") for s in cfg.splits) or cfg.episodes < 1:
        raise UserError("--splits take train, val, test; --episodes at least 1")
    out = cfg.out or Path("gauges") / cfg.task
    with folder_lock(out, "bagbc gauge"):
        run = cfg.policy if cfg.policy is not None else _state_learner(cfg, env_id, out)
        policy = Policy.load(run, device="cpu")
        if env_id not in policy.tasks:
            raise UserError(f"--policy {run}: a policy of {', '.join(policy.tasks)}, not of {env_id}")
        policy.set_task(env_id)  # a multi-task learner acts for this task
        limit = cfg.max_steps or get_task(env_id).step_limit or policy.max_steps
        path = out / "gauge.json"
        record = read_object(path, "delete it to start the gauge again") if path.exists() else {"evaluations": []}
        record.update(task=cfg.task, learner=str(cfg.policy) if cfg.policy is not None else
                      f"privileged-state learner (state-mlp, {cfg.steps} steps, {cfg.demos} demonstrations, "
                      f"action noise {cfg.action_noise}, seed {cfg.seed})")
        model = policy.source.sha256
        for split in cfg.splits:
            env = None
            for part in cfg.expert_drives:
                key = {"model": model, "split": split, "part": part, "episodes": cfg.episodes, "max_steps": limit}
                done = next((e for e in record["evaluations"] if {k: e.get(k) for k in key} == key), None)
                if done is None:
                    env = env or policy.make_env(max_steps=limit, split=split)
                    t0 = time.time()
                    eps = [rollout(policy, env, c, EPISODE_SEED0 + i, part, limit) for i in range(cfg.episodes)]
                    done = {**key, "run": str(run), "seconds": round(time.time() - t0, 1), "per_episode": eps}
                    record["evaluations"].append(done)
                    record["provenance"] = provenance(_command(cfg))
                    write_json_atomic(path, record)
                console.print(summary_line(cfg.task, c, done))
            if env is not None:
                env.close()
    if cfg.page is not None:
        from bagbc.files import write_text_atomic

        write_text_atomic(cfg.page, gauge_page(read_object(path, "run the gauge again")))
        console.print(f"page -> {cfg.page}")
    console.print(f"gauge -> {path}")
    return path


def _command(cfg: GaugeConfig) -> str:
    import shlex
    import sys

    return "bagbc " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:2] == ["gauge"] else \
        f"bagbc gauge {cfg.task}"


def figures(done: dict) -> dict:
    """One evaluation's figures: successes of episodes with their Wilson 95% interval, the episodes
    that reached the phase switch, the tool's median closest approach to the grasp (cm)."""
    from bagbc.stats import wilson_interval

    eps = done["per_episode"]
    k = sum(e["success"] for e in eps)
    return {"k": k, "n": len(eps), "ci": wilson_interval(k, len(eps)), "switched": sum(e["switched"] for e in eps),
            "closest_cm": float(np.median([e["closest"] for e in eps])) * 100}


def gauge_page(record: dict) -> str:
    """A gauge's results page from its gauge.json alone: per split, each part's :func:`figures`."""
    c = coach(TASKS.get(record.get("task", ""), record.get("task", "")))
    prov = record.get("provenance", {})
    lines = [f"# Gauge: {record.get('task')}", "",
             "Which part of the task the learner falls short at: the same episodes once per part, the task's "
             "expert computing that part of every action (`bagbc gauge`, docs/studies.md).", "",
             f"Learner: {record.get('learner')}. Made by `{prov.get('command', '?')}` at commit "
             f"{prov.get('commit', '?')} on {prov.get('date', '?')} ({prov.get('machine', '?')}).", ""]
    evals = record.get("evaluations", [])
    for split in dict.fromkeys(e["split"] for e in evals):
        lines += [f"## {split} objects", "", "| expert drives | success | 95% CI | reached the switch | "
                  "closest to the grasp (median) |", "|---|---|---|---|---|"]
        for e in (e for e in evals if e["split"] == split):
            f = figures(e)
            lines.append(f"| {e['part']} | {f['k']}/{f['n']} | [{f['ci'][0]:.2f}, {f['ci'][1]:.2f}] | "
                         f"{f['switched']}/{f['n']} | {f['closest_cm']:.1f} cm |")
        lines.append("")
    lines += [f"The switch: {c.phases[0]} ends and {c.phases[1]} begins there; episodes {len(evals[0]['per_episode']) if evals else 0} "
              f"a part, seeds {EPISODE_SEED0}.., step limit {evals[0]['max_steps'] if evals else '?'}.", ""]
    return "\n".join(lines)


def summary_line(task: str, c: Coach, done: dict) -> str:
    """One evaluation's :func:`figures` in a line."""
    f = figures(done)
    return (f"[gauge] {task} {done['split']:5s} expert drives {done['part']:11s}: {f['k']}/{f['n']} "
            f"[{f['ci'][0]:.2f}, {f['ci'][1]:.2f}]; reached the {c.phases[0]}'s end in {f['switched']}; "
            f"closest to the grasp {f['closest_cm']:.1f} cm (median)")


def _state_learner(cfg: GaugeConfig, env_id: str, out: Path) -> Path:
    """Collect, convert to privileged states and train ManiSkill3's state BC recipe, each reused."""
    from bagbc.collect.collect import CollectConfig, TooFewDemonstrations, collect
    from bagbc.convert.convert import ConvertConfig, convert
    from bagbc.experiments.runner import Stages
    from bagbc.files import read_object
    from bagbc.sim.observe import ObsConfig
    from bagbc.stages import train_unless_done
    from bagbc.train.config import train_config

    timed = Stages("gauge", out / "timings.jsonl")
    raw = out / "demos" / f"{env_id}.h5"
    try:
        timed("collect", raw.exists(), lambda: collect(CollectConfig(
            env=env_id, episodes=cfg.demos, out=raw.parent, split="train", action_noise=cfg.action_noise,
            procs=cfg.procs, max_attempts=10 * cfg.demos + 10)))  # a noised expert fails more seeds (DART on buckets)
    except TooFewDemonstrations as e:  # collect's own advice names options the gauge does not have
        raise TooFewDemonstrations(e.ok, e.asked, e.tried, "the expert fails too many seeds: lower "
                                   "--action-noise or --demos") from None
    index = read_object(raw.with_suffix(".json"), "delete the gauge's demos folder")
    noise, n = index.get("bagbc_collect", {}).get("action_noise", 0.0), len(index.get("episodes", []))
    if noise != cfg.action_noise or n != cfg.demos:
        raise UserError(f"{raw} holds {n} demonstrations collected with --action-noise {noise}, not "
                        f"{cfg.demos} with {cfg.action_noise}: give another --out")
    data = out / "data"
    timed("convert", (data / "manifest.json").exists(), lambda: convert(ConvertConfig(
        raw=raw, out=data, obs=ObsConfig(mode="state"), overwrite=True, procs=cfg.procs)))
    run = out / f"state-learner-s{cfg.seed}"
    tcfg = train_config(data=[data], preset="state-mlp", steps=cfg.steps, seed=cfg.seed, out=run, overwrite=True,
                        log_every=max(1, min(500, cfg.steps)), checkpoint_every=max(1, min(2500, cfg.steps)))
    train_unless_done(tcfg, replace=False, runner=lambda n, done, fn: timed("train", done, fn))
    return run


def check_config(cfg: GaugeConfig) -> GaugeConfig:
    if cfg.task not in TASKS and cfg.task not in TASKS.values():
        raise UserError(f"no gauge for {cfg.task!r}: give one of {', '.join(TASKS)}")
    if cfg.policy is not None and not cfg.policy.exists():
        raise UserError(f"--policy {cfg.policy}: no such run")
    if cfg.demos < 1 or cfg.steps < 1 or cfg.procs < 1:
        raise UserError("--demos, --steps and --procs must be at least 1")
    return dataclasses.replace(cfg, task=next((k for k, v in TASKS.items() if v == cfg.task), cfg.task))


def gauge_command(cfg: GaugeConfig) -> Path:
    return gauge(check_config(cfg))


COMMANDS = {"gauge": (GaugeConfig, gauge_command)}
