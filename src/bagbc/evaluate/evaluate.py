"""``bagbc eval``: success rates in the simulator, on training objects and on unseen ones.

The evaluation's settings and its order are here; which episodes it runs is
:mod:`bagbc.evaluate.episodes`, where its results are kept and reused :mod:`bagbc.evaluate.results`,
its summary :mod:`bagbc.evaluate.summary`, the stepping of envs the rollout engine
:mod:`bagbc.evaluate.rollout`."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import tyro

from bagbc.errors import UserError
from bagbc.evaluate.episodes import check_seeds, episode_seeds, object_splits, split_episodes
from bagbc.evaluate.summary import print_table, summarize
from bagbc.policy import default_max_steps


@dataclass
class EvalConfig:
    """Roll a trained policy out in ManiSkill3 and measure its success."""

    model: Annotated[Path, tyro.conf.Positional]
    """A run folder, a checkpoint folder, or a model folder."""
    env: str | None = None
    """Env id to evaluate on (default: the model's task; required for multi-task models)."""
    split: Literal["train", "val", "test", "all"] = "all"
    """Objects to evaluate on, for tasks with object splits (bagbc's cabinets): training, validation
    (for choosing a recipe), unseen test objects, or all of the task's splits."""
    episodes: int = 50
    """Episodes per evaluation seed (and per split)."""
    seeds: list[int] = field(default_factory=lambda: [0])
    """Evaluation seeds (rounds); results are reported as mean ± std over them."""
    max_steps: int | None = None
    """Step limit per episode (default: 1.2 x the longest demonstration, rounded up to 10, at most the
    task's own limit: 200 steps for chairs and buckets)."""
    until_success: bool = True
    """End an episode at its first success (the challenge's measure, success once); off: run every
    episode to the step limit, so that success at the end is meaningful too."""
    balanced: bool = False
    """Objects balanced: episode i of a split runs object i mod K of its K objects (its start from
    the episode seed), so every object gets the same episodes and every policy evaluated so sees
    exactly the same ones (what a paired comparison needs). Off: each episode draws its object."""
    objects: int | None = None
    """Only the first N objects of each split, a smaller, cheaper sample of its objects: with
    --balanced episode i runs object i mod N; without, each episode draws among the N as a split of
    N objects would. Default: all of them."""
    num_envs: int = 1
    """Parallel environments (CPU: worker processes)."""
    dropout_samples: int = 0
    """Per step, also the action's std over this many passes with dropout on (>= 2; 0: off): a
    learner's own uncertainty, the length-free baseline for the members' disagreement as a warning
    of failure. The actions, and so the outcomes, are the same either way."""
    video: int = 0
    """Save mp4 videos of the first K episodes."""
    out: Path | None = None
    """Output folder (default: MODEL/eval/<name of the settings>, named by eval_name)."""
    overwrite: bool = False
    """Re-run an evaluation whose results exist with the same settings (without it they are reused),
    or replace results made with other settings in --out."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    """Where the policy runs."""
    allow_seed_overlap: bool = False
    """Evaluate even if an episode seed appears in the training data (not an honest test)."""
    ray: str | None = None
    """Spread the episodes over Ray workers: 'local' or a cluster address."""
    offline: Path | None = None
    """No simulation: the policy's action error on every frame of this converted dataset (e.g.
    held-out demonstrations of validation or test objects: `bagbc collect --split val`, then
    `bagbc convert` as the training data was). Seconds instead of minutes, but open-loop: it is
    reported beside success rates, never instead of them. Results: MODEL/eval/offline-<dataset>-<hash>/."""


def check_episodes(episodes: int) -> None:
    if episodes < 1:
        raise UserError("--episodes must be at least 1")


def check_args(cfg: "EvalConfig") -> None:
    """The arguments that are wrong whatever the model: refused before anything loads."""
    check_episodes(cfg.episodes)
    if not cfg.seeds:
        raise UserError("--seeds needs at least one seed")
    dup = sorted({s for s in cfg.seeds if list(cfg.seeds).count(s) > 1})
    if dup:
        raise UserError(f"--seeds repeats {', '.join(map(str, dup))}: a seed's episodes would be run and counted twice")
    if any(s < 0 for s in cfg.seeds):
        raise UserError("--seeds must be 0 or more")
    if cfg.max_steps is not None and cfg.max_steps < 1:
        raise UserError("--max-steps must be at least 1 (leave it out for the default)")
    if cfg.num_envs < 1:
        raise UserError("--num-envs must be at least 1")
    if cfg.video < 0:
        raise UserError("--video must be 0 or more")
    if cfg.objects is not None and cfg.objects < 1:
        raise UserError("--objects N needs N >= 1 (the first N objects of each split)")
    if cfg.dropout_samples == 1 or cfg.dropout_samples < 0:
        raise UserError("--dropout-samples needs 2 or more passes (0: off)")
    if cfg.dropout_samples and cfg.ray:
        raise UserError("--dropout-samples runs in local env processes only; leave out --ray")


def evaluate_model(policy, env_id: str, split: str, episodes: int, rounds: list[int],
                   max_steps: int | None = None, num_envs: int = 1, video: int = 0,
                   video_dir: Path | None = None, allow_seed_overlap: bool = False,
                   label: str = "eval", runner=None, until_success: bool = True,
                   balanced: bool = False, objects: int | None = None, dropout_samples: int = 0) -> dict:
    """The whole evaluation of a :class:`bagbc.policy.Policy` on ``env_id`` (one of its tasks, which
    it is set to); returns the results dict (also what results.json holds). ``runner``: the episodes'
    backend, ``runner(policy, spec, seeds, on_episode=, until_success=, objects=) -> (episodes,
    timing)`` (None: local env processes, :func:`bagbc.evaluate.rollout.run_episodes`)."""
    from bagbc.evaluate.rollout import run_episodes
    from bagbc.progress import progress
    from bagbc.envs.make import check_env_id

    check_env_id(env_id)
    meta, model = policy.meta, policy.model
    policy.set_task(env_id)
    task = env_id
    check_args(EvalConfig(model=Path("."), episodes=episodes, seeds=list(rounds), max_steps=max_steps,
                          num_envs=num_envs, video=video, dropout_samples=dropout_samples,
                          ray="backend" if dropout_samples and runner is not None else None))
    _check_dropout(model, dropout_samples)
    splits = object_splits(env_id, split)
    seeds = episode_seeds(rounds, episodes)
    check_seeds(meta, task, seeds, allow_seed_overlap)
    steps = max_steps or default_max_steps(meta, task)
    all_eps: list[dict] = []
    timing = {"env_steps": 0, "seconds": 0.0, "policy_seconds": 0.0}
    total = episodes * len(rounds) * len(splits)
    with progress() as bar:
        t = bar.add_task(f"{label} {env_id}", total=total, info="")
        done = {"n": 0, "ok": 0}

        def on_episode(ep):
            done["n"] += 1
            done["ok"] += ep["success_once"]
            bar.update(t, advance=1, info=f"success {done['ok']}/{done['n']}")

        for sp in splits:
            spec, assigned = split_episodes(policy, env_id, sp, steps, episodes, balanced, objects)
            for r in rounds:
                if runner is not None:  # another backend, chosen by the command layer (Ray)
                    eps, tm = runner(policy, spec, seeds[r], on_episode=on_episode, until_success=until_success,
                                     objects=assigned)
                else:
                    eps, tm = run_episodes(policy, spec, seeds[r], num_envs,
                                           video_first=video if r == rounds[0] else 0, on_episode=on_episode,
                                           until_success=until_success, objects=assigned,
                                           dropout_samples=dropout_samples)
                all_eps.extend(_labelled(eps, sp, r, video_dir))
                for k in timing:
                    timing[k] += tm[k]
    timing["steps_per_s"] = timing["env_steps"] / max(timing["seconds"], 1e-9)
    return {"env_id": env_id, "task": task, "split": split, "max_steps": steps, "num_envs": num_envs,
            "until_success": until_success, "balanced": bool(balanced), "objects": objects,
            "dropout_samples": dropout_samples, "render": _rendering(meta),
            "rounds": rounds, "episodes_per_round": episodes, "summary": summarize(all_eps), "timing": timing,
            "members": model.cfg.members, "episodes": all_eps}


def _check_dropout(model, samples: int) -> None:
    """--dropout-samples needs a model with dropout to sample."""
    from bagbc.model.layers import StackedDropout

    if samples and not any(isinstance(m, StackedDropout) for m in model.modules()):
        raise UserError("--dropout-samples: this model has no dropout to sample")


def _labelled(eps: list[dict], split: str, rnd: int, video_dir: Path | None) -> list[dict]:
    """The episodes of one split and seed round, labelled so; their videos written to ``video_dir``."""
    for e in eps:
        e.update(split=split, round=rnd)
        frames = e.pop("video", None)
        if frames and video_dir is not None:
            _save_video(frames, video_dir / f"{split}-seed{e['seed']}.mp4")
    return eps


def _rendering(meta: dict) -> str | None:
    """How the env rendered its point clouds, as the policy's data was made (None: state observations)."""
    obs = meta.get("obs") or {}
    if obs.get("mode", "pointcloud") != "pointcloud":
        return None
    return f"{obs.get('render', 'fast')}, {obs.get('shading', 'lit')}"


def _save_video(frames: list, path: Path) -> None:
    import imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(str(path), [np.asarray(f, dtype=np.uint8) for f in frames], fps=20)


def evaluate(cfg: EvalConfig, runner=None) -> dict:
    """``bagbc eval``: the evaluation of these settings, reused when its results exist for this very
    model; the results folder is locked while it is written (one writer per folder). In order: the
    arguments, the model (loaded once, the bytes loaded hashed), the result store, the episodes."""
    from bagbc.evaluate.results import ResultStore, requested_settings
    from bagbc.lock import folder_lock
    from bagbc.policy import Policy
    from bagbc.progress import console

    check_args(cfg)  # before loading the model
    if cfg.offline is not None:
        from bagbc.evaluate.offline import evaluate_offline

        return evaluate_offline(cfg)
    policy = Policy.load(cfg.model, cfg.device)
    env_id = cfg.env or policy.trained_task()
    source, here = policy.source, policy.source.sha256
    store = ResultStore.for_eval(cfg, env_id, source.eval_home)
    members = policy.model.cfg.members
    title = (f"{env_id}: {members}-member policy, {cfg.episodes} episodes x {len(cfg.seeds)} seed(s), "
             "limit {} steps")
    with folder_lock(store.folder, "bagbc eval"):
        old = store.reusable(requested_settings(cfg, env_id), here, cfg.overwrite)
        if old is not None:
            print_table(old["summary"], title.format(old["max_steps"]), members)
            console.print(f"reusing the evaluation with these settings (pass --overwrite to run it again); "
                          f"results -> {store.path}")
            return old
        with store.writing():
            t0 = time.time()
            res = evaluate_model(policy, env_id, cfg.split, cfg.episodes, list(cfg.seeds), cfg.max_steps,
                                 cfg.num_envs, cfg.video, store.folder / "videos", cfg.allow_seed_overlap,
                                 runner=runner, until_success=cfg.until_success, balanced=cfg.balanced,
                                 objects=cfg.objects, dropout_samples=cfg.dropout_samples)
            res.update(model=str(source.path.resolve()), model_sha256=here, model_step=policy.meta.get("step"),
                       config={k: str(v) if isinstance(v, Path) else v for k, v in asdict(cfg).items()},
                       wall_seconds=time.time() - t0)
            store.write(res)
    print_table(res["summary"], title.format(res["max_steps"]), members)
    rendering = f" ({res['render']} rendering)" if res.get("render") else ""
    console.print(f"{res['timing']['steps_per_s']:.1f} env steps/s{rendering}; results -> {store.path}")
    return res
