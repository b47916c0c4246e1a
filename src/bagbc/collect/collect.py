"""``bagbc collect``: expert demonstrations saved in ManiSkill3's own trajectory format.

Each worker process drives its own CPU env with the task's expert, one seed after another,
and keeps only successful episodes (ManiSkill3's ``RecordEpisode`` writes them). With several
processes, process i tries seeds ``seed + i, seed + i + procs, ...``: the output is deterministic
for a given (seed, procs). The parts are merged into ``OUT/<env_id>.h5`` + ``.json``, written
under a temporary name and renamed only when complete.
"""

from __future__ import annotations

import contextlib
import io
import json
import multiprocessing as mp
import os
import shutil
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from bagbc.errors import UserError

#: A demonstration's step limit where the task declares none (TaskSpec.step_limit): ManiSkill3's
#: planners need more than some tasks' registered 50 (PushCube-v1's expert takes 50-99 steps).
UNDECLARED_STEPS = 500


class TooFewDemonstrations(UserError):
    """The expert succeeded on fewer seeds than demonstrations were asked for, within the attempts allowed."""

    def __init__(self, ok: int, asked: int, tried: int, advice: str = "raise --max-attempts, or pass --allow-fewer "
                 "to keep them"):
        self.ok, self.asked, self.tried = ok, asked, tried
        super().__init__(f"only {ok} of {asked} demonstrations succeeded ({tried} seeds tried); nothing written: "
                         f"{advice}")


@dataclass
class CollectConfig:
    """Collect expert demonstrations (ManiSkill3 .h5 + .json)."""

    env: str = "PickCube-v1"
    """ManiSkill3 (or bagbc) env id with an expert; `bagbc collect --list` shows them."""
    episodes: int = 50
    """Number of successful demonstrations to keep."""
    out: Path = Path("demos")
    """Output folder; the trajectory is written to OUT/<env>.h5 and OUT/<env>.json."""
    seed: int = 0
    """First episode seed; seeds that fail are skipped and the next one tried."""
    procs: int = 1
    """Parallel worker processes (each its own CPU simulator)."""
    max_episode_steps: int | None = None
    """Step limit per demonstration (default: the task's own limit where it declares one, 200 for chairs
    and buckets, so that a kept demonstration is a success by the task's rules; else
    :data:`UNDECLARED_STEPS`, 500)."""
    max_attempts: int | None = None
    """Stop after this many seeds in all (default: 3 x episodes + 10)."""
    split: str | None = None
    """Object split for tasks that declare splits (bagbc's cabinets, chairs, buckets: train, val or test; default: the task's own, train)."""
    env_kwargs: str = "{}"
    """Extra gym.make keyword arguments as JSON, e.g. '{"object_ids": [0, 1]}' for bagbc's procedural tasks."""
    action_noise: float = 0.0
    """Std of Gaussian noise added to the executed actions (not to the recorded ones; the gripper's
    dimension is left alone): the data then shows how the expert recovers from small errors (DART).
    Only for experts whose action depends on the current state (bagbc's cabinet expert)."""
    overwrite: bool = False
    """Replace an existing OUT/<env>.h5."""
    allow_fewer: bool = False
    """Keep (and exit 0 with) fewer demonstrations than --episodes when the expert fails too often;
    without it that is an error and nothing is written."""
    list: bool = False
    """Print the env ids that have an expert and exit."""


def _parse_env_kwargs(text: str) -> dict:
    try:
        kw = json.loads(text)
    except json.JSONDecodeError as e:
        raise UserError(f"--env-kwargs is not valid JSON: {e}") from None
    if not isinstance(kw, dict):
        raise UserError("--env-kwargs must be a JSON object, e.g. '{\"object_ids\": [0, 1]}'")
    return kw


def _worker(args: dict, queue, stop=None) -> None:
    """One collection process; reports ('ok'|'fail'|'error', seed, info) per attempt. ``stop`` set
    (the in-thread worker's Event): it ends after this attempt and closes its env before the exit."""
    try:
        from bagbc.sim.quiet import quiet_maniskill

        quiet_maniskill()
        from mani_skill.utils.wrappers.record import RecordEpisode

        from bagbc.envs.make import make_env
        from bagbc.tasks import get_task

        task = get_task(args["env_id"])
        solve = task.expert
        env = make_env(
            args["env_id"],
            obs_mode="none",
            control_mode=task.expert_control_mode,
            sim_backend="cpu",
            max_episode_steps=args["max_episode_steps"],
            env_kwargs=args["env_kwargs"],
            render_mode="rgb_array",
        )
        if args["action_noise"] > 0:
            from bagbc.collect.noise import ActionNoise

            env = ActionNoise(env, args["action_noise"])
        part = Path(args["part"])
        env = RecordEpisode(
            env,
            output_dir=str(part.parent),
            trajectory_name=part.stem,
            save_video=False,
            source_type="motionplanning" if task.expert_control_mode == "pd_joint_pos" else "scripted",
            source_desc=f"bagbc collect: expert for {args['env_id']}",
            record_reward=True,
            save_on_reset=False,
        )
        kept = 0
        for k in range(args["max_attempts"]):
            if kept >= args["quota"] or (stop is not None and stop.is_set()):
                break
            seed = args["start"] + k * args["stride"]
            try:
                with contextlib.redirect_stdout(io.StringIO()):
                    res = solve(env, seed=seed)
            except Exception as e:  # a planner failure is a failed attempt, not a crash
                res = -1
                queue.put(("note", seed, f"{type(e).__name__}: {e}"))
            ok = res != -1 and bool(res[-1]["success"].item())
            # experts drive past truncation: a demonstration longer than the limit is not kept
            if ok and args["max_episode_steps"] is not None:
                ok = int(env.unwrapped.elapsed_steps.max()) <= args["max_episode_steps"]
            env.flush_trajectory(save=ok)
            kept += ok
            queue.put(("ok" if ok else "fail", seed, None))
        env.close()
        queue.put(("done", kept, None))
    except BaseException as e:  # report, so the parent can say what went wrong
        queue.put(("error", None, f"{type(e).__name__}: {e}\n{traceback.format_exc()}"))


def _remove_if_empty_tree(top: Path, tmp: Path) -> None:
    """Remove ``top`` (a folder this collection created) when it holds nothing but ``tmp``."""
    shutil.rmtree(tmp, ignore_errors=True)
    for p in sorted([top, *top.rglob("*")], key=lambda p: len(p.parts), reverse=True):
        try:
            p.rmdir()
        except OSError:
            pass


def _checked(cfg: CollectConfig):
    """The task's spec and the env's keyword arguments, every setting checked before anything is written."""
    from bagbc.envs.make import check_env_id
    from bagbc.tasks import expert_env_ids, get_task, split_env_ids

    if cfg.episodes < 1:
        raise UserError("--episodes must be at least 1")
    if cfg.procs < 1:
        raise UserError("--procs must be at least 1")
    if cfg.max_attempts is not None and cfg.max_attempts < 1:
        raise UserError("--max-attempts must be at least 1 (leave it out for the default, 3 x episodes + 10)")
    if cfg.max_attempts is not None and cfg.max_attempts < cfg.episodes and not cfg.allow_fewer:
        raise UserError(f"--max-attempts {cfg.max_attempts} cannot give {cfg.episodes} demonstrations; "
                        "raise it, or pass --allow-fewer")
    if cfg.max_episode_steps is not None and cfg.max_episode_steps < 1:
        raise UserError("--max-episode-steps must be at least 1")
    check_env_id(cfg.env)
    spec = get_task(cfg.env)
    if spec.expert is None:
        raise UserError(f"no expert for '{cfg.env}'; experts exist for: {', '.join(expert_env_ids())}")
    env_kwargs = _parse_env_kwargs(cfg.env_kwargs)
    if not 0 <= cfg.action_noise < 1:
        raise UserError(f"--action-noise must be in [0, 1) (a std in action units), not {cfg.action_noise}")
    if cfg.split is not None:
        if not spec.splits:
            raise UserError(f"'{cfg.env}' has no object splits; --split applies to: {', '.join(split_env_ids())}")
        if cfg.split not in spec.splits:
            raise UserError(f"--split must be one of {', '.join(spec.splits)} for {cfg.env}, not '{cfg.split}'")
        if env_kwargs.get("split", cfg.split) != cfg.split:
            raise UserError(f"--split {cfg.split} contradicts --env-kwargs split '{env_kwargs['split']}'")
        env_kwargs["split"] = cfg.split
    if (cfg.out / f"{cfg.env}.h5").exists() and not cfg.overwrite:
        raise UserError(f"{cfg.out / f'{cfg.env}.h5'} exists; choose another --out or pass --overwrite")
    if cfg.out.exists() and not cfg.out.is_dir():
        raise UserError(f"--out {cfg.out} is a file, not a folder; choose another --out")
    return spec, env_kwargs


def _jobs(cfg: CollectConfig, spec, env_kwargs: dict, tmp: Path) -> list[dict]:
    """One job per worker: seeds start + i, start + i + procs, ...; the episodes and attempts shared out."""
    procs = min(cfg.procs, cfg.episodes)
    steps = cfg.max_episode_steps or spec.step_limit or UNDECLARED_STEPS
    attempts_total = cfg.max_attempts or 3 * cfg.episodes + 10
    return [dict(env_id=cfg.env, start=cfg.seed + i, stride=procs, quota=cfg.episodes // procs + (i < cfg.episodes % procs),
                 max_attempts=max(1, attempts_total // procs), part=str(tmp / f"part{i}.h5"), max_episode_steps=steps,
                 env_kwargs=env_kwargs, action_noise=cfg.action_noise) for i in range(procs)]


def _run_workers(env_id: str, jobs: list[dict], episodes: int) -> tuple[int, int, list[str]]:
    """Run the jobs (one in a thread, more in spawned processes) with a progress bar; returns the
    successful and failed attempts and the experts' exceptions (one note per attempt that raised)."""
    from bagbc.progress import progress

    if len(jobs) == 1:  # no process start-up cost: the one worker runs in a thread
        import queue as queue_mod
        import threading

        queue = queue_mod.Queue()
        stop = threading.Event()
        workers = [threading.Thread(target=_worker, args=(jobs[0], queue, stop), daemon=True)]
    else:
        ctx, stop = mp.get_context("spawn"), None
        queue = ctx.Queue()
        workers = [ctx.Process(target=_worker, args=(j, queue), daemon=True) for j in jobs]
    for w in workers:
        w.start()
    ok = fail = done = 0
    notes: list[str] = []
    try:
        with progress() as bar:
            task = bar.add_task(f"collect {env_id}", total=episodes, info="")
            while done < len(jobs):
                try:
                    kind, a, b = queue.get(timeout=5)
                except Exception:
                    if not any(w.is_alive() for w in workers):
                        raise UserError("a collection worker died without reporting (see messages above)")
                    continue
                if kind == "ok":
                    ok += 1
                    bar.advance(task)
                elif kind == "fail":
                    fail += 1
                elif kind == "note":
                    notes.append(f"seed {a}: {b}")
                elif kind == "done":
                    done += 1
                elif kind == "error":
                    if os.environ.get("BAGBC_DEBUG") == "1":
                        raise RuntimeError(f"collection worker failed: {b}")
                    raise UserError(f"collection failed: {b.splitlines()[0]} (BAGBC_DEBUG=1 shows the traceback)")
                bar.update(task, info=f"success {ok / max(ok + fail, 1):.0%} ({ok}/{ok + fail} seeds)")
        for w in workers:
            w.join()
    finally:
        for w in workers:
            if w.is_alive() and hasattr(w, "terminate"):
                w.terminate()
            elif w.is_alive():  # the thread: its attempt ends, its env closes (else the exit aborts)
                stop.set()
                w.join(timeout=60)
    return ok, fail, notes


def _merge_into_place(jobs: list[dict], tmp: Path, final_h5: Path, collected: dict) -> None:
    """The workers' parts merged into one ManiSkill3 file, ``collected`` recorded in its .json,
    moved into place (the .json first: the .h5 appearing marks completion)."""
    parts = [j["part"] for j in jobs if Path(j["part"]).exists()]
    merged = tmp / "merged.h5"
    with contextlib.redirect_stdout(io.StringIO()):
        from mani_skill.trajectory.merge_trajectory import merge_trajectories

        merge_trajectories(str(merged), parts)
    index = json.loads(merged.with_suffix(".json").read_text())
    index["bagbc_collect"] = collected
    merged.with_suffix(".json").write_text(json.dumps(index, indent=2))
    if final_h5.exists():
        final_h5.unlink()
    shutil.move(str(merged.with_suffix(".json")), str(final_h5.with_suffix(".json")))
    shutil.move(str(merged), str(final_h5))


def collect(cfg: CollectConfig) -> Path:
    """Expert demonstrations of ``cfg.env`` into OUT/<env>.h5 (+ .json), ManiSkill3's trajectory format."""
    from bagbc.progress import console
    from bagbc.safety import remove_stale
    from bagbc.sim.quiet import quiet_maniskill

    quiet_maniskill()
    spec, env_kwargs = _checked(cfg)
    out_dir = cfg.out
    final_h5 = out_dir / f"{cfg.env}.h5"
    created = next((p for p in reversed([out_dir, *out_dir.parents]) if not p.exists()), None)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot create output folder {out_dir}: {e.strerror}") from None
    remove_stale(out_dir, f".bagbc-collect-{cfg.env}-")  # what killed collections left
    tmp = out_dir / f".bagbc-collect-{cfg.env}-{os.getpid()}-{int(time.time() * 1000)}"
    tmp.mkdir()
    jobs = _jobs(cfg, spec, env_kwargs, tmp)
    t0 = time.time()
    try:
        ok, fail, notes = _run_workers(cfg.env, jobs, cfg.episodes)
        if ok == 0:
            raise UserError(f"no successful demonstrations for {cfg.env} in {fail} attempts; nothing written")
        if ok < cfg.episodes and not cfg.allow_fewer:
            raise TooFewDemonstrations(ok, cfg.episodes, ok + fail)
        _merge_into_place(jobs, tmp, final_h5, {"action_noise": cfg.action_noise,
                                                "expert_control_mode": spec.expert_control_mode})
    except BaseException:
        if created is not None and not final_h5.exists():  # leave no empty folder behind
            _remove_if_empty_tree(created, tmp)
        raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    console.print(f"collected {ok} successful {cfg.env} demonstrations ({ok}/{ok + fail} seeds succeeded) "
                  f"in {time.time() - t0:.1f} s -> {final_h5}")
    if notes:
        console.print(f"the expert raised in {len(notes)} attempt(s), counted as failed (first: {notes[0]})")
    if ok < cfg.episodes:
        console.print(f"[yellow]only {ok} of {cfg.episodes} asked for (--allow-fewer): the expert failed too often "
                      f"(raise --max-attempts)[/yellow]")
    return final_h5
